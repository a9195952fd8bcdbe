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

Re-acquiring. An offset that lasts — a genuine relocation, a device re-homed, a sender that
jumped and stays there — is not accepted by elapsed time either. While it lasts less than
``reacquire_hold_s`` the probe holds (a single glitch moves nothing); then the guard takes the
device's pose as its new reference and reports it as ``reacquire``: the node does not follow it
in a step but starts a re-acquisition (:mod:`.reacquire`: the probe approaches along a critically
damped path). The first pose after a silence longer than ``gap_s`` (the node's stale timeout: the
probe held, the force was zero) is reported as ``gap`` and re-acquired the same way, whatever the
distance; the very first pose as ``first``. A jump back is an offset like any other.
Speeds are in the device frame, m/s.

Warnings. The guard only counts (:attr:`PoseGuard.rejected`); probe_node logs each rejection
through its :class:`~deform_sim_ros.ros.quiet_log.QuietLog`, cause ``rejected_<reason>``: the
first at once, then at most one line per cause per second with the count since the last line,
whatever the stream does (an alternating stream opened a new jump episode every 10 ms: 291
lines in one second).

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
GAP = "gap"
FIRST = "first"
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
    episode for ``jump``).
    """

    def __init__(self, max_speed_mps: float = 2.0, frame_id: str = "", reacquire_hold_s: float = 0.1,
                 gap_s: float = math.inf) -> None:
        if not (math.isfinite(max_speed_mps) and max_speed_mps > 0):
            raise ValueError(f"max_speed_mps: got {max_speed_mps!r}; allowed: a finite number > 0 m/s")
        if not (math.isfinite(reacquire_hold_s) and reacquire_hold_s >= 0):
            raise ValueError(f"reacquire_hold_s: got {reacquire_hold_s!r}; allowed: a finite number ≥ 0 s")
        if not gap_s > 0:
            raise ValueError(f"gap_s: got {gap_s!r}; allowed: a number > 0 s")
        self.max_speed = float(max_speed_mps)
        self.frame_id = frame_id
        self.reacquire_hold = float(reacquire_hold_s)
        self.gap = float(gap_s)
        self.accepted = 0
        self.reacquired = 0                       # re-acquisitions started (first, gap, sustained jump)
        self.rejected = {r: 0 for r in REJECTIONS}
        self.last_speed = 0.0
        self.new_cause = False
        self._causes: set = set()
        self._out: tuple[float, float, float] | None = None
        self._t_out = 0.0
        self._t_prev = 0.0
        self._t_any = -math.inf
        self._offset_since: float | None = None

    @property
    def reacquiring(self) -> bool:
        """Whether the device is offset from its last accepted pose (the probe holds)."""
        return self._offset_since is not None

    def _reject(self, reason: str, cause) -> tuple[None, str]:
        self.rejected[reason] += 1
        self.new_cause = cause not in self._causes
        self._causes.add(cause)
        return None, reason

    def filter(self, position, orientation, recv_s: float, frame_id: str = ""):
        """(position to publish or None, reason or None) for a pose received at ``recv_s`` (s).

        Reason None: follow the device pose; ``first``, ``gap``, ``reacquire``: the device pose,
        to be re-acquired (not followed in a step); one of :data:`REJECTIONS`: nothing to publish.
        """
        self.new_cause = False
        silent = recv_s - self._t_any > self.gap      # no pose at all (valid or not) for gap_s
        self._t_any = recv_s
        px, py, pz = float(position[0]), float(position[1]), float(position[2])
        qx, qy, qz, qw = float(orientation[0]), float(orientation[1]), float(orientation[2]), float(orientation[3])
        isf = math.isfinite
        if not (isf(px) and isf(py) and isf(pz) and isf(qx) and isf(qy) and isf(qz) and isf(qw)):
            return self._reject(NONFINITE, NONFINITE)
        n = math.hypot(qx, qy, qz, qw)                  # overflow-free (1e300 components)
        if not (isf(n) and abs(n - 1.0) <= QUAT_NORM_TOL):
            return self._reject(QUATERNION, QUATERNION)
        if self.frame_id and frame_id not in ("", self.frame_id):
            return self._reject(FRAME, (FRAME, frame_id))
        p = (px, py, pz)
        if self._out is None:
            return self._take(p, recv_s, FIRST)
        if silent:
            return self._take(p, recv_s, GAP)
        self._t_prev = recv_s
        d = math.dist(p, self._out)
        if self._offset_since is not None and recv_s - self._offset_since >= self.reacquire_hold:
            return self._take(p, recv_s, REACQUIRE)
        dt = min(max(recv_s - self._t_out, MIN_DT_S), MAX_DT_S)
        if d <= self.max_speed * dt:
            self.last_speed = d / dt
            return self._take(p, recv_s, None)
        if self._offset_since is None:
            self._offset_since = recv_s
            self._causes.discard(JUMP)                       # a new episode
        return self._reject(JUMP, JUMP)

    def _take(self, p, recv_s, reason):
        self._out, self._t_out, self._t_prev = p, recv_s, recv_s
        self._offset_since = None
        if reason is None:
            self.accepted += 1
        else:
            self.reacquired += 1
        return p, reason

    def reset(self) -> None:
        """Forget the reference (the next valid pose is a ``first`` one)."""
        self._out = None
        self._offset_since = None
