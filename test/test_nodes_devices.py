"""probe_node speaks real drivers' topics (ros/device_io.py), on a real DDS graph: the test plays
the driver with publishers and subscribers of exactly the driver's names and types, and the
simulation on /probe/wrench."""
import math
import re
import signal
import struct
import time

import numpy as np
import pytest

pytest.importorskip("rclpy")
from diagnostic_msgs.msg import DiagnosticArray  # noqa: E402
from geometry_msgs.msg import Point, PoseStamped, Vector3, WrenchStamped  # noqa: E402

from conftest import group_alive, wait_until  # noqa: E402

pytestmark = pytest.mark.timeout(180)


def _wrench(fx, fy, fz):
    m = WrenchStamped()
    m.header.frame_id = "world"
    m.wrench.force.x, m.wrench.force.y, m.wrench.force.z = float(fx), float(fy), float(fz)
    return m


def _diag(graph, diag):
    for _, a in reversed(graph.snapshot(diag)):
        for st in a.status:
            if st.name.startswith("probe_node"):
                return {kv.key: kv.value for kv in st.values}
    return None


def _stop_cleanly(p):
    rc = p.stop(signal.SIGINT, timeout=20)
    assert rc == 0, p.text()[-3000:]
    assert not group_alive(p.pid)


def _stream(seconds, send, dt=0.002, until=None, timeout=30.0):
    """Call send(i) every dt for ``seconds`` — and on, up to ``timeout``, until ``until()`` holds
    (a loaded machine delivers fewer samples per second; the test waits for what it needs, never
    for a rate). Returns the number sent."""
    t0 = time.monotonic()
    i = 0
    while True:
        t = time.monotonic() - t0
        if t >= seconds and (until is None or until() or t >= timeout):
            return i
        send(i)
        i += 1
        time.sleep(max(0.0, t0 + i * dt - time.monotonic()))


