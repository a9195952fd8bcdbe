"""Shaping of the force sent back to the operator's device.

From the force the body exerts on the probe, f_w (N, world frame), to the device command:

    f_t = sat( k · Rᵀ · f_w )              scale k, rotation into the device frame, then
                                          sat(f) = f · min(1, F_max / |f|)   (norm saturation)
    f_n = f_{n-1} + clip(f_t − f_{n-1})    rate limit: |f_n − f_{n-1}| ≤ Ḟ_max · Δt

F_max defaults to 3.3 N (the peak force of a Geomagic/3D Systems Touch) and Ḟ_max keeps a stiff
contact from kicking the operator's hand. Both steps keep |f_n| ≤ F_max: f_n lies on the segment
between two vectors inside the ball of radius F_max. Δt is the time since the previous output,
capped at :data:`MAX_DT_S` (10 ms) so that a pause does not license a jump; the first output
after start or after :meth:`ForceShaper.zero` uses :data:`FIRST_DT_S` (1 ms, one 1 kHz step). :meth:`ForceShaper.zero`
(stale input, clutch disengaged) sets the output to zero at once — removing force is the safe
direction — and the next contact ramps up from zero.
"""
from __future__ import annotations

import math

import numpy as np

MAX_DT_S = 0.01
FIRST_DT_S = 1e-3


class ForceShaper:
    """Scale, saturate and rate-limit forces (N) that are already in the device frame."""

    def __init__(self, force_scale: float = 1.0, max_force_n: float = 3.3,
                 max_rate_n_per_s: float = 500.0) -> None:
        self.last = (0.0, 0.0, 0.0)
        self.set_limits(force_scale, max_force_n, max_rate_n_per_s)
        self._t_last: float | None = None
        self.lag = 0.0
        self.saturated = 0          # outputs whose target was saturated
        self.rate_limited = 0       # outputs that the rate limit held back

    def set_limits(self, force_scale: float, max_force_n: float, max_rate_n_per_s: float) -> None:
        """New k, F_max, Ḟ_max from the next output on. A lower F_max also shrinks the last
        output into the new ball at once (removing force is the safe direction), so that the
        rate limit, which starts from it, cannot lead outside: |f_n| ≤ F_max holds from the
        next output."""
        if not max_force_n > 0:
            raise ValueError(f"max_force_n: got {max_force_n!r}; allowed: > 0 N")
        if not max_rate_n_per_s > 0:
            raise ValueError(f"max_rate_n_per_s: got {max_rate_n_per_s!r}; allowed: > 0 N/s")
        self.k = float(force_scale)
        self.f_max = float(max_force_n)
        self.rate = float(max_rate_n_per_s)
        lx, ly, lz = self.last
        n = math.sqrt(lx * lx + ly * ly + lz * lz)
        if n > self.f_max:
            s = self.f_max / n
            self.last = (lx * s, ly * s, lz * s)

    def shape(self, f_device, t_s: float, dt: float | None = None,
              rate: float | None = None) -> tuple[float, float, float]:
        """Output force for the target ``f_device`` (N, before scaling) at time ``t_s`` (s, monotonic).
        ``dt`` (s) replaces the step since the previous output (the device's clock, for a
        feedback that answers a pose); ``rate`` (N/s) a lower rate limit for this output (a soft
        start: min(rate, Ḟ_max) applies)."""
        x, y, z = (self.k * float(f_device[0]), self.k * float(f_device[1]), self.k * float(f_device[2]))
        if not (math.isfinite(x) and math.isfinite(y) and math.isfinite(z)):
            x = y = z = 0.0
        n = math.sqrt(x * x + y * y + z * z)
        if n > self.f_max:
            s = self.f_max / n
            x, y, z = x * s, y * s, z * s
            self.saturated += 1
        if self._t_last is None:
            dt = FIRST_DT_S
        elif dt is None:
            dt = min(max(t_s - self._t_last, 0.0), MAX_DT_S)
        else:
            dt = min(max(dt, 0.0), MAX_DT_S)
        self._t_last = t_s
        lx, ly, lz = self.last
        dx, dy, dz = x - lx, y - ly, z - lz
        dn = math.sqrt(dx * dx + dy * dy + dz * dz)
        step = (self.rate if rate is None else min(rate, self.rate)) * dt
        self.lag = max(dn - step, 0.0)  # N the rate limit holds back in this output (0: on target)
        if dn > step:
            s = step / dn
            x, y, z = lx + dx * s, ly + dy * s, lz + dz * s
            self.rate_limited += 1
        self.last = (x, y, z)
        return self.last

    def zero(self, t_s: float) -> tuple[float, float, float]:
        """Output zero now (no ramp) and restart the rate limit from zero."""
        self.last = (0.0, 0.0, 0.0)
        self._t_last = None
        return self.last

    @staticmethod
    def norm(f) -> float:
        return float(np.linalg.norm(f))
