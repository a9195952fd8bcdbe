"""sim_node on a real DDS graph (loopback, a domain per test) with the shipped level-4 sphere:
the test places the probe on /probe/pose and reads /probe/wrench, the mesh and /diagnostics."""
import math
import signal
import time

import numpy as np
import pytest

pytest.importorskip("rclpy")
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus  # noqa: E402
from geometry_msgs.msg import PoseStamped, WrenchStamped  # noqa: E402
from std_srvs.srv import Trigger  # noqa: E402
from visualization_msgs.msg import Marker  # noqa: E402

from conftest import group_alive, wait_until  # noqa: E402

pytestmark = pytest.mark.timeout(240)

TOP = 0.1 + 0.01          # sphere radius + probe radius: probe centre touching the rest surface, m
NS = 1_000_000_000


def _stamp_ns(h):
    return h.stamp.sec * NS + h.stamp.nanosec


def _probe(z, x=0.0):
    m = PoseStamped()
    m.header.frame_id = "world"
    m.pose.position.x, m.pose.position.z = float(x), float(z)
    m.pose.orientation.w = 1.0
    return m


class SimRig:
    def __init__(self, graph):
        self.g = graph
        self.pose_pub = graph.publisher("/probe/pose", PoseStamped)
        self.wrench = graph.collect("/probe/wrench", WrenchStamped)
        self.applied = graph.collect("/deformable/probe_applied", PoseStamped)
        self.diag = graph.collect("/diagnostics", DiagnosticArray)

    def connected(self, proc, timeout=120.0):
        proc.wait_for_log("ready", timeout)
        wait_until(lambda: self.pose_pub.get_subscription_count() > 0, timeout, what="sim_node subscription")
        wait_until(lambda: len(self.wrench) > 50, timeout, what="wrenches")

    def hold(self, z, seconds, x=0.0):
        """Publish the probe at (x, 0, z) for ``seconds``; the wrenches of its steady part (N)."""
        t_end = time.monotonic() + seconds
        while time.monotonic() < t_end:
            self.pose_pub.publish(_probe(z, x))
            time.sleep(0.005)
        ap = [m for _, m in self.g.snapshot(self.applied)
              if m.pose.position.z == z and m.pose.position.x == x]
        assert ap, f"no /deformable/probe_applied for z={z}"
        t_first = _stamp_ns(ap[-1].header)
        t_end = t_first + int((seconds - 0.05) * NS)
        wait_until(lambda: self.g.snapshot(self.wrench) and _stamp_ns(self.g.snapshot(self.wrench)[-1][1].header) >= t_end,
                   30, what="the wrenches of the hold")
        # the steady part: the last 500 wrenches (0.5 s at 1 kHz) stamped at least 0.5 s (half a
        # short hold) into the hold. A subscriber starved on a loaded machine misses some of its 1 kHz samples, and a
        # sim_node that was held back skips stamps to stay on ROS time (honest time): any 20 do
        t_steady = t_first + min(500_000_000, (t_end - t_first) // 2)
        got = [(_stamp_ns(m.header), m) for _, m in self.g.snapshot(self.wrench)
               if t_steady < _stamp_ns(m.header) <= t_end][-500:]
        gaps = np.diff([s for s, _ in got]) if len(got) > 1 else np.array([0])
        assert len(got) > 20, (f"{len(got)} wrenches stamped in the hold's last {(t_end - t_steady) * 1e-9:.2f} s; "
                               f"largest stamp gap {gaps.max() * 1e-6:.1f} ms")
        f = np.array([[m.wrench.force.x, m.wrench.force.y, m.wrench.force.z] for _, m in got])
        return f

    def status(self):
        for _, a in reversed(self.g.snapshot(self.diag)):
            for st in a.status:
                if st.name.startswith("sim_node"):
                    return st
        return None


def _values(st):
    return {kv.key: kv.value for kv in st.values}


def _stop_cleanly(p):
    rc = p.stop(signal.SIGINT, timeout=30)
    assert rc == 0, p.text()[-3000:]
    assert not group_alive(p.pid)


def test_pressing_the_sphere_gives_an_opposing_wrench_that_grows_with_depth(launch, graph):
    p = launch("sim_node", params={"scene": "sphere", "mesh_rate_hz": 5.0})
    rig = SimRig(graph)
    rig.connected(p)
    away = rig.hold(TOP + 0.05, 1.0)
    assert np.all(away == 0.0)                                  # a probe that never touches: zero wrench
    shallow = rig.hold(TOP - 0.002, 1.5).mean(axis=0)
    deep = rig.hold(TOP - 0.005, 1.5).mean(axis=0)
    # the body pushes the probe back up (+z) against a press along −z, more the deeper it goes
    assert shallow[2] > 0 and deep[2] > shallow[2]
    assert abs(deep[0]) < 0.05 * deep[2] and abs(deep[1]) < 0.05 * deep[2]
    released = rig.hold(TOP + 0.05, 1.0)
    assert np.all(released == 0.0)

    # stamps: t0 + s·dt, one per step, frame world; each applied pose shares its first step's stamp
    w = [m for _, m in graph.snapshot(rig.wrench)]
    stamps = np.array([_stamp_ns(m.header) for m in w])
    assert all(m.header.frame_id == "world" for m in w)
    d = np.diff(stamps)
    assert np.all(d > 0) and np.all(d % 1_000_000 == 0)         # dt = 1 ms, gaps only if a sample was lost
    assert np.median(d) == 1_000_000
    by_stamp = {s: m for s, m in zip(stamps, w)}
    for _, a in graph.snapshot(rig.applied):
        s = _stamp_ns(a.header)
        assert a.header.frame_id == "world"
        assert (s - stamps[0]) % 1_000_000 == 0
        if s in by_stamp and a.pose.position.z == TOP - 0.005:
            assert by_stamp[s].wrench.force.z > 0.0              # the first step with the deep centre pushes
    _stop_cleanly(p)


def test_mesh_marker_carries_5120_triangles_and_diagnostics_report_the_loop(launch, graph):
    p = launch("sim_node", params={"scene": "sphere", "mesh_rate_hz": 30.0})
    meshes = graph.collect("/deformable/mesh", Marker)
    rig = SimRig(graph)
    rig.connected(p)
    wait_until(lambda: len(meshes) >= 3, 60, what="meshes")
    m = graph.snapshot(meshes)[-1][1]
    assert m.type == Marker.TRIANGLE_LIST and m.header.frame_id == "world"
    assert len(m.points) == 3 * 5120 and len(m.points) // 3 == 5120
    assert len(m.colors) == len(m.points)
    pts = np.array([[q.x, q.y, q.z] for q in m.points])
    assert np.allclose(np.linalg.norm(pts, axis=1), 0.1, atol=1e-3)    # the sphere at rest, r = 0.1 m
    wait_until(lambda: rig.status() is not None and _values(rig.status())["achieved_rate_hz"] != "nan",
               30, what="a diagnostics report with a rate")
    v = _values(rig.status())
    for key in ("achieved_rate_hz", "step_time_p50_ms", "step_time_p99_ms", "period_p99_ms", "energy_j",
                "stability_margin", "mesh_rate_hz"):
        assert math.isfinite(float(v[key])), key
    assert float(v["achieved_rate_hz"]) > 0 and float(v["stability_margin"]) > 0
    assert v["triangles"] == "5120" and v["diverged_steps"] == "0"
    _stop_cleanly(p)


def test_reset_returns_the_body_to_rest_and_clock_carries_the_simulated_time(launch, graph):
    from rosgraph_msgs.msg import Clock

    p = launch("sim_node", params={"scene": "sphere", "mesh_rate_hz": 0.0, "publish_clock": True})
    clock = graph.collect("/clock", Clock)
    rig = SimRig(graph)
    rig.connected(p)
    wait_until(lambda: len(clock) > 100, 30, what="/clock")
    wrench_stamps = {_stamp_ns(m.header) for _, m in graph.snapshot(rig.wrench)}
    clock_stamps = [m.clock.sec * NS + m.clock.nanosec for _, m in graph.snapshot(clock)]
    assert sum(s in wrench_stamps for s in clock_stamps) > 50      # the same t0 + s·dt as the wrenches
    pressed = rig.hold(TOP - 0.005, 1.5)
    assert pressed[:, 2].mean() > 0
    n_diag = len(rig.diag)
    wait_until(lambda: len(rig.diag) > n_diag, 10, what="a diagnostics report while pressed")
    assert float(_values(rig.status())["energy_j"]) > 0             # deformed: elastic + kinetic energy
    rig.hold(TOP + 0.05, 0.3)                                   # lift the probe off
    for name in ("/sim_node/reset", "/deformable/reset"):
        r = graph.call(Trigger, name, Trigger.Request())
        assert r.success, r.message
    n_diag = len(rig.diag)
    wait_until(lambda: len(rig.diag) > n_diag, 10, what="a diagnostics report after the reset")
    v = _values(rig.status())
    # simulated time restarted at the reset while the step count went on (≥ 1.8 s of steps before it)
    assert int(v["steps"]) * 1e-3 - float(v["sim_time_s"]) > 1.5
    assert float(v["energy_j"]) == pytest.approx(0.0, abs=1e-12)   # at rest, probe clear of the body
    _stop_cleanly(p)


UNSTABLE_SCENE = """\
name: unstable_sphere
body: {shape: icosphere, level: 2, radius: 0.1, center: [0.0, 0.0, 0.0]}
model: {type: navier_fd, young: 1.0e8, poisson: 0.3, density: 1000.0, damping: 0.0}
forces: []
constraints:
  - pin: {below_z: -0.08}
contact: {probe_radius: 0.01, stiffness: 5.0e6}
integrator: {method: symplectic_euler, dt: 1.0e-3, substeps: 1, on_unstable: ignore}
initial: {vertex: top, radial_offset: 0.01}
"""


def test_a_blow_up_never_reaches_the_wire_and_the_node_keeps_running(launch, graph, tmp_path):
    scene = tmp_path / "unstable.yaml"
    scene.write_text(UNSTABLE_SCENE)
    p = launch("sim_node", params={"scene": str(scene), "max_wrench_n": 20.0, "mesh_rate_hz": 10.0})
    rig = SimRig(graph)
    rig.connected(p)
    rig.hold(TOP - 0.005, 1.0)
    wait_until(lambda: rig.status() is not None and rig.status().level == DiagnosticStatus.WARN
               and "recovered" in rig.status().message, 30, what="WARN (recovered) in diagnostics")
    v = _values(rig.status())
    assert int(v["diverged_steps"]) > 0 and "diverged" in v["last_divergence"] and int(v["recoveries"]) > 0
    n = len(rig.wrench)
    wait_until(lambda: len(rig.wrench) > n + 200, 30, what="wrenches after the blow-up")   # still running
    f = np.array([[m.wrench.force.x, m.wrench.force.y, m.wrench.force.z] for _, m in graph.snapshot(rig.wrench)])
    assert np.all(np.isfinite(f)) and np.linalg.norm(f, axis=1).max() <= 20.0 + 1e-9
    assert "diverged" in p.text()                               # logged with its cause
    # never a stuck clamp: with the tool 5 cm clear of the body the wrench is zero
    rig.hold(TOP + 0.05, 1.0)
    n = len(rig.wrench)
    wait_until(lambda: len(rig.wrench) > n + 300, 30, what="wrenches with the tool clear")
    f = np.array([[m.wrench.force.x, m.wrench.force.y, m.wrench.force.z] for _, m in graph.snapshot(rig.wrench)[-100:]])
    assert np.all(f == 0.0)
    _stop_cleanly(p)


def test_the_fem_sphere_runs_in_sim_node_with_its_1280_triangle_mesh(launch, graph):
    """sphere_fem (co-rotational FEM, 2960 tetrahedra) in sim_node: one wrench per 1 ms step,
    the mesh of its 1280 surface triangles, and a press pushed back. Its rate (with the mesh at
    30 Hz) is measured by scripts/bench_ros.py (table A), not here; the mesh runs at 5 Hz so that
    this test's Python subscriber keeps up with the 1 kHz wrench on a loaded machine."""
    p = launch("sim_node", params={"scene": "sphere_fem", "mesh_rate_hz": 5.0})
    meshes = graph.collect("/deformable/mesh", Marker)
    rig = SimRig(graph)
    rig.connected(p)
    wait_until(lambda: len(meshes) >= 3, 60, what="meshes")
    m = graph.snapshot(meshes)[-1][1]
    assert len(m.points) == 3 * 1280
    pts = np.array([[q.x, q.y, q.z] for q in m.points])
    assert np.allclose(np.linalg.norm(pts, axis=1), 0.1, atol=1e-3)
    f = rig.hold(TOP - 0.004, 1.5).mean(axis=0)
    assert f[2] > 0 and abs(f[0]) < 0.05 * f[2]
    stamps = np.array([_stamp_ns(mm.header) for _, mm in graph.snapshot(rig.wrench)])
    assert np.median(np.diff(stamps)) == 1_000_000
    wait_until(lambda: rig.status() is not None and _values(rig.status())["achieved_rate_hz"] != "nan",
               30, what="a diagnostics report with a rate")
    assert _values(rig.status())["triangles"] == "1280" and _values(rig.status())["diverged_steps"] == "0"
    _stop_cleanly(p)
