"""probe_node on a real DDS graph (loopback, a domain per test): the test plays both the
operator's device (/operator/pose) and the simulation (/probe/wrench)."""
import math
import signal
import sys
import time

import numpy as np
import pytest

pytest.importorskip("rclpy")
from diagnostic_msgs.msg import DiagnosticArray  # noqa: E402
from geometry_msgs.msg import PoseStamped, Vector3, Wrench, WrenchStamped  # noqa: E402
from std_srvs.srv import SetBool  # noqa: E402

from conftest import group_alive, wait_until  # noqa: E402

pytestmark = pytest.mark.timeout(180)


def _pose(x, y, z, stamp_ns=None):
    m = PoseStamped()
    m.header.frame_id = "device"
    if stamp_ns is not None:
        m.header.stamp.sec, m.header.stamp.nanosec = divmod(int(stamp_ns), 1_000_000_000)
    m.pose.position.x, m.pose.position.y, m.pose.position.z = float(x), float(y), float(z)
    m.pose.orientation.w = 1.0
    return m


def _wrench(fx, fy, fz, stamp_ns=0):
    m = WrenchStamped()
    m.header.frame_id = "world"
    m.header.stamp.sec, m.header.stamp.nanosec = divmod(int(stamp_ns), 1_000_000_000)
    m.wrench.force.x, m.wrench.force.y, m.wrench.force.z = float(fx), float(fy), float(fz)
    return m


class Rig:
    """Test-side device + simulation for one probe_node process."""

    def __init__(self, graph):
        self.g = graph
        self.pose_pub = graph.publisher("/operator/pose", PoseStamped)
        self.wrench_pub = graph.publisher("/probe/wrench", WrenchStamped)
        self.probe = graph.collect("/probe/pose", PoseStamped)
        self.fb = graph.collect("/operator/force_feedback", WrenchStamped)
        self.diag = graph.collect("/diagnostics", DiagnosticArray)
        self.t_ns = time.time_ns()
        self.sent = {}                      # header stamp (ns) → device position sent with it

    def connected(self, node_proc, timeout=60.0):
        node_proc.wait_for_log("ready", timeout)
        wait_until(lambda: self.pose_pub.get_subscription_count() > 0
                   and self.wrench_pub.get_subscription_count() > 0, timeout, what="probe_node subscriptions")
        wait_until(lambda: self.g.node.count_publishers("/operator/force_feedback") > 0, timeout,
                   what="probe_node publishers")

    def stream(self, seconds, pose_fn=None, force_fn=None, dt=0.002):
        """Publish device poses (pose_fn(i) → (x, y, z)) and world wrenches (force_fn(i) → f)."""
        n = int(seconds / dt)
        t0 = time.monotonic()
        for i in range(n):
            self.t_ns += int(dt * 1e9)
            if pose_fn is not None:
                self.sent[self.t_ns] = pose_fn(i)
                self.pose_pub.publish(_pose(*self.sent[self.t_ns], stamp_ns=self.t_ns))
            if force_fn is not None:
                self.wrench_pub.publish(_wrench(*force_fn(i), stamp_ns=self.t_ns))
            time.sleep(max(0.0, t0 + (i + 1) * dt - time.monotonic()))

    def diag_values(self):
        arrs = [m for _, m in self.g.snapshot(self.diag)]
        for a in reversed(arrs):
            for st in a.status:
                if st.name.startswith("probe_node"):
                    return {kv.key: kv.value for kv in st.values}
        return None


def _stop_cleanly(p):
    rc = p.stop(signal.SIGINT, timeout=20)
    assert rc == 0, p.text()[-3000:]
    assert not group_alive(p.pid)


