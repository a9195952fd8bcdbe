"""Device → world mapping of the teleoperated probe, with workspace box and clutch.

Frames (REP 103/105): the device frame is the haptic device's base frame (right-handed, m); the
world frame is the scene's (z up). A device position p_d maps to

    p_w = clamp_box( o + s · R · p_d )                                   (1)

with scale s (world m per device m), rotation R (device → world) and offset o (m, world); the
clamp keeps the probe inside the workspace box [box_min, box_max]. The orientation maps as
q_w = q_R ⊗ q_d. Forces come back with the transpose: f_d = Rᵀ · f_w (see :mod:`.feedback`).

Clutch (like lifting a mouse off the table): while disengaged the probe holds its last world
pose and device motion is ignored; on re-engaging, the offset is re-computed as
o = p_held − s · R · p_d(now) so that (1) gives the held position and the probe does not jump.
"""
from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt

IDENTITY_XYZW = (0.0, 0.0, 0.0, 1.0)


def quat_from_rpy(roll: float, pitch: float, yaw: float) -> np.ndarray:
    """Quaternion (x, y, z, w) of fixed-axis roll (x), pitch (y), yaw (z) in rad: R = Rz·Ry·Rx."""
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    return np.array([sr * cp * cy - cr * sp * sy,
                     cr * sp * cy + sr * cp * sy,
                     cr * cp * sy - sr * sp * cy,
                     cr * cp * cy + sr * sp * sy])


def quat_normalized(q) -> np.ndarray:
    """Unit quaternion (x, y, z, w); a zero quaternion (an unset orientation) reads as identity."""
    q = np.asarray(q, dtype=np.float64)
    n = float(np.linalg.norm(q))
    return np.array(IDENTITY_XYZW) if n < 1e-12 else q / n


def quat_multiply(a, b) -> np.ndarray:
    """Hamilton product a ⊗ b of (x, y, z, w) quaternions (apply b, then a)."""
    ax, ay, az, aw = a
    bx, by, bz, bw = b
    return np.array([aw * bx + ax * bw + ay * bz - az * by,
                     aw * by - ax * bz + ay * bw + az * bx,
                     aw * bz + ax * by - ay * bx + az * bw,
                     aw * bw - ax * bx - ay * by - az * bz])


def quat_to_matrix(q) -> np.ndarray:
    """3×3 rotation matrix of a unit quaternion (x, y, z, w)."""
    x, y, z, w = quat_normalized(q)
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                     [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                     [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])


