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


CONTROLLERS = ("none", "tdpa")


def make_controller(kind: str, dt: float, mass_kg: float = 0.045, damping_n_s_per_m: float = 0.0,
                    alpha_max: float = 0.0):
    """The controller named ``kind`` (one of :data:`CONTROLLERS`) for a device of ``mass_kg``
    (kg) with viscous damping ``damping_n_s_per_m`` sampled every ``dt`` s; ``alpha_max`` 0:
    mass_kg / dt (the stable limit of the device step)."""
    a_max = alpha_max or mass_kg / dt
    if kind == "none":
        return PassivityController(dt, alpha_max=a_max, enabled=False)
    if kind == "tdpa":
        return PassivityController(dt, alpha_max=a_max)
    raise ValueError(f"controller: got {kind!r}; allowed: one of {', '.join(CONTROLLERS)}")