def test_feedback_is_saturated_rotated_and_relayed_to_driver_topics(launch, graph):
    # the wrench path (each feedback answers one wrench, with its stamp): the tracking model, which
    # renders only from probe/local_model (none here); the mediated default renders its own model at
    # every pose, with the last wrench's force held, so a pose stamped after a wrench changed can
    # carry the force before it
    # stale_timeout_s 0.5: a stall of this test's stream over the default 0.1 s beside a busy
    # neighbour made a stale zero and a re-acquisition inside the steady phase
    p = launch("probe_node", params={"rotation_rpy": [0.0, 0.0, math.pi / 2], "max_force_n": 3.3,
                                     "stale_timeout_s": 0.5,
                                     "max_force_rate_n_per_s": 1.0e5, "reacquire_force_rate_n_per_s": 1.0e5,
                                     "wrench_command_topic": "/touch/wrench_cmd",
                                     "vector3_command_topic": "/touch/force_cmd", "local_model_type": "tracking"})
    rig = Rig(graph)
    wcmd = graph.collect("/touch/wrench_cmd", Wrench)
    vcmd = graph.collect("/touch/force_cmd", Vector3)
    rig.connected(p)
    rng = np.random.default_rng(0)
    big = rng.normal(scale=30.0, size=(2000, 3))
    rig.stream(1.0, pose_fn=lambda i: (0.0, 0.0, 0.12), force_fn=lambda i: (0.0, 0.0, 0.0))
    rig.stream(2.0, pose_fn=lambda i: (0.0, 0.0, 0.12), force_fn=lambda i: big[i % len(big)])
    # a steady world +y force of 1 N: device x maps to world y, so the device feels +x
    phase3_ns = rig.t_ns + 10_000_000
    rig.stream(1.0, pose_fn=lambda i: (0.0, 0.0, 0.12), force_fn=lambda i: (0.0, 1.0, 0.0))
    # then the input goes stale: wait for the watchdog's zero (a deadline, not a bound: under load
    # the last answers are still in flight for a while)
    wait_until(lambda: graph.snapshot(rig.fb) and graph.snapshot(rig.fb)[-1][1].wrench.force.x == 0.0, 60,
               what="the stale zero after the stream")
    fb = [m for _, m in graph.snapshot(rig.fb)]
    assert len(fb) > 100                                       # not vacuous (2000 wrenches were sent)
    norms = np.array([math.sqrt(m.wrench.force.x ** 2 + m.wrench.force.y ** 2 + m.wrench.force.z ** 2) for m in fb])
    assert norms.max() <= 3.3 + 1e-9
    assert norms.max() > 3.2                                   # saturation was reached, not avoided
    assert all(m.header.frame_id == "device" for m in fb)
    # feedback carries the stamp of the wrench it answers (later ones are the stale watchdog's zeros)
    steady = [m.wrench.force for m in fb
              if phase3_ns < m.header.stamp.sec * 1_000_000_000 + m.header.stamp.nanosec <= rig.t_ns]
    assert len(steady) > 20                                    # of 500 sent (best-effort, keep_last 1 under load)
    assert all((f.x, f.y, f.z) == pytest.approx((1.0, 0.0, 0.0), abs=1e-9) for f in steady)
    assert fb[-1].wrench.force.x == 0.0                       # and then the input went stale
    wait_until(lambda: len(wcmd) > 100 and len(vcmd) > 100, 60, what="driver command topics")
    assert max(math.sqrt(v.x ** 2 + v.y ** 2 + v.z ** 2) for _, v in graph.snapshot(vcmd)) <= 3.3 + 1e-9
    assert any(w.force.x == pytest.approx(1.0) and w.force.y == pytest.approx(0.0, abs=1e-9)
               for _, w in graph.snapshot(wcmd)[-200:])
    _stop_cleanly(p)


def test_stale_operator_input_drops_feedback_to_zero_and_the_probe_holds(launch, graph):
    p = launch("probe_node", params={"stale_timeout_s": 0.1, "max_force_rate_n_per_s": 1.0e5,
                                     "reacquire_force_rate_n_per_s": 1.0e5})
    rig = Rig(graph)
    rig.connected(p)
    rig.stream(1.5, pose_fn=lambda i: (0.0, 0.0, 0.1 - 1e-6 * i), force_fn=lambda i: (0.0, 0.0, 2.0))
    live = [m.wrench.force.z for _, m in graph.snapshot(rig.fb)]
    assert live and max(live) == pytest.approx(2.0)
    t_stop = time.monotonic()
    time.sleep(0.2)                                             # poses still in flight arrive
    n_probe = len(rig.probe)
    # the operator goes silent; the simulation keeps pressing with 2 N
    rig.stream(1.0, force_fn=lambda i: (0.0, 0.0, 2.0))
    late = [m.wrench.force.z for t, m in graph.snapshot(rig.fb) if t > t_stop + 0.5]
    assert len(late) > 50 and all(f == 0.0 for f in late)
    assert len(rig.probe) == n_probe                            # no new probe pose: it holds
    # and the simulation going silent too: the watchdog keeps commanding zero
    n_fb = len(rig.fb)
    time.sleep(0.5)
    assert len(rig.fb) > n_fb and all(m.wrench.force.z == 0.0 for _, m in graph.snapshot(rig.fb)[n_fb:])
    wait_until(lambda: (rig.diag_values() or {}).get("stale") == "True", 10, what="stale in diagnostics")
    _stop_cleanly(p)


