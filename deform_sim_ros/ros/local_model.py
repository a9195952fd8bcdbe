"""A local contact model rendered at the device's rate: force at transport speed (ROS-free).

The simulation's force reaches the hand a physics step and two network hops after the pose
that caused it, and only as often as the physics steps. A haptic device wants a force for the
pose it has *now*. The answer of the haptics literature is an intermediate representation
(Adachi et al. 1995; Mark et al. 1996) or a multirate local linearisation (Çavuşoğlu & Tendick
2000): the simulation sends, with every step, a local model of the contact, and the device side
evaluates that model at every new pose, the simulation's force being the truth it converges to.

Ours is a power-law contact against the tangent plane of the proxy (core/contact.py). Each update
carries the force F₀ (N) the body exerted for the tool centre x₀ (m, world), the contact normal n
and the signed depth δ₀ (m; > 0 the proxy's depth in contact, ≤ 0 minus the tool's clearance from
the tangent plane at the nearest surface point; ``Simulation.contact_info``). For a tool at x,

    δ(x) = δ₀ + min((x₀ − x)·n, v_max·(a + h)),       a = age of the update (s), h = 1 ms,
    F(x) = 0                                           if δ(x) ≤ 0,
    F(x) = F₀ + [K δ(x)^p − K max(δ₀, 0)^p] n          otherwise, normal part ≥ 0, |F| ≤ f_max,

with K (N/m^p) measured on the last update in contact, K = (F₀·n)/δ₀^p (a new K needs
δ₀ ≥ ``depth_floor``), and the change
of the normal force bounded by ``k_max``·|δ(x) − δ₀| (N). The depth may grow no faster than the
proxy's own speed limit v_max (m/s; the simulation re-acquires a jump at bounded speed, so must
its model), withdrawal is immediate (as the proxy's). At x = x₀ the model returns exactly the
simulation's force; out of contact it renders the touch before the simulation has seen it, once a
K is known (before the first contact K = 0: the first touch is felt one update late).

Without a plane (n = 0: far from the body, or a cloth, whose δ is 0), it holds F₀ (zero-order
hold). An update older than ``stale_s`` renders zero.

The exponent p: a half-space pressed by a sphere has p = 3/2 (Hertz; Johnson 1985 §4.2), but
the bodies here are 10 cm spheres pressed 2–8 mm by a 1 cm tool, whose force grows nearly
linearly with depth. ``python -m deform_sim_ros.bench.local_model --lags 2,5,10 --exponents 1,1.5``
renders sphere_fem's press and stroke 2–10 ms late: p = 1 gives the least error at every lag
(press / stroke, % of the peak: 0.95 / 1.16 at 2 ms, 2.05 / 2.75 at 5 ms, 3.96 / 5.39 at 10 ms;
holding the last force: 1.15 / 1.58, 2.52 / 3.82, 4.77 / 7.44; p = 1.5: 1.22 / 1.18, 2.95 / 2.91,
6.95 / 6.08, worse than holding on the press), so p = 1 is the default.
"""
from __future__ import annotations

import math

import numpy as np

DEFAULT_EXPONENT = 1.0

#: Fields of ``probe/local_model`` (std_msgs/Float64MultiArray, one dimension labelled with them),
#: published by sim_node after every tick with the wrench of that tick: the stamp of that wrench
#: (sec, nanosec), the contact flag (1/0), the tool centre x₀ that was applied (m, world), the
#: force F₀ (N, world, as on probe/wrench), the normal n, the signed depth δ₀ (m) and the proxy's
#: speed limit v_max (m/s).
LOCAL_MODEL_FIELDS = ("sec", "nanosec", "active", "x", "y", "z", "fx", "fy", "fz", "nx", "ny", "nz",
                      "depth", "max_speed")
LEAD_S = 1e-3          # h: one step of depth growth allowed even for a fresh update


