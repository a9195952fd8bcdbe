"""BagWriter/BagReader round trip and the rosbag2 Jazzy / MCAP `ros2` profile layout."""
import random

import pytest
import yaml

from deform_sim_ros.bag import BagExistsError, BagReader, BagWriter, qos
from deform_sim_ros.bag import msgdefs
from deform_sim_ros.bag.info import format_info
from deform_sim_ros.bag.metadata import BagMetadata

rclpy_serialization = pytest.importorskip("rclpy.serialization")
from builtin_interfaces.msg import Time  # noqa: E402
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue  # noqa: E402
from geometry_msgs.msg import Point, PoseStamped, WrenchStamped  # noqa: E402
from std_msgs.msg import ColorRGBA  # noqa: E402
from visualization_msgs.msg import Marker  # noqa: E402

serialize = rclpy_serialization.serialize_message
deserialize = rclpy_serialization.deserialize_message

TYPES = {
    "/probe/pose": "geometry_msgs/msg/PoseStamped",
    "/probe/wrench": "geometry_msgs/msg/WrenchStamped",
    "/deformable/mesh": "visualization_msgs/msg/Marker",
    "/diagnostics": "diagnostic_msgs/msg/DiagnosticArray",
}


def _stamp(ns):
    return Time(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)


def _session(n_fast=3000, n_mesh=20, seed=1):
    """(topic, cdr, log_time_ns) in time order: 1 kHz pose+wrench, 30 Hz marker, 1 Hz diag."""
    rng = random.Random(seed)
    t0 = 1_700_000_000_000_000_000
    out = []
    for i in range(n_fast):
        t = t0 + i * 1_000_000
        p = PoseStamped()
        p.header.stamp, p.header.frame_id = _stamp(t), "world"
        p.pose.position.x, p.pose.position.y = rng.uniform(-1, 1), rng.uniform(-1, 1)
        p.pose.orientation.w = 1.0
        out.append(("/probe/pose", serialize(p), t))
        w = WrenchStamped()
        w.header.stamp, w.header.frame_id = _stamp(t), "world"
        w.wrench.force.x, w.wrench.force.z = rng.gauss(0, 1), rng.gauss(0, 1)
        out.append(("/probe/wrench", serialize(w), t + 1))
        if i % 33 == 0 and i // 33 < n_mesh:
            m = Marker()
            m.header.stamp, m.header.frame_id = _stamp(t), "world"
            m.type, m.ns, m.id = Marker.TRIANGLE_LIST, "body", 0
            m.scale.x = m.scale.y = m.scale.z = 1.0
            m.color = ColorRGBA(r=0.2, g=0.5, b=0.9, a=1.0)
            m.points = [Point(x=rng.random(), y=rng.random(), z=rng.random()) for _ in range(960)]
            out.append(("/deformable/mesh", serialize(m), t + 2))
        if i % 1000 == 0:
            d = DiagnosticArray()
            d.header.stamp = _stamp(t)
            d.status = [DiagnosticStatus(name="sim", message="ok",
                                         values=[KeyValue(key="step_time_ms", value=f"{rng.random():.3f}")])]
            out.append(("/diagnostics", serialize(d), t + 3))
    return out


def _write(path, msgs, **kw):
    with BagWriter(path, **kw) as w:
        for topic, type_name in TYPES.items():
            w.add_topic(topic, type_name, [qos.profile(history="unknown", depth=0)])
        for topic, data, t in msgs:
            w.write(topic, data, t, t)
    return w


@pytest.fixture(scope="module")
def session():
    return _session()


@pytest.fixture(scope="module")
def bag(tmp_path_factory, session):
    path = tmp_path_factory.mktemp("bags") / "round_trip"
    _write(path, session, chunk_size=256 * 1024)
    return path


def test_every_message_reads_back_bit_identical_in_order(bag, session):
    got = [(m.topic, m.data, m.log_time_ns) for m in BagReader(bag).messages()]
    assert len(got) == len(session)
    assert got == session
    types = {m.topic: m.type for m in BagReader(bag).messages()}
    assert types == TYPES


def test_messages_deserialize_to_what_was_written(bag, session):
    marker = next(m for m in BagReader(bag).messages(topics=["/deformable/mesh"]))
    original = next(d for t, d, _ in session if t == "/deformable/mesh")
    a, b = deserialize(marker.data, Marker), deserialize(original, Marker)
    assert a.type == Marker.TRIANGLE_LIST and len(a.points) == 960
    assert [p.x for p in a.points] == [p.x for p in b.points]


