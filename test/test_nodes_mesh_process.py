"""sim_node's mesh published from a child process (``mesh_publisher: process``, the default from
20 000 triangles): the same Marker on the same (namespaced, remapped) topic, the positions of the
body, and no process left behind — whether sim_node stops at SIGINT or is killed."""
import math
import os
import signal
import time

import numpy as np
import pytest

pytest.importorskip("rclpy")
from diagnostic_msgs.msg import DiagnosticArray  # noqa: E402
from geometry_msgs.msg import PoseStamped  # noqa: E402
from visualization_msgs.msg import Marker  # noqa: E402

from conftest import group_alive, group_members, wait_until  # noqa: E402

pytestmark = pytest.mark.timeout(240)

TOP = 0.1 + 0.01          # sphere radius + probe radius, m


def _probe(z):
    m = PoseStamped()
    m.header.frame_id = "world"
    m.pose.position.z = float(z)
    m.pose.orientation.w = 1.0
    return m


def _values(arr_list):
    for _, arr in reversed(arr_list):
        for st in arr.status:
            if st.name.startswith("sim_node"):
                return {kv.key: kv.value for kv in st.values}
    return None


def _top_z(marker):
    pts = np.array([[q.x, q.y, q.z] for q in marker.points])
    near_axis = np.hypot(pts[:, 0], pts[:, 1]) < 0.004
    return pts[near_axis, 2].max()


def test_mesh_from_a_child_process_follows_the_body_on_the_namespaced_topic(launch, graph):
    p = launch("sim_node", "-r", "__ns:=/robot1",
               params={"scene": "sphere", "mesh_rate_hz": 10.0, "mesh_publisher": "process"})
    meshes = graph.collect("/robot1/deformable/mesh", Marker)
    diag = graph.collect("/diagnostics", DiagnosticArray)
    pose = graph.publisher("/robot1/probe/pose", PoseStamped)
    p.wait_for_log("ready", 120)
    assert "(process)" in p.text()
    wait_until(lambda: len(meshes) >= 2, 60, what="meshes from the mesh process")
    names = {(ns, n) for n, ns in graph.node.get_node_names_and_namespaces()}
    assert ("/robot1", "sim_node_mesh") in names and ("/robot1", "sim_node") in names
    m = graph.snapshot(meshes)[-1][1]
    assert m.type == Marker.TRIANGLE_LIST and m.header.frame_id == "world"
    assert len(m.points) == 3 * 5120 and len(m.colors) == len(m.points)
    assert _top_z(m) == pytest.approx(0.1, abs=2e-4)                # at rest
    # press 5 mm: the published surface follows the body (its top moves down by millimetres). The
    # press goes on until a mesh shows the top 2 mm down, at most 20 s (beside busy neighbours the
    # physics and the mesh process can run behind the wall clock)
    t_out = time.monotonic() + 20.0
    tops = []
    while not tops or tops[-1] >= 0.1 - 0.002:
        for _ in range(20):
            pose.publish(_probe(TOP - 0.005))
            time.sleep(0.005)
        tops = [_top_z(m) for _, m in graph.snapshot(meshes)[-1:]]
        assert time.monotonic() < t_out, f"the published top never went 2 mm down in 20 s: last {tops}"
    pressed = graph.snapshot(meshes)[-1][1]
    assert 0.1 - 0.006 < _top_z(pressed) < 0.1 - 0.002
    wait_until(lambda: _values(graph.snapshot(diag)) is not None
               and _values(graph.snapshot(diag))["mesh_rate_hz"] != "nan", 30, what="diagnostics")
    v = _values(graph.snapshot(diag))
    assert v["mesh_publisher"] == "process"
    assert float(v["mesh_rate_hz"]) > 0 and math.isfinite(float(v["mesh_encode_p50_ms"]))
    os.kill(p.pid, signal.SIGINT)                                   # sim_node only: it stops its child
    assert p.proc.wait(timeout=30) == 0, p.text()[-3000:]
    wait_until(lambda: not group_alive(p.pid), 5, what="the mesh process to end with sim_node")


def test_the_mesh_process_ends_when_sim_node_is_killed(launch, graph):
    p = launch("sim_node", params={"scene": "sphere", "mesh_rate_hz": 10.0, "mesh_publisher": "process"})
    meshes = graph.collect("/deformable/mesh", Marker)
    p.wait_for_log("ready", 120)
    wait_until(lambda: len(meshes) >= 2, 60, what="meshes")
    os.kill(p.pid, signal.SIGKILL)                                  # sim_node only, not its group
    p.proc.wait(timeout=10)
    wait_until(lambda: not group_alive(p.pid), 10, what="the mesh process to notice and exit")


