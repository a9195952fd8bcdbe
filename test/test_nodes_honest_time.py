"""Honest time (issue 9, part 4): sim_node's stamps are the simulated time and stay within 5 ms of
ROS time; when the physics cannot keep up — here: the process is frozen with SIGSTOP — it says
so once per event (a warning, /diagnostics WARN with real_time_factor and lag_ms), re-anchors the
stamps to ROS time instead of drifting behind, the lag does not add up over freezes, and a
recording of it still re-simulates exactly (the anchors are recorded)."""
import math
import os
import signal
import time

import numpy as np
import pytest

pytest.importorskip("rclpy")
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus  # noqa: E402
from geometry_msgs.msg import PoseStamped, WrenchStamped  # noqa: E402

from conftest import group_alive, wait_until  # noqa: E402

pytestmark = pytest.mark.timeout(240)
NS = 1_000_000_000
TOP = 0.1 + 0.01
FREEZES = (0.3, 0.5)            # s


def _stamp_ns(h):
    return h.stamp.sec * NS + h.stamp.nanosec


def _status(diag):
    for _, a in reversed(diag):
        for st in a.status:
            if st.name.startswith("sim_node"):
                return st, {kv.key: kv.value for kv in st.values}
    return None, {}


def test_freezes_re_anchor_the_stamps_once_per_event_and_the_recording_still_resimulates(launch, graph, tmp_path):
    from deform_sim_ros.bag.resim import resimulate

    bag = tmp_path / "honest"
    rec = launch("recorder", params={"output": str(bag), "custom_data": ["scene=sphere"],
                                     "topics": ["/probe/wrench", "/deformable/probe_applied",
                                                "/deformable/time_anchor", "/probe/pose"]})
    rec.wait_for_log("recording to", 90)
    sim = launch("sim_node", params={"scene": "sphere", "mesh_rate_hz": 0.0, "diagnostics_rate_hz": 4.0})
    wrench = graph.collect("/probe/wrench", WrenchStamped)
    diag = graph.collect("/diagnostics", DiagnosticArray)
    pub = graph.publisher("/probe/pose", PoseStamped)
    sim.wait_for_log("ready", 120)
    wait_until(lambda: pub.get_subscription_count() > 0 and len(wrench) > 100, 60, what="sim_node up")
    # the recorder subscribes to a topic once it sees its publisher: press only when it records
    wait_until(lambda: graph.node.count_subscribers("/probe/wrench") >= 2
               and graph.node.count_subscribers("/deformable/time_anchor") >= 1
               and graph.node.count_subscribers("/deformable/probe_applied") >= 1, 60, what="the recorder")
    time.sleep(0.3)
    wall_minus_mono = time.time() - time.monotonic()

    def press(seconds, z):
        t_end = time.monotonic() + seconds
        m = PoseStamped()
        m.header.frame_id = "world"
        m.pose.position.z, m.pose.orientation.w = z, 1.0
        while time.monotonic() < t_end:
            pub.publish(m)
            time.sleep(0.01)

    press(0.5, TOP - 0.004)
    for i, hold in enumerate(FREEZES):
        os.kill(sim.pid, signal.SIGSTOP)
        time.sleep(hold)
        os.kill(sim.pid, signal.SIGCONT)
        press(1.5, TOP - 0.004 - 0.001 * (i + 1))
    press(0.5, TOP + 0.01)
    time.sleep(0.6)                                            # a diagnostics report after the last freeze

    # stamps vs ROS time at this subscriber (same host, same clock): after every freeze the lag
    # comes back to the transport's, it does not add up
    rx = graph.snapshot(wrench)
    lag = np.array([(t + wall_minus_mono) - _stamp_ns(m.header) / NS for t, m in rx])
    stamps = np.array([_stamp_ns(m.header) for _, m in rx])
    assert np.all(np.diff(stamps) > 0), "stamps go back in time"
    jumps = np.diff(stamps)[np.diff(stamps) > 50_000_000] / NS
    assert len(jumps) >= len(FREEZES), f"stamp jumps {jumps} s: each freeze should skip its time"
    for hold in FREEZES:                                       # each freeze: its time skipped, not more
        assert any(abs(j - hold) < 0.1 for j in jumps), (hold, jumps)
    # (at this subscriber a reliable retransmission arrives late with its old stamp: the median)
    assert np.median(lag) < 0.005, np.median(lag)

    # the warnings so far, then a report made after them: a loaded machine may add events of its own
    warned_before = sim.text().count("physics behind ROS time")
    n_reports = len(diag)
    wait_until(lambda: len(diag) >= n_reports + 2, 10, what="two more /diagnostics reports")
    st, v = _status(graph.snapshot(diag))
    assert st is not None
    # sim_node's own measure, as each wrench is stamped: p99 of ROS time − stamp, last 4096
    assert float(v["lag_ms"]) <= 5.0, v
    # events: re-anchors closer than 0.5 s are one (a loaded machine adds short ones of its own)
    assert 1 <= int(v["reanchor_events"]) <= int(v["reanchors"]), v
    assert int(v["skipped_steps"]) >= 0.9 * sum(FREEZES) * 1000, v
    assert "real_time_factor" in v
    warned = [st for _, a in graph.snapshot(diag) for st in a.status
              if st.name.startswith("sim_node") and st.level == DiagnosticStatus.WARN
              and "real_time_factor" in st.message]
    assert warned, "no /diagnostics WARN with real_time_factor during the freezes"
    # once per event: no more warnings than events before the report, every event counted by it warned
    events = int(v["reanchor_events"])
    assert warned_before <= events, (warned_before, events)
    wait_until(lambda: sim.text().count("physics behind ROS time") >= events, 5, what="the warnings")
    n_warn = sim.text().count("physics behind ROS time")
    assert events <= n_warn, (n_warn, v)

    assert sim.stop(signal.SIGINT, timeout=30) == 0, sim.text()[-3000:]
    assert rec.stop(signal.SIGINT, timeout=30) == 0, rec.text()[-3000:]
    assert not group_alive(sim.pid)
    r = resimulate(bag)
    assert r.ok and r.max_diff == 0.0 and not r.approximate, r.report()
    from deform_sim_ros.bag.reader import BagReader
    from deform_sim_ros.bag.resim import _series
    w = _series(BagReader(bag), "/probe/wrench", 6)
    span_steps = (w[-1][0] - w[0][0]) / 1e6 + 1                # dt = 1 ms
    assert r.steps <= span_steps - 0.9 * sum(FREEZES) * 1000, \
        (r.steps, span_steps, "re-simulation should not have stepped through the skipped stamp time")
    assert math.isfinite(r.rms_diff)
