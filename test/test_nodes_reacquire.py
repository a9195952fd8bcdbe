"""Re-acquisition on a live graph (sim_node on sphere_fem + probe_node; the test is the device):
the force never steps — not for a first pose 3 cm inside the body, not for a live offset change
of −5 cm, not for a restarted probe_node whose device is 3 cm deeper than the simulation's probe.

The issue measured 6 N steps in one sample for each. The bound designed, MAX_STEP_N = 0.1 N per
1 ms device tick, is the issue's own bound of a clean hold (goal 3: max_step_n ≤ 0.1 N; its
smooth connected press had 0.026 N). The probe's own approach stays under it: against
sphere_fem's contact stiffness K (~600 N/m at the top: 6 N at the proxy's 1 cm) the force changes
by K · reacquire_speed_mps · 1 ms = 600 · 0.1 · 0.001 = 0.06 N per tick. What reaches it is the
simulation, whose ticks bunch on a loaded machine (a held force, then 0.6 N at once, seen here at
load 11 on two cores before the soft start); the soft start (reacquire_force_rate_n_per_s =
100 N/s: 0.1 N per tick) holds those to the bound until the feedback is on target. Without
re-acquisition the same first pose stepped by 1.4 N here. Measured over the rise (to 90 % of
the plateau): 0.100 N in every run here since, at load 11–21 on two cores. The assertion,
ASSERT_STEP_N = 0.2 N, leaves a margin for a loaded machine (a simulation at a real-time factor
of 0.2–0.9 bunches its ticks by tens of ms; 0.12 N was seen once when the window still included
the hold) and is still 30 times below the 6 N step of the issue.
"""
import math
import signal
import threading
import time

import numpy as np
import pytest

pytest.importorskip("rclpy")
from geometry_msgs.msg import PoseStamped, WrenchStamped  # noqa: E402

from conftest import wait_until  # noqa: E402
from test_nodes_live_params import Params  # noqa: E402

pytestmark = pytest.mark.timeout(300)
TOP = 0.1 + 0.01            # sphere_fem: centre 0, radius 0.1 m; probe radius 0.01 m: centre on the surface
MAX_STEP_N = 0.1            # the soft start's bound per device tick (reacquire_force_rate_n_per_s · 1 ms)
ASSERT_STEP_N = 2 * MAX_STEP_N   # what is asserted: see the module docstring


class Device:
    """A 1 kHz device at z = self.z (device frame = world, identity mapping), stamped k ms."""

    def __init__(self, graph, z):
        self.pub = graph.publisher("/operator/pose", PoseStamped)
        self.z = z
        self.k = 0
        self.t0_ns = time.time_ns()
        self._stop = threading.Event()
        self._thread = None

    def start(self):
        self._stop.clear()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self):
        m = PoseStamped()
        m.header.frame_id = "device"
        m.pose.orientation.w = 1.0
        t0 = time.monotonic()
        n = 0
        while not self._stop.is_set():
            self.k += 1
            n += 1
            m.header.stamp.sec, m.header.stamp.nanosec = divmod(self.t0_ns + self.k * 1_000_000, 1_000_000_000)
            m.pose.position.z = float(self.z)
            self.pub.publish(m)
            time.sleep(max(0.0, t0 + n * 1e-3 - time.monotonic()))

    def stop(self):
        self._stop.set()
        self._thread.join(5)


def _steps(fb, since, dev):
    """The feedback after ``since`` (monotonic s), in arrival order: (|f| per message, largest
    |Δf| per 1 ms device tick). Between two feedbacks answering device poses a change over n ms of
    their stamps counts as n ticks; a feedback stamped otherwise (on probe/wrench, while the
    simulation stalled longer than stale_timeout_s on a loaded machine and its local model went
    stale) counts as one tick. A change *to* an exact zero is not counted: that is the stale
    watchdog's zero (the test's sender stalled for stale_timeout_s), removed at once by design;
    the force that comes back after it is counted (a re-acquisition after a gap). Counted over the
    rise, up to the first feedback at 90 % of the largest: the hold that follows rings with the
    body and steps with a simulation that lags on a loaded machine — the hold's feel, which is
    issue 16's goal 3 (the passivity controller), not the re-acquisition's."""
    items = [(m.header.stamp.sec * 1_000_000_000 + m.header.stamp.nanosec, m.wrench.force)
             for t, m in fb if t >= since]
    st = np.array([s_ for s_, _ in items], dtype=np.int64)
    f = np.array([[v.x, v.y, v.z] for _, v in items])
    ours = ((st - dev.t0_ns) % 1_000_000 == 0) & (st > dev.t0_ns)          # stamped with a device pose's stamp
    both = ours[1:] & ours[:-1]
    ticks = np.where(both, np.maximum(1.0, np.round(np.diff(st) / 1e6)), 1.0)
    per_tick = np.linalg.norm(np.diff(f, axis=0), axis=1) / ticks
    to_zero = np.all(f[1:] == 0.0, axis=1)
    mag = np.linalg.norm(f, axis=1)
    rise = int(np.argmax(mag >= 0.9 * mag.max())) + 1     # the rise: until 90 % of the plateau (the
    return mag, float(per_tick[:rise][~to_zero[:rise]].max())   # hold after it is the feel of goal 3)