def test_nonfinite_and_jumping_poses_are_rejected_and_counted(launch, graph):
    p = launch("probe_node", params={"max_speed_mps": 2.0})
    rig = Rig(graph)
    rig.connected(p)
    good = lambda i: (0.001 * math.sin(i / 50.0), 0.0, 0.15)  # noqa: E731 - ≤ 0.01 m/s
    rig.stream(1.0, pose_fn=good)
    bad = [(math.nan, 0.0, 0.15), (0.0, math.inf, 0.15), (0.0, 0.0, -math.inf), (0.5, 0.0, 0.15),
           (0.0, -0.3, 0.15)]
    for b in bad:
        # stamps 2 ms apart (the jumps are 250 and 150 m/s by stamp), sent 50 ms apart so that the
        # best-effort keep-one subscription sees each of them (none is superseded)
        rig.t_ns += 2_000_000
        rig.pose_pub.publish(_pose(*b, stamp_ns=rig.t_ns))
        time.sleep(0.05)
    rig.stream(1.0, pose_fn=good)
    time.sleep(0.3)
    out = np.array([[m.pose.position.x, m.pose.position.y, m.pose.position.z] for _, m in graph.snapshot(rig.probe)])
    assert len(out) > 300
    assert np.all(np.isfinite(out))
    assert np.abs(out[:, 0]).max() <= 0.0011 and np.abs(out[:, 1]).max() == 0.0   # no jump passed on
    wait_until(lambda: (rig.diag_values() or {}).get("rejected_jump") == "2", 10, what="jump count")
    v = rig.diag_values()
    assert v["rejected_nonfinite"] == "3"
    assert "rejected" in p.text()                               # logged
    _stop_cleanly(p)


def test_clutch_lets_the_device_recentre_without_moving_the_probe(launch, graph):
    # stale_timeout_s 0.5 (the guard's gap): a stall of this test's own stream longer than the
    # default 0.1 s made a re-acquisition, whose approach is not the exact relative motion checked
    p = launch("probe_node", params={"stale_timeout_s": 0.5})
    rig = Rig(graph)
    rig.connected(p)
    rig.stream(0.5, pose_fn=lambda i: (0.0, 0.0, 0.15), force_fn=lambda i: (0.0, 0.0, 1.0))
    time.sleep(0.2)                                             # poses still in flight arrive
    held = graph.snapshot(rig.probe)[-1][1].pose.position
    r = graph.call(SetBool, "/probe_node/clutch", SetBool.Request(data=True))
    assert r.success
    n = len(rig.probe)
    # device travels 5 cm at 0.1 m/s while disengaged, then rests there (as a hand does before it
    # lets go of the clutch): the probe does not follow, feedback is zero
    rig.stream(0.5, pose_fn=lambda i: (0.0002 * min(i, 249), 0.0, 0.15), force_fn=lambda i: (0.0, 0.0, 1.0))
    rig.stream(0.05, pose_fn=lambda i: (0.0498, 0.0, 0.15))
    assert len(rig.probe) == n
    assert graph.snapshot(rig.fb)[-1][1].wrench.force.z == 0.0
    assert graph.call(SetBool, "/probe_node/clutch", SetBool.Request(data=False)).success
    # continue from where the device was (0.0498 m): the probe starts where it was held and then
    # moves as the device moves (relative motion). Each probe pose carries its device pose's stamp,
    # so every one is checked against the pose it came from (the keep-one subscription may drop any).
    # The anchor is the last device pose probe_node had taken when it re-engaged: beside busy
    # neighbours it can be one of the stream's first (seen: the 9th), so it is inferred, the same for
    # every probe pose (exact relative motion), and within the stream's first 0.2 s (0.002 m)
    rig.stream(0.5, pose_fn=lambda i: (0.0498 + 0.00002 * i, 0.0, 0.15), force_fn=lambda i: (0.0, 0.0, 1.0))
    time.sleep(0.2)
    after = [m for _, m in graph.snapshot(rig.probe)[n:]]
    assert len(after) > 100, "probe poses resume after re-engaging"
    anchors = [rig.sent[m.header.stamp.sec * 1_000_000_000 + m.header.stamp.nanosec][0] - (m.pose.position.x - held.x)
               for m in after]
    assert max(anchors) - min(anchors) <= 1e-9, (min(anchors), max(anchors))     # relative motion, exactly
    assert 0.0498 - 1e-9 <= anchors[0] <= 0.0498 + 0.002, anchors[0]
    assert abs(after[0].pose.position.x - held.x) <= 0.002      # no jump (the device moved 0.0498 m meanwhile)
    assert after[-1].pose.position.x - held.x > 0.004                  # and it did move (5 mm sent)
    _stop_cleanly(p)


