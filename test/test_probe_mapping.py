"""Teleoperation maths of probe_node, without a ROS graph: mapping, clutch, force shaping, guards."""
import math

import numpy as np
import pytest

from deform_sim_ros.ros.feedback import FIRST_DT_S, MAX_DT_S, ForceShaper
from deform_sim_ros.ros.pose_guard import (FIRST, FRAME, GAP, JUMP, MAX_DT_S, NONFINITE,
                                          QUATERNION, REACQUIRE, PoseGuard)
from deform_sim_ros.ros.quiet_log import QuietLog
from deform_sim_ros.ros.reacquire import CATCH_M, Reacquisition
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
Q = (0.0, 0.0, 0.0, 1.0)


def _stream(g, positions, t0, dt=1e-3, frame="device"):
    """Feed positions at receive times t0, t0 + dt, ...; the (published, reason) of each."""
    return [g.filter(p, Q, t0 + i * dt, frame) for i, p in enumerate(positions)]


def test_nonfinite_poses_are_rejected():
    g = PoseGuard(max_speed_mps=2.0)
    assert g.filter([0, 0, 0], Q, 0.0) == ((0.0, 0.0, 0.0), FIRST)
    assert g.filter([math.nan, 0, 0], Q, 0.001) == (None, NONFINITE)
    assert g.filter([0, 0, 0], [0, 0, math.inf, 1], 0.002) == (None, NONFINITE)
    assert g.rejected[NONFINITE] == 2 and g.reacquired == 1


@pytest.mark.parametrize("q", [(1e300, 0.0, 0.0, 0.0), (0.0, 0.0, 0.0, 0.0), (0.0, 0.0, 0.0, 2.0),
                               (1e-300, 0.0, 0.0, 1e-300)])
def test_a_quaternion_that_is_not_unit_is_rejected(q):
    g = PoseGuard()
    assert g.filter([0, 0, 0], Q, 0.0)[1] == FIRST
    assert g.filter([0, 0, 0], q, 0.001) == (None, QUATERNION)
    assert g.new_cause
    assert g.filter([0, 0, 0], (0.0, 0.0, math.sqrt(0.5), math.sqrt(0.5)), 0.002)[1] is None


def test_a_wrong_frame_is_rejected_and_each_frame_id_is_a_new_cause_once():
    g = PoseGuard(frame_id="device")
    assert g.filter([0, 0, 0], Q, 0.0, "device")[1] == FIRST
    assert g.filter([0, 0, 0], Q, 0.001, "")[1] is None              # an empty frame id is taken as the device's
    assert g.filter([0, 0, 0], Q, 0.002, "world") == (None, FRAME) and g.new_cause
    assert g.filter([0, 0, 0], Q, 0.003, "world") == (None, FRAME) and not g.new_cause
    assert g.filter([0, 0, 0], Q, 0.004, "map") == (None, FRAME) and g.new_cause
    assert g.rejected[FRAME] == 3


def test_speed_is_measured_by_receive_time_with_a_1ms_floor():
    g = PoseGuard(max_speed_mps=2.0)
    assert g.filter([0, 0, 0], Q, 1.0)[1] == FIRST
    assert g.filter([0.0015, 0, 0], Q, 1.00001)[1] is None          # bunched arrival: dt floored at 1 ms
    assert g.filter([0.0100, 0, 0], Q, 1.00002) == (None, JUMP)
    assert g.filter([0.0030, 0, 0], Q, 1.00202)[1] is None          # 1.5 mm in 2 ms from the last taken
    assert g.last_speed == pytest.approx(0.0015 / 0.00201)


def test_teleport_path_1_a_far_future_stamp_licenses_nothing():
    # the old guard took Δt from the header stamps: a stamp 1000 s ahead passed any jump. The
    # guard no longer sees stamps; a 0.5 m step 1 ms after the last pose is a jump.
    g = PoseGuard(max_speed_mps=2.0, reacquire_hold_s=0.1)
    _stream(g, [(0.0, 0.0, 0.1)] * 10, 0.0)
    assert g.filter((0.5, 0.0, 0.1), Q, 0.010) == (None, JUMP)


def test_teleport_path_2_a_silence_licenses_at_most_a_max_dt_step():
    g = PoseGuard(max_speed_mps=2.0, reacquire_hold_s=0.1)
    _stream(g, [(0.0, 0.0, 0.1)] * 10, 0.0)
    # 1 s of silence, then 1.9 m away: the old guard took it (1.9 m < 2 m/s · 1 s)
    assert g.filter((1.9, 0.0, 0.1), Q, 1.009) == (None, JUMP)
    # a step the device could make in MAX_DT_S is still followed after a silence
    g2 = PoseGuard(max_speed_mps=2.0)
    _stream(g2, [(0.0, 0.0, 0.1)] * 10, 0.0)
    assert g2.filter((2.0 * MAX_DT_S * 0.99, 0.0, 0.1), Q, 1.009)[1] is None
    assert g2.filter((2.0 * MAX_DT_S * 2.1, 0.0, 0.1), Q, 2.0)[1] == JUMP