def test_first_pose_inside_live_offset_and_restart_are_reacquired_without_a_force_step(launch, graph):
    sim = launch("sim_node", params={"scene": "sphere_fem", "mesh_rate_hz": 0.0})
    probe_params = {"max_force_n": 20.0}                       # the ceiling: the whole rise is seen, unsaturated
    probe = launch("probe_node", params=probe_params)
    fb = graph.collect("/operator/force_feedback", WrenchStamped)
    sim.wait_for_log("ready", 180)
    probe.wait_for_log("ready", 60)
    # the device waits for the loop to close (as virtual_device does): probe_node's first feedback
    wait_until(lambda: len(fb) > 0, 60, what="a first feedback (the loop closed)")
    dev = Device(graph, TOP - 0.03)                            # its first pose: 3 cm inside the body
    wait_until(lambda: dev.pub.get_subscription_count() > 0, 30, what="probe_node's subscription")

    # 1. a first pose 3 cm inside
    t1 = time.monotonic()
    dev.start()
    time.sleep(2.0)
    f1, step1 = _steps(graph.snapshot(fb), t1, dev)
    print(f"first pose 3 cm in: force {f1[:5]} ... {f1[-1]:.3f} N, max step per tick {step1:.4f} N")
    assert f1.max() > 2.0                                      # it does press (the proxy holds 1 cm: ~6 N)
    assert step1 <= ASSERT_STEP_N, step1

    # 2. back to 5 mm clear of the surface (slowly), then a live offset change of -5 cm
    for i in range(100):
        dev.z = TOP - 0.03 + 0.035 * (i + 1) / 100             # 3.5 cm in 1 s
        time.sleep(0.01)
    time.sleep(0.5)
    params = Params(graph, "/probe_node")
    t2 = time.monotonic()
    ok, reason = params.set("offset", [0.0, 0.0, -0.05])
    assert ok, reason
    time.sleep(2.0)
    f2, step2 = _steps(graph.snapshot(fb), t2, dev)
    print(f"offset -5 cm live: force {f2[0]:.3f} → {f2[-1]:.3f} N, max step per tick {step2:.4f} N")
    assert f2[0] < 0.05 and f2.max() > 2.0                     # from clear to pressed, ...
    assert step2 <= ASSERT_STEP_N, step2  # ... never in a step

    # 3. back clear; probe_node restarts; the device comes back 3 cm deeper than the simulation's probe
    ok, reason = params.set("offset", [0.0, 0.0, 0.0])
    assert ok, reason
    time.sleep(1.5)
    dev.stop()
    assert probe.stop(signal.SIGINT, timeout=20) == 0
    probe2 = launch("probe_node", params=probe_params, log_name="probe_node_restarted")
    probe2.wait_for_log("ready", 60)
    n0 = len(fb)
    wait_until(lambda: len(fb) > n0, 60, what="the restarted probe_node's first feedback")
    time.sleep(0.3)                                            # its first local models arrive
    dev.z = TOP + 0.005 - 0.03                                 # 3 cm deeper than where the simulation's probe is
    t3 = time.monotonic()
    dev.start()
    time.sleep(2.0)
    dev.stop()
    f3, step3 = _steps(graph.snapshot(fb), t3, dev)
    print(f"restarted probe_node, device 3 cm deeper: force {f3[0]:.3f} → {f3[-1]:.3f} N, "
          f"max step per tick {step3:.4f} N")
    assert f3.max() > 2.0
    assert step3 <= ASSERT_STEP_N, step3
    probe2.stop(signal.SIGINT)
    sim.stop(signal.SIGINT)