def test_teleports_wrong_frames_and_bad_quaternions_never_reach_the_probe(launch, graph):
    v_re = 0.1
    p = launch("probe_node", params={"max_speed_mps": 2.0, "reacquire_hold_s": 0.1, "reacquire_speed_mps": v_re})
    rig = Rig(graph)
    rig.connected(p)
    home = (0.0, 0.0, 0.15)
    rig.stream(0.5, pose_fn=lambda i: home)
    # 1. a far-future header stamp (the old guard took Δt from stamps: 1000 s licensed 2 km), three
    #    times 20 ms apart: probe_node's keep-one reader lost the only one once beside a busy neighbour
    for _ in range(3):
        far = _pose(0.3, 0.0, 0.15, stamp_ns=rig.t_ns + 1000 * 1_000_000_000)
        rig.pose_pub.publish(far)
        time.sleep(0.02)
    time.sleep(0.03)
    # 2. wrong frame and non-unit quaternions, five of each, at the home position
    for _ in range(5):
        m = _pose(*home, stamp_ns=rig.t_ns)
        m.header.frame_id = "world"
        rig.pose_pub.publish(m)
        time.sleep(0.01)
        for q in ((1e300, 0.0, 0.0, 0.0), (0.0, 0.0, 0.0, 0.0)):
            m = _pose(*home, stamp_ns=rig.t_ns)
            m.pose.orientation.x, m.pose.orientation.y, m.pose.orientation.z, m.pose.orientation.w = q
            rig.pose_pub.publish(m)
            time.sleep(0.01)
    # home poses until more than 200 probe poses came back (10 s at most: beside busy neighbours the
    # keep-one subscriptions drop many; 139 of 400 were seen in 0.8 s)
    t_out = time.monotonic() + 10.0
    rig.stream(0.3, pose_fn=lambda i: home)
    while len(rig.probe) <= 200 and time.monotonic() < t_out:
        rig.stream(0.1, pose_fn=lambda i: home)
    time.sleep(0.2)
    before = graph.snapshot(rig.probe)
    assert len(before) > 200
    assert max(abs(m.pose.position.x) for _, m in before) == 0.0
    assert all(abs(math.sqrt(m.pose.orientation.x ** 2 + m.pose.orientation.y ** 2 + m.pose.orientation.z ** 2
                             + m.pose.orientation.w ** 2) - 1.0) < 1e-9 for _, m in before)
    # 3. a silence of 1 s, then the device 0.1 m away and staying there: re-acquired (a gap) at ≤ v_re
    time.sleep(1.0)
    n0 = len(before)
    rig.stream(3.0, pose_fn=lambda i: (0.1, 0.0, 0.15))      # 1 s at v_re, then the critically damped tail
    time.sleep(0.2)
    after = graph.snapshot(rig.probe)[n0:]
    xs = np.array([m.pose.position.x for _, m in after])
    t = np.array([t for t, _ in after])
    assert xs[-1] == pytest.approx(0.1)                         # caught up, then followed exactly
    assert np.diff(np.r_[0.0, xs]).max() <= v_re * 0.01 + 1e-9  # each step ≤ v_re · MAX_DT_S
    moving = t[(xs > 0.005) & (xs < 0.095)]
    assert moving[-1] - moving[0] >= 0.8 * 0.09 / v_re          # 9 cm took ≥ 0.72 s (0.9 s at v_re)
    # counted: 5 wrong frames and 10 bad quaternions were sent, 10 ms apart; probe_node's keep-one
    # reader may drop one beside busy neighbours (9 of 10 counted in a run), so each count is ≥ 1 and
    # at most what was sent
    wait_until(lambda: int((rig.diag_values() or {}).get("rejected_frame", 0)) >= 1, 10, what="frame count")
    v = rig.diag_values()
    assert 1 <= int(v["rejected_frame"]) <= 5 and 1 <= int(v["rejected_quaternion"]) <= 10, v
    assert 1 <= int(v["rejected_jump"]) <= 3 and int(v["reacquired_poses"]) > 100, v
    log = p.text()
    assert log.count("rejected (frame)") == 1 and log.count("rejected (quaternion)") == 1   # once per cause
    _stop_cleanly(p)


