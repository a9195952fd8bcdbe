"""Operator poses that must never move the probe discontinuously.

:meth:`PoseGuard.filter` turns the stream of device poses into the positions the probe may take.
A pose is rejected (nothing is published) when

- any position or orientation component is NaN or ±Inf (``nonfinite``);
- its quaternion is not a unit quaternion within :data:`QUAT_NORM_TOL` — zero, (1e300, 0, 0, 0)
  and the like cannot be normalised into a meaningful rotation (``quaternion``);
- its frame_id is neither the expected device frame nor empty (``frame``);
- it lies farther from the probe's last position p_out than a device moving at ``max_speed_mps``
  could go since then (``jump``):

      |p − p_out| > v_max · clamp(t_rx − t_out, MIN_DT_S, MAX_DT_S)                 (1)

  t_rx is the receive time of the pose and t_out that of the last published position: the
  sender's header stamp is never used (a far-future stamp licenses nothing). The floor
  :data:`MIN_DT_S` (1 ms, one period of a 1 kHz device) lets two samples that arrive bunched
  together through; the cap :data:`MAX_DT_S` (10 ms) means a silence of any length licenses at
  most a v_max · 10 ms step (2 cm at 2 m/s), never a teleport.

Re-acquiring. An offset between device and probe that lasts — a genuine relocation, a device
re-homed, a sender that jumped and stays there — is not accepted by elapsed time either. While it
lasts less than ``reacquire_hold_s`` the probe holds (a single glitch moves nothing); then the
probe moves towards the device at ``reacquire_speed_mps`` (receive time between samples, each
step capped at MAX_DT_S: no silence or sample burst speeds it up), every such position
published (``reacquire``), until it reaches the device, which it then follows exactly under (1)
again. A jump back is an offset like any other. Speeds are in the device frame, m/s.

Stamps. Nothing here reads a header stamp: every verdict is on receive times. An unstamped
device input (the Force Dimension node's Point, deform_sim_ros.ros.device_io) reaches the guard
stamped with its receive time, and is judged exactly as a stamped pose: there is no stale or
future-stamp verdict that such a stamp could trip.
"""
from __future__ import annotations

import math

MIN_DT_S = 1e-3
MAX_DT_S = 0.01
QUAT_NORM_TOL = 0.1
NONFINITE = "nonfinite"
QUATERNION = "quaternion"
FRAME = "frame"
JUMP = "jump"
REACQUIRE = "reacquire"
REJECTIONS = (NONFINITE, QUATERNION, FRAME, JUMP)


def unit_quaternion_ok(q) -> bool:
    """Whether ``q`` (x, y, z, w) is finite with |‖q‖ − 1| ≤ QUAT_NORM_TOL (overflow-free norm)."""
    if not all(math.isfinite(c) for c in q):
        return False
    n = math.hypot(*q)
    return math.isfinite(n) and abs(n - 1.0) <= QUAT_NORM_TOL


class PoseGuard:
    """Stateful filter of a pose stream; counts rejections per reason in :attr:`rejected`.

    ``frame_id``: the expected frame ('' accepts any). :attr:`new_cause` tells after each call
    whether a rejection is the first of its cause (per reason; per frame id for ``frame``; per
    episode for ``jump``); probe_node logs each reason at most once a second (ros/quiet_log.py)
    and counts them all.
    """

    def __init__(self, max_speed_mps: float = 2.0, frame_id: str = "", reacquire_speed_mps: float = 0.1,
                 reacquire_hold_s: float = 0.1) -> None:
        for name, v in (("max_speed_mps", max_speed_mps), ("reacquire_speed_mps", reacquire_speed_mps)):
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"{name}: got {v!r}; allowed: a finite number > 0 m/s")
        if not (math.isfinite(reacquire_hold_s) and reacquire_hold_s >= 0):
            raise ValueError(f"reacquire_hold_s: got {reacquire_hold_s!r}; allowed: a finite number ≥ 0 s")
        self.max_speed = float(max_speed_mps)
        self.frame_id = frame_id
        self.reacquire_speed = float(reacquire_speed_mps)
        self.reacquire_hold = float(reacquire_hold_s)
        self.accepted = 0
        self.reacquired = 0                       # positions published while re-acquiring
        self.rejected = {r: 0 for r in REJECTIONS}
        self.last_speed = 0.0
        self.new_cause = False
        self._causes: set = set()
        self._out: tuple[float, float, float] | None = None
        self._t_out = 0.0
        self._t_prev = 0.0
        self._offset_since: float | None = None

    @property
    def reacquiring(self) -> bool:
        """Whether the device is offset from the probe (held or being re-acquired)."""
        return self._offset_since is not None

    def _reject(self, reason: str, cause) -> tuple[None, str]:
        self.rejected[reason] += 1
        self.new_cause = cause not in self._causes
        self._causes.add(cause)
        return None, reason

    def filter(self, position, orientation, recv_s: float, frame_id: str = ""):
        """(position to publish or None, reason or None) for a pose received at ``recv_s`` (s).

        Reason None: the device pose itself; ``reacquire``: a bounded-speed step towards it;
        one of :data:`REJECTIONS`: nothing to publish.
        """
        self.new_cause = False
        if not all(math.isfinite(v) for v in tuple(position) + tuple(orientation)):
            return self._reject(NONFINITE, NONFINITE)
        if not unit_quaternion_ok(orientation):
            return self._reject(QUATERNION, QUATERNION)
        if self.frame_id and frame_id not in ("", self.frame_id):
            return self._reject(FRAME, (FRAME, frame_id))
        p = (float(position[0]), float(position[1]), float(position[2]))
        if self._out is None:
            return self._take(p, recv_s, None)
        gap = min(max(recv_s - self._t_prev, 0.0), MAX_DT_S)     # since the previous valid sample
        self._t_prev = recv_s
        d = math.dist(p, self._out)
        if self._offset_since is not None and recv_s - self._offset_since >= self.reacquire_hold:
            step = self.reacquire_speed * gap                     # re-acquiring: bounded speed to the end
            if d <= step:
                return self._take(p, recv_s, REACQUIRE)
        else:
            dt = min(max(recv_s - self._t_out, MIN_DT_S), MAX_DT_S)
            if d <= self.max_speed * dt:
                self.last_speed = d / dt
                return self._take(p, recv_s, None)
            if self._offset_since is None:
                self._offset_since = recv_s
                self._causes.discard(JUMP)                       # a new episode warns again
            return self._reject(JUMP, JUMP)
        s = step / d
        o = self._out
        self._out = (o[0] + s * (p[0] - o[0]), o[1] + s * (p[1] - o[1]), o[2] + s * (p[2] - o[2]))
        self._t_out = recv_s
        self.reacquired += 1
        return self._out, REACQUIRE

    def _take(self, p, recv_s, reason):
        self._out, self._t_out, self._t_prev = p, recv_s, recv_s
        self._offset_since = None
        if reason is None:
            self.accepted += 1
        else:
            self.reacquired += 1
        return p, reason

    def reset(self) -> None:
        """Forget the reference (the next valid pose is taken whatever its position)."""
        self._out = None
        self._offset_since = None
