"""Time-domain passivity: an observer and a controller at the operator's device (ROS-free).

Hannaford & Ryu, "Time-domain passivity control of haptic interfaces", IEEE Trans. Robotics and
Automation 18(1), 2002. Everything behind the device — the network, probe_node, the simulation,
the way back — is one port seen from the device: the device moves at v (m/s, its velocity) and
receives the force f (N) that port returns. The energy that port has absorbed up to sample n,

    E(n) = − Σ_{k≤n} f_out(k)·v(k)·Δt                                          (J)

(f_out the force actually rendered), is ≥ 0 for a passive port: it can give back only what it was
given. A delay makes a passive body look active: the force arrives late, pushes while the hand
withdraws, and E turns negative — the start of the oscillations that make a delayed haptic loop
unstable. The **observer** computes E every sample; the **controller** (impedance causality:
v in, f out) adds a variable damper only when E would go below zero,

    f_out = f − α v,   α = max(0, −(E(n−1) − f·v Δt) / (|v|² Δt))  ≤ α_max         (N·s/m)

which dissipates exactly the energy the port created, so E(n) ≥ 0 at every sample where |v| > 0
and α ≤ α_max (a device cannot render an arbitrarily large damping: what α_max cannot dissipate
is carried to the next samples). No model of the delay or of the body is needed. The cost is
force fidelity when the controller acts (it damps what the operator feels), and nothing when the
port is passive.
"""
from __future__ import annotations

import math

import numpy as np


class PassivityController:
    """Observer + controller of one port (see the module docstring).

    ``dt`` the sample period (s); ``alpha_max`` the largest damping the device may render
    (N·s/m, inf: no limit); ``enabled=False`` keeps the observer running and renders f unchanged
    (to measure the loop without the controller).
    """

    def __init__(self, dt: float, alpha_max: float = math.inf, enabled: bool = True, v_min: float = 1e-6):
        if not (math.isfinite(dt) and dt > 0):
            raise ValueError(f"dt: got {dt!r}; allowed: a finite number > 0 s")
        if not (alpha_max > 0):
            raise ValueError(f"alpha_max: got {alpha_max!r}; allowed: a number > 0 N·s/m (inf: no limit)")
        self.dt, self.alpha_max, self.enabled, self.v_min = float(dt), float(alpha_max), bool(enabled), float(v_min)
        self.energy = 0.0            # J, E(n): energy absorbed by the port
        self.energy_min = 0.0        # J, the lowest E reached
        self.dissipated = 0.0        # J, by the controller
        self.alpha = 0.0             # N·s/m, last damping applied
        self.active_samples = 0

    def reset(self) -> None:
        self.energy = self.energy_min = self.dissipated = self.alpha = 0.0
        self.active_samples = 0

    def step(self, f, v) -> np.ndarray:
        """The force to render (3,) N for the port's force ``f`` (3,) and the device velocity ``v`` (3,)."""
        f = np.asarray(f, dtype=float)
        v = np.asarray(v, dtype=float)
        p = float(f @ v) * self.dt                 # energy the port gives the device this sample
        e = self.energy - p                        # E(n) without the controller
        alpha = 0.0
        v2 = float(v @ v)
        if self.enabled and e < 0.0 and v2 > self.v_min ** 2:
            alpha = min(-e / (v2 * self.dt), self.alpha_max)
        out = f - alpha * v
        self.alpha = alpha
        if alpha > 0.0:
            self.active_samples += 1
            self.dissipated += alpha * v2 * self.dt
        self.energy = e + alpha * v2 * self.dt
        self.energy_min = min(self.energy_min, self.energy)
        return out