# a device as a driver is: one process that publishes its pose at 500 Hz (main thread) and takes the
# feedback (an executor thread); it prints "pressed" when it first feels the press and the
# monotonic time of each fall of the force to zero
_OPERATOR_SCRIPT = """
import sys, threading, time
import rclpy
from geometry_msgs.msg import PoseStamped, WrenchStamped
from rclpy.qos import QoSProfile
from deform_sim_ros.ros import qos
rclpy.init()
node = rclpy.create_node("freeze_operator")
pub = node.create_publisher(PoseStamped, "/operator/pose", QoSProfile(depth=100))
last = [0.0, False]
def on_feedback(w):
    z = w.wrench.force.z
    if z == 0.0 and last[0] > 0.1:
        print(f"zero {time.monotonic():.6f}", flush=True)
    if z > 0.5 and not last[1]:
        last[1] = True
        print("pressed", flush=True)
    last[0] = z
node.create_subscription(WrenchStamped, "/operator/force_feedback", on_feedback, qos.HAPTIC_SUB)
threading.Thread(target=rclpy.spin, args=(node,), daemon=True).start()
m = PoseStamped()
m.header.frame_id = "device"
m.pose.orientation.w = 1.0
print("ready", flush=True)
k, t0 = 0, time.monotonic()
while rclpy.ok():                                   # 500 Hz: ramp 2.5 cm into the top, then hold
    m.pose.position.z = 0.13 - 0.025 * min(1.0, k / 250.0)
    m.header.stamp = node.get_clock().now().to_msg()
    pub.publish(m)
    k += 1
    time.sleep(max(0.0, t0 + k * 2e-3 - time.monotonic()))
"""