def test_teleport_path_3_a_sustained_offset_is_handed_to_reacquisition_after_the_hold_and_so_is_the_jump_back():
    hold = 0.1
    g = PoseGuard(max_speed_mps=2.0, reacquire_hold_s=hold)
    _stream(g, [(0.0, 0.0, 0.1)] * 10, 0.0)
    far = (0.3, 0.0, 0.1)
    out = _stream(g, [far] * 300, 0.010)                             # the sender stays 0.3 m away
    held = [r for p, r in out[:int(hold / 1e-3)]]
    assert held and all(r == JUMP for r in held)                     # the probe holds first ...
    i_re = next(i for i, (p, r) in enumerate(out) if r == REACQUIRE)
    assert i_re * 1e-3 == pytest.approx(hold, abs=2e-3) and out[i_re][0] == far   # ... then re-acquires
    assert all(r is None for _, r in out[i_re + 1:]) and not g.reacquiring      # and follows it
    back = _stream(g, [(0.0, 0.0, 0.1)] * 300, 0.5)                 # the jump back is an offset like any other
    assert back[0] == (None, JUMP) and any(r == REACQUIRE for _, r in back)


def test_a_single_glitch_moves_nothing_and_the_stream_resumes():
    g = PoseGuard(max_speed_mps=2.0, reacquire_hold_s=0.1)
    _stream(g, [(0.0, 0.0, 0.1)] * 10, 0.0)
    assert g.filter((0.5, 0.0, 0.1), Q, 0.010) == (None, JUMP) and g.new_cause
    assert g.filter((0.5, 0.0, 0.1), Q, 0.011) == (None, JUMP) and not g.new_cause
    assert g.filter((0.0005, 0.0, 0.1), Q, 0.012) == ((0.0005, 0.0, 0.1), None)
    assert not g.reacquiring and g.rejected[JUMP] == 2


def test_the_first_pose_after_a_gap_is_a_reacquisition_whatever_the_distance():
    g = PoseGuard(max_speed_mps=2.0, gap_s=0.1)
    _stream(g, [(0.0, 0.0, 0.1)] * 10, 0.0)
    assert g.filter((0.0005, 0.0, 0.1), Q, 0.2) == ((0.0005, 0.0, 0.1), GAP)   # near: still a re-acquisition
    assert g.filter((0.3, 0.0, 0.1), Q, 0.5) == ((0.3, 0.0, 0.1), GAP)         # far: not a rejected jump
    assert g.filter((0.3, 0.0, 0.1), Q, 0.501)[1] is None


