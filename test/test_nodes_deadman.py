"""probe_node's deadman (ros/deadman.py) on a real DDS graph: when probe_node itself stops, the
device is still commanded to zero within stale_timeout_s, and the force comes back softly."""
import os
import signal
import time

import numpy as np
import pytest

pytest.importorskip("rclpy")

from conftest import group_alive, wait_until  # noqa: E402
from test_nodes_probe import Rig, _stop_cleanly  # noqa: E402

pytestmark = pytest.mark.timeout(180)

STALE = 0.1


def _pressing(rig):
    last = rig.g.snapshot(rig.fb)[-20:]
    return len(last) == 20 and all(m.wrench.force.z > 0.5 for _, m in last)


def _stream_in_background(rig, stop):
    """Device poses (at rest) and the simulation's wrenches (1 N up) at 500 Hz until ``stop``."""
    import threading

    def run():
        k, t0 = 0, time.monotonic()
        while not stop.is_set():
            rig.stream(0.002, pose_fn=lambda i: (0.0, 0.0, 0.15), force_fn=lambda i: (0.0, 0.0, 1.0))
            k += 1
            time.sleep(max(0.0, t0 + k * 0.002 - time.monotonic()))
    t = threading.Thread(target=run, daemon=True)
    t.start()
    return t


def _sleep_overshoot(seconds):
    """Calibration: the worst overshoot of a 1 ms sleep on this machine over ``seconds`` (s)."""
    worst, t_end = 0.0, time.monotonic() + seconds
    while time.monotonic() < t_end:
        t = time.monotonic()
        time.sleep(0.001)
        worst = max(worst, time.monotonic() - t - 0.001)
    return worst


def test_a_stopped_probe_node_leaves_no_force_on_the_device_and_resumes_softly(launch, graph):
    import threading

    soft = 100.0                                   # N/s: the soft start, 0.1 N per 1 kHz tick
    p = launch("probe_node", params={"deadman": True, "stale_timeout_s": STALE, "local_model": False,
                                     "max_force_rate_n_per_s": 1.0e4, "reacquire_force_rate_n_per_s": soft})
    rig = Rig(graph)
    rig.connected(p)
    stop = threading.Event()
    _stream_in_background(rig, stop)
    try:
        wait_until(lambda: (rig.diag_values() or {}).get("deadman") == "running", 60, what="the deadman")
        wait_until(lambda: (rig.diag_values() or {}).get("deadman_readers") == "1", 30,
                   what="the deadman's publisher matched to this device")
        for i in range(5):
            wait_until(lambda: _pressing(rig), 30, what=f"a steady 1 N feedback before stop {i}")
            n0 = len(rig.fb)
            t_stop, w_stop, rig_stop = time.monotonic(), time.time_ns(), rig.t_ns
            os.kill(p.pid, signal.SIGSTOP)             # probe_node itself (not its deadman), its watchdog with it
            late = _sleep_overshoot(0.35)
            os.kill(p.pid, signal.SIGCONT)
            seq = graph.snapshot(rig.fb)[n0:]
            zeros = [m for t, m in seq if m.wrench.force.z == 0.0 and t < t_stop + 0.35]
            assert zeros, f"stop {i}: no zero reached the device while probe_node was stopped"
            # the zero was sent (its stamp: the deadman's clock, same host) within stale_timeout_s of the
            # last input probe_node had (≤ 2 ms before the stop) + a check period of the deadman (5 ms),
            # plus what this machine made a sleeping thread wait meanwhile (0 when it is quiet)
            sent = (zeros[0].header.stamp.sec * 1_000_000_000 + zeros[0].header.stamp.nanosec - w_stop) * 1e-9
            assert sent <= STALE + 0.005 + 0.005 + late, (i, sent, late)
            # resumed: the force comes back from zero at the soft start's rate, never in a step
            wait_until(lambda: _pressing(rig), 30, what=f"the feedback back after stop {i}")
            # (one feedback probe_node had computed before the stop — it answers a wrench this test sent
            # before it — may be published as it resumes, after the deadman's zeros: a frozen process's
            # message in flight; at most one. The rig's stamps lag the wall clock, which stamps the zeros)
            resumed = [m for t, m in graph.snapshot(rig.fb)[n0:] if t > t_stop + 0.35]
            stamp = lambda m: m.header.stamp.sec * 1_000_000_000 + m.header.stamp.nanosec   # noqa: E731
            assert sum(stamp(m) <= rig_stop for m in resumed) <= 1, i
            after = np.array([m.wrench.force.z for m in resumed if stamp(m) > rig_stop])
            assert np.max(np.diff(after)) <= 2 * soft * 1e-3 + 1e-9, (i, np.max(np.diff(after)))
        wait_until(lambda: int((rig.diag_values() or {}).get("deadman_episodes", 0)) >= 5, 10, what="5 episodes")
        assert rig.diag_values()["deadman"] == "running"
        assert "zero force sent to the device" in p.text()
    finally:
        stop.set()
    _stop_cleanly(p)