def test_the_stale_zero_arrives_within_the_timeout_in_every_freeze_of_sim_node(launch, graph):
    """SIGSTOP sim_node 20 times while the probe presses the sphere. In every freeze probe_node
    sends the zero feedback within stale_timeout_s + 20 ms of the SIGSTOP (its stamp: the
    operator pose's it answered, or probe_node's clock from the watchdog; same host), and it
    arrives at the device's process (which publishes its pose meanwhile) within that time, every time.

    What held probe_node for a whole freeze in about 1 of 50 while both were on shared memory
    (docs/nodes.md, "Freezes of sim_node"): its publish of probe/pose into sim_node's port waited
    for the port's mutex, held by the stopped process, with the GIL held; and what held this
    test's device-side process in 1 of 20 (its publish into probe_node's port, held by a sim_node
    stopped mid-send). sim_node and probe_node are now on UDPv4 only (ros/transport.py): no port of
    theirs to hold. probe_node's deadman (ros/deadman.py) stays on, as for a real device."""
    import os

    stale = 0.1
    sim = launch("sim_node", params={"scene": "sphere", "mesh_rate_hz": 0.0})
    p = launch("probe_node", params={"deadman": True, "stale_timeout_s": stale, "max_force_rate_n_per_s": 1.0e4,
                                     "reacquire_force_rate_n_per_s": 1.0e4})
    fb = graph.collect("/operator/force_feedback", WrenchStamped)
    wrenches = graph.collect("/probe/wrench", WrenchStamped, raw=True)     # sim_node's, as probe_node gets them
    diag = graph.collect("/diagnostics", DiagnosticArray)
    sim.wait_for_log("ready", 90)
    p.wait_for_log("ready", 60)

    def deadman_readers():
        for _, a in reversed(graph.snapshot(diag)):
            for st in a.status:
                if st.name.startswith("probe_node"):
                    return {kv.key: kv.value for kv in st.values}.get("deadman_readers")
    wait_until(lambda: deadman_readers() == "1", 60, what="probe_node's deadman matched to this device")
    op = launch("freeze_operator", argv=[sys.executable, "-c", _OPERATOR_SCRIPT])
    op.wait_for_log("ready", 60)
    sent, arrived, late, behind, stops = [], [], [], [], []
    from deform_sim_ros.ros import cdr

    def last_wrench_ns(before_ns):
        stamps = [(lambda t: t[0] * 1_000_000_000 + t[1])(cdr.decode_stamped_vector(bytes(m), 6)[:2])
                  for _, m in graph.snapshot(wrenches)[-3000:]]
        return max((t for t in stamps if t <= before_ns), default=before_ns)
    wall_minus_mono = time.time() - time.monotonic()
    # calibration, in the same run: how late this machine wakes a thread that sleeps 1 ms
    # (monotonic s, overshoot s); a freeze's allowance grows by the worst overshoot seen in it
    import threading
    wakes, stop = [], threading.Event()

    def sampler():
        while not stop.is_set():
            t = time.monotonic()
            time.sleep(0.001)
            wakes.append((t, time.monotonic() - t - 0.001))
    threading.Thread(target=sampler, daemon=True).start()

    def pressing():
        last = graph.snapshot(fb)[-20:]
        return len(last) == 20 and all(m.wrench.force.z > 0.5 for _, m in last) and \
            time.monotonic() - last[-1][0] < 0.05
    op.wait_for_log("pressed", 60)                            # the device's feedback is matched
    for i in range(20):
        wait_until(pressing, 60, what=f"feedback of the press before freeze {i} (so far {sent})")
        n0 = len(fb) - 1                                       # a non-zero feedback (pressing())
        t_wall = time.time_ns()
        t_mono = time.monotonic()
        os.kill(sim.pid, signal.SIGSTOP)
        stops.append(t_mono)
        time.sleep(0.4)
        os.kill(sim.pid, signal.SIGCONT)
        wait_until(lambda: any(m.wrench.force.z == 0.0 for _, m in graph.snapshot(fb)[n0:]), 30,
                   what=f"the zero feedback of freeze {i} at this receiver")
        seq = graph.snapshot(fb)[n0:]
        j = next(j for j, (_, m) in enumerate(seq) if m.wrench.force.z == 0.0)
        # the answer to the last wrench, then the zero: no ramp down between (the feedback in the
        # stale 0.1 s follows the local model, 0.49 N after a press of > 0.5 N was seen once)
        press = min(m.wrench.force.z for _, m in graph.snapshot(fb)[max(0, n0 - 19):n0 + 1])
        assert j > 0 and seq[j - 1][1].wrench.force.z > 0.5 * press, (seq[j - 1][1].wrench.force.z, press)
        st = seq[j][1].header.stamp
        sent.append((st.sec * 1_000_000_000 + st.nanosec - t_wall) * 1e-9)
        arrived.append(seq[j][0] + wall_minus_mono - t_wall * 1e-9)
        late.append(max((d for t, d in list(wakes) if t_mono <= t <= t_mono + stale + 0.1), default=0.0))
        # the watchdog's clock starts at the last wrench, which a starved sim_node sent before the SIGSTOP
        behind.append((t_wall - last_wrench_ns(t_wall)) * 1e-9)
    # the device's process: the first fall to zero after each SIGSTOP
    def device_zeros():
        return [float(ln.split()[1]) for ln in op.text().splitlines() if ln.startswith("zero ")]
    wait_until(lambda: any(z >= stops[-1] for z in device_zeros()), 30, what="the device's last zero")
    zs = device_zeros()
    ends = stops[1:] + [math.inf]
    at_device = [min((z for z in zs if t <= z < e), default=math.inf) - t for t, e in zip(stops, ends)]
    stop.set()
    print("SIGSTOP → zero feedback sent (its stamp), s:", " ".join(f"{x:.4f}" for x in sent))
    print("SIGSTOP → zero at the device's process, s:", " ".join(f"{x:.4f}" for x in at_device))
    print("SIGSTOP → zero feedback arrived here, s:", " ".join(f"{x:.4f}" for x in arrived))
    print("worst 1 ms sleep overshoot in each freeze (calibration), s:", " ".join(f"{x:.4f}" for x in late))
    # none early (a wrench can be a few ms older than the SIGSTOP), every one on time: 20 ms, plus
    # what this machine made a sleeping thread wait in that freeze (0 when it is quiet)
    print("last wrench before each SIGSTOP, s before it:", " ".join(f"{x:.4f}" for x in behind))
    assert len(sent) == 20 and all(x >= stale - 0.015 - b for x, b in zip(sent, behind)), list(zip(sent, behind))
    # on time in every freeze: by probe_node's watchdog, or by its deadman where probe_node is held
    on_time = [x <= stale + 0.020 + d for x, d in zip(sent, late)]
    print(f"zero sent on time in {sum(on_time)} of {len(on_time)} freezes")
    assert all(on_time), list(zip(sent, late))
    # and it reached the device's process on time in every freeze, while that process published its
    # pose to probe_node (a publish into probe_node's shared-memory port, held by a sim_node stopped
    # mid-send, held it 0.40–0.80 s in 1 to 3 of 20 freezes before sim_node and probe_node were on
    # UDPv4 only). The arrival at this test's process is printed, not asserted: its one executor
    # also takes sim_node's 1 kHz wrenches and is a second worker's neighbour (0.13–0.30 s behind in
    # 5 of 20 freezes once, with the device on time in all 20).
    assert all(a <= stale + 0.020 + d for a, d in zip(at_device, late)), list(zip(at_device, late))
    op.stop()
    _stop_cleanly(p)
    _stop_cleanly(sim)