def test_metadata_counts_equal_the_messages_in_the_file(bag, session):
    md = BagMetadata.read(bag)
    counted = {}
    for m in BagReader(bag).messages():
        counted[m.topic] = counted.get(m.topic, 0) + 1
    assert {t.name: t.message_count for t in md.topics} == counted
    assert md.message_count == len(session) == sum(counted.values())
    assert md.files[0].message_count == len(session)
    assert md.starting_time_ns == session[0][2]
    assert md.duration_ns == max(t for *_, t in session) - session[0][2]
    # and the file's own summary (an independent reader) agrees
    from mcap.reader import make_reader

    with open(bag / md.files[0].path, "rb") as f:
        stats = make_reader(f).get_summary().statistics
    assert stats.message_count == len(session)
    assert stats.chunk_count > 1


def test_metadata_yaml_is_rosbag2_version_9(bag):
    text = (bag / "metadata.yaml").read_text()
    doc = yaml.safe_load(text)["rosbag2_bagfile_information"]
    assert doc["version"] == 9 and doc["storage_identifier"] == "mcap"
    assert doc["ros_distro"] == "jazzy"
    assert doc["compression_format"] == "" and doc["compression_mode"] == ""
    assert doc["relative_file_paths"] == ["round_trip_0.mcap"]
    assert set(doc) == {"version", "storage_identifier", "duration", "starting_time", "message_count",
                        "topics_with_message_count", "compression_format", "compression_mode",
                        "relative_file_paths", "files", "custom_data", "ros_distro"}
    tm = doc["topics_with_message_count"][0]["topic_metadata"]
    assert set(tm) == {"name", "type", "serialization_format", "offered_qos_profiles",
                       "type_description_hash"}
    assert tm["serialization_format"] == "cdr"
    assert tm["offered_qos_profiles"][0]["reliability"] == "reliable"
    assert tm["offered_qos_profiles"][0]["deadline"] == {"sec": 9223372036, "nsec": 854775807}
    assert tm["type_description_hash"].startswith("RIHS01_")
    # yaml-cpp layout: sequences indented under their key, empty strings quoted
    assert "\n  topics_with_message_count:\n    - topic_metadata:\n        name: " in text
    assert '\n  compression_format: ""\n' in text


def test_schema_has_the_full_definition_with_nested_types(bag):
    from mcap.reader import make_reader

    md = BagMetadata.read(bag)
    with open(bag / md.files[0].path, "rb") as f:
        reader = make_reader(f)
        header = reader.get_header()
        summary = reader.get_summary()
    assert header.profile == "ros2"
    schemas = {s.name: s for s in summary.schemas.values()}
    assert set(schemas) == set(TYPES.values())
    wrench = schemas["geometry_msgs/msg/WrenchStamped"]
    assert wrench.encoding == "ros2msg"
    text = wrench.data.decode()
    sep = "=" * 80
    for nested in ("std_msgs/Header", "builtin_interfaces/Time", "geometry_msgs/Wrench",
                   "geometry_msgs/Vector3"):
        assert f"\n{sep}\nMSG: {nested}\n" in text
    assert text.count(sep) == 4
    assert text.startswith(msgdefs.msg_text("geometry_msgs/msg/WrenchStamped"))
    marker = schemas["visualization_msgs/msg/Marker"].data.decode()
    assert "\nMSG: std_msgs/ColorRGBA\n" in marker and "\nMSG: geometry_msgs/Point\n" in marker
    for ch in summary.channels.values():
        assert ch.message_encoding == "cdr"
        assert ch.metadata["topic_type_hash"] == msgdefs.type_description_hash(TYPES[ch.topic])
        profiles = yaml.safe_load(ch.metadata["offered_qos_profiles"])
        assert profiles[0]["history"] == "unknown" and profiles[0]["durability"] == "volatile"


def test_rosbag2_metadata_record_holds_serialized_metadata(bag):
    from mcap.reader import make_reader

    with open(bag / "round_trip_0.mcap", "rb") as f:
        records = {m.name: m.metadata for m in make_reader(f).iter_metadata()}
    inner = yaml.safe_load(records["rosbag2"]["serialized_metadata"])
    assert inner["version"] == 9
    assert inner["message_count"] == BagMetadata.read(bag).message_count


