"""Parameters: the spec tables validate, and a node given a bad value stops with code 2 and a
message that names the parameter, the value and what is allowed. Also operator_demo's script."""
import math
from pathlib import Path

import numpy as np
import pytest

from deform_sim_ros.ros import params as P

REPO = Path(__file__).resolve().parents[1]


def test_spec_converts_yaml_types_and_names_the_allowed_range():
    spec = [P.Param("rate_hz", 1000.0, "rate", "Hz", low=1.0, high=20000.0),
            P.Param("offset", [0.0, 0.0, 0.0], "offset", "m", length=3),
            P.Param("mode", "a", "mode", choices=("a", "b")),
            P.Param("n", 3, "count", low=1)]
    v = P.validate(spec, {"rate_hz": 500, "offset": [1, 2, 3]})
    assert v.rate_hz == 500.0 and isinstance(v.rate_hz, float)
    assert v.offset == [1.0, 2.0, 3.0] and v.mode == "a" and v.n == 3
    with pytest.raises(P.ParameterError, match=r"'rate_hz' = 0.5: allowed a finite number in \[1, 20000\] Hz"):
        P.validate(spec, {"rate_hz": 0.5})
    with pytest.raises(P.ParameterError, match=r"'rate_hz' = nan"):
        P.validate(spec, {"rate_hz": math.nan})
    with pytest.raises(P.ParameterError, match=r"'offset'.*a list of 3 numbers"):
        P.validate(spec, {"offset": [1.0, 2.0]})
    with pytest.raises(P.ParameterError, match=r"'mode' = 'c': allowed one of 'a', 'b'"):
        P.validate(spec, {"mode": "c"})
    with pytest.raises(P.ParameterError, match=r"'n' = 2.5"):
        P.validate(spec, {"n": 2.5})
    with pytest.raises(P.ParameterError, match="'n' = True"):
        P.validate(spec, {"n": True})


def test_every_node_spec_accepts_its_defaults_and_its_config_file():
    import yaml

    pytest.importorskip("rclpy")                   # the node modules import rclpy at their top
    from deform_sim_ros.nodes import operator_demo, probe_node, sim_node

    for mod, cfg, name in ((sim_node, "sim_node.yaml", "sim_node"), (probe_node, "probe.yaml", "probe_node"),
                           (operator_demo, "operator_demo.yaml", "operator_demo")):
        P.validate(mod.SPEC, {})
        values = yaml.safe_load((REPO / "config" / cfg).read_text())[f"/**/{name}"]["ros__parameters"]
        assert set(values) == {p.name for p in mod.SPEC}, cfg     # the file documents every parameter
        P.validate(mod.SPEC, values)


def test_sim_node_refuses_a_rate_that_is_not_a_whole_number_of_steps():
    pytest.importorskip("rclpy")
    from deform_sim_ros.nodes.sim_node import steps_per_tick

    assert steps_per_tick(1000.0, 1e-3) == 1
    assert steps_per_tick(500.0, 1e-3) == 2
    with pytest.raises(P.ParameterError, match=r"'physics_rate_hz' = 700.0.*dt = 0.001 s"):
        steps_per_tick(700.0, 1e-3)
    with pytest.raises(P.ParameterError, match="physics_rate_hz"):
        steps_per_tick(2000.0, 1e-3)


def test_scripted_motions_stay_below_the_probe_speed_limit_and_press_to_depth():
    from deform_sim_ros.ros.trajectories import Motion

    press = Motion("press", depth=0.01, clearance=0.02, period=2.0)
    z = np.array([press.world(t)[2] for t in np.arange(0, 2.0, 1e-3)])
    assert z.max() == pytest.approx(0.1 + 0.01 + 0.02) and z.min() == pytest.approx(0.1 + 0.01 - 0.01)
    for kind in ("press", "stroke", "push_flag"):
        assert Motion(kind).max_speed() < 2.0, kind              # probe_node's default max_speed_mps
    stroke = Motion("stroke", depth=0.005, stroke_angle=0.5)
    p = np.array([stroke.world(t) for t in np.arange(0.4, 1.6, 1e-2)])
    assert np.ptp(p[:, 0]) > 0.08                                 # slides across the top
    np.testing.assert_allclose(np.linalg.norm(p, axis=1), 0.1 + 0.01 - 0.005, atol=1e-9)  # at constant depth
    shifted = Motion("press", device_offset=(0.0, 0.0, 0.5), device_scale=2.0)
    np.testing.assert_allclose(shifted.device(0.3) * 2.0 + [0, 0, 0.5], shifted.world(0.3))


pytest.importorskip("rclpy")


