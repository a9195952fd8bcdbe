"""Teleoperation maths of probe_node, without a ROS graph: mapping, clutch, force shaping, guards."""
import math

import numpy as np
import pytest

from deform_sim_ros.ros.feedback import FIRST_DT_S, MAX_DT_S, ForceShaper
from deform_sim_ros.ros.pose_guard import JUMP, NONFINITE, PoseGuard
from deform_sim_ros.ros.teleop import (TeleopMap, quat_from_rpy, quat_multiply, quat_normalized,
                                       quat_to_matrix)


# ----------------------------------------------------------------------------- rotations
def test_rpy_quaternion_matches_fixed_axis_rotations():
    q = quat_from_rpy(0.0, 0.0, math.pi / 2)          # yaw 90°: x → y
    np.testing.assert_allclose(quat_to_matrix(q) @ [1, 0, 0], [0, 1, 0], atol=1e-12)
    q = quat_from_rpy(math.pi / 2, 0.0, 0.0)          # roll 90°: y → z
    np.testing.assert_allclose(quat_to_matrix(q) @ [0, 1, 0], [0, 0, 1], atol=1e-12)
    r, p, y = 0.3, -0.7, 1.1                          # R = Rz·Ry·Rx
    Rx = quat_to_matrix(quat_from_rpy(r, 0, 0))
    Ry = quat_to_matrix(quat_from_rpy(0, p, 0))
    Rz = quat_to_matrix(quat_from_rpy(0, 0, y))
    np.testing.assert_allclose(quat_to_matrix(quat_from_rpy(r, p, y)), Rz @ Ry @ Rx, atol=1e-12)


def test_quaternion_product_composes_rotations_and_zero_reads_as_identity():
    a, b = quat_from_rpy(0.1, 0.2, 0.3), quat_from_rpy(-0.5, 0.4, 0.9)
    np.testing.assert_allclose(quat_to_matrix(quat_multiply(a, b)), quat_to_matrix(a) @ quat_to_matrix(b),
                               atol=1e-12)
    np.testing.assert_array_equal(quat_normalized([0, 0, 0, 0]), [0, 0, 0, 1])


# ----------------------------------------------------------------------------- mapping
def test_mapping_applies_scale_rotation_offset():
    m = TeleopMap(scale=2.0, offset=(0.0, 0.0, 0.2), rotation_xyzw=quat_from_rpy(0, 0, math.pi / 2))
    p, q = m.update([0.01, 0.0, 0.0])
    np.testing.assert_allclose(p, [0.0, 0.02, 0.2], atol=1e-12)     # device x → world y, ×2, + offset
    np.testing.assert_allclose(quat_to_matrix(q) @ [1, 0, 0], [0, 1, 0], atol=1e-12)
    assert not m.clamped


def test_mapping_clamps_to_the_workspace_box():
    m = TeleopMap(scale=10.0, box_min=(-0.2, -0.2, 0.0), box_max=(0.2, 0.2, 0.3))
    p, _ = m.update([0.05, -0.1, -0.01])
    np.testing.assert_allclose(p, [0.2, -0.2, 0.0])
    assert m.clamped


def test_forces_return_through_the_transpose_rotation():
    m = TeleopMap(rotation_xyzw=quat_from_rpy(0, 0, math.pi / 2))
    # a world +y force is a device +x force when device x maps to world y
    np.testing.assert_allclose(m.force_to_device([0, 1.0, 0]), [1.0, 0, 0], atol=1e-12)


def test_clutch_holds_the_probe_and_reengaging_does_not_jump():
    m = TeleopMap(scale=1.0, offset=(0.0, 0.0, 0.1))
    p0, _ = m.update([0.0, 0.0, 0.0])
    m.set_engaged(False)
    assert m.update([0.05, 0.0, 0.0]) is None                      # device moves, probe holds
    np.testing.assert_allclose(m.held_pose[0], p0)
    m.update([0.08, 0.0, 0.0])
    m.set_engaged(True)
    p1, _ = m.update([0.08, 0.0, 0.0])                             # same device pose: no jump
    np.testing.assert_allclose(p1, p0, atol=1e-12)
    p2, _ = m.update([0.09, 0.0, 0.0])                             # and motion is relative again
    np.testing.assert_allclose(p2, p0 + [0.01, 0, 0], atol=1e-12)


def test_mapping_rejects_bad_configuration():
    with pytest.raises(ValueError, match="scale"):
        TeleopMap(scale=0.0)
    with pytest.raises(ValueError, match="workspace box"):
        TeleopMap(box_min=(0, 0, 1), box_max=(1, 1, 0))