def test_mcap_ros2_decoder_reads_our_file(bag, session):
    """An independent ROS 2 decoder (what MCAP viewers use) decodes every message."""
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    n = 0
    with open(bag / "round_trip_0.mcap", "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        for schema, channel, message, decoded in reader.iter_decoded_messages(log_time_order=False):
            n += 1
            if channel.topic == "/probe/wrench":
                original = deserialize(message.data, WrenchStamped)
                assert decoded.wrench.force.x == original.wrench.force.x
            elif channel.topic == "/deformable/mesh":
                assert len(decoded.points) == 960
    assert n == len(session)


def test_refuses_to_overwrite_an_existing_bag_unless_told(tmp_path, session):
    path = tmp_path / "b"
    _write(path, session[:10])
    before = (path / "b_0.mcap").read_bytes()
    with pytest.raises(BagExistsError, match="already holds a bag"):
        BagWriter(path)
    assert (path / "b_0.mcap").read_bytes() == before
    other = path / "notes.txt"
    other.write_text("keep me")
    _write(path, session[:20], overwrite=True)
    assert sum(1 for _ in BagReader(path).messages()) == 20
    assert other.read_text() == "keep me"


def test_writer_writes_only_inside_its_directory(tmp_path, session):
    root = tmp_path / "root"
    root.mkdir()
    _write(root / "bag", session[:50])
    files = sorted(p.relative_to(root).as_posix() for p in root.rglob("*"))
    assert files == ["bag", "bag/bag_0.mcap", "bag/metadata.yaml"]


def test_chunks_are_written_as_they_fill(tmp_path, session):
    """Before close, complete chunks are on disk already (what survives SIGKILL)."""
    w = BagWriter(tmp_path / "open", chunk_size=64 * 1024)
    for topic, type_name in TYPES.items():
        w.add_topic(topic, type_name)
    for topic, data, t in session[:4000]:
        w.write(topic, data, t)
    assert w.chunks_written >= 3
    r = BagReader(tmp_path / "open")
    assert r.truncated and not r.has_metadata_yaml
    n = sum(1 for _ in r.messages())
    assert 0 < n <= 4000
    w.close()
    assert sum(1 for _ in BagReader(tmp_path / "open").messages()) == 4000


def test_info_text_matches_ros2_bag_info_layout(bag):
    text = format_info(BagReader(bag))
    lines = text.splitlines()
    assert lines[0] == ""
    assert lines[1] == "Files:             round_trip_0.mcap"
    assert lines[3] == "Storage id:        mcap"
    assert lines[4] == "ROS Distro:        jazzy"
    assert lines[5].startswith("Duration:          2.999") and lines[5].endswith("s")
    assert lines[8] == f"Messages:          {BagMetadata.read(bag).message_count}"
    assert lines[9].startswith("Topic information: Topic: /deformable/mesh | "
                               "Type: visualization_msgs/msg/Marker | Count: 20 | "
                               "Serialization Format: cdr")
    assert lines[10] == (" " * 19 + "Topic: /diagnostics | Type: diagnostic_msgs/msg/DiagnosticArray"
                         " | Count: 3 | Serialization Format: cdr")


def test_lz4_compression_round_trips(tmp_path, session):
    _write(tmp_path / "lz", session[:500], compression="lz4")
    got = [(m.topic, m.data, m.log_time_ns) for m in BagReader(tmp_path / "lz").messages()]
    assert got == session[:500]
    raw = (tmp_path / "lz" / "lz_0.mcap").read_bytes()
    assert b"lz4" in raw


def test_late_topic_gets_its_channel_when_it_appears(tmp_path, session):
    with BagWriter(tmp_path / "late") as w:
        w.add_topic("/probe/pose", TYPES["/probe/pose"])
        for topic, data, t in session[:1000]:
            if topic == "/probe/pose":
                w.write(topic, data, t)
        w.add_topic("/probe/wrench", TYPES["/probe/wrench"])
        for topic, data, t in session[1000:2000]:
            if topic in ("/probe/pose", "/probe/wrench"):
                w.write(topic, data, t)
    first = sum(1 for t, *_ in session[:1000] if t == "/probe/pose")
    later = {n: sum(1 for t, *_ in session[1000:2000] if t == n) for n in ("/probe/pose", "/probe/wrench")}
    md = BagMetadata.read(tmp_path / "late")
    assert {t.name: t.message_count for t in md.topics} == {
        "/probe/pose": first + later["/probe/pose"], "/probe/wrench": later["/probe/wrench"]}
    assert later["/probe/wrench"] > 0


def test_msgdefs_dependency_parser_matches_rosbag2_rules():
    text = "std_msgs/Header header\nPoint[] points\nfloat64[9] cov\nstring<=5 s\n# Pose p\nint8 X=1\n"
    assert msgdefs.dependencies(text, "geometry_msgs") == ["geometry_msgs/Point", "std_msgs/Header"]
    with pytest.raises(msgdefs.MessageDefinitionError, match="expected 'package/msg/Type'"):
        msgdefs.message_definition("not a type")
    with pytest.raises(msgdefs.MessageDefinitionError, match="not found"):
        msgdefs.message_definition("geometry_msgs/msg/NoSuchType")


def test_qos_profile_rejects_unknown_policy_names():
    with pytest.raises(ValueError, match="reliability='sometimes'"):
        qos.profile(reliability="sometimes")
    assert qos.loads(qos.dumps([qos.profile()])) == [qos.profile()]
    legacy = qos.loads("- history: 3\n  depth: 0\n  reliability: 1\n  durability: 2\n"
                       "  deadline: {sec: 0, nsec: 0}\n  lifespan: {sec: 0, nsec: 0}\n"
                       "  liveliness: 1\n  liveliness_lease_duration: {sec: 0, nsec: 0}\n"
                       "  avoid_ros_namespace_conventions: false\n")
    assert legacy[0]["reliability"] == "reliable" and legacy[0]["history"] == "unknown"