def test_jump_warnings_are_rate_limited_under_an_alternating_stream():
    # the case: a square wave between two poses 5 mm apart every 10 ms opened a new jump
    # episode each time and logged 291 lines in one second. probe_node logs each rejection through
    # its QuietLog (cause rejected_<reason>): here the same pair, on the stream's own clock.
    g = PoseGuard(max_speed_mps=0.1, reacquire_hold_s=0.1)
    clock = [0.0]

    class Lines(list):
        def warning(self, text):
            self.append((clock[0], text))

    lines = Lines()
    log = QuietLog(lines, clock=lambda: clock[0])
    for k in range(3000):                                            # 3 s at 1 kHz
        clock[0] = k * 1e-3
        p, r = g.filter((0.0, 0.0, 0.1 + (0.005 if (k // 10) % 2 else 0.0)), Q, clock[0])
        if p is None:
            log.warning(f"rejected_{r}", f"rejected ({r})")
    assert g.rejected[JUMP] > 500
    times = [t for t, _ in lines]
    assert 2 <= len(lines) <= 3 and all(b - a >= 1.0 for a, b in zip(times, times[1:]))   # ≤ 1 a second
    assert log.count("rejected_jump") == g.rejected[JUMP]          # every one counted for /diagnostics
    assert "more of this (rejected_jump)" in lines[1][1]            # a later line carries the count


# ----------------------------------------------------------------------------- re-acquisition
def _reacquire(r, device, t0=0.0, dt=1e-3, n=2000):
    """The probe positions for device(i) at t0 + (i + 1)·dt, i < n."""
    return np.array([r.follow(device(i), t0 + (i + 1) * dt) for i in range(n)])


def test_reacquisition_is_the_critically_damped_approach_without_overshoot():
    tau = 0.05
    r = Reacquisition(time_constant_s=tau, max_speed_mps=100.0)      # speed bound out of the way
    r.start((0.0, 0.0, 0.13), (0.0, 0.0, 0.10), 0.0)                 # 3 cm above a still device
    z = _reacquire(r, lambda i: (0.0, 0.0, 0.10))[:, 2]
    t = (np.arange(len(z)) + 1) * 1e-3
    w = 1.0 / tau
    exact = 0.10 + 0.03 * (1 + w * t) * np.exp(-w * t)
    caught = np.argmax(z == 0.10)
    assert caught > 0 and np.allclose(z[:caught], exact[:caught], atol=1e-12)   # e₀(1 + ωt)e^{−ωt}, exactly
    assert np.all(np.diff(z) <= 0) and z.min() == 0.10              # monotone, never past the device
    assert 0.03 * (1 + w * t[caught - 1]) * np.exp(-w * t[caught - 1]) <= CATCH_M * 1.5
    assert not r.active


def test_reacquisition_bounds_the_offset_speed_and_passes_the_device_motion_through():
    r = Reacquisition(time_constant_s=0.05, max_speed_mps=0.1)
    r.start((0.0, 0.0, 0.13), (0.0, 0.0, 0.10), 0.0)
    v_dev = 0.02                                                     # the device moves sideways at 2 cm/s
    p = _reacquire(r, lambda i: (v_dev * (i + 1) * 1e-3, 0.0, 0.10))
    dz = np.diff(np.r_[0.13, p[:, 2]])
    assert np.abs(dz).max() <= 0.1 * 1e-3 + 1e-12                    # offset closes at ≤ 0.1 m/s
    assert np.abs(dz).max() >= 0.099e-3                              # and the bound is what limits it
    assert np.allclose(np.diff(p[:, 0]), v_dev * 1e-3)              # the device's motion at once, all along
    assert p[-1, 2] == 0.10 and not r.active                         # caught up within 2 s
    # a silence does not speed it up: each update is capped at MAX_DT_S
    r.start((0.0, 0.0, 0.13), (0.0, 0.0, 0.10), 10.0)
    a = r.follow((0.0, 0.0, 0.10), 15.0)
    assert 0.13 - a[2] <= 0.1 * 0.01 + 1e-12


def test_reacquisition_refuses_bad_limits_and_ignores_a_null_offset():
    with pytest.raises(ValueError, match="max_speed_mps"):
        Reacquisition(max_speed_mps=0.0)
    with pytest.raises(ValueError, match="time_constant_s"):
        Reacquisition(time_constant_s=math.nan)
    r = Reacquisition()
    r.start((0.1, 0.0, 0.0), (0.1, 0.0, 0.0), 0.0)
    assert not r.active and r.follow((0.2, 0.0, 0.0), 0.001) == (0.2, 0.0, 0.0)


def test_guard_rejects_bad_configuration():
    with pytest.raises(ValueError, match="reacquire_hold_s"):
        PoseGuard(reacquire_hold_s=-1.0)
    with pytest.raises(ValueError, match="max_speed_mps"):
        PoseGuard(max_speed_mps=math.nan)


def test_reacquisition_steps_by_the_device_clock_bounded_by_the_receive_clock():
    # poses stamped 1 ms apart arrive bunched (5 at once after a 5 ms stall): each still advances
    # one device tick, so the force changes by the same small step per tick
    r = Reacquisition(time_constant_s=0.05, max_speed_mps=0.1)
    r.start((0.0, 0.0, 0.13), (0.0, 0.0, 0.10), 0.0, 0.0)
    z = [r.follow((0.0, 0.0, 0.10), 0.005, k * 1e-3)[2] for k in range(1, 6)]      # all received at 5 ms
    ref = Reacquisition(time_constant_s=0.05, max_speed_mps=0.1)
    ref.start((0.0, 0.0, 0.13), (0.0, 0.0, 0.10), 0.0, 0.0)
    assert z == [ref.follow((0.0, 0.0, 0.10), k * 1e-3, k * 1e-3)[2] for k in range(1, 6)]   # as if received on time
    # a stamp far in the future licenses nothing: the receive clock (≥ 1 ms floor) bounds the step
    a = r.follow((0.0, 0.0, 0.10), 0.006, 1000.0)[2]
    assert z[-1] - a <= 0.1 * 1e-3 + 1e-12
    # stamps that do not advance (a sender that does not stamp): the receive clock alone
    r.start((0.0, 0.0, 0.13), (0.0, 0.0, 0.10), 1.0, 0.0)
    b = r.follow((0.0, 0.0, 0.10), 1.002, 0.0)[2]
    assert 0.0 < 0.13 - b <= 0.1 * 2e-3 + 1e-12
