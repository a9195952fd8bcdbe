"""Names follow namespaces: two whole session graphs (sim_node, probe_node, operator_demo) under
/robot1 and /robot2 in one domain do not hear each other, and with no namespace the names are
exactly those of the design (shared/docs/design.md)."""
import time

import numpy as np
import pytest

pytest.importorskip("rclpy")
from geometry_msgs.msg import PoseStamped, WrenchStamped  # noqa: E402

from conftest import wait_until  # noqa: E402

pytestmark = pytest.mark.timeout(300)

TOP = 0.1 + 0.01            # sphere radius + probe radius: a probe centre touching the rest surface, m
HOLD_Z = TOP + 0.05         # robot2's operator holds here (clearance 0.05 m); robot1's press stays ≤ TOP + 0.02
NS = 1_000_000_000

DESIGN_TOPICS = {"/operator/pose", "/probe/pose", "/probe/wrench", "/operator/force_feedback",
                 "/deformable/mesh", "/deformable/probe_applied", "/deformable/time_anchor",
                 "/probe/local_model", "/deformable/scene", "/deformable/keyframe", "/diagnostics"}
ROS_OWN_TOPICS = {"/rosout", "/parameter_events"}
DESIGN_SERVICES = {"/deformable/reset", "/sim_node/reset", "/probe_node/clutch"}


def _start_graph(launch, ns_args, tag, motion_params):
    launch("sim_node", *ns_args, params={"scene": "sphere", "mesh_rate_hz": 2.0}, log_name=f"sim_node{tag}")
    launch("probe_node", *ns_args, log_name=f"probe_node{tag}")
    return launch("operator_demo", *ns_args, params={"rate_hz": 500.0, **motion_params},
                  log_name=f"operator_demo{tag}")


def _stamp(m):
    return m.header.stamp.sec * NS + m.header.stamp.nanosec


def _force(m):
    f = m.wrench.force
    return np.array([f.x, f.y, f.z])


