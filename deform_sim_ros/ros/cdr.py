"""CDR serialization written from numpy, for the messages the nodes publish at rate.

ROS 2 (rmw_fastrtps, rmw_cyclonedds) puts messages on the wire as XCDR1 little-endian CDR: a
4-byte encapsulation header ``00 01 00 00`` followed by the fields in .msg order, each primitive
aligned to its own size (1, 4 or 8 bytes) relative to the end of that header; a string is a
uint32 length that counts the terminating NUL, the bytes and the NUL; a sequence is a uint32
count followed by the elements. ``Publisher.publish()`` takes such a buffer as ``bytes``.

Why: a 5120-triangle ``visualization_msgs/Marker`` (15360 points + 15360 colours) costs ~15 ms to
build from ``geometry_msgs/Point`` objects and 10–18 ms more to convert on publish, which a 30 Hz
mesh stream beside a 1 kHz physics loop cannot afford. Writing the same bytes from numpy arrays
costs ~0.2 ms. The encoders here are checked byte for byte against
``rclpy.serialization.serialize_message`` (test/test_cdr.py).

Field order follows the Jazzy definitions in share/<pkg>/msg/*.msg:
``visualization_msgs/Marker``: header, ns, id, type, action, pose, scale, color, lifetime,
frame_locked, points, colors, texture_resource, texture (sensor_msgs/CompressedImage: header,
format, data), uv_coordinates, text, mesh_resource, mesh_file (filename, data),
mesh_use_embedded_materials.
"""
from __future__ import annotations

import struct

import numpy as np
import numpy.typing as npt

ENCAPSULATION_CDR_LE = b"\x00\x01\x00\x00"

# visualization_msgs/Marker constants (Marker.msg)
MARKER_TRIANGLE_LIST = 11
MARKER_ADD = 0
MARKER_DELETE = 2
MARKER_DELETEALL = 3

NS_PER_S = 1_000_000_000


def split_stamp(t_ns: int) -> tuple[int, int]:
    """builtin_interfaces/Time (sec, nanosec) of a time in integer nanoseconds (t_ns ≥ 0)."""
    t_ns = int(t_ns)
    return t_ns // NS_PER_S, t_ns % NS_PER_S


class CdrWriter:
    """Append-only XCDR1 little-endian writer; alignment is relative to the payload start."""

    __slots__ = ("_chunks", "_offset", "padding")

    def __init__(self) -> None:
        self._chunks: list[bytes] = [ENCAPSULATION_CDR_LE]
        self._offset = 0
        #: (start, stop) byte ranges of alignment padding in the buffer (header included). The
        #: padding is written as zeros; CDR leaves its content unspecified (rclpy writes whatever
        #: was in memory), so comparisons with other serializers skip these ranges.
        self.padding: list[tuple[int, int]] = []

    def _align(self, n: int) -> None:
        pad = (-self._offset) % n
        if pad:
            start = len(ENCAPSULATION_CDR_LE) + self._offset
            self.padding.append((start, start + pad))
            self._chunks.append(b"\x00" * pad)
            self._offset += pad

    def _raw(self, b: bytes) -> None:
        self._chunks.append(b)
        self._offset += len(b)

    def bool(self, v: bool) -> None:
        self._raw(b"\x01" if v else b"\x00")

    def int32(self, v: int) -> None:
        self._align(4)
        self._raw(struct.pack("<i", v))

    def uint32(self, v: int) -> None:
        self._align(4)
        self._raw(struct.pack("<I", v))

    def float32s(self, *v: float) -> None:
        self._align(4)
        self._raw(struct.pack(f"<{len(v)}f", *v))

    def float64s(self, *v: float) -> None:
        self._align(8)
        self._raw(struct.pack(f"<{len(v)}d", *v))

    def string(self, s: str) -> None:
        b = s.encode("utf-8")
        self.uint32(len(b) + 1)
        self._raw(b + b"\x00")

    def octets(self, data: bytes) -> None:
        """uint8[] sequence."""
        self.uint32(len(data))
        self._raw(bytes(data))

    def time(self, sec: int, nanosec: int) -> None:
        """builtin_interfaces/Time or Duration: int32 sec, uint32 nanosec."""
        self._align(4)
        self._raw(struct.pack("<iI", sec, nanosec))

    def header(self, sec: int, nanosec: int, frame_id: str) -> None:
        """std_msgs/Header."""
        self.time(sec, nanosec)
        self.string(frame_id)

    def array_sequence(self, a: npt.NDArray, dtype: str, width: int) -> None:
        """A sequence of fixed-size structs of one primitive type, e.g. Point[] = (n, 3) float64.

        ``a`` is (n, width) and is written as ``dtype`` ('<f8' or '<f4'), C order.
        """
        arr = np.ascontiguousarray(a, dtype=dtype)
        if arr.ndim != 2 or arr.shape[1] != width:
            raise ValueError(f"sequence array: got shape {arr.shape}; allowed: (n, {width})")
        self.uint32(arr.shape[0])
        if arr.shape[0]:
            self._align(arr.dtype.itemsize)
            self._raw(arr.tobytes())

    def getvalue(self) -> bytes:
        return b"".join(self._chunks)


