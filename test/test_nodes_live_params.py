"""Live parameters, through the parameter services as `ros2 param set` uses them (an rclpy
AsyncParameterClient on the test's own node), never through the nodes' internals: a valid value
takes effect in the running node, a value that start-up would refuse is refused with the same
one-line reason and the old value stays, a read-only parameter is refused."""
import math
import time

import numpy as np
import pytest

pytest.importorskip("rclpy")
from geometry_msgs.msg import PoseStamped, WrenchStamped  # noqa: E402
from rcl_interfaces.msg import ParameterType  # noqa: E402
from rclpy.parameter import Parameter, parameter_value_to_python  # noqa: E402
from rclpy.parameter_client import AsyncParameterClient  # noqa: E402
from visualization_msgs.msg import Marker  # noqa: E402

from conftest import wait_until  # noqa: E402

pytestmark = pytest.mark.timeout(240)


class Params:
    """`ros2 param get/set/describe` for one remote node, over its parameter services."""

    def __init__(self, graph, node_name):
        self.g = graph
        self.client = AsyncParameterClient(graph.node, node_name)
        assert self.client.wait_for_services(timeout_sec=60.0), f"{node_name}: no parameter services"

    def _result(self, fut, timeout=30.0):
        wait_until(fut.done, timeout, what="a parameter service response")
        return fut.result()

    def set(self, name, value):
        """(successful, reason) of setting one parameter."""
        r = self._result(self.client.set_parameters([Parameter(name, value=value)])).results[0]
        return r.successful, r.reason

    def get(self, name):
        v = self._result(self.client.get_parameters([name])).values[0]
        value = parameter_value_to_python(v)
        return (list(value) if not isinstance(value, (str, bytes, bool, int, float)) else value), v.type

    def describe(self, name):
        return self._result(self.client.describe_parameters([name])).descriptors[0]


def _pose(z, stamp_ns):
    m = PoseStamped()
    m.header.frame_id = "device"
    m.header.stamp.sec, m.header.stamp.nanosec = divmod(int(stamp_ns), 1_000_000_000)
    m.pose.position.z = float(z)
    m.pose.orientation.w = 1.0
    return m


def _wrench(fz, stamp_ns):
    m = WrenchStamped()
    m.header.frame_id = "world"
    m.header.stamp.sec, m.header.stamp.nanosec = divmod(int(stamp_ns), 1_000_000_000)
    m.wrench.force.z = float(fz)
    return m


def _norm(m):
    f = m.wrench.force
    return math.sqrt(f.x * f.x + f.y * f.y + f.z * f.z)


