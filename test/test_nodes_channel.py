"""channel on a real DDS graph (loopback): a PoseStamped stream relayed with a set delay, jitter
and loss arrives that late, that often, in order (FIFO) or overtaking (reorder), unchanged."""
import signal
import time

import numpy as np
import pytest

pytest.importorskip("rclpy")
from geometry_msgs.msg import PoseStamped  # noqa: E402

from conftest import group_alive, wait_until  # noqa: E402

pytestmark = pytest.mark.timeout(180)


def _stream(graph, pub, out, n, period=1e-3):
    """Publish n poses (x = index) at 1 kHz; {index: send monotonic time}."""
    sent = {}
    t0 = time.monotonic()
    for k in range(n):
        while time.monotonic() < t0 + k * period:
            time.sleep(0.0002)
        m = PoseStamped()
        m.header.frame_id = "device"
        m.pose.position.x = float(k)
        m.pose.orientation.w = 1.0
        sent[k] = time.monotonic()
        pub.publish(m)
    return sent


@pytest.mark.parametrize("reorder", [False, True])
def test_the_channel_delays_jitters_and_drops_as_set(launch, graph, reorder):
    p = launch("channel", params={"inputs": ["operator/pose"], "outputs": ["remote/operator/pose"],
                                  "types": ["geometry_msgs/msg/PoseStamped"], "delay_ms": 50.0,
                                  "jitter_ms": 10.0, "loss": 0.01, "reorder": reorder, "seed": 4})
    pub = graph.publisher("/operator/pose", PoseStamped)
    got = graph.collect("/remote/operator/pose", PoseStamped)
    p.wait_for_log("ready", 60)
    wait_until(lambda: pub.get_subscription_count() > 0, 60, what="channel subscription")
    # warm-up until poses come back: the output side's discovery can outlast a short burst (then
    # everything relayed before this test's subscription matched is gone), so keep sending
    t_end = time.monotonic() + 60
    while len(got) <= 100 and time.monotonic() < t_end:
        _stream(graph, pub, got, 200)
        time.sleep(0.1)
    assert len(got) > 100, "no relayed poses within 60 s of streaming"
    time.sleep(0.3)
    with graph._lock:
        got.clear()
    n = 2000
    sent = _stream(graph, pub, got, n, period=2e-3)           # 500 Hz: room on a loaded 2-core machine
    time.sleep(0.5)                                            # the last ones are 50 ± 30 ms late
    rx = [(t, int(m.pose.position.x)) for t, m in graph.snapshot(got)]
    idx = np.array([k for _, k in rx])
    lat = np.array([t - sent[k] for t, k in rx]) * 1e3
    assert np.all(idx >= 0) and np.all(idx < n)
    # the set delay, plus delivery (≲ 1 ms on a quiet machine; a starved process only adds)
    assert 45.0 < np.median(lat) < 60.0, f"median {np.median(lat):.2f} ms"
    assert lat.min() > 50.0 - 30.0 - 1.0                       # never early: the 3σ truncation
    assert 5.0 < np.percentile(lat, 75) - np.percentile(lat, 25) < 30.0   # σ = 10 ms: IQR 13.5 ms
    lost = 1.0 - len(set(idx.tolist())) / n
    assert 0.002 < lost < 0.03, f"lost {100 * lost:.2f} %"       # 1 % set (a 2000-sample estimate)
    overtakes = int(np.sum(np.diff(idx) < 0))
    if reorder:
        assert overtakes > 100                                 # σ = 10 ms at 2 ms spacing: many overtakes
    else:
        assert overtakes == 0                                  # FIFO
    rc = p.stop(signal.SIGINT, timeout=20)
    assert rc == 0, p.text()[-2000:]
    assert not group_alive(p.pid)


def test_bad_channel_settings_stop_it_naming_the_parameter(launch, graph):
    p = launch("channel", params={"inputs": ["a", "b"], "outputs": ["c"]})
    rc = p.wait(timeout=60)
    assert rc == 2 and "outputs" in p.text()