class TeleopMap:
    """Equation (1) with a clutch. Positions in m, quaternions (x, y, z, w).

    ``rotation_xyzw`` is R as a quaternion (device → world); ``box_min``/``box_max`` the world
    workspace corners, m.
    """

    def __init__(self, scale: float = 1.0, offset=(0.0, 0.0, 0.0), rotation_xyzw=IDENTITY_XYZW,
                 box_min=(-np.inf,) * 3, box_max=(np.inf,) * 3) -> None:
        self.set_mapping(scale, offset, rotation_xyzw, box_min, box_max)
        self.engaged = True
        self.clamped = False                       # whether the last mapped position was clamped
        self._held: tuple[np.ndarray, np.ndarray] | None = None
        self._last_device: np.ndarray | None = None
        self._last_world: tuple[np.ndarray, np.ndarray] | None = None

    def set_mapping(self, scale: float, offset, rotation_xyzw, box_min, box_max) -> None:
        """s, o, R and the workspace box of (1), for the next pose on; the clutch state is kept
        (re-engaging still holds the probe where it is, with the new s and R)."""
        if not (math.isfinite(scale) and scale > 0):
            raise ValueError(f"scale: got {scale!r}; allowed: a finite number > 0")
        box_min, box_max = np.array(box_min, dtype=np.float64), np.array(box_max, dtype=np.float64)
        if np.any(box_min > box_max):
            raise ValueError(f"workspace box: min {box_min.tolist()} exceeds max {box_max.tolist()}")
        self.scale = float(scale)
        self.offset = np.array(offset, dtype=np.float64)
        self.q_r = quat_normalized(rotation_xyzw)
        self.R = quat_to_matrix(self.q_r)
        self.box_min, self.box_max = box_min, box_max
        self._floats()

    def _floats(self) -> None:
        """The mapping as plain floats for :meth:`update_xyz` (numpy on 3-vectors costs ~1 µs a
        call: the pose path of probe_node is latency, issue 16)."""
        self._sR = tuple(float(self.scale * c) for c in self.R.ravel())
        self._o = tuple(float(c) for c in self.offset)
        self._qr = tuple(float(c) for c in self.q_r)
        self._lo = tuple(float(c) for c in self.box_min)
        self._hi = tuple(float(c) for c in self.box_max)
        self._Rt = tuple(float(c) for c in self.R.T.ravel())

    def map_position(self, p_device: npt.ArrayLike) -> np.ndarray:
        """Equation (1) without the clutch: world position of a device position, m."""
        p = self.offset + self.scale * (self.R @ np.asarray(p_device, dtype=np.float64))
        c = np.minimum(np.maximum(p, self.box_min), self.box_max)
        self.clamped = bool(np.any(c != p))
        return c

    def map_orientation(self, q_device) -> np.ndarray:
        return quat_multiply(self.q_r, quat_normalized(q_device))

    def update(self, p_device: npt.ArrayLike, q_device=IDENTITY_XYZW) -> tuple[np.ndarray, np.ndarray] | None:
        """World (position, orientation) for a new device pose; None while the clutch is disengaged."""
        self._last_device = np.array(p_device, dtype=np.float64)
        if not self.engaged:
            return None
        pose = (self.map_position(self._last_device), self.map_orientation(q_device))
        self._last_world = pose
        return pose

    def update_xyz(self, p_device, q_device=IDENTITY_XYZW):
        """:meth:`update` on plain floats: ((x, y, z), (qx, qy, qz, qw)) tuples, or None while the
        clutch is disengaged. Same equation (1), same clamp, same clutch state."""
        px, py, pz = float(p_device[0]), float(p_device[1]), float(p_device[2])
        self._last_device = (px, py, pz)
        if not self.engaged:
            return None
        r = self._sR
        o, lo, hi = self._o, self._lo, self._hi
        x = o[0] + r[0] * px + r[1] * py + r[2] * pz
        y = o[1] + r[3] * px + r[4] * py + r[5] * pz
        z = o[2] + r[6] * px + r[7] * py + r[8] * pz
        cx, cy, cz = min(max(x, lo[0]), hi[0]), min(max(y, lo[1]), hi[1]), min(max(z, lo[2]), hi[2])
        self.clamped = cx != x or cy != y or cz != z
        bx, by, bz, bw = float(q_device[0]), float(q_device[1]), float(q_device[2]), float(q_device[3])
        n = math.sqrt(bx * bx + by * by + bz * bz + bw * bw)
        if n < 1e-12:
            bx, by, bz, bw = IDENTITY_XYZW
        else:
            bx, by, bz, bw = bx / n, by / n, bz / n, bw / n
        ax, ay, az, aw = self._qr
        q = (aw * bx + ax * bw + ay * bz - az * by, aw * by - ax * bz + ay * bw + az * bx,
             aw * bz + ax * by - ay * bx + az * bw, aw * bw - ax * bx - ay * by - az * bz)
        pose = ((cx, cy, cz), q)
        self._last_world = pose
        return pose

    def force_to_device_xyz(self, f_world) -> tuple[float, float, float]:
        """:meth:`force_to_device` on plain floats."""
        t = self._Rt
        fx, fy, fz = float(f_world[0]), float(f_world[1]), float(f_world[2])
        return (t[0] * fx + t[1] * fy + t[2] * fz, t[3] * fx + t[4] * fy + t[5] * fz,
                t[6] * fx + t[7] * fy + t[8] * fz)

    def set_engaged(self, engaged: bool) -> None:
        """Engage (True) or disengage (False) the clutch; re-engaging keeps the probe where it is."""
        if engaged == self.engaged:
            return
        if not engaged:
            self._held = self._last_world
        elif self._held is not None and self._last_device is not None:
            self.offset = (np.asarray(self._held[0], dtype=np.float64)
                           - self.scale * (self.R @ np.asarray(self._last_device, dtype=np.float64)))
            self._floats()
        self.engaged = engaged

    @property
    def held_pose(self):
        """The world pose the probe holds while disengaged (None if none was mapped yet)."""
        return self._held if not self.engaged else None

    def force_to_device(self, f_world: npt.ArrayLike) -> np.ndarray:
        """f_d = Rᵀ · f_w (no scaling), N."""
        return self.R.T @ np.asarray(f_world, dtype=np.float64)