def test_geomagic_touch_driver_pose_in_and_force_command_out(launch, graph):
    """The Touch driver's `pose` (PoseStamped) drives the probe; its `force_command`
    (WrenchStamped) gets the saturated, rotated feedback; operator/pose is not listened to."""
    p = launch("probe_node", params={"device_profile": "geomagic_touch", "device_namespace": "/omni1",
                                     "device_frame": "omni1_base", "rotation_rpy": [0.0, 0.0, math.pi / 2],
                                     "max_force_n": 3.3, "max_force_rate_n_per_s": 1.0e5})
    pose_pub = graph.publisher("/omni1/pose", PoseStamped)
    wrench_pub = graph.publisher("/probe/wrench", WrenchStamped)
    cmd = graph.collect("/omni1/force_command", WrenchStamped)
    fb = graph.collect("/operator/force_feedback", WrenchStamped)
    probe = graph.collect("/probe/pose", PoseStamped)
    diag = graph.collect("/diagnostics", DiagnosticArray)
    p.wait_for_log("ready", 60)
    wait_until(lambda: pose_pub.get_subscription_count() > 0 and wrench_pub.get_subscription_count() > 0, 60,
               what="probe_node subscriptions")
    wait_until(lambda: graph.node.count_publishers("/omni1/force_command") > 0, 60, what="force_command publisher")
    assert graph.node.count_subscribers("/operator/pose") == 0
    assert "device geomagic_touch: /omni1/pose" in p.text()
    t_ns = time.time_ns()

    def send(i, force):
        m = PoseStamped()
        m.header.frame_id = "omni1_base"
        m.header.stamp.sec, m.header.stamp.nanosec = divmod(t_ns + i * 2_000_000, 1_000_000_000)
        m.pose.position.x, m.pose.position.y, m.pose.position.z = 0.01, 0.0, 0.12
        m.pose.orientation.w = 1.0
        pose_pub.publish(m)
        wrench_pub.publish(_wrench(*force))

    def seen(f):
        return lambda: any((m.wrench.force.x, m.wrench.force.y, m.wrench.force.z) == pytest.approx(f, abs=1e-9)
                           for _, m in graph.snapshot(cmd)[-50:])

    n = _stream(0.6, lambda i: send(i, (0.0, 0.0, 0.0)))
    n += _stream(1.0, lambda i: send(n + i, (0.0, 1.0, 0.0)), until=seen((1.0, 0.0, 0.0)))  # world +y: device +x
    _stream(0.5, lambda i: send(n + i, (0.0, 40.0, 0.0)), until=seen((3.3, 0.0, 0.0)))     # saturated at 3.3 N
    time.sleep(0.3)
    out = graph.snapshot(probe)
    assert len(out) > 10
    # device (0.01, 0, 0.12) rotated by yaw π/2 → world (0, 0.01, 0.12)
    pos = out[-1][1].pose.position
    assert (pos.x, pos.y, pos.z) == pytest.approx((0.0, 0.01, 0.12), abs=1e-12)
    got = graph.snapshot(cmd)
    forces = np.array([[m.wrench.force.x, m.wrench.force.y, m.wrench.force.z] for _, m in got])
    assert np.linalg.norm(forces, axis=1).max() <= 3.3 + 1e-9
    assert any(f == pytest.approx((1.0, 0.0, 0.0), abs=1e-9) for f in forces.tolist())
    assert any(f == pytest.approx((3.3, 0.0, 0.0), abs=1e-9) for f in forces.tolist())
    assert all(m.header.frame_id == "omni1_base" for _, m in got)
    # the driver's command carries what operator/force_feedback carries, message for message
    fb_all = [(m.header.stamp.sec, m.header.stamp.nanosec, m.wrench.force.x) for _, m in graph.snapshot(fb)]
    cmd_all = [(m.header.stamp.sec, m.header.stamp.nanosec, m.wrench.force.x) for _, m in got]
    # (every command whose stamp this test also received on operator/force_feedback carries the same
    # force; either subscription of this process may drop a message beside busy neighbours: a zero
    # seen only on force_command failed a run)
    fb_stamps = {(s, ns) for s, ns, _ in fb_all}
    both = [c for c in cmd_all if c[:2] in fb_stamps]
    assert len(both) > 10, (len(both), len(cmd_all), len(fb_all))
    assert set(both) <= set(fb_all)
    wait_until(lambda: int((_diag(graph, diag) or {}).get("device_commands", 0)) > 10, 10, what="diagnostics")
    v = _diag(graph, diag)
    assert v["device_profile"] == "geomagic_touch" and v["device_pose_topic"] == "/omni1/pose"
    assert v["device_command_topic"] == "/omni1/force_command"
    _stop_cleanly(p)