def test_probe_node_force_limit_and_mapping_are_live_and_bad_values_are_refused(launch, graph):
    # stale_timeout_s 0.5 (also the guard's gap): a pause of this test's own stream (its process is
    # not real-time; a 0.2 s stall made a stale zero and a soft restart inside the rate-limit ramp)
    # is not taken for the device going away
    p = launch("probe_node", params={"max_force_rate_n_per_s": 1.0e5,
                                     "reacquire_force_rate_n_per_s": 1.0e5, "stale_timeout_s": 0.5})
    pose_pub = graph.publisher("/operator/pose", PoseStamped)
    wrench_pub = graph.publisher("/probe/wrench", WrenchStamped)
    fb = graph.collect("/operator/force_feedback", WrenchStamped)
    probe = graph.collect("/probe/pose", PoseStamped)
    p.wait_for_log("ready", 120)
    wait_until(lambda: pose_pub.get_subscription_count() > 0 and wrench_pub.get_subscription_count() > 0,
               60, what="probe_node subscriptions")
    params = Params(graph, "/probe_node")
    t_ns = [time.time_ns()]

    def press(seconds, z=0.1, fz=5.0):
        """Device at height z, the body pushing with fz N (world z) — more than any limit here.
        The feedback received meanwhile (N), as (receive time, norm)."""
        t_start = time.monotonic()
        while time.monotonic() - t_start < seconds:
            t_ns[0] += 2_000_000
            pose_pub.publish(_pose(z, t_ns[0]))
            wrench_pub.publish(_wrench(fz, t_ns[0]))
            time.sleep(0.002)
        time.sleep(0.2)
        return [(t, _norm(m)) for t, m in graph.snapshot(fb) if t >= t_start]

    before = press(1.5)
    assert max(n for _, n in before) == pytest.approx(3.3)          # the start-up limit saturates

    ok, reason = params.set("max_force_n", 1.0)
    assert ok, reason
    t_set = time.monotonic()
    after = press(1.5)
    assert [n for t, n in after if t > t_set]
    assert max(n for t, n in after if t > t_set) <= 1.0 + 1e-9          # the new limit holds at once ...
    assert max(n for t, n in after if t > t_set) == pytest.approx(1.0)  # ... and saturates there
    assert params.get("max_force_n") == (1.0, ParameterType.PARAMETER_DOUBLE)

    # refused with the start-up reason; the old value stays, in force and on the service
    for value, needle in ((-1.0, "parameter 'max_force_n' = -1.0: allowed a finite number in [0.01, 20] N"),
                          ("abc", "parameter 'max_force_n' = 'abc': allowed a finite number in [0.01, 20] N"),
                          (20.5, "parameter 'max_force_n' = 20.5: allowed a finite number in [0.01, 20] N")):
        ok, reason = params.set("max_force_n", value)
        assert not ok and reason == needle
        assert params.get("max_force_n") == (1.0, ParameterType.PARAMETER_DOUBLE)
    assert params.describe("max_force_n").type == ParameterType.PARAMETER_DOUBLE
    ok, reason = params.set("workspace_min", [0.0, 0.0, 2.0])       # min above max: a rule of two rows
    assert not ok and "'workspace_max'" in reason and "workspace_min" in reason
    assert params.get("workspace_min")[0] == [-1.0, -1.0, -1.0]
    t_ref = time.monotonic()
    still = press(1.0)
    assert max(n for t, n in still if t > t_ref) == pytest.approx(1.0)

    # an integer for a float parameter is a float, as at start-up
    ok, reason = params.set("max_force_n", 2)
    assert ok, reason
    assert params.get("max_force_n") == (2.0, ParameterType.PARAMETER_DOUBLE)

    # the mapping is live: scale 2 doubles the probe's height for the same device pose (the
    # device's jump to z = 0.05 is re-acquired at reacquire_speed_mps, 0.1 m/s, so wait for it)
    ok, reason = params.set("scale", 2.0)
    assert ok, reason
    t_scale = time.monotonic()
    press(2.0, z=0.05, fz=0.0)
    zs = [m.pose.position.z for t, m in graph.snapshot(probe) if t > t_scale + 1.6]
    assert zs and all(z == pytest.approx(0.1) for z in zs)

    # read-only: refused, and the description says why
    ok, reason = params.set("device_frame", "tool")
    assert not ok and "read-only" in reason
    assert params.get("device_frame")[0] == "device"
    d = params.describe("device_frame")
    assert d.read_only and "read-only:" in d.description
    assert "parameters set: max_force_n = 1.0" in p.text()


def test_sim_node_wrench_clamp_and_mesh_rate_are_live_physics_rate_is_read_only(launch, graph):
    p = launch("sim_node", params={"scene": "sphere", "mesh_rate_hz": 2.0})
    pose_pub = graph.publisher("/probe/pose", PoseStamped)
    wrench = graph.collect("/probe/wrench", WrenchStamped)
    meshes = graph.collect("/deformable/mesh", Marker, raw=True)      # counted, not decoded (5120 triangles)
    p.wait_for_log("ready", 120)
    wait_until(lambda: pose_pub.get_subscription_count() > 0 and len(wrench) > 50, 120, what="sim_node")
    params = Params(graph, "/sim_node")

    def mesh_rate(seconds):
        n0, t0 = len(meshes), time.monotonic()
        time.sleep(seconds)
        return (len(meshes) - n0) / (time.monotonic() - t0)

    assert mesh_rate(3.0) < 4.0
    ok, reason = params.set("mesh_rate_hz", 20.0)
    assert ok, reason
    time.sleep(0.5)
    assert mesh_rate(3.0) > 10.0                                   # 20 Hz asked; a loaded box may lag
    ok, reason = params.set("mesh_rate_hz", "abc")
    assert not ok and reason == "parameter 'mesh_rate_hz' = 'abc': allowed a finite number in [0, 240] Hz"
    assert params.get("mesh_rate_hz") == (20.0, ParameterType.PARAMETER_DOUBLE)
    assert params.describe("mesh_rate_hz").type == ParameterType.PARAMETER_DOUBLE
    ok, reason = params.set("mesh_rate_hz", 0.0)                    # 0: off
    assert ok, reason
    time.sleep(1.0)
    assert mesh_rate(2.0) == 0.0

    # the clamp on |force|: press 8 mm deep, then clamp at 0.5 N
    def press(seconds):
        t_start = time.monotonic()
        while time.monotonic() - t_start < seconds:
            m = PoseStamped()
            m.header.frame_id = "world"
            m.pose.position.z, m.pose.orientation.w = 0.1 + 0.01 - 0.008, 1.0
            pose_pub.publish(m)
            time.sleep(0.005)
        time.sleep(0.2)
        return np.array([_norm(m) for t, m in graph.snapshot(wrench) if t >= t_start + 0.5])

    assert press(1.5).max() > 0.6
    ok, reason = params.set("max_wrench_n", 0.5)
    assert ok, reason
    clamped = press(1.5)
    assert len(clamped) > 200 and clamped.max() <= 0.5 + 1e-9 and clamped.max() == pytest.approx(0.5)

    ok, reason = params.set("physics_rate_hz", 500.0)
    assert not ok and "read-only" in reason
    assert params.get("physics_rate_hz")[0] == 1000.0
    assert "read-only:" in params.describe("physics_rate_hz").description
    ok, reason = params.set("scene", "flag")
    assert not ok and "read-only" in reason


