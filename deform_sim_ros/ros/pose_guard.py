"""Rejection of operator poses that must never reach the probe.

A pose is rejected when

- any position or orientation component is NaN or ±Inf (``nonfinite``), or
- it moved faster than ``max_speed_mps`` from the last accepted pose (``jump``):
  |p − p_last| / Δt > v_max, where Δt is the difference of the header stamps when both are set
  and increasing, else the difference of the receive times; Δt is floored at
  :data:`MIN_DT_S` (1 ms, the period of a 1 kHz device) so that two samples that arrive
  bunched together do not read as a jump.

The reference stays the last *accepted* pose, so after a genuine relocation the stream is
re-acquired once the elapsed time makes the speed plausible (a 0.5 m step at 2 m/s: 0.25 s).
Speeds are in the device frame, m/s.
"""
from __future__ import annotations

import math

MIN_DT_S = 1e-3
NONFINITE = "nonfinite"
JUMP = "jump"


class PoseGuard:
    """Stateful check of a pose stream; counts rejections per reason in :attr:`rejected`."""

    def __init__(self, max_speed_mps: float = 2.0) -> None:
        if not max_speed_mps > 0:
            raise ValueError(f"max_speed_mps: got {max_speed_mps!r}; allowed: > 0 m/s")
        self.max_speed = float(max_speed_mps)
        self.accepted = 0
        self.rejected = {NONFINITE: 0, JUMP: 0}
        self.last_speed = 0.0
        self._last: tuple[tuple[float, float, float], float, float] | None = None

    def check(self, position, orientation, stamp_s: float, recv_s: float) -> str | None:
        """None if the pose is accepted (and becomes the reference), else the reason.

        ``stamp_s`` is the header stamp in s (0 = unset), ``recv_s`` the receive time, s.
        """
        vals = tuple(position) + tuple(orientation)
        if not all(math.isfinite(v) for v in vals):
            self.rejected[NONFINITE] += 1
            return NONFINITE
        p = (float(position[0]), float(position[1]), float(position[2]))
        if self._last is not None:
            lp, lstamp, lrecv = self._last
            if stamp_s > 0 and lstamp > 0 and stamp_s > lstamp:
                dt = stamp_s - lstamp
            else:
                dt = recv_s - lrecv
            dt = max(dt, MIN_DT_S)
            speed = math.dist(p, lp) / dt
            if speed > self.max_speed:
                self.rejected[JUMP] += 1
                return JUMP
            self.last_speed = speed
        self._last = (p, float(stamp_s), float(recv_s))
        self.accepted += 1
        return None

    def reset(self) -> None:
        """Forget the reference (the next finite pose is accepted whatever its position)."""
        self._last = None
