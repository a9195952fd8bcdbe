"""The numpy CDR encoders write exactly the bytes rclpy's own serializer writes."""
import numpy as np
import pytest

pytest.importorskip("rclpy")
from builtin_interfaces.msg import Duration, Time  # noqa: E402
from geometry_msgs.msg import Point, PoseStamped, WrenchStamped  # noqa: E402
from rclpy.serialization import deserialize_message, serialize_message  # noqa: E402
from rosgraph_msgs.msg import Clock  # noqa: E402
from std_msgs.msg import ColorRGBA  # noqa: E402
from visualization_msgs.msg import Marker  # noqa: E402

from deform_sim_ros.ros import cdr  # noqa: E402


def assert_same_cdr(ours: bytes, reference: bytes, padding) -> None:
    """Byte equality except inside alignment padding, whose content CDR leaves unspecified
    (rclpy's serializer leaves whatever was in memory there); ours must be zeros."""
    assert len(ours) == len(reference)
    a, b = bytearray(ours), bytearray(reference)
    for start, stop in padding:
        assert a[start:stop] == bytes(stop - start)
        b[start:stop] = bytes(stop - start)
    assert a == b


def _reference_marker(stamp, frame_id, vertices, colors, **kw):
    m = Marker()
    m.header.stamp = Time(sec=stamp[0], nanosec=stamp[1])
    m.header.frame_id = frame_id
    m.ns = kw.get("ns", "")
    m.id = kw.get("marker_id", 0)
    m.type = Marker.TRIANGLE_LIST
    m.action = kw.get("action", Marker.ADD)
    p = kw.get("position", (0.0, 0.0, 0.0))
    q = kw.get("orientation_xyzw", (0.0, 0.0, 0.0, 1.0))
    m.pose.position.x, m.pose.position.y, m.pose.position.z = p
    m.pose.orientation.x, m.pose.orientation.y, m.pose.orientation.z, m.pose.orientation.w = q
    m.scale.x, m.scale.y, m.scale.z = kw.get("scale", (1.0, 1.0, 1.0))
    m.color = ColorRGBA(**dict(zip("rgba", kw.get("color_rgba", (1.0, 1.0, 1.0, 1.0)))))
    lt = kw.get("lifetime", (0, 0))
    m.lifetime = Duration(sec=lt[0], nanosec=lt[1])
    m.frame_locked = kw.get("frame_locked", False)
    m.points = [Point(x=float(a), y=float(b), z=float(c)) for a, b, c in vertices]
    if colors is not None:
        m.colors = [ColorRGBA(r=float(r), g=float(g), b=float(b), a=float(a)) for r, g, b, a in colors]
    return serialize_message(m)


@pytest.mark.parametrize("frame_id", ["", "w", "world", "wor", "a_longer_frame_name"])
@pytest.mark.parametrize("with_colors", [False, True])
def test_triangle_marker_bytes_equal_rclpy_serializer(frame_id, with_colors):
    rng = np.random.default_rng(7)
    v = rng.normal(size=(3 * 5, 3))
    c = rng.uniform(size=(15, 4)).astype(np.float32) if with_colors else None
    kw = dict(ns="deformable", marker_id=3, position=(0.5, -1.0, 2.0),
              orientation_xyzw=(0.0, 0.0, 0.6, 0.8), scale=(1.0, 2.0, 3.0),
              color_rgba=(0.25, 0.5, 0.75, 1.0), lifetime=(2, 500), frame_locked=True)
    w = cdr.triangle_marker_writer((12, 345678), frame_id, v, c, **kw)
    assert_same_cdr(w.getvalue(), _reference_marker((12, 345678), frame_id, v, c, **kw), w.padding)
    assert w.getvalue() == cdr.encode_triangle_marker((12, 345678), frame_id, v, c, **kw)


def test_empty_and_full_size_marker_round_trip():
    w = cdr.triangle_marker_writer((0, 0), "world", np.zeros((0, 3)))
    assert_same_cdr(w.getvalue(), _reference_marker((0, 0), "world", np.zeros((0, 3)), None), w.padding)
    rng = np.random.default_rng(1)
    v = rng.normal(size=(3 * 5120, 3))
    c = rng.uniform(size=(3 * 5120, 4)).astype(np.float32)
    buf = cdr.encode_triangle_marker((1, 2), "world", v, c, ns="body")
    m = deserialize_message(buf, Marker)
    assert m.type == Marker.TRIANGLE_LIST and m.ns == "body" and m.header.frame_id == "world"
    assert len(m.points) == 3 * 5120 and len(m.colors) == 3 * 5120
    assert m.points[4097].y == v[4097, 1]
    assert m.colors[-1].a == pytest.approx(float(c[-1, 3]))


