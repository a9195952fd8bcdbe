"""Read the few CDR fields re-simulation needs, without rclpy: the header stamp of a stamped
message and the float64 fields that follow the header (PoseStamped: position x y z, orientation
x y z w; WrenchStamped: force x y z, torque x y z). Both byte orders of plain CDR are handled.
"""
import struct

from .errors import BagCorruptError


def stamped_doubles(data: bytes, count: int, topic: str = "message"):
    """(stamp_ns, (f0, ..., f{count-1})) of a std_msgs/Header-first message in CDR."""
    n = len(data)
    if n < 16:
        raise BagCorruptError(f"{topic}: cannot read a stamped message: {n} bytes; the encapsulation and "
                              f"a header need at least 16")
    if data[0] != 0 or data[1] not in (0, 1):
        raise BagCorruptError(f"{topic}: cannot read a stamped message: encapsulation "
                              f"{bytes(data[:2]).hex(' ')}; allowed: 00 00 or 00 01 (plain CDR)")
    e = "<" if data[1] == 1 else ">"
    sec, nsec = struct.unpack_from(e + "iI", data, 4)
    slen = struct.unpack_from(e + "I", data, 12)[0]
    pos = 16 + slen
    pos = 4 + ((pos - 4 + 7) & ~7)  # float64 alignment, relative to the payload start
    if n < pos + 8 * count:
        raise BagCorruptError(f"{topic}: cannot read a stamped message: {n} bytes; {pos + 8 * count} needed "
                              f"for a frame_id of {max(slen - 1, 0)} bytes and {count} float64 values")
    values = struct.unpack_from(f"{e}{count}d", data, pos)
    return sec * 1_000_000_000 + nsec, values
