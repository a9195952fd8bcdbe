"""Quiet, precise messages: a cause is logged at most once a second and every occurrence is
counted (ros/quiet_log.py); an error says what was expected and what came — a short CDR buffer
says it is short, with both lengths; an unknown parameter is named, with a close match and the
node's parameters, at start-up and through `ros2 param set`'s service."""
import struct

import pytest

from deform_sim_ros.ros.quiet_log import QuietLog


class _Logger:
    def __init__(self):
        self.lines = []

    def warning(self, text):
        self.lines.append(("warning", text))

    def error(self, text):
        self.lines.append(("error", text))

    def info(self, text):
        self.lines.append(("info", text))


def test_a_cause_is_logged_at_most_once_per_period_and_every_occurrence_is_counted():
    t = [0.0]
    log = _Logger()
    q = QuietLog(log, period_s=1.0, clock=lambda: t[0])
    written = []
    for i in range(3000):                       # 1 kHz for 3 s, two causes interleaved
        t[0] = i * 1e-3
        written.append(q.warning("rejected_jump", f"jump {i}"))
        if i % 2:
            q.error("bad_pose", f"bad {i}")
    jumps = [text for level, text in log.lines if level == "warning"]
    assert [j.split(" [")[0] for j in jumps] == ["jump 0", "jump 1000", "jump 2000"]   # t = 0, 1, 2 s
    assert "999 more of this (rejected_jump) in the last 1.0 s" in jumps[1]
    assert sum(written) == 3
    assert len([1 for level, _ in log.lines if level == "error"]) == 3                  # its own limit
    assert q.diagnostics() == {"errors.bad_pose": 1500, "warnings.rejected_jump": 3000}
    assert q.count("rejected_jump") == 3000 and q.count("bad_pose", "warning") == 0


def test_a_rare_cause_is_never_held_back():
    t = [0.0]
    log = _Logger()
    q = QuietLog(log, clock=lambda: t[0])
    for k in range(5):
        t[0] = 1.5 * k
        q.warning("stale", "input stale")
    assert [text for _, text in log.lines] == ["input stale"] * 5         # no "more of this" note
    with pytest.raises(ValueError, match="period_s"):
        QuietLog(log, period_s=-1.0)


def test_a_short_cdr_buffer_says_it_is_short_with_both_lengths():
    from deform_sim_ros.ros import cdr

    # the buffer of issue 20: a valid little-endian header, nothing after it
    with pytest.raises(ValueError) as e:
        cdr.decode_stamped_vector(b"\x00\x01\x00\x00", 6)
    assert str(e.value) == "CDR WrenchStamped: buffer too short: 4 bytes; a WrenchStamped needs at least 16"
    full = cdr.pose_stamped_encoder("device").encode((1, 2), (0.1, 0.2, 0.3, 0, 0, 0, 1))
    with pytest.raises(ValueError) as e:
        cdr.decode_stamped_vector(full[:-8], 7)
    assert str(e.value) == (f"CDR PoseStamped: buffer too short: {len(full) - 8} bytes; {len(full)} needed for "
                            f"the header (frame_id of 6 bytes) and 7 float64 values")
    with pytest.raises(ValueError, match=r"encapsulation 00 00; allowed: 00 01"):
        cdr.decode_stamped_vector(b"\x00\x00" + full[2:], 7)
    with pytest.raises(ValueError, match="buffer too short: 20 bytes; a Point needs at least 28"):
        cdr.decode_xyz(b"\x00\x01\x00\x00" + struct.pack("<2d", 1.0, 2.0), "Point")
    assert cdr.decode_xyz(cdr.encode_xyz(1.0, -2.0, 3.5)) == (1.0, -2.0, 3.5)
    with pytest.raises(ValueError, match="Float64MultiArray: buffer too short: 8 bytes"):
        cdr.decode_float64_array(b"\x00\x01\x00\x00\x01\x00\x00\x00")


def test_a_short_bag_record_says_it_is_short_with_both_lengths():
    from deform_sim_ros.bag.cdr import stamped_doubles
    from deform_sim_ros.bag.errors import BagCorruptError

    with pytest.raises(BagCorruptError, match=r"/probe/wrench: cannot read a stamped message: 4 bytes; .* at least 16"):
        stamped_doubles(b"\x00\x01\x00\x00", 6, "/probe/wrench")
    rec = b"\x00\x01\x00\x00" + struct.pack("<iII", 1, 2, 6) + b"world\x00" + b"\x00" * 6 + struct.pack("<2d", 1, 2)
    with pytest.raises(BagCorruptError, match=r"44 bytes; 76 needed for a frame_id of 5 bytes and 6 float64"):
        stamped_doubles(rec, 6, "/probe/wrench")


def test_the_rclpy_cdr_of_point_and_vector3_is_what_decode_xyz_reads():
    pytest.importorskip("rclpy")
    from geometry_msgs.msg import Point, Vector3
    from rclpy.serialization import serialize_message

    from deform_sim_ros.ros import cdr

    assert cdr.decode_xyz(serialize_message(Point(x=0.25, y=-1.0, z=3.0))) == (0.25, -1.0, 3.0)
    assert cdr.encode_xyz(0.5, 0.0, -2.0) == serialize_message(Vector3(x=0.5, y=0.0, z=-2.0))


# ------------------------------------------------------------------ unknown parameters, live


@pytest.mark.timeout(240)
@pytest.mark.parametrize("node", ["probe_node", "virtual_device"])     # with and without live parameters
def test_setting_an_unknown_parameter_names_it_and_lists_the_nodes_parameters(launch, graph, node):
    pytest.importorskip("rclpy")
    from rclpy.parameter import Parameter
    from rclpy.parameter_client import AsyncParameterClient

    from conftest import wait_until

    p = launch(node)
    client = AsyncParameterClient(graph.node, node)
    assert client.wait_for_services(timeout_sec=90.0), p.text()[-2000:]
    p.wait_for_log("ready" if node == "probe_node" else "waiting for the loop to close", 90)   # up and spinning

    def call(send):
        # a request sent while DDS is still matching the service's response writer to this client
        # gets no answer (discovery of the request reader is what wait_for_services sees): ask again
        for _ in range(3):
            fut = send()
            try:
                wait_until(fut.done, 10, what="a parameter service response")
                return fut.result()
            except AssertionError:
                continue
        raise AssertionError(f"no parameter service response from {node} in 3 requests")

    def set_(name, value):
        r = call(lambda: client.set_parameters([Parameter(name, value=value)])).results[0]
        return r.successful, r.reason

    ok, reason = set_("max_forse_n", 2.0)                              # `ros2 param set /n max_forse_n 2.0`
    assert not ok
    assert reason.startswith(f"parameter 'max_forse_n' is not a parameter of /{node} (did you mean 'max_force_n'?); "
                             "its parameters: "), reason
    assert "max_force_n" in reason.split("its parameters: ")[1].split(", ")
    assert "Invalid access" not in reason and "use_sim_time" not in reason.split("its parameters: ")[1]
    ok, reason = set_("zzz", 1)
    assert not ok and "(did you mean" not in reason and "is not a parameter of" in reason
    r = call(lambda: client.set_parameters_atomically([Parameter("max_force_n", value=2.0),
                                                      Parameter("nope", value=1)])).result
    assert not r.successful and "parameter 'nope' is not a parameter of" in r.reason
    if node == "probe_node":                                           # a known name still goes through
        assert set_("max_force_n", 2.0) == (True, "")
        fut = client.get_parameters(["max_force_n"])
        wait_until(fut.done, 30, what="get")
        assert fut.result().values[0].double_value == 2.0
    assert p.stop() == 0
