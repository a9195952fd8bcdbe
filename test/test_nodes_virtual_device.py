"""virtual_device closes the loop on a live graph: sim_node + probe_node + the hand-held device."""
import signal

import numpy as np
import pytest

pytest.importorskip("rclpy")
from geometry_msgs.msg import PoseStamped, WrenchStamped  # noqa: E402

from conftest import REPO  # noqa: E402

pytestmark = pytest.mark.timeout(240)
K_H = 200.0


def test_pressing_the_sphere_the_device_stops_short_of_the_target_by_F_over_k_h(launch, graph, tmp_path):
    poses = graph.collect("/operator/pose", PoseStamped)
    fb = graph.collect("/operator/force_feedback", WrenchStamped)
    # all three at once, as `ros2 launch` starts them: the device waits for the loop to close
    # (sim_node compiles and loads first) before it moves
    # target: 1 cm below the rest surface at the top of the sphere, held 0.3·4 s … 0.5·4 s of each cycle
    dev = launch("virtual_device", params_file=REPO / "config" / "virtual_device.yaml",
                 params={"motion": "press", "depth": 0.01, "period": 4.0, "hand_stiffness_n_per_m": K_H,
                         "duration_s": 13.0, "trace_file": str(tmp_path / "trace.npz")})
    sim = launch("sim_node", params={"scene": "sphere", "mesh_rate_hz": 0.0})
    probe = launch("probe_node")
    dev.wait_for_log("ready", 150)
    assert dev.wait(90) == 0, dev.text()[-3000:]
    log = dev.text()
    assert log.count("waiting for the loop to close") == 1 and "loop closed after" in log, log[-3000:]
    z_target = 0.0 + 0.1 + 0.01 - 0.01                        # sphere centre + radius + probe radius − depth
    p = graph.snapshot(poses)
    f = graph.snapshot(fb)
    assert len(p) > 5000                                       # 1 kHz for 13 s, less discovery
    z = np.array([m.pose.position.z for _, m in p])
    assert np.all(np.isfinite(z))
    assert all(m.header.frame_id == "device" for _, m in p[:10])
    fz = np.array([m.wrench.force.z for _, m in f])
    # equilibrium in contact, on the device's own clock (its trace: a loaded machine delays and
    # drops what this test receives, not what the device felt): the last half of each hold
    # (target constant from 0.3 to 0.5 of the 4 s period) with more than 0.3 N felt
    tr = np.load(tmp_path / "trace.npz")
    col = {c: i for i, c in enumerate(tr["columns"])}
    tr = tr["trace"]
    phase = (tr[:, col["t"]] % 4.0) / 4.0
    still = (phase > 0.4) & (phase < 0.5) & (tr[:, col["fb_z"]] > 0.3)
    assert still.sum() > 500, still.sum()                      # 3 holds of 0.4 s at 1 kHz: ~1200
    offset = tr[still, col["z"]] - z_target                    # > 0: above the open-loop target
    expected = tr[still, col["fb_z"]] / K_H
    fz_at = tr[still, col["fb_z"]]
    print(f"settled samples {still.sum()}: offset median {np.median(offset) * 1e3:.3f} mm, "
          f"F/k_h median {np.median(expected) * 1e3:.3f} mm, force median {np.median(fz_at):.3f} N, "
          f"lowest z {z.min():.5f} m (target {z_target} m)")
    assert np.any(fz > 0.3)
    assert np.median(expected) > 0.002                         # a force the hand notices: ≥ 2 mm of offset
    # the penetration is smaller than the target's by F/k_h, within Coulomb's band F_c/k_h and 0.3 mm
    # (medians over the holds: tick by tick a feedback that arrives late makes the hand ring about it)
    assert abs(np.median(offset) - np.median(expected)) <= 0.04 / K_H + 3e-4
    # the loop is closed from the device's first pose on: not even the first press goes where the
    # target goes (before the start gate, the hand pushed open loop for 0.4–1.1 s in the first cycle)
    assert z.min() > z_target, z.min()
    xyz = np.array([[m.pose.position.x, m.pose.position.y, m.pose.position.z] for _, m in p])
    tiny = np.finfo(np.float64).tiny
    assert np.all((xyz == 0.0) | (np.abs(xyz) >= tiny))      # normal floats only: no subnormal left the device
    probe.stop(signal.SIGINT)
    sim.stop(signal.SIGINT)


def test_a_bad_parameter_stops_the_device_with_one_line(launch):
    p = launch("virtual_device", params={"coulomb_n": -0.1})
    assert p.wait(60) == 2
    line = [ln for ln in p.text().splitlines() if "ParameterError" in ln]
    assert line and "'coulomb_n' = -0.1" in line[0] and "allowed" in line[0]
