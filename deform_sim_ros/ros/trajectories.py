"""Scripted operator motions: device-frame probe positions as functions of time.

Each motion is a pure function t (s) → position (3,) m, smooth (cosine-eased) so that the speed
stays below the probe_node's ``max_speed_mps``. Targets are given in the world (the scene's
frame, REP 103, z up) and expressed in the device frame through the inverse of probe_node's
mapping with identity rotation: p_d = (p_w − offset) / scale.

- ``press``:  from ``clearance`` above the top of the sphere (centre c, radius r) straight down
  along −z to ``depth`` below the rest surface, hold, back up, pause; repeat every ``period``.
- ``stroke``: press to ``depth`` at the top, slide along +x over the surface by ``stroke_angle``
  each way (keeping the depth below the rest surface along the arc), lift; repeat.
- ``push_flag``: wait ``settle_s`` for the flag to hang, then from ``clearance`` in front of the
  cloth (+y) push through its plane to ``depth`` behind it (−y) at ``flag_point``, and back.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

MOTIONS = ("press", "stroke", "push_flag", "hold")


def _ease(s: float) -> float:
    """0 → 1 with zero slope at both ends (half cosine), s clipped to [0, 1]."""
    s = min(max(s, 0.0), 1.0)
    return 0.5 - 0.5 * math.cos(math.pi * s)


@dataclass
class Motion:
    """Parameters of the scripted motions (SI units, world frame)."""

    kind: str = "press"
    center: tuple[float, float, float] = (0.0, 0.0, 0.0)     # sphere centre, m
    radius: float = 0.1                                       # sphere radius, m
    probe_radius: float = 0.01                                # tool radius, m
    depth: float = 0.01                                       # press depth below the rest surface, m
    clearance: float = 0.02                                   # gap to the surface at the start, m
    period: float = 2.0                                       # one press/stroke/push cycle, s
    stroke_angle: float = 0.5                                 # half-arc of a stroke, rad
    flag_point: tuple[float, float, float] = (0.12, 0.0, 0.7)  # where the flag is pushed, m
    settle_s: float = 1.0                                     # flag: time before the first push, s
    device_scale: float = 1.0                                 # probe_node scale
    device_offset: tuple[float, float, float] = field(default=(0.0, 0.0, 0.0))  # probe_node offset, m

    def __post_init__(self) -> None:
        if self.kind not in MOTIONS:
            raise ValueError(f"motion: got {self.kind!r}; allowed: one of {', '.join(MOTIONS)}")

    # ------------------------------------------------------------------ world frame
    def world(self, t: float) -> np.ndarray:
        """Probe centre in the world at time ``t`` (s), m."""
        return getattr(self, "_" + self.kind)(max(t, 0.0))

    def device(self, t: float) -> np.ndarray:
        """Device-frame position at ``t``: the inverse of probe_node's mapping, m."""
        return (self.world(t) - np.asarray(self.device_offset)) / self.device_scale

    def _top(self, gap: float, angle: float = 0.0) -> np.ndarray:
        """Probe centre at signed gap ``gap`` (m, < 0 inside) from the rest surface, at polar
        angle ``angle`` (rad) from +z towards +x."""
        d = self.radius + self.probe_radius + gap
        return np.asarray(self.center) + d * np.array([math.sin(angle), 0.0, math.cos(angle)])

    def _hold(self, t: float) -> np.ndarray:
        return self._top(self.clearance)

    def _press(self, t: float) -> np.ndarray:
        s = (t % self.period) / self.period       # 0–0.3 down, 0.3–0.5 hold, 0.5–0.8 up, pause
        if s < 0.3:
            a = _ease(s / 0.3)
        elif s < 0.5:
            a = 1.0
        else:
            a = 1.0 - _ease((s - 0.5) / 0.3)
        gap = self.clearance + a * (-self.depth - self.clearance)
        return self._top(gap)

    def _stroke(self, t: float) -> np.ndarray:
        s = (t % self.period) / self.period       # 0–0.15 down, 0.15–0.85 slide ±angle, 0.85–1 up
        if s < 0.15:
            return self._top(self.clearance + _ease(s / 0.15) * (-self.depth - self.clearance))
        if s < 0.85:
            u = (s - 0.15) / 0.7
            angle = self.stroke_angle * math.sin(2.0 * math.pi * u)
            return self._top(-self.depth, angle)
        return self._top(-self.depth + _ease((s - 0.85) / 0.15) * (self.depth + self.clearance))

    def _push_flag(self, t: float) -> np.ndarray:
        fx, fy, fz = self.flag_point
        front = fy + self.probe_radius + self.clearance
        back = fy - self.depth
        if t < self.settle_s:
            return np.array([fx, front, fz])
        s = ((t - self.settle_s) % self.period) / self.period   # 0–0.4 push, 0.4–0.5 hold, 0.5–0.9 back
        if s < 0.4:
            a = _ease(s / 0.4)
        elif s < 0.5:
            a = 1.0
        else:
            a = 1.0 - _ease((s - 0.5) / 0.4)
        return np.array([fx, front + a * (back - front), fz])

    def max_speed(self, dt: float = 1e-3, horizon: float | None = None) -> float:
        """Largest speed of the motion in the device frame (finite differences), m/s."""
        horizon = horizon if horizon is not None else self.settle_s + 2 * self.period
        ts = np.arange(0.0, horizon, dt)
        p = np.array([self.device(t) for t in ts])
        return float(np.max(np.linalg.norm(np.diff(p, axis=0), axis=1)) / dt)
