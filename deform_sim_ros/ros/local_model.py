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


class MediatedContactModel:
    """The operator side's own model of the contact, for model-mediated teleoperation (Mitra &
    Niemeyer 2008, "Model-mediated telemanipulation", IJRR 27(2)): the device renders this model
    at its own rate, with no delay in the force loop, and the simulation's results, however late,
    only *update* the model.

    The model is the body's rest surface near the contact as a sphere of tool centres (centre C,
    radius ρ: a plane when ρ = ∞) and a power-law force along its normal,

        δ(x) = ρ − |x − C|,     n(x) = (x − C)/|x − C|,     F(x) = K δ(x)^p n(x)  (δ > 0), 0 otherwise

    (p = 1.5 by default: a sphere pressed into an elastic body is Hertz's contact, F ∝ δ^{3/2},
    and sphere_fem's quasi-static curve follows it: K = F/δ^{1.5} is 6.2, 6.1, 6.1 kN/m^1.5 at 1,
    3, 5 mm, where F/δ grows from 195 to 430 N/m — a linear model fitted at one depth would be
    wrong at the next), identified from each update (tool centre x₀, normal n₀, signed depth δ₀,
    force F₀: the ``probe/local_model`` fields of :class:`LocalContactModel`): the point
    q = x₀ + δ₀ n₀ lies on the surface of tool centres at rest, so C = q − ρ n₀; ρ is estimated
    from successive updates on that surface, ρ ≈ |q₂ − q₁| / |n₂ − n₁| (exact on a sphere; taken
    when the normal turned by more than 50 mrad over more than 3 mm, the median of the last 9,
    bounded to [``rho_min``, ``rho_max``]; a plane until then); K = F₀·n₀/δ₀^p from updates at
    least ``depth_floor`` deep (before the first, ``prior_stiffness``: the first touch of an
    unknown body is felt at once with a guessed stiffness, corrected as the contact's updates
    arrive, instead of a round trip later in one step). A first surface that arrives with the
    device already inside it starts through the device and drifts to where it belongs, as below.

    **Passive updates.** An update moves the parameters (q, n, 1/ρ, K) towards the new ones by the
    fraction w = 1 − exp(−Δt/τ) (Δt since the previous update, ``tau`` s), and by less if that
    would change the force rendered at the device's last position by more than ``df_max`` N: a
    late correction of the model is felt as a drift of at most ``df_max`` per update (50 N/s at
    1 kHz), never as a step; the force that the device's own motion changes is rendered at once
    (it is the model's). What energy the drift can still inject is bounded by the device's
    controller (ros/passivity.py). An update older than ``stale_s`` (none arriving) renders
    zero; a non-finite update is ignored. A contact without a surface (a cloth: in contact with
    δ₀ = 0, n₀ the force's direction) has no geometry to mediate: its F₀ is held (zero-order
    hold, as :class:`LocalContactModel` without a plane), so that the mediated model can be the
    default for every scene.

    **The geometry before contact** (:meth:`set_prior`; Mitra & Niemeyer's operator-side model
    is known *before* the first touch). The simulation reports a surface only once the tool is
    within its radius of the body's box, and that report reaches the operator a round trip T
    after the pose: a device moving at v toward the body is v·T inside (8 mm for the stroke at
    2 × 200 ms) before a model built from updates alone knows the surface. The rest surface of
    the body is known before the session moves (sim_node's transient-local ``deformable/scene``
    carries the scene; :func:`surface_prior` turns it into the rest surface of tool centres as a
    sphere: centre C_p, radius ρ_p = R + r, R the body's, r the tool's). Set before the first
    surface update, it *is* the model's first value,

        (q, n, κ, K) = (C_p + ρ_p ẑ, ẑ, 1/ρ_p, ``prior_stiffness``),    ρ estimate := ρ_p,

    so the first touch is rendered at once, δ(x) = ρ_p − |x − C_p|, F = K δ^p n(x), and the
    updates only correct it, by the passive blend above. A sphere has no preferred (q, n): before
    each blend the current sphere is re-expressed at its point nearest the update's q_u,

        u = (q_u − C)/|q_u − C|,   (q, n) ← (C + ρ u, u),   C = q − ρ n
        (the same sphere: δ(x), F(x) unchanged everywhere),

    so that the blend towards (q_u, n_u) compares the two surfaces where the update is, moving
    the sphere radially there, instead of swinging its centre (blending distant normals on one
    sphere moves C by up to ρ(1 − |m|), m = (1 − w) n + w n_u) or dragging it tangentially (a
    contact point that lags along the surface). The first surface update after the prior (no
    Δt yet) has w = 0.
    A prior set while the device is already inside it starts through the device (C_p moved by
    δ(x) along −n(x)) and drifts to the reported surface as the updates arrive: never a step.
    A prior that arrives after the first surface update is not used (the updates already hold
    the geometry).
    """

    def __init__(self, exponent: float = 1.5, tau: float = 0.03, stale_s: float = 0.5,
                 f_max: float = 50.0, depth_floor: float = 2e-4, rho_min: float = 0.01, rho_max: float = 10.0,
                 prior_stiffness: float = 6000.0, df_max: float = 0.05):
        for name, v in (("exponent", exponent), ("tau", tau), ("stale_s", stale_s), ("f_max", f_max),
                        ("prior_stiffness", prior_stiffness), ("df_max", df_max),
                        ("depth_floor", depth_floor), ("rho_min", rho_min), ("rho_max", rho_max)):
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"{name}: got {v!r}; allowed: a finite number > 0")
        self.exponent, self.tau, self.stale_s, self.f_max = float(exponent), float(tau), float(stale_s), float(f_max)
        self.depth_floor, self.rho_min, self.rho_max = float(depth_floor), float(rho_min), float(rho_max)
        self.df_max = float(df_max)
        self.t = -math.inf
        self.updates = 0
        self.has_plane = False
        # (q: a point of the surface of tool centres (m), n: its normal, κ = 1/ρ its curvature
        # (1/m, 0: a plane), K (N/m^p): the prior until the first contact update)
        self._p = ((0.0, 0.0, 0.0), (0.0, 0.0, 0.0), 0.0, float(prior_stiffness))
        self._rho_est = math.inf
        self._rhos: list[float] = []
        self._last_qn = None
        self._t_upd = None
        self._x_last = None               # the device's last rendered position
        self.x0 = (0.0, 0.0, 0.0)
        self.prior = None                 # (C_p, ρ_p) of set_prior, if it was taken
        self._f_hold = None               # F₀ of a contact without a surface (a cloth): zero-order hold
        self._surface_updates = 0         # updates that carried a surface

    def set_prior(self, center, radius: float) -> bool:
        """The rest surface of tool centres before contact: a sphere of centre ``center`` (3,) m
        and radius ``radius`` m (:func:`surface_prior`; class docstring). Taken only before the
        first surface update (False otherwise, or for a non-finite or non-positive sphere)."""
        c = (float(center[0]), float(center[1]), float(center[2]))
        rho = float(radius)
        if not (all(math.isfinite(v) for v in c) and math.isfinite(rho) and rho > 0) or self._surface_updates:
            return False
        n = (0.0, 0.0, 1.0)
        if self._x_last is not None:              # express it at the device's direction (any n is the same sphere)
            dx = (self._x_last[0] - c[0], self._x_last[1] - c[1], self._x_last[2] - c[2])
            r = math.sqrt(dx[0] * dx[0] + dx[1] * dx[1] + dx[2] * dx[2])
            if r > 0:
                n = (dx[0] / r, dx[1] / r, dx[2] / r)
                if r < rho:                       # already inside: the sphere starts through the device
                    c = (c[0] - (rho - r) * n[0], c[1] - (rho - r) * n[1], c[2] - (rho - r) * n[2])
        self._p = ((c[0] + rho * n[0], c[1] + rho * n[1], c[2] + rho * n[2]), n, 1.0 / rho, self._p[3])
        self._rho_est = rho
        self.has_plane = True
        self.prior = (c, rho)
        return True

    def alive(self, t: float) -> None:
        """The simulation answers at ``t`` (s) without an update (a wrench: sim_node publishes
        probe/local_model only once a probe is applied): the model stays current, so that a prior
        renders from the device's first pose instead of a round trip later. Staleness (``stale_s``)
        is measured from the last answer of either kind."""
        t = float(t)
        if math.isfinite(t) and t > self.t:
            self.t = t

    def update(self, t: float, active: bool, normal, depth: float, force, device, v_max=None) -> None:
        """An update (same arguments as :meth:`LocalContactModel.update`; ``v_max`` unused).
        Plain floats: it runs at every physics tick."""
        nx, ny, nz = float(normal[0]), float(normal[1]), float(normal[2])
        fx, fy, fz = float(force[0]), float(force[1]), float(force[2])
        px, py, pz = float(device[0]), float(device[1]), float(device[2])
        depth, t = float(depth), float(t)
        if not all(math.isfinite(c) for c in (nx, ny, nz, fx, fy, fz, px, py, pz, depth, t)):
            return
        self.x0 = (px, py, pz)          # the simulation's tool centre of this update (a restarted probe_node re-acquires from it)
        nn = math.sqrt(nx * nx + ny * ny + nz * nz)
        if nn == 0.0 or (depth == 0.0 and active):     # no plane (far, or a cloth): keep the model
            self.t = t
            # a contact without a depth (a cloth: no surface to press into): hold its F₀, as
            # LocalContactModel does; out of contact (far from a body) nothing is held
            self._f_hold = (fx, fy, fz) if active else None
            return
        self._f_hold = None
        n = (nx / nn, ny / nn, nz / nn)
        q = (px + depth * n[0], py + depth * n[1], pz + depth * n[2])
        if self._last_qn is not None:
            q1, n1 = self._last_qn
            dn = math.dist(n, n1)
            dq = math.dist(q, q1)
            if dn > 5e-2 and dq > 3e-3:
                self._rhos = (self._rhos + [min(max(dq / dn, self.rho_min), self.rho_max)])[-9:]
                self._rho_est = sorted(self._rhos)[len(self._rhos) // 2]
                self._last_qn = (q, n)
        else:
            self._last_qn = (q, n)
        fn = fx * n[0] + fy * n[1] + fz * n[2]
        k_new = fn / depth ** self.exponent if (active and depth >= self.depth_floor and fn > 0) else None
        self._surface_updates += 1
        if not self.has_plane:
            self._p = (q, n, 0.0 if not math.isfinite(self._rho_est) else 1.0 / self._rho_est,
                       self._p[3] if k_new is None else k_new)
            self.has_plane = True
            if self._x_last is not None:               # the device is already inside: the surface
                d0, _ = self._depth_normal(self._p, self._x_last)    # starts through it and drifts to q
                if d0 > 0:
                    self._p = ((q[0] - d0 * n[0], q[1] - d0 * n[1], q[2] - d0 * n[2]),) + self._p[1:]
        else:
            w = 0.0 if self._t_upd is None else 1.0 - math.exp(-max(t - self._t_upd, 0.0) / self.tau)
            old = self._p
            if old[2] > 0.0:                            # a sphere: re-expressed at its point nearest q
                rho0 = 1.0 / old[2]
                q0, n0 = old[0], old[1]
                c0 = (q0[0] - rho0 * n0[0], q0[1] - rho0 * n0[1], q0[2] - rho0 * n0[2])
                ux, uy, uz = q[0] - c0[0], q[1] - c0[1], q[2] - c0[2]
                un = math.sqrt(ux * ux + uy * uy + uz * uz)
                if un > 0.0:
                    u = (ux / un, uy / un, uz / un)
                    old = ((c0[0] + rho0 * u[0], c0[1] + rho0 * u[1], c0[2] + rho0 * u[2]), u, old[2], old[3])
            kap = 0.0 if not math.isfinite(self._rho_est) else 1.0 / self._rho_est
            new = self._blend(old, q, n, kap, k_new, w)
            if self._x_last is not None:
                f0 = self._force(old, self._x_last)
                f1 = self._force(new, self._x_last)
                df = math.dist(f0, f1)
                if df > self.df_max:
                    new = self._blend(old, q, n, kap, k_new, w * self.df_max / df)
            self._p = new
        self._t_upd = t
        self.t = t
        self.updates += 1

    @staticmethod
    def _blend(old, q, n, kap, k, w):
        """Parameters (q, n, κ = 1/ρ, K) moved by the fraction w towards (q, n, κ, K); κ stays
        where it is until an estimate exists (κ 0 then means: no estimate, a plane)."""
        q0, n0, kap0, k0 = old
        q1 = (q0[0] + w * (q[0] - q0[0]), q0[1] + w * (q[1] - q0[1]), q0[2] + w * (q[2] - q0[2]))
        mx, my, mz = n0[0] + w * (n[0] - n0[0]), n0[1] + w * (n[1] - n0[1]), n0[2] + w * (n[2] - n0[2])
        mn = math.sqrt(mx * mx + my * my + mz * mz)
        kap1 = kap0 + w * (kap - kap0) if kap > 0 else kap0
        return q1, (mx / mn, my / mn, mz / mn), kap1, (k0 if k is None else k0 + w * (k - k0))

    def _force(self, params, x) -> tuple[float, float, float]:
        d, n = self._depth_normal(params, x)
        if d <= 0.0:
            return (0.0, 0.0, 0.0)
        f = min(params[3] * d ** self.exponent, self.f_max)
        return (f * n[0], f * n[1], f * n[2])

    @staticmethod
    def _depth_normal(params, x):
        q, n, kap = params[0], params[1], params[2]
        x0, x1, x2 = float(x[0]), float(x[1]), float(x[2])
        if kap > 0.0:
            rho = 1.0 / kap
            dx, dy, dz = x0 - (q[0] - rho * n[0]), x1 - (q[1] - rho * n[1]), x2 - (q[2] - rho * n[2])
            r = math.sqrt(dx * dx + dy * dy + dz * dz)
            return rho - r, ((dx / r, dy / r, dz / r) if r > 0 else n)
        return (q[0] - x0) * n[0] + (q[1] - x1) * n[1] + (q[2] - x2) * n[2], n

    @property
    def q(self) -> np.ndarray:
        return np.array(self._p[0])

    @property
    def n(self) -> np.ndarray:
        return np.array(self._p[1])

    @property
    def rho(self) -> float:
        return 1.0 / self._p[2] if self._p[2] > 0 else math.inf

    @property
    def stiffness(self) -> float:
        return self._p[3]

    def depth_normal(self, x) -> tuple[float, np.ndarray]:
        """δ(x) (m, > 0 inside) and n(x) of the model's surface."""
        d, n = self._depth_normal(self._p, x)
        return d, np.array(n)

    def render(self, t: float, x) -> np.ndarray:
        """The force (3,) N of the model at the tool centre ``x`` (m) at time ``t`` (s)."""
        return np.array(self.render_xyz(t, x))

    def render_xyz(self, t: float, x) -> tuple[float, float, float]:
        """:meth:`render` as a tuple of plain floats: it runs at every device pose."""
        self._x_last = (float(x[0]), float(x[1]), float(x[2]))
        if t - self.t > self.stale_s:
            return (0.0, 0.0, 0.0)
        if self._f_hold is not None:
            fx, fy, fz = self._f_hold
            mag = math.sqrt(fx * fx + fy * fy + fz * fz)
            s = min(1.0, self.f_max / mag) if mag > 0 else 1.0
            return (fx * s, fy * s, fz * s)
        if not self.has_plane or self._p[3] <= 0.0:
            return (0.0, 0.0, 0.0)
        return self._force(self._p, self._x_last)


def surface_prior(scene, probe_radius: float | None = None, tolerance: float = 1e-3):
    """The rest surface of tool centres of ``scene``'s body as a sphere ``(centre (3,), radius)``
    (m, world), for :meth:`MediatedContactModel.set_prior`; None where it is not one.

    An icosphere body (centre c, radius R) gives (c, R + r), r the tool's radius
    (``probe_radius``, else the scene's ``contact.probe_radius``). A mesh body is fitted by the
    least-squares sphere through its vertices, |x|² = 2 c·x + (R² − |c|²) (linear in c and
    R² − |c|²). Either is used only where the triangles the contact sees are that sphere within
    ``tolerance``: every vertex within it of the sphere, and every face's plane no deeper than
    R − tolerance from c (a flat face lies inside the sphere through its corners by its sagitta:
    0.38 mm at icosphere level 3 with R = 0.1 m, 1.5 mm at level 2 — there the prior would press
    before the body does). An open body (a cloth, a grid), a body without contact, or one that
    is not a sphere has none: its first touch is learned from the updates."""
    body = scene.body
    if scene.contact is None or body.shape not in ("icosphere", "mesh"):
        return None
    r = float(probe_radius) if probe_radius else float(scene.contact.probe_radius)
    try:
        if body.shape == "icosphere":
            from ..core.icosphere import icosphere
            X, F = icosphere(body.level, body.radius, body.center)
            c, radius = np.asarray(body.center, dtype=float), float(body.radius)
        else:
            from ..core.mesh_io import load_mesh
            X, F = load_mesh(body.mesh, body.scale, body.translate, field="body.path")
            X = np.asarray(X, dtype=float)
            A = np.hstack([2.0 * X, np.ones((len(X), 1))])
            sol, *_ = np.linalg.lstsq(A, np.sum(X * X, axis=1), rcond=None)
            c = sol[:3]
            radius_sq = float(sol[3] + c @ c)
            if not radius_sq > 0:
                return None
            radius = math.sqrt(radius_sq)
    except Exception:  # noqa: BLE001 - no mesh file here: no prior (the updates still teach the model)
        return None
    X, F = np.asarray(X, dtype=float), np.asarray(F)
    if float(np.max(np.abs(np.linalg.norm(X - c, axis=1) - radius))) > tolerance:
        return None
    a, b, d = X[F[:, 0]], X[F[:, 1]], X[F[:, 2]]
    nf = np.cross(b - a, d - a)
    nf /= np.maximum(np.linalg.norm(nf, axis=1), 1e-300)[:, None]
    plane = np.abs(np.sum(nf * (a - c), axis=1))       # distance of each face's plane from c
    if radius - float(np.min(plane)) > tolerance:
        return None
    return tuple(float(v) for v in c), radius + r