def test_the_local_model_renders_the_force_for_every_pose_at_once_and_converges_to_the_simulation(launch, graph):
    """With a local model arriving (the test plays sim_node's probe/local_model), every operator
    pose gets its feedback at once, stamped with the pose's stamp, for that pose: the
    simulation's force where the simulation computed it, the power law deeper, zero clear of
    the plane; no feedback is sent on probe/wrench while the model arrives."""
    from std_msgs.msg import Float64MultiArray, MultiArrayDimension

    from deform_sim_ros.ros.local_model import LOCAL_MODEL_FIELDS

    # both rate limits open (the soft start of the first pose too): the render itself is checked;
    # the tracking model (probe_node beside sim_node), not the default mediated one
    # (stale_timeout_s at its largest: a pause of this test's stream on a loaded machine must not
    # make the next pose a re-acquisition, whose approach renders the model a few µm off)
    p = launch("probe_node", params={"local_model_type": "tracking", "max_force_rate_n_per_s": 1.0e6,
                                     "reacquire_force_rate_n_per_s": 1.0e6, "max_force_n": 10.0,
                                     "stale_timeout_s": 0.5})
    rig = Rig(graph)
    lm = graph.publisher("/probe/local_model", Float64MultiArray)
    rig.connected(p)
    wait_until(lambda: lm.get_subscription_count() > 0, 60, what="probe_node's local model subscription")

    def model(depth, fz, z0):
        m = Float64MultiArray()
        m.layout.dim = [MultiArrayDimension(label=",".join(LOCAL_MODEL_FIELDS), size=14, stride=14)]
        m.data = [0.0, 0.0, 1.0 if depth > 0 else 0.0, 0.0, 0.0, z0, 0.0, 0.0, fz, 0.0, 0.0, 1.0,
                  depth, 0.5]
        return m

    # the simulation saw the probe at z = 0.108, 2 mm deep, 0.5 N: K = 250 N/m (p = 1)
    cases = {0.108: 0.5, 0.1075: 0.5 + 250 * 0.0005, 0.111: 0.0, 0.1079: 0.5 + 250 * 0.0001}
    seen = {}

    def feed(i):
        lm.publish(model(0.002, 0.5, 0.108))
        rig.wrench_pub.publish(_wrench(0.0, 0.0, 99.0))        # ignored while the model arrives
        return (0.0, 0.0, list(cases)[(i // 5) % len(cases)])
    for _ in range(20):                                       # the model flows before any wrench
        lm.publish(model(0.002, 0.5, 0.108))
        time.sleep(0.005)
    n0 = len(rig.fb)
    rig.stream(2.0, pose_fn=feed)
    time.sleep(0.2)
    fb = graph.snapshot(rig.fb)[n0:]
    first = min(rig.sent)
    stamps = {m.header.stamp.sec * 1_000_000_000 + m.header.stamp.nanosec: m for _, m in fb}
    stamps = {st: m for st, m in stamps.items() if st >= first}   # the stream's (not the start-up zeros)
    matched = [(rig.sent[s], m) for s, m in stamps.items() if s in rig.sent]
    # each feedback answers one pose (its stamp); poses lost on the way (best effort, a loaded
    # machine) get none
    others = [m for st, m in stamps.items() if st not in rig.sent]   # the watchdog's, stamped by its clock
    assert all(m.wrench.force.z == 0.0 for m in others), others[:3]
    assert len(matched) >= 0.5 * len(rig.sent), (len(matched), len(rig.sent))
    for (x, y, z), m in matched[50:]:
        seen.setdefault(z, []).append(m.wrench.force.z)
    for z, fz in cases.items():
        got = np.array(seen[z])
        assert np.allclose(got, fz, atol=1e-9), (z, fz, got[:5])
    assert max(m.wrench.force.z for _, m in fb) < 1.0            # the 99 N wrench never went out
    v = rig.diag_values()
    assert v["feedback_source"] == "local_model" and int(v["rendered_feedback"]) > 0, v
    _stop_cleanly(p)


def test_the_mediated_model_feels_the_first_touch_from_the_scene_before_any_local_model(launch, graph):
    """Model-mediated, beside the device (docs/teleop.md): sim_node's transient-local
    deformable/scene (played by the test: sphere_fem's document) gives probe_node the body's
    rest surface; with the simulation answering only with wrenches (no probe/local_model yet: a
    round trip after the first pose over a delayed link), a pose 4 mm inside the sphere of tool
    centres already gets the prior's K·δ^1.5 along the normal, and one outside gets zero."""
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
    from std_msgs.msg import String

    from deform_sim_ros.bag.session import scene_document
    from deform_sim_ros.core.scene import CONFIG_DIR

    p = launch("probe_node", params={"local_model_type": "mediated", "max_speed_mps": 50.0, "max_force_rate_n_per_s": 1.0e6,
                                     "reacquire_force_rate_n_per_s": 1.0e6, "max_force_n": 10.0})
    scene_qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1, reliability=ReliabilityPolicy.RELIABLE,
                           durability=DurabilityPolicy.TRANSIENT_LOCAL)
    scene_pub = graph.publisher("/deformable/scene", String, scene_qos)
    text = (CONFIG_DIR / "sphere_fem.yaml").read_text()
    scene_pub.publish(String(data=scene_document("sphere_fem", "config/sphere_fem.yaml", text, {},
                                                 {"world_frame": "world", "probe_radius_m": 0.0})))
    rig = Rig(graph)
    rig.connected(p)
    p.wait_for_log("mediated model: rest surface", 60)
    cases = {0.106: 6000.0 * 0.004 ** 1.5, 0.112: 0.0}          # 4 mm inside; 2 mm outside
    n0 = len(rig.fb)
    rig.stream(2.0, pose_fn=lambda i: (0.0, 0.0, list(cases)[(i // 100) % 2]), force_fn=lambda i: (0.0, 0.0, 0.0))
    time.sleep(0.2)
    fb = graph.snapshot(rig.fb)[n0:]
    stamps = {m.header.stamp.sec * 1_000_000_000 + m.header.stamp.nanosec: m for _, m in fb}
    seen = {}
    for s, m in stamps.items():
        if s in rig.sent:
            seen.setdefault(rig.sent[s][2], []).append((m.wrench.force.x, m.wrench.force.y, m.wrench.force.z))
    for z, fz in cases.items():
        got = np.array(seen[z][20:])                          # after the first poses' re-acquisition
        assert len(got) > 10 and np.allclose(got, (0.0, 0.0, fz), atol=1e-6), (z, fz, got[:5])
    # a report from while the stream ran (the last one may come after it, the input stale by then)
    reports = [{kv.key: kv.value for kv in st.values} for _, a in graph.snapshot(rig.diag) for st in a.status
               if st.name.startswith("probe_node")]
    assert any(r["feedback_source"] == "local_model" and "sphere" in r["mediated_prior"] for r in reports), reports[-1:]
    assert int(reports[-1]["local_models_received"]) == 0, reports[-1]
    _stop_cleanly(p)