def encode_triangle_marker(*args, **kwargs) -> bytes:
    """Serialized ``visualization_msgs/Marker`` TRIANGLE_LIST; arguments of :func:`triangle_marker_writer`."""
    return triangle_marker_writer(*args, **kwargs).getvalue()


def triangle_marker_writer(
    stamp: tuple[int, int],
    frame_id: str,
    vertices: npt.NDArray[np.float64],
    colors: npt.NDArray[np.float32] | None = None,
    *,
    ns: str = "",
    marker_id: int = 0,
    action: int = MARKER_ADD,
    position: tuple[float, float, float] = (0.0, 0.0, 0.0),
    orientation_xyzw: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 1.0),
    scale: tuple[float, float, float] = (1.0, 1.0, 1.0),
    color_rgba: tuple[float, float, float, float] = (1.0, 1.0, 1.0, 1.0),
    lifetime: tuple[int, int] = (0, 0),
    frame_locked: bool = False,
) -> CdrWriter:
    """A :class:`CdrWriter` holding a ``visualization_msgs/Marker`` of type TRIANGLE_LIST.

    ``vertices`` is (3M, 3) float64 in m in ``frame_id``: three consecutive rows per triangle,
    counter-clockwise seen from outside (outward normal). ``colors`` is None (empty ``colors``:
    the marker uses ``color_rgba``) or (3M, 4) float32 RGBA in [0, 1], one per vertex.
    ``stamp`` is (sec, nanosec). Texture, uv, text and mesh fields are left empty.
    """
    v = np.asarray(vertices)
    if v.ndim != 2 or v.shape[1] != 3 or v.shape[0] % 3:
        raise ValueError(f"marker vertices: got shape {v.shape}; allowed: (3M, 3), three rows per triangle")
    if colors is not None and len(colors) != len(v):
        raise ValueError(f"marker colors: got {len(colors)} rows; allowed: 0 or {len(v)} (one per vertex)")
    w = CdrWriter()
    w.header(stamp[0], stamp[1], frame_id)
    w.string(ns)
    w.int32(marker_id)
    w.int32(MARKER_TRIANGLE_LIST)
    w.int32(action)
    w.float64s(*position, *orientation_xyzw)        # geometry_msgs/Pose
    w.float64s(*scale)                              # geometry_msgs/Vector3
    w.float32s(*color_rgba)                         # std_msgs/ColorRGBA
    w.time(*lifetime)                               # builtin_interfaces/Duration
    w.bool(frame_locked)
    w.array_sequence(v, "<f8", 3)                   # geometry_msgs/Point[] points
    if colors is None:
        w.uint32(0)
    else:
        w.array_sequence(colors, "<f4", 4)          # std_msgs/ColorRGBA[] colors
    w.string("")                                    # texture_resource
    w.header(0, 0, "")                              # texture: sensor_msgs/CompressedImage
    w.string("")                                    #   format
    w.octets(b"")                                   #   data
    w.uint32(0)                                     # UVCoordinate[] uv_coordinates
    w.string("")                                    # text
    w.string("")                                    # mesh_resource
    w.string("")                                    # mesh_file.filename
    w.octets(b"")                                   # mesh_file.data
    w.bool(False)                                   # mesh_use_embedded_materials
    return w