# ----------------------------------------------------------------------------- force shaping
def test_force_is_saturated_at_max_force_in_any_direction():
    fs = ForceShaper(force_scale=1.0, max_force_n=3.3, max_rate_n_per_s=1e9)
    rng = np.random.default_rng(3)
    t = 0.0
    for f in rng.normal(scale=20.0, size=(500, 3)):
        t += 1e-3
        out = fs.shape(f, t)
        assert np.linalg.norm(out) <= 3.3 * (1 + 1e-12)
    out = fs.shape([0.0, 0.0, 100.0], t + 1e-3)
    np.testing.assert_allclose(out, [0, 0, 3.3])
    assert fs.saturated > 0


def test_force_rate_limit_bounds_the_change_per_step():
    fs = ForceShaper(max_force_n=3.3, max_rate_n_per_s=200.0)
    out = [fs.shape([0, 0, 3.0], 0.001 * k) for k in range(1, 40)]
    steps = np.diff(np.r_[[[0.0, 0, 0]], np.array(out)], axis=0)
    # 1 ms between outputs (and FIRST_DT_S for the first) → at most 0.2 N per step
    assert FIRST_DT_S == 1e-3
    assert np.all(np.linalg.norm(steps, axis=1) <= 0.2 + 1e-12)
    assert out[-1][2] == pytest.approx(3.0)                        # the target is reached
    assert fs.rate_limited > 0
    # a pause does not license a jump: after 1 s the step is still capped at MAX_DT_S
    out = fs.shape([0, 0, -3.0], 0.039 + 1.0)
    assert abs(out[2] - 3.0) <= 200.0 * MAX_DT_S + 1e-12


def test_force_scale_and_zeroing():
    fs = ForceShaper(force_scale=0.5, max_force_n=3.3, max_rate_n_per_s=1e9)
    np.testing.assert_allclose(fs.shape([1.0, -2.0, 0.0], 0.01), [0.5, -1.0, 0.0])
    assert fs.zero(0.02) == (0.0, 0.0, 0.0)
    slow = ForceShaper(max_force_n=3.3, max_rate_n_per_s=100.0)
    slow.shape([0, 0, 3.0], 0.0)
    slow.zero(0.5)                                                  # zero is immediate ...
    assert slow.shape([0, 0, 3.0], 0.6) == pytest.approx((0, 0, 0.1))   # ... and ramps up again
    np.testing.assert_allclose(fs.shape([float("nan"), 0, 0], 0.03), [0, 0, 0])


# ----------------------------------------------------------------------------- pose guard
def test_nonfinite_poses_are_rejected():
    g = PoseGuard(max_speed_mps=2.0)
    assert g.check([0, 0, 0], [0, 0, 0, 1], 0.0, 0.0) is None
    assert g.check([math.nan, 0, 0], [0, 0, 0, 1], 0.0, 0.001) == NONFINITE
    assert g.check([0, 0, 0], [0, 0, math.inf, 1], 0.0, 0.002) == NONFINITE
    assert g.rejected[NONFINITE] == 2 and g.accepted == 1


def test_jumps_faster_than_max_speed_are_rejected_by_stamp_then_reacquired():
    g = PoseGuard(max_speed_mps=2.0)
    q = [0, 0, 0, 1]
    assert g.check([0, 0, 0], q, 10.000, 0.0) is None
    assert g.check([0.001, 0, 0], q, 10.001, 0.0) is None          # 1 m/s
    assert g.check([0.101, 0, 0], q, 10.002, 0.0) == JUMP          # 100 m/s
    assert g.check([0.002, 0, 0], q, 10.003, 0.0) is None          # reference is the last accepted
    assert g.check([0.5, 0, 0], q, 10.004, 0.0) == JUMP
    assert g.check([0.5, 0, 0], q, 10.5, 0.0) is None               # 0.498 m in 0.497 s: plausible again
    assert g.rejected[JUMP] == 2


def test_jump_uses_receive_time_when_stamps_are_unset_with_a_1ms_floor():
    g = PoseGuard(max_speed_mps=2.0)
    q = [0, 0, 0, 1]
    assert g.check([0, 0, 0], q, 0.0, 1.0) is None
    assert g.check([0.0015, 0, 0], q, 0.0, 1.00001) is None         # bunched arrival: dt floored at 1 ms
    assert g.check([0.0100, 0, 0], q, 0.0, 1.00002) == JUMP
