"""Re-acquisition: the probe approaches the device along a critically damped path, never in a step.

When the probe cannot simply follow the device — the first pose (the simulation's probe is
elsewhere), the first after a gap (the probe held), a restarted or newly connected device, a
mapping change (offset, rotation, scale, workspace), a sustained jump — probe_node publishes

    p(t) = p_d(t) + e(t),     ë = −ω² e − 2ω ė,     |ė| ≤ v_r                          (1)

with p_d the device pose mapped to the world (m), e the offset of the probe from it, starting at
e₀ = p_start − p_d(t₀), ė₀ = 0, ω = 1/τ (τ = ``reacquire_time_s``, s) and the offset's speed
bounded by v_r (``reacquire_speed_mps``, m/s, world). Without the bound, e(t) = e₀(1 + ωt)e^{−ωt}:
the critically damped approach of the simulation's proxy after a jump (core/contact.py, its
``contact.reacquire_time``), no overshoot (the probe never goes deeper than the device), the
probe's velocity continuous (ė₀ = 0: it keeps the device's), the device's own motion felt at
once. Each update integrates (1) exactly over the step h of the device's own clock (the poses'
stamps: the force then changes smoothly per device tick even when the network bunches poses),
bounded by the receive-time step (floored at :data:`MIN_DT_S`, 1 ms: a far-future stamp licenses
nothing) and capped at :data:`MAX_DT_S` (no silence licenses a large step):

    h = clamp(min(Δt_stamp, max(Δt_rx, MIN_DT_S)), 0, MAX_DT_S)

(Δt_rx alone when the stamps do not advance: a sender that does not stamp its poses).

    E = e^{−ωh},   e' = (e + (ė + ω e) h) E,   ė' = (ė − ω (ė + ω e) h) E              (2)

then bounds the step, |e' − e| ≤ v_r·h (ė' = (e' − e)/h when it binds). It ends — the probe
follows the device exactly — once |e| ≤ :data:`CATCH_M` (10 µm: against the stiffest contact
rendered, 10⁴ N/m, the last step is ≤ 0.1 N; against sphere_fem's ~500 N/m it is 5 mN).

Force. Against a contact of stiffness K (N/m) the force then changes by at most K·v_r·h per
step from the re-acquisition: 500 N/m · 0.1 m/s · 1 ms = 0.05 N per 1 kHz tick for sphere_fem,
where a step into the body would give K·|e₀| (3 cm: 15 N, saturated at the device's limit).
"""
from __future__ import annotations

import math

MAX_DT_S = 0.01
MIN_DT_S = 1e-3
CATCH_M = 1e-5


def device_step(stamp: float, t: float, stamp_prev: float, t_prev: float) -> float:
    """h (s) of the device's clock between two poses: min(Δt_stamp, max(Δt_rx, MIN_DT_S)), Δt_rx
    alone when the stamps do not advance, clamped to [0, MAX_DT_S] (module docstring)."""
    dts, dtr = stamp - stamp_prev, t - t_prev
    return min(max(min(dts, max(dtr, MIN_DT_S)) if dts > 0.0 else dtr, 0.0), MAX_DT_S)


class Reacquisition:
    """Equation (1) on plain floats (it runs at every device pose, ~2 µs)."""

    def __init__(self, time_constant_s: float = 0.05, max_speed_mps: float = 0.1) -> None:
        self.set_limits(time_constant_s, max_speed_mps)
        self.e = (0.0, 0.0, 0.0)
        self.de = (0.0, 0.0, 0.0)
        self.active = False
        self.started = 0            # re-acquisitions started
        self._t = 0.0
        self._ts = 0.0

    def set_limits(self, time_constant_s: float, max_speed_mps: float) -> None:
        for name, v in (("time_constant_s", time_constant_s), ("max_speed_mps", max_speed_mps)):
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"{name}: got {v!r}; allowed: a finite number > 0")
        self.omega = 1.0 / float(time_constant_s)
        self.v_max = float(max_speed_mps)

    def start(self, p_start, p_device, t: float, stamp: float | None = None) -> None:
        """Begin at the probe position ``p_start`` (m) with the device mapped at ``p_device`` (m),
        received at ``t`` (s, monotonic) with the device's ``stamp`` (s; None: ``t``); an offset
        within CATCH_M starts nothing."""
        e = (float(p_start[0]) - float(p_device[0]), float(p_start[1]) - float(p_device[1]),
             float(p_start[2]) - float(p_device[2]))
        if not all(math.isfinite(c) for c in e) or math.sqrt(e[0] * e[0] + e[1] * e[1] + e[2] * e[2]) <= CATCH_M:
            self.active = False
            return
        self.e, self.de, self.active = e, (0.0, 0.0, 0.0), True
        self._t, self._ts = float(t), float(t if stamp is None else stamp)
        self.started += 1

    def follow(self, p_device, t: float, stamp: float | None = None) -> tuple[float, float, float]:
        """The probe position (m) for the device mapped at ``p_device`` (m), received at ``t``
        (s, monotonic) with the device's ``stamp`` (s; None: ``t``)."""
        px, py, pz = float(p_device[0]), float(p_device[1]), float(p_device[2])
        if not self.active:
            return px, py, pz
        ts = t if stamp is None else stamp
        h = device_step(ts, t, self._ts, self._t)
        self._t = t
        if ts > self._ts:
            self._ts = ts
        if h > 0.0:
            w = self.omega
            E = math.exp(-w * h)
            (ex, ey, ez), (vx, vy, vz) = self.e, self.de
            cx, cy, cz = vx + w * ex, vy + w * ey, vz + w * ez
            nx, ny, nz = (ex + cx * h) * E, (ey + cy * h) * E, (ez + cz * h) * E
            vx, vy, vz = (vx - w * cx * h) * E, (vy - w * cy * h) * E, (vz - w * cz * h) * E
            sx, sy, sz = nx - ex, ny - ey, nz - ez
            step = math.sqrt(sx * sx + sy * sy + sz * sz)
            lim = self.v_max * h
            if step > lim:
                k = lim / step
                sx, sy, sz = sx * k, sy * k, sz * k
                nx, ny, nz = ex + sx, ey + sy, ez + sz
                vx, vy, vz = sx / h, sy / h, sz / h
            self.e, self.de = (nx, ny, nz), (vx, vy, vz)
            if math.sqrt(nx * nx + ny * ny + nz * nz) <= CATCH_M:
                self.active = False
                self.e = self.de = (0.0, 0.0, 0.0)
                return px, py, pz
        ex, ey, ez = self.e
        return px + ex, py + ey, pz + ez

    def stop(self) -> None:
        """Follow the device exactly from now on."""
        self.active = False
        self.e = self.de = (0.0, 0.0, 0.0)