def _children(pid):
    """Child pids of every thread of ``pid`` (a process started from a thread is that thread's child)."""
    out = []
    try:
        tids = os.listdir(f"/proc/{pid}/task")
    except OSError:
        return out
    for tid in tids:
        try:
            out += [int(c) for c in open(f"/proc/{pid}/task/{tid}/children").read().split()]
        except OSError:
            pass
    return out


def _mesh_child(pid):
    for c in _children(pid):
        try:
            if "spawn_main" in open(f"/proc/{c}/cmdline").read().replace("\0", " ") and \
                    "resource_tracker" not in open(f"/proc/{c}/cmdline").read():
                return c
        except OSError:
            pass
    return None


def _physics_cpu_s(pid):
    """CPU seconds run so far by sim_node's physics thread (the RateLoop thread named "physics",
    /proc/<pid>/task/<tid>/schedstat): read from outside, so that neither this test's receiver
    (held for seconds under load, or while a mesh process is frozen) nor DDS delivery enters."""
    for tid in os.listdir(f"/proc/{pid}/task"):
        try:
            if open(f"/proc/{pid}/task/{tid}/comm").read().strip() == "physics":
                return int(open(f"/proc/{pid}/task/{tid}/schedstat").read().split()[0]) * 1e-9
        except OSError:
            pass
    raise AssertionError(f"no thread named 'physics' in sim_node ({pid})")


def _cpu_share(pid, seconds):
    """Share of wall time the physics thread ran over the next ``seconds`` s."""
    c0, t0 = _physics_cpu_s(pid), time.monotonic()
    time.sleep(seconds)
    return (_physics_cpu_s(pid) - c0) / (time.monotonic() - t0)


BLOCKED = 0.1     # a physics waiting on its mesh process runs not at all; load alone keeps > 10 % of the baseline


def test_a_killed_mesh_process_is_replaced_and_a_stopped_one_does_not_hang_shutdown(launch, graph):
    """The physics goes on while the mesh process is replaced and while it is frozen.

    Measured as the CPU time of sim_node's physics thread (a thread that waits on a lock or the
    GIL runs not at all), not by counting wrenches here: under load (two busy neighbours on two
    cores) this test's receiver lags by seconds, and sim_node's stamps re-anchor by 0.2–2 s now
    and then with or without a mesh process. The bound is calibrated in the same run: over the
    replacement and over a 2 s freeze the physics must run at least ``BLOCKED`` × its share in
    the 2 s before the kill. (With sim_node on shared memory it did not: a mesh process stopped
    inside a publish held the port sim_node's wrenches go through; sim_node.main.) Then sim_node
    is stopped with its child still frozen and must exit 0 and leave nothing behind."""
    p = launch("sim_node", params={"scene": "sphere", "mesh_rate_hz": 10.0, "mesh_publisher": "process"})
    meshes = graph.collect("/deformable/mesh", Marker)
    p.wait_for_log("ready", 120)
    wait_until(lambda: len(meshes) >= 2, 60, what="meshes")
    base = _cpu_share(p.pid, 2.0)
    assert base > 0, "the physics thread did not run before the kill"
    child = _mesh_child(p.pid)
    assert child is not None, _children(p.pid)
    c0, t0 = _physics_cpu_s(p.pid), time.monotonic()
    os.kill(child, signal.SIGKILL)                                  # the mesh process dies
    p.wait_for_log("starting another", 20)
    n0 = len(meshes)
    wait_until(lambda: len(meshes) >= n0 + 3, 60, what="meshes from the new mesh process")
    assert p.proc.poll() is None                                     # sim_node went on
    time.sleep(max(0.0, t0 + 2.0 - time.monotonic()))
    replaced = (_physics_cpu_s(p.pid) - c0) / (time.monotonic() - t0)
    assert replaced > BLOCKED * base, (replaced, base)               # ... and so did its physics
    child = _mesh_child(p.pid)
    assert child is not None
    os.kill(child, signal.SIGSTOP)                                   # a frozen mesh process
    frozen = _cpu_share(p.pid, 2.0)
    assert frozen > BLOCKED * base, (frozen, base)                   # the physics does not wait for it
    print(f"\nphysics thread CPU share: before {base:.3f}, while replaced {replaced:.3f}, while frozen {frozen:.3f}")
    os.kill(p.pid, signal.SIGINT)
    assert p.proc.wait(timeout=30) == 0, p.text()[-3000:]
    try:
        wait_until(lambda: not group_alive(p.pid), 10, what="the stopped mesh process to be ended")
    except AssertionError as e:
        raise AssertionError(f"{e}; still in the group: {group_members(p.pid)}") from None