def test_marker_rejects_a_vertex_count_that_is_not_triangles():
    with pytest.raises(ValueError, match=r"\(3M, 3\)"):
        cdr.encode_triangle_marker((0, 0), "world", np.zeros((4, 3)))
    with pytest.raises(ValueError, match="colors"):
        cdr.encode_triangle_marker((0, 0), "world", np.zeros((3, 3)), np.zeros((2, 4), np.float32))


@pytest.mark.parametrize("frame_id", ["", "world", "device", "tool0_link"])
def test_wrench_and_pose_encoders_equal_rclpy_serializer(frame_id):
    w = WrenchStamped()
    w.header.stamp = Time(sec=1797120796, nanosec=211000541)
    w.header.frame_id = frame_id
    w.wrench.force.x, w.wrench.force.y, w.wrench.force.z = 1.5, -2.25, 3.0e-9
    w.wrench.torque.x, w.wrench.torque.y, w.wrench.torque.z = 0.0, -0.0, 7.0
    enc = cdr.wrench_stamped_encoder(frame_id)
    ours = enc.encode((1797120796, 211000541), (1.5, -2.25, 3.0e-9, 0.0, -0.0, 7.0))
    assert_same_cdr(ours, serialize_message(w), enc.padding)

    p = PoseStamped()
    p.header.stamp = Time(sec=3, nanosec=999_999_999)
    p.header.frame_id = frame_id
    p.pose.position.x, p.pose.position.y, p.pose.position.z = 0.1, 0.2, 0.3
    p.pose.orientation.x, p.pose.orientation.y, p.pose.orientation.z, p.pose.orientation.w = 0.0, 0.6, 0.0, 0.8
    enc = cdr.pose_stamped_encoder(frame_id)
    ours = enc.encode((3, 999_999_999), (0.1, 0.2, 0.3, 0.0, 0.6, 0.0, 0.8))
    assert_same_cdr(ours, serialize_message(p), enc.padding)
    back = deserialize_message(ours, PoseStamped)
    assert back.header.frame_id == frame_id and back.pose.orientation.y == 0.6


def test_clock_and_stamp_split():
    assert cdr.split_stamp(12_000_000_007) == (12, 7)
    assert cdr.encode_clock((5, 6)) == serialize_message(Clock(clock=Time(sec=5, nanosec=6)))


def test_triangle_soup_repeats_shared_vertices_per_face():
    pos = np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]])
    faces = np.array([[0, 1, 2], [0, 2, 3]], dtype=np.int32)
    soup = cdr.triangle_soup(pos, faces)
    assert soup.shape == (6, 3)
    np.testing.assert_array_equal(soup[3], pos[0])
    np.testing.assert_array_equal(soup[5], pos[3])


@pytest.mark.parametrize("frame_id", ["", "world", "device_base"])
def test_stamped_vector_decoder_reads_rclpy_messages(frame_id):
    w = WrenchStamped()
    w.header.stamp = Time(sec=42, nanosec=7)
    w.header.frame_id = frame_id
    w.wrench.force.z, w.wrench.torque.x = -1.25, 0.5
    assert cdr.decode_stamped_vector(serialize_message(w), 6) == (42, 7, frame_id, (0, 0, -1.25, 0.5, 0, 0))
    p = PoseStamped()
    p.header.frame_id = frame_id
    p.pose.position.y = 0.3
    sec, ns, fid, vals = cdr.decode_stamped_vector(serialize_message(p), 7)
    assert (sec, ns, fid) == (0, 0, frame_id) and vals == (0.0, 0.3, 0.0, 0.0, 0.0, 0.0, 1.0)


def test_stamped_vector_decoder_rejects_truncated_buffers():
    buf = cdr.wrench_stamped_encoder("world").encode((1, 2), (1, 2, 3, 4, 5, 6))
    with pytest.raises(ValueError, match="too short"):
        cdr.decode_stamped_vector(buf[:-8], 6)
    with pytest.raises(ValueError, match="encapsulation"):
        cdr.decode_stamped_vector(b"\x00\x00\x00\x00" + buf[4:], 6)