def test_force_dimension_position_and_velocity_in_vector3_force_out(launch, graph):
    """The Force Dimension node's robot/feedback/position (Point) and robot/feedback/velocity
    (Vector3) in, robot/command/force (Vector3) out. A Point has no stamp: probe/pose and the
    feedback carry its receive time, and the guard never judges it stale or early."""
    p = launch("probe_node", params={"device_profile": "force_dimension", "max_force_n": 3.3,
                                     "max_force_rate_n_per_s": 1.0e5})
    pos_pub = graph.publisher("/robot/feedback/position", Point)
    vel_pub = graph.publisher("/robot/feedback/velocity", Vector3)
    wrench_pub = graph.publisher("/probe/wrench", WrenchStamped)
    cmd = graph.collect("/robot/command/force", Vector3)
    probe = graph.collect("/probe/pose", PoseStamped)
    diag = graph.collect("/diagnostics", DiagnosticArray)
    p.wait_for_log("ready", 60)
    wait_until(lambda: pos_pub.get_subscription_count() > 0 and vel_pub.get_subscription_count() > 0
               and wrench_pub.get_subscription_count() > 0, 60, what="probe_node subscriptions")
    wait_until(lambda: graph.node.count_publishers("/robot/command/force") > 0, 60, what="command/force publisher")
    assert graph.node.count_subscribers("/operator/pose") == 0
    sent_ns = []

    def send(i, force):
        x = 0.02 + 1e-5 * i                                     # 5 mm/s along x
        sent_ns.append(time.time_ns())
        pos_pub.publish(Point(x=x, y=-0.01, z=0.1))
        vel_pub.publish(Vector3(x=0.005, y=0.0, z=0.0))
        wrench_pub.publish(_wrench(*force))

    def seen():
        return any((v.x, v.y, v.z) == pytest.approx((0.5, -1.0, 2.0), abs=1e-9) for _, v in graph.snapshot(cmd)[-50:])

    n = _stream(0.6, lambda i: send(i, (0.0, 0.0, 0.0)))
    n += _stream(1.0, lambda i: send(n + i, (0.5, -1.0, 2.0)), until=seen)
    time.sleep(0.3)
    done_ns = time.time_ns()
    out = graph.snapshot(probe)
    assert len(out) > 10
    stamps = np.array([m.header.stamp.sec * 1_000_000_000 + m.header.stamp.nanosec for _, m in out])
    # receive-time stamps: after the first send, before now, never decreasing
    assert stamps.min() >= sent_ns[0] and stamps.max() <= done_ns
    assert np.all(np.diff(stamps) >= 0)
    last = out[-1][1]
    assert (last.pose.position.x, last.pose.position.y, last.pose.position.z) == pytest.approx(
        (0.02 + 1e-5 * (n - 1), -0.01, 0.1), abs=1e-12)          # the last Point sent
    assert (last.pose.orientation.w, last.header.frame_id) == (1.0, "world")
    forces = [(v.x, v.y, v.z) for _, v in graph.snapshot(cmd)]
    assert any(f == pytest.approx((0.5, -1.0, 2.0), abs=1e-9) for f in forces)
    assert max(math.sqrt(x * x + y * y + z * z) for x, y, z in forces) <= 3.3 + 1e-9
    wait_until(lambda: int((_diag(graph, diag) or {}).get("device_velocities", 0)) > 10, 10, what="diagnostics")
    v = _diag(graph, diag)
    assert float(v["device_speed_mps"]) == pytest.approx(0.005)
    assert v["rejected_jump"] == "0" and v["rejected_frame"] == "0"
    assert int(v["device_poses"]) > 10 and v["device_pose_topic"] == "/robot/feedback/position"
    # the device went quiet: the warning names the topic a user checks first
    wait_until(lambda: "input stale: no pose on /robot/feedback/position for" in p.text(), 10, what="stale line")
    _stop_cleanly(p)


def test_a_short_point_buffer_is_reported_with_its_length_once_a_second_and_counted(launch, graph):
    """A malformed driver message says what came and what was expected, at most once a second,
    and every one is counted in /diagnostics (errors.bad_device_position)."""
    p = launch("probe_node", params={"device_profile": "force_dimension", "device_namespace": "/fd1"})
    pos_pub = graph.publisher("/fd1/feedback/position", Point)
    diag = graph.collect("/diagnostics", DiagnosticArray)
    p.wait_for_log("ready", 60)
    wait_until(lambda: pos_pub.get_subscription_count() > 0, 60, what="probe_node subscription")
    short = b"\x00\x01\x00\x00" + struct.pack("<2d", 0.1, 0.2)        # two doubles, not three: 20 bytes
    n = 0
    t0 = time.monotonic()
    while time.monotonic() - t0 < 1.5:                                # 200 a second for 1.5 s
        pos_pub.publish(short)
        n += 1
        time.sleep(0.005)
    counts = []                                 # the count in /diagnostics, once it stops growing

    def settled():
        c = int((_diag(graph, diag) or {}).get("errors.bad_device_position", 0))
        counts.append(c)
        return c > 0 and counts[-20:].count(c) == 20
    wait_until(settled, 20, interval=0.1, what="the count in diagnostics")
    count = counts[-1]
    lines = [ln for ln in p.text().splitlines() if "feedback/position" in ln and "too short" in ln]
    assert lines and "20 bytes; a Point needs at least 28" in lines[0], p.text()[-2000:]
    assert "encapsulation" not in lines[0]
    # 1.5 s of errors with a 1 s limit: 2 lines, 3 if a line falls at each end (never one per message)
    assert 1 <= len(lines) <= 3, lines
    # every one that arrived is counted: the lines plus what they say was held back (best-effort
    # delivery may drop some of the n sent on a loaded machine, never add)
    held = sum(int(m) for m in re.findall(r"\[(\d+) more of this", "\n".join(lines)))
    assert len(lines) + held <= count <= n and count > len(lines), (count, held, lines)
    _stop_cleanly(p)