def test_node_classes_live_at_module_level_and_the_core_cli_imports_no_ros():
    import subprocess
    import sys

    from rclpy.node import Node

    from deform_sim_ros.nodes import operator_demo, player, probe_node, recorder, sim_node

    for mod, cls in ((sim_node, "SimNode"), (probe_node, "ProbeNode"), (operator_demo, "OperatorDemo"),
                     (recorder, "Recorder"), (player, "Player")):
        c = getattr(mod, cls)
        assert issubclass(c, Node) and c.__module__ == mod.__name__ and c.__qualname__ == cls
        assert callable(mod.main) and not hasattr(mod, "_make_node_class")
    # the ROS-free side never pays for rclpy: the headless CLI and the core import none of it
    r = subprocess.run([sys.executable, "-c", "import sys, deform_sim_ros.cli, deform_sim_ros.core; "
                        "print(sorted(m for m in sys.modules if m.split('.')[0] in ('rclpy', 'rosidl_parser')))"],
                       capture_output=True, text=True, cwd=REPO, timeout=120)
    assert r.returncode == 0 and r.stdout.strip() == "[]", r.stdout + r.stderr


@pytest.mark.timeout(180)
@pytest.mark.parametrize("node, params, needle", [
    ("probe_node", {"max_force_n": -1.0}, "'max_force_n' = -1.0: allowed a finite number in [0.01, 20] N"),
    ("probe_node", {"workspace_min": [0.0, 0.0, 0.0], "workspace_max": [1.0, -1.0, 1.0]}, "'workspace_max'"),
    ("probe_node", {"max_forse_n": 3.0}, "'max_forse_n'"),                     # a typo is not ignored
    ("sim_node", {"scene": "no_such_scene"}, "'scene' = 'no_such_scene'"),
    ("sim_node", {"physics_rate_hz": 700.0}, "'physics_rate_hz' = 700.0"),
    ("operator_demo", {"motion": "wave"}, "'motion' = 'wave': allowed one of"),
])
def test_a_bad_parameter_stops_the_node_with_code_2_naming_it(launch, node, params, needle):
    p = launch(node, params=params)
    assert p.wait(timeout=120) == 2, p.text()
    assert needle in p.text()


@pytest.mark.timeout(180)
def test_operator_demo_publishes_at_1khz_and_ends_by_itself(launch, graph):
    from geometry_msgs.msg import PoseStamped

    from conftest import wait_until

    poses = graph.collect("/operator/pose", PoseStamped)
    # no simulation here: start_timeout_s 0 starts the script at once (the loop gate is tested below)
    pub_probe = launch("operator_demo", params={"motion": "hold", "duration_s": 1.0, "start_timeout_s": 0.0},
                       log_name="warmup")
    # wait for discovery with a first short run, then count a full one
    assert pub_probe.wait(timeout=120) == 0, pub_probe.text()
    p = launch("operator_demo", params={"motion": "press", "duration_s": 4.0, "depth": 0.01, "start_timeout_s": 0.0})
    p.wait_for_log("ready", 120)
    assert p.wait(timeout=120) == 0, p.text()
    assert "script done: 4000 poses" in p.text()                 # exact count from the schedule
    wait_until(lambda: len(poses) > 1000, 10, what="poses")
    z = np.array([m.pose.position.z for _, m in graph.snapshot(poses)])
    assert z.min() < 0.1 + 0.01 - 0.009                           # pressed below the surface ...
    assert z.max() > 0.1 + 0.01 + 0.019                           # ... and released above it
    assert all(m.header.frame_id == "device" for _, m in graph.snapshot(poses)[-10:])


@pytest.mark.timeout(180)
def test_operator_demo_does_not_move_before_the_loop_closes_and_fails_after_start_timeout(launch, graph):
    """No probe_node: the loop never closes. One line says what it waits for, nothing is
    published, and after start_timeout_s the node stops with exit code 3 naming what was missing."""
    from geometry_msgs.msg import PoseStamped

    from deform_sim_ros.ros.loop_gate import EXIT_LOOP_NOT_CLOSED

    poses = graph.collect("/operator/pose", PoseStamped)      # a subscriber: the pose side is matched
    p = launch("operator_demo", params={"motion": "press", "duration_s": 2.0, "start_timeout_s": 3.0})
    assert p.wait(timeout=120) == EXIT_LOOP_NOT_CLOSED, p.text()
    text = p.text()
    waiting = [ln for ln in text.splitlines() if "waiting for the loop to close" in ln]
    assert len(waiting) == 1 and "/operator/force_feedback" in waiting[0], text
    fatal = [ln for ln in text.splitlines() if "did not close within start_timeout_s = 3 s" in ln]
    assert fatal and "a publisher of /operator/force_feedback" in fatal[0], text
    assert len(poses) == 0 and "script done" not in text                  # nothing moved


@pytest.mark.timeout(180)
def test_a_device_waiting_for_the_loop_stops_cleanly_on_sigint(launch):
    import signal

    p = launch("virtual_device", params={"scene": "sphere"})
    p.wait_for_log("waiting for the loop to close", 120)
    assert p.stop(signal.SIGINT, timeout=20) == 0, p.text()
    assert "ready:" not in p.text()                                          # it never moved


def test_start_timeout_s_is_validated_like_the_others():
    pytest.importorskip("rclpy")
    from deform_sim_ros.nodes import operator_demo, virtual_device

    for mod in (operator_demo, virtual_device):
        assert P.validate(mod.SPEC, {}).start_timeout_s == 180.0
        with pytest.raises(P.ParameterError, match=r"'start_timeout_s' = -1.0: allowed a finite number in \[0, 3600\] s"):
            P.validate(mod.SPEC, {"start_timeout_s": -1.0})