class LocalContactModel:
    """Power-law-against-the-tangent-plane local model of the probe contact (module docstring)."""

    def __init__(self, k_max: float = 1.0e4, f_max: float = 50.0, depth_max: float = math.inf,
                 stale_s: float = 0.1, exponent: float = DEFAULT_EXPONENT, depth_floor: float = 2e-4,
                 v_max: float = math.inf):
        for name, v in (("k_max", k_max), ("f_max", f_max), ("stale_s", stale_s), ("exponent", exponent),
                        ("depth_max", depth_max), ("v_max", v_max)):
            if not (v > 0):
                raise ValueError(f"{name}: got {v!r}; allowed: a number > 0")
        self.k_max, self.f_max, self.depth_max = float(k_max), float(f_max), float(depth_max)
        self.stale_s, self.exponent, self.depth_floor = float(stale_s), float(exponent), float(depth_floor)
        self.v_max = float(v_max)
        self.t = -math.inf
        self.active = False
        self.depth = 0.0
        self.stiffness = 0.0        # K, N/m^p: kept across updates out of contact
        self.updates = 0
        self._f0 = self._x0 = self._n = (0.0, 0.0, 0.0)     # F₀, x₀, n as plain floats

    f0 = property(lambda self: np.array(self._f0), doc="F₀ (3,) N, world")
    x0 = property(lambda self: np.array(self._x0), doc="x₀ (3,) m, world: the tool centre the update is for")
    n = property(lambda self: np.array(self._n), doc="the contact normal (3,), zero without a plane")

    def update(self, t: float, active: bool, normal, depth: float, force, device,
               v_max: float | None = None) -> None:
        """The simulation's result at time ``t`` (s): contact flag, normal (3,), signed depth δ₀
        (m), force (3,) N, for the tool centre ``device`` (3,) m; ``v_max`` the proxy's speed
        limit (m/s) if it changed. Plain floats: it runs at every physics tick (~2 µs)."""
        fx, fy, fz = float(force[0]), float(force[1]), float(force[2])
        x0 = (float(device[0]), float(device[1]), float(device[2]))
        nx, ny, nz = float(normal[0]), float(normal[1]), float(normal[2])
        depth, t = float(depth), float(t)
        if not math.isfinite(fx + fy + fz + x0[0] + x0[1] + x0[2] + nx + ny + nz + depth + t) and not all(
                math.isfinite(c) for c in (fx, fy, fz, *x0, nx, ny, nz, depth, t)):
            self.t = t if math.isfinite(t) else -math.inf
            self.active = False
            self._f0 = self._n = (0.0, 0.0, 0.0)
            return                                      # renders zero (f0 = 0, no plane)
        self.t = t
        self.active = bool(active)
        self.depth = min(depth, self.depth_max)
        nn = math.sqrt(nx * nx + ny * ny + nz * nz)
        if nn > 0 and not (self.active and self.depth == 0.0):
            nx, ny, nz = nx / nn, ny / nn, nz / nn
        else:                                           # no plane; in contact without a depth (a cloth): hold F₀
            nx = ny = nz = 0.0
        if v_max is not None and v_max > 0:
            self.v_max = float(v_max)
        self._f0, self._x0, self._n = (fx, fy, fz), x0, (nx, ny, nz)
        fn = fx * nx + fy * ny + fz * nz
        if self.active and self.depth >= self.depth_floor and fn > 0:
            self.stiffness = float(fn / self.depth ** self.exponent)
        self.updates += 1

    def render(self, t: float, x) -> np.ndarray:
        """The force (3,) N for a tool centre ``x`` (m) at time ``t`` (s)."""
        return np.array(self.render_xyz(t, x))

    def render_xyz(self, t: float, x) -> tuple[float, float, float]:
        """:meth:`render` as a tuple of plain floats: it runs at every device pose (~2 µs)."""
        age = t - self.t
        f0x, f0y, f0z = self._f0
        if age > self.stale_s or not math.isfinite(f0x + f0y + f0z):
            return (0.0, 0.0, 0.0)
        nx, ny, nz = self._n
        if nx * nx + ny * ny + nz * nz == 0.0:          # no plane: zero-order hold
            return self._limit(f0x, f0y, f0z)
        x0 = self._x0
        dd = (x0[0] - x[0]) * nx + (x0[1] - x[1]) * ny + (x0[2] - x[2]) * nz
        dd = min(dd, self.v_max * (max(age, 0.0) + LEAD_S))
        d = min(self.depth + dd, self.depth_max)
        if d <= 0.0:
            return (0.0, 0.0, 0.0)
        p = self.exponent
        dfn = self.stiffness * (d ** p - max(self.depth, 0.0) ** p)
        bound = self.k_max * abs(d - self.depth)
        dfn = min(max(dfn, -bound), bound)
        fx, fy, fz = f0x + dfn * nx, f0y + dfn * ny, f0z + dfn * nz
        fn = fx * nx + fy * ny + fz * nz
        if fn < 0.0:
            fx, fy, fz = fx - fn * nx, fy - fn * ny, fz - fn * nz
        return self._limit(fx, fy, fz)

    def _limit(self, fx: float, fy: float, fz: float) -> tuple[float, float, float]:
        mag = math.sqrt(fx * fx + fy * fy + fz * fz)
        if mag > self.f_max:
            s = self.f_max / mag
            fx, fy, fz = fx * s, fy * s, fz * s
        return (fx, fy, fz)
