"""Bounds a device can trust (issue 16, goal 5): probe_node's force-shaping parameters refuse
what a device cannot take or what would silently zero its output, at start-up and live; no
force_scale puts more than max_force_n on the device; live mapping changes (offset, rotation,
workspace) move the probe along the re-acquisition, never in a step.

The issue's cases: max_force_n accepted 100 N, force_scale 100 put 100 N on
operator/force_feedback, stale_timeout_s 10 sent no zero in 3 s of silence, max_force_n 1e-300
silently zeroed the feedback, rotation_rpy π moved the probe 20.6 cm in one sample."""
import math
import time

import numpy as np
import pytest

from deform_sim_ros.ros import params as P

pytestmark = pytest.mark.timeout(240)

# (parameter, refused value, text of the reason) — every bound of goal 5
REFUSED = [
    ("max_force_n", 100.0, "in [0.01, 20] N"),          # the issue: 100 N accepted
    ("max_force_n", 20.5, "in [0.01, 20] N"),           # the hard ceiling
    ("max_force_n", 1e-300, "in [0.01, 20] N"),         # the issue: silently zeroed the feedback
    ("max_force_n", 0.0, "in [0.01, 20] N"),
    ("force_scale", 1e-300, "in [0.01, 100]"),          # a positive scale that zeroes the output
    ("force_scale", 0.0, "in [0.01, 100]"),
    ("force_scale", 101.0, "in [0.01, 100]"),
    ("stale_timeout_s", 10.0, "in [0.01, 0.5] s"),      # the issue: no zero in 3 s of silence
    ("stale_timeout_s", 0.6, "in [0.01, 0.5] s"),
    ("stale_timeout_s", 1e-300, "in [0.01, 0.5] s"),    # every input stale: zero for ever
    ("max_force_rate_n_per_s", 1e-300, "in [1, 1e+06] N/s"),   # the force could never rise
    ("reacquire_force_rate_n_per_s", 1e-300, "in [1, 1e+06] N/s"),
    ("reacquire_speed_mps", 1e-300, "in [0.001, 2] m/s"),       # a probe that never re-acquires
]


@pytest.mark.parametrize("name,value,allowed", REFUSED)
def test_each_bound_refuses_with_its_reason(name, value, allowed):
    pytest.importorskip("rclpy")
    from deform_sim_ros.nodes.probe_node import SPEC

    with pytest.raises(P.ParameterError) as e:
        P.validate(SPEC, {name: value})
    assert f"parameter '{name}' = {value!r}: allowed a finite number {allowed}" == str(e.value)


def test_the_defaults_are_the_device_limits():
    pytest.importorskip("rclpy")
    from deform_sim_ros.nodes.probe_node import SPEC

    p = P.validate(SPEC, {})
    assert p.max_force_n == 3.3 and p.stale_timeout_s <= 0.5 and p.force_scale == 1.0
    # the edges themselves are allowed
    P.validate(SPEC, {"max_force_n": 20.0, "force_scale": 100.0, "stale_timeout_s": 0.5})
    P.validate(SPEC, {"max_force_n": 0.01, "force_scale": 0.01, "stale_timeout_s": 0.01})


@pytest.mark.parametrize("name,value", [("max_force_n", 1e-300), ("stale_timeout_s", 10.0)])
def test_probe_node_refuses_a_bound_at_start_with_one_line(launch, name, value):
    p = launch("probe_node", params={name: value})
    assert p.wait(timeout=120) == P.EXIT_BAD_PARAMETER, p.text()
    assert f"parameter '{name}' = {value!r}: allowed" in p.text()


def test_live_bounds_force_scale_cannot_exceed_the_limit_and_mapping_changes_never_step(launch, graph):
    from test_nodes_live_params import Params
    from test_nodes_probe import Rig

    v_r = 0.1
    p = launch("probe_node", params={"max_force_rate_n_per_s": 1.0e5, "reacquire_force_rate_n_per_s": 1.0e5,
                                     "reacquire_speed_mps": v_r})
    rig = Rig(graph)
    rig.connected(p)
    params = Params(graph, "/probe_node")
    # every bound refused live too, with the start-up reason; the old value stays
    for name, value, allowed in REFUSED:
        ok, reason = params.set(name, value)
        assert not ok and reason == f"parameter '{name}' = {value!r}: allowed a finite number {allowed}", reason
    assert params.get("max_force_n")[0] == 3.3 and params.get("stale_timeout_s")[0] == 0.1

    # force_scale 100 against a 50 N wrench: the device gets max_force_n, never more (the issue: 100 N)
    ok, reason = params.set("force_scale", 100.0)
    assert ok, reason
    n0 = len(rig.fb)
    rig.stream(0.6, pose_fn=lambda i: (0.0, 0.0, 0.15), force_fn=lambda i: (0.0, 0.0, 50.0))
    f = np.array([m.wrench.force.z for _, m in graph.snapshot(rig.fb)[n0:]])
    assert f.max() == pytest.approx(3.3) and f.max() <= 3.3 + 1e-12
    # ... and a live max_force_n at the ceiling still bounds it
    ok, reason = params.set("max_force_n", 20.0)
    assert ok, reason
    n0 = len(rig.fb)
    rig.stream(0.4, pose_fn=lambda i: (0.0, 0.0, 0.15), force_fn=lambda i: (0.0, 0.0, 50.0))
    f = np.array([m.wrench.force.z for _, m in graph.snapshot(rig.fb)[n0:]])
    assert f.max() == pytest.approx(20.0) and f.max() <= 20.0 + 1e-12

    # live mapping changes while the device streams: the probe re-acquires, each step ≤ v_r · 10 ms
    # (the cap of one update; at the stream's 2 ms: ≤ v_r · 2 ms + rounding)
    def probe_steps(since):
        pts = np.array([[m.pose.position.x, m.pose.position.y, m.pose.position.z]
                        for t, m in graph.snapshot(rig.probe) if t >= since])
        return pts, np.linalg.norm(np.diff(pts, axis=0), axis=1)

    # device at z = 0.15: offset −5 cm → 0.10; then rotation π about x → −0.15 − 0.05 = −0.20 (30 cm
    # away); then the workspace's top at −0.25 → clamped there
    for name, value, expect, seconds in (("offset", [0.0, 0.0, -0.05], (0.0, 0.0, 0.10), 3.0),
                                         ("rotation_rpy", [math.pi, 0.0, 0.0], (0.0, 0.0, -0.20), 8.0),
                                         ("workspace_max", [1.0, 1.0, -0.25], (0.0, 0.0, -0.25), 3.0)):
        t0 = time.monotonic()
        done = {}

        def pose(i):
            if i == 50:
                done["ok"], done["reason"] = params.set(name, value)    # mid-stream
            return (0.0, 0.0, 0.15)
        rig.stream(seconds, pose_fn=pose, force_fn=lambda i: (0.0, 0.0, 0.0))
        assert done["ok"], done["reason"]
        time.sleep(0.2)
        pts, steps = probe_steps(t0)
        print(f"{name} → {value}: {len(pts)} probe poses, largest step {steps.max() * 1e3:.3f} mm, "
              f"end {pts[-1]}")
        assert steps.max() <= v_r * 0.010 + 1e-9, (name, steps.max())    # the issue: 5 cm and 20.6 cm in one sample
        assert pts[-1] == pytest.approx(expect, abs=1e-9), (name, pts[-1])   # and it gets there