def test_the_deadman_is_restarted_when_killed_and_exits_with_a_killed_probe_node(launch, graph):
    p = launch("probe_node", params={"deadman": True, "stale_timeout_s": STALE})
    rig = Rig(graph)
    rig.connected(p)
    wait_until(lambda: (rig.diag_values() or {}).get("deadman") == "running", 60, what="the deadman")

    def deadman_pids():
        out = []
        for d in os.listdir("/proc"):
            if d.isdigit() and int(d) != p.pid:
                try:
                    if os.getpgid(int(d)) == p.pid and "deform_sim_ros.ros.deadman" in open(f"/proc/{d}/cmdline").read():
                        out.append(int(d))
                except (OSError, ProcessLookupError):
                    pass
        return out
    wait_until(lambda: len(deadman_pids()) >= 1, 30, what="the deadman process")
    for pid in deadman_pids():
        os.kill(pid, signal.SIGKILL)
    wait_until(lambda: (rig.diag_values() or {}).get("deadman_restarts") == "1", 30, what="a restart")
    wait_until(lambda: (rig.diag_values() or {}).get("deadman") == "running", 30, what="the new deadman")
    assert "the deadman process is gone" in p.text()
    # SIGKILL of probe_node while it presses: its deadman notices the parent is gone, zeroes the
    # device and exits (no orphan left, no force left standing)
    import threading
    stop = threading.Event()
    _stream_in_background(rig, stop)
    try:
        wait_until(lambda: (rig.diag_values() or {}).get("deadman_readers") == "1", 30,
                   what="the new deadman's publisher matched to this device")
        wait_until(lambda: _pressing(rig), 30, what="a steady 1 N feedback")
        n0 = len(rig.fb)
        os.kill(p.pid, signal.SIGKILL)
        p.wait(10)                                              # reaped (a zombie still counts in its group)
        wait_until(lambda: not group_alive(p.pid), 10, what="the deadman gone after probe_node")
        assert any(m.wrench.force.z == 0.0 for _, m in graph.snapshot(rig.fb)[n0:]), "no zero after the kill"
    finally:
        stop.set()


def test_the_udp_profile_is_one_file_per_user_and_content(tmp_path):
    """Every start under LOCALHOST names the same profile file: nothing is left per start (a child
    killed before its participant read a per-start file used to leave one behind), and a file of
    that name holding other text is replaced, not trusted."""
    from deform_sim_ros.ros import transport

    a = transport.loopback_profile(str(tmp_path))
    b = transport.loopback_profile(str(tmp_path))
    assert a == b and os.listdir(tmp_path) == [os.path.basename(a)]
    with open(a) as f:
        assert f.read() == transport.LOOPBACK_UDP_PROFILE
    with open(a, "w") as f:
        f.write("<profiles/>")
    assert transport.loopback_profile(str(tmp_path)) == a and os.listdir(tmp_path) == [os.path.basename(a)]
    with open(a) as f:
        assert f.read() == transport.LOOPBACK_UDP_PROFILE
    env = transport.udp_only_environment({"ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST"})
    assert env["FASTRTPS_DEFAULT_PROFILES_FILE"] == transport.loopback_profile()
    assert env["ROS_AUTOMATIC_DISCOVERY_RANGE"] == "SYSTEM_DEFAULT"


def test_nodes_go_udp_only_and_give_a_child_its_transports_back():
    """avoid_shared_memory_stalls (sim_node, probe_node): UDPv4 by the profile under LOCALHOST, by
    FASTDDS_BUILTIN_TRANSPORTS under the other ranges; it returns the former values (a child that
    sets them has the caller's transports back); a user's choice or another RMW is kept."""
    from deform_sim_ros.ros import transport

    env = {"ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST", "ROS_DOMAIN_ID": "7"}
    back = transport.avoid_shared_memory_stalls(env)
    assert env == {"ROS_AUTOMATIC_DISCOVERY_RANGE": "SYSTEM_DEFAULT", "ROS_DOMAIN_ID": "7",
                   "FASTRTPS_DEFAULT_PROFILES_FILE": transport.loopback_profile()}
    assert back == {"ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST", "FASTRTPS_DEFAULT_PROFILES_FILE": None}
    env.update(back)
    assert {k: v for k, v in env.items() if v is not None} == {"ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST",
                                                              "ROS_DOMAIN_ID": "7"}
    env = {"ROS_LOCALHOST_ONLY": "1"}
    assert transport.avoid_shared_memory_stalls(env) == {"ROS_LOCALHOST_ONLY": "1", "FASTRTPS_DEFAULT_PROFILES_FILE": None,
                                                         "ROS_AUTOMATIC_DISCOVERY_RANGE": None}
    env = {"ROS_AUTOMATIC_DISCOVERY_RANGE": "SUBNET"}
    assert transport.avoid_shared_memory_stalls(env) == {"FASTDDS_BUILTIN_TRANSPORTS": None}
    assert env["FASTDDS_BUILTIN_TRANSPORTS"] == "UDPv4"
    for mine in ({"ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST", "FASTDDS_BUILTIN_TRANSPORTS": "DEFAULT"},
                 {"ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST", "FASTRTPS_DEFAULT_PROFILES_FILE": "/my.xml"},
                 {"ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST", "RMW_IMPLEMENTATION": "rmw_cyclonedds_cpp"}):
        env = dict(mine)
        assert transport.avoid_shared_memory_stalls(env) == {} and env == mine