class StampedVectorEncoder:
    """Fast encoder for header + N float64 messages with a fixed frame id.

    ``WrenchStamped`` (force xyz, torque xyz) and ``PoseStamped`` (position xyz, orientation
    xyzw) are a ``std_msgs/Header`` followed by float64 fields; with the frame id fixed, the
    whole message is one precompiled ``struct`` pack (~1 µs), cheap enough for every 1 kHz step.
    """

    def __init__(self, frame_id: str, n_float64: int) -> None:
        fid = frame_id.encode("utf-8") + b"\x00"
        head = 8 + 4 + len(fid)                     # stamp, string length, string
        pad = (-head) % 8
        self._n = n_float64
        self._struct = struct.Struct(f"<4siII{len(fid)}s{pad}x{n_float64}d")
        self._fid = fid
        #: (start, stop) of the alignment padding, as :attr:`CdrWriter.padding`.
        self.padding = [(4 + head, 4 + head + pad)] if pad else []

    def encode(self, stamp: tuple[int, int], values) -> bytes:
        """Serialized message; ``values`` are the ``n_float64`` doubles in .msg order."""
        return self._struct.pack(ENCAPSULATION_CDR_LE, stamp[0], stamp[1], len(self._fid), self._fid, *values)


def wrench_stamped_encoder(frame_id: str) -> StampedVectorEncoder:
    """Encoder of ``geometry_msgs/WrenchStamped``: values = (fx, fy, fz, tx, ty, tz), N and N·m."""
    return StampedVectorEncoder(frame_id, 6)


def pose_stamped_encoder(frame_id: str) -> StampedVectorEncoder:
    """Encoder of ``geometry_msgs/PoseStamped``: values = (x, y, z, qx, qy, qz, qw), m."""
    return StampedVectorEncoder(frame_id, 7)


def encode_clock(stamp: tuple[int, int]) -> bytes:
    """Serialized ``rosgraph_msgs/Clock``."""
    return ENCAPSULATION_CDR_LE + struct.pack("<iI", stamp[0], stamp[1])


def triangle_soup(positions: npt.NDArray[np.float64], faces: npt.NDArray[np.integer]) -> npt.NDArray[np.float64]:
    """(3M, 3) vertex rows of a TRIANGLE_LIST: ``positions[faces]`` flattened, m."""
    return positions[faces].reshape(-1, 3)


def decode_stamped_vector(buf: bytes, n_float64: int) -> tuple[int, int, str, tuple[float, ...]]:
    """(sec, nanosec, frame_id, values) of a serialized header + ``n_float64`` doubles message.

    The inverse of :class:`StampedVectorEncoder` for WrenchStamped (6) and PoseStamped (7),
    used by subscriptions taken with ``raw=True`` on the 1 kHz path. Raises ValueError if the
    buffer is not little-endian CDR of that shape.
    """
    what = _STAMPED_NAMES.get(n_float64, f"header + {n_float64} float64")
    check_encapsulation(buf, 16, what)
    sec, nanosec, slen = struct.unpack_from("<iII", buf, 4)
    if slen == 0 or 16 + slen > len(buf):
        raise ValueError(f"CDR {what}: frame_id length {slen} does not fit the {len(buf)}-byte buffer "
                         f"(needs {16 + max(slen, 1)} bytes or more)")
    try:
        frame_id = bytes(buf[16:16 + slen - 1]).decode("utf-8")
    except UnicodeDecodeError as e:
        raise ValueError(f"CDR {what}: frame_id is not UTF-8 ({e})") from None
    off = 12 + slen
    off += (-off) % 8
    need = 4 + off + 8 * n_float64
    if len(buf) < need:
        raise ValueError(f"CDR {what}: buffer too short: {len(buf)} bytes; {need} needed for the header "
                         f"(frame_id of {slen - 1} bytes) and {n_float64} float64 values")
    values = struct.unpack_from(f"<{n_float64}d", buf, 4 + off)
    return sec, nanosec, frame_id, values