def test_probe_node_guard_and_rate_limit_are_live(launch, graph):
    # stale_timeout_s 0.5 (also the guard's gap): a pause of this test's own stream (its process is
    # not real-time; a 0.2 s stall made a stale zero and a soft restart inside the rate-limit ramp)
    # is not taken for the device going away
    p = launch("probe_node", params={"max_force_rate_n_per_s": 1.0e5,
                                     "reacquire_force_rate_n_per_s": 1.0e5, "stale_timeout_s": 0.5})
    pose_pub = graph.publisher("/operator/pose", PoseStamped)
    wrench_pub = graph.publisher("/probe/wrench", WrenchStamped)
    fb = graph.collect("/operator/force_feedback", WrenchStamped)
    probe = graph.collect("/probe/pose", PoseStamped)
    p.wait_for_log("ready", 120)
    wait_until(lambda: pose_pub.get_subscription_count() > 0 and wrench_pub.get_subscription_count() > 0,
               60, what="probe_node subscriptions")
    params = Params(graph, "/probe_node")
    t_ns = [time.time_ns()]
    z = [0.1]

    def stream(seconds, speed=0.0, fz=0.0):
        """Device moving up at ``speed`` m/s (by stamp), the body pushing with fz N."""
        t_start = time.monotonic()
        while time.monotonic() - t_start < seconds:
            t_ns[0] += 2_000_000
            z[0] += speed * 0.002
            pose_pub.publish(_pose(z[0], t_ns[0]))
            wrench_pub.publish(_wrench(fz, t_ns[0]))
            time.sleep(0.002)
        time.sleep(0.2)
        return t_start

    stream(0.5)
    ok, reason = params.set("max_speed_mps", 0.05)
    assert ok, reason
    ok, reason = params.set("reacquire_hold_s", 10.0)             # no re-acquisition within the stream
    assert ok, reason
    t = stream(1.0, speed=0.1)                                    # twice the new limit: every pose rejected ...
    late = [m for r, m in graph.snapshot(probe) if r > t + 0.1]
    # ... but perhaps the first: after a pause of the parameter calls longer than the gap it is a
    # re-acquisition (issue 16), taken as the target, not in a step; its probe pose may arrive late
    assert len(late) <= 1 and all(m.pose.position.z <= 0.1 + 0.1 * 0.002 + 1e-9 for m in late), late
    ok, reason = params.set("reacquire_hold_s", 0.1)
    assert ok, reason
    ok, reason = params.set("max_speed_mps", 0.0)                 # (0, 100] m/s: refused, 0.05 stays
    assert not ok and reason == "parameter 'max_speed_mps' = 0.0: allowed a finite number in (0, 100] m/s"
    ok, reason = params.set("max_speed_mps", 2.0)
    assert ok, reason
    t = stream(1.0, speed=0.1)
    # accepted again (rejected, at most one came through): some of the ~450 sent after 0.1 s (a
    # keep-one reader beside busy neighbours passed 92)
    assert len([m for r, m in graph.snapshot(probe) if r > t + 0.1]) > 20

    # the rate limit: 2 N/s makes a 0 → 3 N step a ramp of ≤ 0.02 N per feedback (Δt capped at 10 ms);
    # the drop to zero when the input stops is not limited (removing force is the safe direction)
    ok, reason = params.set("max_force_rate_n_per_s", 2.0)
    assert ok, reason
    t = stream(1.0, fz=3.0)
    f = np.array([_norm(m) for r, m in graph.snapshot(fb) if r > t])
    assert len(f) > 100 and np.diff(f).max() <= 0.02 + 1e-9
    assert 0.5 < f.max() < 2.5                                     # still ramping after ~1 s, not jumped


def test_recorder_parameters_are_read_only(launch, graph, tmp_path):
    p = launch("recorder", params={"output": str(tmp_path / "bag")})
    p.wait_for_log("recording to", 120)
    params = Params(graph, "/recorder")
    ok, reason = params.set("topics", ["/other"])
    assert not ok and "read-only" in reason
    assert "read-only:" in params.describe("output").description
    assert p.stop() == 0