class EnergyFollowingController:
    """TDPA with the energy split by direction and reference-energy following, at one port
    (after Ryu, Preusche, Hannaford & Hirzinger 2005, "Time domain passivity control with
    reference energy following", IEEE TCST 13(5); Ryu & Preusche 2007, ICRA: the energy flows
    split by direction).

    The port's energy is kept as two monotone sums (J), the energy the hand put in and the energy
    the port gave back,

        E_in(n)  = Σ max(−f·v, 0)·Δt,        E_out(n) = Σ max(f_out·v, 0)·Δt,      E = E_in − E_out,

    so a flow that merely changes sign (a hand at rest, a buzz) is not netted into a deficit
    that the controller then answers all at once. An elastic contact that pushes with |f| still
    holds up to E_ref = |f|²/(2K̂) that it may give back on unloading (K̂ N/m: the port's
    stiffness, estimated from df/dx while pressing in, ≥ ``k_floor``); the controller therefore
    follows the *reference* E ≥ E_ref instead of waiting for E < 0: it dissipates the deficit
    D = E_ref − E ahead of the unloading, spread over ``tau`` seconds,

        α*(n) = D / (tau · (|v|² + v_c²)),    α(n) = α(n−1) + clip(α* − α(n−1), ±Δα_max),
        α ≤ α_s,       f_out = f − α·v                                              (N·s/m, N)

    (v_c a velocity floor, so that a hand at rest is not met with an unbounded damper; Δα_max
    bounds the force step a change of α makes: 0.5 N·s/m × 0.12 m/s, the stroke's speed, is
    0.06 N; α_s = ``alpha_smooth_max``, 10 N·s/m, bounds the step a sudden change of the
    hand's velocity makes through the damper: 10 N·s/m × 9 mm/s in one tick, a stroke starting
    to slide, is 0.09 N). When the reference fails — the hand withdraws faster than the deficit was
    dissipated — the TDPA law of :class:`PassivityController` takes over where E would go
    below −``e_slack``, its α raised by at most ``dalpha_hard`` (5 N·s/m) per sample up to
    ``alpha_max`` (TDPA's one-sample jump to 45 N·s/m is a 0.7 N kick at 1.5 cm/s): the port may give back at most ``e_slack`` (J, 2 mJ by
    default: about what the bench press stores in sphere_fem, 0.4·F·δ = 1.8 mJ at 1.29 N and
    3.5 mm) more than it absorbed, plus what the rate limit defers —
    a bounded energy injection instead of TDPA's E ≥ 0 at every sample, which is what makes
    TDPA switch α between 0 and its maximum at a slightly active port (a one-tick-late
    rendering, a model update). The damping is therefore continuous in time except where it
    keeps that bound; it acts where a delay makes the port active, ahead of the withdrawal, and
    not at all on a passive port (E ≥ E_ref throughout). ``ref_scale`` scales E_ref (0: no
    reference, the smooth law alone).
    """

    def __init__(self, dt: float, alpha_max: float = math.inf, enabled: bool = True, tau: float = 0.05,
                 v_c: float = 0.01, dalpha_max: float = 0.5, k_floor: float = 300.0, k_max: float = 2.0e4,
                 ref_scale: float = 1.0, e_slack: float = 0.002, alpha_smooth_max: float = 10.0,
                 dalpha_hard: float = 5.0):
        if not (math.isfinite(dt) and dt > 0):
            raise ValueError(f"dt: got {dt!r}; allowed: a finite number > 0 s")
        if not (alpha_max > 0):
            raise ValueError(f"alpha_max: got {alpha_max!r}; allowed: a number > 0 N·s/m (inf: no limit)")
        for name, v in (("tau", tau), ("v_c", v_c), ("dalpha_max", dalpha_max), ("k_floor", k_floor)):
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"{name}: got {v!r}; allowed: a finite number > 0")
        self.dt, self.alpha_max, self.enabled = float(dt), float(alpha_max), bool(enabled)
        self.tau, self.v_c, self.dalpha_max = float(tau), float(v_c), float(dalpha_max)
        self.k_floor, self.k_max = float(k_floor), float(k_max)
        self.ref_scale = float(ref_scale)
        self.e_slack = float(e_slack)
        self.alpha_smooth_max = float(alpha_smooth_max)
        self.dalpha_hard = float(dalpha_hard)
        self.reset()

    def reset(self) -> None:
        self.e_in = self.e_out = 0.0
        self.energy = self.energy_min = self.dissipated = self.alpha = 0.0
        self.active_samples = 0
        self.k_hat = self.k_floor
        self._x = np.zeros(3)
        self._f_prev = None
        self.e_ref = 0.0

    def step(self, f, v) -> np.ndarray:
        f = np.asarray(f, dtype=float)
        v = np.asarray(v, dtype=float)
        dt = self.dt
        # stiffness estimate: the force's growth against the motion into it (|Δf| / |Δx| pressing in)
        dx = v * dt
        if self._f_prev is not None:
            df = float(np.linalg.norm(f)) - float(np.linalg.norm(self._f_prev))
            step = float(np.linalg.norm(dx))
            if df > 0 and step > 1e-7 and float(f @ v) < 0:
                k = min(df / step, self.k_max)
                self.k_hat += 0.02 * (k - self.k_hat)
        self._f_prev = f
        fm2 = float(f @ f)
        self.e_ref = self.ref_scale * fm2 / (2.0 * max(self.k_hat, self.k_floor))
        v2 = float(v @ v)
        p_in = -float(f @ v) * dt                   # energy into the port this sample, before control
        alpha = 0.0
        if self.enabled:
            deficit = self.e_ref - (self.energy + p_in)
            a_cap = min(self.alpha_smooth_max, self.alpha_max)
            target = min(max(deficit, 0.0) / (self.tau * (v2 + self.v_c ** 2)), a_cap)
            alpha = self.alpha + min(max(target - self.alpha, -self.dalpha_max), self.dalpha_max)
            alpha = min(max(alpha, 0.0), max(a_cap, self.alpha - self.dalpha_max))
            e_after = self.energy + p_in + alpha * v2 * dt
            if e_after < -self.e_slack and v2 > 1e-12:   # the reference failed: TDPA, its α rate-limited
                alpha = min(alpha + min((-self.e_slack - e_after) / (v2 * dt), self.dalpha_hard), self.alpha_max)
        out = f - alpha * v
        self.alpha = alpha
        p = -float(out @ v) * dt                    # energy into the port after control
        if p >= 0:
            self.e_in += p
        else:
            self.e_out -= p
        if alpha > 0.0:
            self.active_samples += 1
            self.dissipated += alpha * v2 * dt
        self.energy = self.e_in - self.e_out
        self.energy_min = min(self.energy_min, self.energy)
        return out


CONTROLLERS = ("none", "tdpa", "tdpa_er")


def make_controller(kind: str, dt: float, mass_kg: float = 0.045, damping_n_s_per_m: float = 0.0,
                    alpha_max: float = 0.0, **kw):
    """The controller named ``kind`` (one of :data:`CONTROLLERS`) for a device of ``mass_kg``
    (kg) with viscous damping ``damping_n_s_per_m`` sampled every ``dt`` s; ``alpha_max`` 0:
    mass_kg / dt (the stable limit of the device step)."""
    a_max = alpha_max or mass_kg / dt
    if kind == "none":
        return PassivityController(dt, alpha_max=a_max, enabled=False)
    if kind == "tdpa":
        return PassivityController(dt, alpha_max=a_max)
    if kind == "tdpa_er":
        return EnergyFollowingController(dt, alpha_max=a_max, **kw)
    raise ValueError(f"controller: got {kind!r}; allowed: one of {', '.join(CONTROLLERS)}")