_STAMPED_NAMES = {6: "WrenchStamped", 7: "PoseStamped"}


def check_encapsulation(buf: bytes, min_len: int, what: str) -> None:
    """ValueError unless ``buf`` is at least ``min_len`` bytes of little-endian plain CDR.

    The length is judged first: a buffer too short for the message says so, with both lengths
    (it is not an encapsulation problem even when its first bytes are ``00 01 00 00``)."""
    if len(buf) < min_len:
        raise ValueError(f"CDR {what}: buffer too short: {len(buf)} bytes; a {what} needs at least {min_len}")
    if buf[0] != 0 or buf[1] != 1:
        raise ValueError(f"CDR {what}: encapsulation {bytes(buf[:2]).hex(' ')}; allowed: 00 01 "
                         f"(little-endian plain CDR, what rmw_fastrtps and rmw_cyclonedds send)")


def decode_xyz(buf: bytes, what: str = "Point") -> tuple[float, float, float]:
    """(x, y, z) of a serialized ``geometry_msgs/Point`` or ``Vector3`` (three float64 right after
    the 4-byte encapsulation: 28 bytes); ValueError naming the type and the lengths otherwise."""
    check_encapsulation(buf, 28, what)
    return struct.unpack_from("<3d", buf, 4)


_XYZ = struct.Struct("<4s3d")


def encode_xyz(x: float, y: float, z: float) -> bytes:
    """Serialized ``geometry_msgs/Vector3`` (or Point): the encapsulation and three float64."""
    return _XYZ.pack(ENCAPSULATION_CDR_LE, x, y, z)


class Float64ArrayEncoder:
    """Fast encoder of ``std_msgs/Float64MultiArray`` with one labelled dimension of ``n`` values.

    Layout: ``layout.dim`` = [MultiArrayDimension(label, size=n, stride=n)], ``data_offset`` = 0,
    ``data`` = the n doubles. The label names the fields (``ros2 topic echo`` shows it), so the
    message describes itself without a custom interface package.
    """

    def __init__(self, label: str, n: int) -> None:
        w = CdrWriter()
        w.uint32(1)                 # dim: one MultiArrayDimension
        w.string(label)
        w.uint32(n)                 # size
        w.uint32(n)                 # stride
        w.uint32(0)                 # data_offset
        w.uint32(n)                 # data: n float64
        w._align(8)
        self._prefix = w.getvalue()
        self.padding = w.padding
        self._n = n
        self._struct = struct.Struct(f"<{n}d")

    def encode(self, values) -> bytes:
        return self._prefix + self._struct.pack(*values)


def decode_float64_array(buf: bytes) -> tuple[list[str], tuple[float, ...]]:
    """(dimension labels, data) of a serialized ``std_msgs/Float64MultiArray``; ValueError if the
    buffer is not little-endian CDR of that type."""
    check_encapsulation(buf, 16, "Float64MultiArray")
    try:
        off = 4
        (ndim,) = struct.unpack_from("<I", buf, off)
        off += 4
        if ndim > 16:
            raise ValueError(f"Float64MultiArray: {ndim} dimensions; allowed: at most 16")
        labels = []
        for _ in range(ndim):
            off += (-(off - 4)) % 4
            (slen,) = struct.unpack_from("<I", buf, off)
            if slen == 0 or off + 4 + slen > len(buf):
                raise ValueError(f"Float64MultiArray: label length {slen} does not fit {len(buf)} bytes")
            labels.append(bytes(buf[off + 4:off + 3 + slen]).decode("utf-8"))
            off += 4 + slen
            off += (-(off - 4)) % 4
            off += 8                                    # size, stride
        off += (-(off - 4)) % 4
        _data_offset, n = struct.unpack_from("<II", buf, off)
        off += 8
        off += (-(off - 4)) % 8
        if off + 8 * n > len(buf):
            raise ValueError(f"Float64MultiArray: {n} values do not fit {len(buf)} bytes")
        data = struct.unpack_from(f"<{n}d", buf, off)
    except struct.error:
        raise ValueError(f"CDR Float64MultiArray: buffer too short: {len(buf)} bytes end inside the "
                         f"field at byte {off}") from None
    return labels, data