def test_two_namespaced_graphs_side_by_side_have_no_crosstalk(launch, graph, tmp_path):
    from rclpy.qos import DurabilityPolicy, QoSProfile

    # probe_applied is transient_local (a holding operator gives one applied pose, which may be
    # sent before this subscription matches): read it the same way, so it is never missed
    latched = QoSProfile(depth=1000, durability=DurabilityPolicy.TRANSIENT_LOCAL)
    streams = {}
    for ns in ("/robot1", "/robot2"):
        streams[ns] = {name: graph.collect(f"{ns}/{name}", typ, qos=latched if "applied" in name else None)
                       for name, typ in (
            ("probe/wrench", WrenchStamped), ("probe/pose", PoseStamped),
            ("deformable/probe_applied", PoseStamped), ("operator/force_feedback", WrenchStamped))}
    # robot1 presses the sphere 1 cm deep every second; robot2 holds its probe 5 cm above it
    _start_graph(launch, ("-r", "__ns:=/robot1"), "1", {"motion": "press", "period": 1.0, "depth": 0.01})
    _start_graph(launch, ("-r", "__ns:=/robot2"), "2", {"motion": "hold", "clearance": 0.05})
    # robot1's recorder with its default (relative) topics records robot1's session only
    rec = launch("recorder", "-r", "__ns:=/robot1", params={"output": str(tmp_path / "bag1")})
    s1, s2 = streams["/robot1"], streams["/robot2"]

    def pressed():
        return any(_force(m)[2] > 0.05 for _, m in graph.snapshot(s1["probe/wrench"]))

    wait_until(pressed, 180, what="robot1's press to reach its wrench stream")
    wait_until(lambda: len(s2["probe/wrench"]) > 2000 and len(s2["operator/force_feedback"]) > 500
               and len(s2["deformable/probe_applied"]) > 0, 120, what="robot2's streams")
    time.sleep(2.0)                                     # a few more press cycles on robot1

    w1 = [m for _, m in graph.snapshot(s1["probe/wrench"])]
    w2 = [m for _, m in graph.snapshot(s2["probe/wrench"])]
    pose1 = np.array([[m.pose.position.x, m.pose.position.y, m.pose.position.z]
                      for _, m in graph.snapshot(s1["probe/pose"])])
    pose2 = np.array([[m.pose.position.x, m.pose.position.y, m.pose.position.z]
                      for _, m in graph.snapshot(s2["probe/pose"])])
    app1 = [m for _, m in graph.snapshot(s1["deformable/probe_applied"])]
    app2 = [m for _, m in graph.snapshot(s2["deformable/probe_applied"])]
    fb1 = np.array([_force(m) for _, m in graph.snapshot(s1["operator/force_feedback"])])
    fb2 = np.array([_force(m) for _, m in graph.snapshot(s2["operator/force_feedback"])])

    # each probe_node maps its own operator: robot1's probe goes below the surface, robot2's stays up
    # (the top with 2 mm to spare: an operator stalled for stale_timeout_s on a loaded machine is
    # re-acquired, the probe closing its offset while the device's motion passes through)
    assert pose1[:, 2].min() < TOP - 0.008 and pose1[:, 2].max() <= TOP + 0.02 + 2e-3
    assert np.all(pose2[:, 2] == pytest.approx(HOLD_Z))
    # each sim_node applies only its own probe's centres
    z_app1 = np.array([m.pose.position.z for m in app1])
    assert np.all(z_app1 <= TOP + 0.02 + 2e-3) and z_app1.min() < TOP - 0.008     # the same centres as pose1
    assert all(m.pose.position.z == pytest.approx(HOLD_Z) for m in app2)
    # the wrench streams differ: robot2's body is never touched, robot1's pushes back
    f1 = np.array([_force(m) for m in w1])
    f2 = np.array([_force(m) for m in w2])
    assert np.all(f2 == 0.0) and np.all(fb2 == 0.0)
    assert f1[:, 2].max() > 0.05 and np.abs(fb1).max() > 0.05
    # and robot1's wrench follows robot1's applied centres: at the first step of each applied
    # centre (the wrench with that applied pose's stamp) a centre clear of the body gives no force.
    # (Only exact stamps: a 1 kHz applied stream can lose samples to a starved reader, and the
    # centre between two received ones is then not known.)
    z_by_stamp = {_stamp(m): m.pose.position.z for m in app1}
    pairs = [(z_by_stamp[_stamp(m)], _force(m)[2]) for m in w1 if _stamp(m) in z_by_stamp]
    assert len(pairs) > 50
    z_at, fz = np.array(pairs).T
    assert np.all(fz[z_at > TOP + 0.01] == 0.0)          # clear of the body: no force
    # pressed 8 mm or more: pushed back (mostly: the soft sphere's surface, shoved fast, can overshoot
    # inwards and leave the probe for a few ms, so not every such step touches). The centre in force
    # at each step's stamp, by sample and hold (a statistic, so a lost applied pose does not matter)
    t_app = np.array(sorted(z_by_stamp))
    z_app = np.array([z_by_stamp[t] for t in t_app])
    t_w = np.array([_stamp(m) for m in w1])
    k = np.searchsorted(t_app, t_w, side="right") - 1
    ok = k >= 0
    z_at, fz = z_app[k[ok]], np.array([_force(m)[2] for m in w1])[ok]
    deep = z_at < TOP - 0.008
    assert deep.sum() > 20 and (fz[deep] > 0.0).mean() > 0.5 and fz[deep].mean() > 0.3

    # nothing of either graph outside its namespace, except what ROS keeps global
    topics = {name for name, _ in graph.node.get_topic_names_and_types()}
    outside = {t for t in topics if not t.startswith(("/robot1/", "/robot2/"))}
    assert outside <= {"/diagnostics", "/clock"} | ROS_OWN_TOPICS, outside
    services = {name for name, _ in graph.node.get_service_names_and_types()}
    for ns in ("/robot1", "/robot2"):
        assert {f"{ns}{s}" for s in DESIGN_SERVICES} <= services, services
    assert not DESIGN_SERVICES & services

    assert rec.stop() == 0, rec.text()[-3000:]
    from deform_sim_ros.bag import BagReader

    recorded = {t.name: t.message_count for t in BagReader(tmp_path / "bag1").metadata.topics}
    assert {"/robot1/probe/wrench", "/robot1/probe/pose", "/robot1/operator/pose",
            "/robot1/operator/force_feedback"} <= set(recorded), recorded
    assert all(t.startswith("/robot1/") or t == "/diagnostics" for t in recorded), recorded
    assert recorded["/robot1/probe/wrench"] > 1000


def test_without_a_namespace_the_names_are_the_design_names(launch, graph):
    _start_graph(launch, (), "", {"motion": "hold"})
    expect = DESIGN_TOPICS | ROS_OWN_TOPICS

    def topics():
        return {name for name, _ in graph.node.get_topic_names_and_types()}

    wait_until(lambda: expect <= topics(), 180, what=f"the topics {sorted(expect)}")
    wait_until(lambda: DESIGN_SERVICES <= {n for n, _ in graph.node.get_service_names_and_types()}, 60,
               what="the services")
    time.sleep(1.0)
    assert topics() == expect
    # the node names come with each participant's discovery data, which beside two busy neighbours
    # reached this process after the topics (operator_demo ready, its name not yet listed): a wait
    wait_until(lambda: {n for n, _ in graph.node.get_node_names_and_namespaces()} >= {"sim_node", "probe_node",
                                                                                       "operator_demo"}, 60,
               what="the node names sim_node, probe_node, operator_demo")
    assert all(ns == "/" for n, ns in graph.node.get_node_names_and_namespaces()
               if n in ("sim_node", "probe_node", "operator_demo"))
