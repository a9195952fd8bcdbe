"""What the hand feels, measured on synthetic traces with known answers (deform_sim_ros.bench.feel)."""
import math

import numpy as np
import pytest

from deform_sim_ros.bench import feel as F

H = 1e-3


def press_trace(seconds=3.0, hold=(1.0, 2.0), depth=4e-3, force=1.2):
    """A press sampled at 1 kHz: target depth ramps to ``depth`` by hold[0], holds to hold[1],
    ramps out; the tool follows the target; the force is ``force``·(δ/depth)^1.5 (N, along z)."""
    t = np.arange(1, int(seconds / H) + 1) * H
    a = np.clip(np.minimum(t / hold[0], (seconds - t) / (seconds - hold[1])), 0.0, 1.0)
    target = -2e-3 + a * (depth + 2e-3)
    d = target.copy()
    f = np.zeros((len(t), 3))
    inside = d > 0
    f[inside, 2] = force * (d[inside] / depth) ** 1.5
    return t, f, d, target


def reference(d, depth=4e-3, force=1.2):
    return np.where(d > 0, force * (np.maximum(d, 0) / depth) ** 1.5, 0.0)


def test_a_smooth_press_has_no_ripple_no_steps_and_follows_its_reference():
    t, f, d, tgt = press_trace()
    fe = F.measure(t, f, d, tgt, reference(d), energy=np.zeros(len(t)))
    assert fe.ripple_rel < 1e-6 and fe.hold_s == pytest.approx(0.8, abs=0.01)   # 1 s hold, first 0.2 s dropped
    assert fe.max_step_n < 0.01 and fe.transparency_rel < 1e-9 and fe.pop_through_s == 0.0
    assert F.stable(fe)


def test_a_buzz_in_the_hold_is_its_rms_over_the_mean():
    t, f, d, tgt = press_trace()
    hold = (t >= 1.0) & (t < 2.0)
    f[hold, 2] *= 1.0 + 0.05 * np.sin(2 * np.pi * 40.0 * t[hold])     # 5 % at 40 Hz
    fe = F.measure(t, f, d, tgt, reference(d))
    assert fe.ripple_rel == pytest.approx(0.05 / math.sqrt(2), rel=0.03)   # RMS of a sine: amplitude/√2
    assert F.stable(fe)                                                    # 3.5 %: felt, not a failure
    f[hold, 2] = 1.2 * (1.0 + 0.2 * np.sign(np.sin(2 * np.pi * 40.0 * t[hold])))   # chatter, 20 %
    assert not F.stable(F.measure(t, f, d, tgt, reference(d)))


def test_a_slow_drift_in_the_hold_is_not_ripple():
    t, f, d, tgt = press_trace()
    hold = (t >= 1.0) & (t < 2.0)
    f[hold, 2] *= 1.0 + 0.1 * (t[hold] - 1.0) ** 2                    # creep: 10 % over the hold, smooth
    assert F.measure(t, f, d, tgt, reference(d)).ripple_rel < 1e-3


def test_the_largest_step_counts_in_contact_only():
    t, f, d, tgt = press_trace()
    f[1500:, 2] += 0.3 * (d[1500:] > 0)                               # a 0.3 N kick in the hold
    fe = F.measure(t, f, d, tgt, reference(d))
    assert fe.max_step_n == pytest.approx(0.3, abs=0.01)
    assert not F.stable(F.measure(t, np.where(np.arange(len(t))[:, None] >= 1500, f + [0, 0, 0.4], f), d, tgt,
                                  reference(d)))      # 0.7 N: a kick
    t2, f2, d2, tgt2 = press_trace()
    d2[:], tgt2[:] = -0.01, -0.01                                      # out of contact everywhere
    f2[:] = 0.0
    assert F.measure(t2, f2, d2, tgt2, reference(d2)).max_step_n == 0.0


def test_transparency_is_the_rms_error_against_the_reference_over_the_mean():
    t, f, d, tgt = press_trace()
    fe = F.measure(t, 1.1 * f, d, tgt, reference(d))                 # 10 % too stiff everywhere
    inside = d > 0
    expected = math.sqrt(np.mean((0.1 * f[inside, 2]) ** 2)) / np.mean(1.1 * f[inside, 2])
    assert fe.transparency_rel == pytest.approx(expected, rel=1e-6)


def test_pop_through_is_the_time_deep_inside_without_the_force():
    t, f, d, tgt = press_trace()
    late = (t < 1.25) & (d > 0)
    f[late] = 0.0                                                      # the force arrives 0.25 s late
    fe = F.measure(t, f, d, tgt, reference(d))
    deep = late & (d > F.POP_DEPTH)
    assert fe.pop_through_s == pytest.approx(deep.sum() * H, abs=2 * H)
    assert fe.pop_through_s > 0.1
    f2 = press_trace()[1]
    f2[late] *= 0.5                                                    # half the force is not a pop-through
    assert F.measure(t, f2, d, tgt, reference(d)).pop_through_s == 0.0


def test_an_invalid_run_or_injected_energy_is_never_stable():
    t, f, d, tgt = press_trace()
    assert not F.stable(F.measure(t, f, d, tgt, reference(d)), valid=False)
    e = np.zeros(len(t))
    e[2000:] = -2 * F.ENERGY_TOL_J
    assert not F.stable(F.measure(t, f, d, tgt, reference(d), energy=e))


def test_saturation_is_applied_to_force_and_reference():
    t, f, d, tgt = press_trace(force=5.0)
    fe = F.measure(t, f, d, tgt, reference(d, force=5.0), f_max=3.3)
    assert fe.transparency_rel < 1e-9 and fe.mean_force_n <= 3.3 + 1e-12


def test_reference_force_interpolates_in_angle_and_depth():
    curves = [(0.0, [0.0, 1e-3], [0.0, 1.0]), (0.5, [0.0, 1e-3], [0.0, 0.5])]
    r = F.reference_force([5e-4, 5e-4, 1e-3, -1e-3], [0.0, 0.25, -0.5, 0.0], curves)
    assert r == pytest.approx([0.5, 0.375, 0.5, 0.0])


def test_sphere_depth_and_angle():
    x = np.array([[0.0, 0.0, 0.105], [0.105 * math.sin(0.3), 0.0, 0.105 * math.cos(0.3)]])
    assert F.sphere_depth(x, (0, 0, 0), 0.1, 0.01) == pytest.approx([5e-3, 5e-3])
    assert F.sphere_angle(x, (0, 0, 0)) == pytest.approx([0.0, 0.3])


def test_bad_traces_are_refused():
    with pytest.raises(ValueError, match="one row per sample"):
        F.measure(np.arange(10) * H, np.zeros((10, 3)), np.zeros(9), np.zeros(10), np.zeros(10))


def test_the_quasi_static_curve_is_the_force_the_body_holds_at_rest():
    """sphere_fem pressed at its top: zero above the surface, growing like Hertz's δ^1.5 between
    1 and 4 mm (the exponent from the curve itself within 0.15), and at each depth what the body
    settles to when the tool is simply held there (a second, independent hold)."""
    from deform_sim_ros.core.simulation import Simulation
    d, f = F.quasi_static_curve("sphere_fem", [0.0, 1e-3, 4e-3])
    assert f[0] == pytest.approx(0.0, abs=1e-6) and f[1] > 0.05 and f[2] > f[1]
    assert math.log(f[2] / f[1]) / math.log(4.0) == pytest.approx(1.5, abs=0.15)
    sim = Simulation("sphere_fem")
    top = float(sim.rest_positions[:, 2].max()) + float(sim.scene.contact.probe_radius)
    n = 600
    for k in range(n):                                                 # a slower press to 4 mm, held 0.6 s
        sim.set_probe((0.0, 0.0, top - 4e-3 * min(1.0, (k + 1) / 300)))
        sim.step()
    held = []
    for _ in range(300):
        sim.step()
        held.append(float(np.linalg.norm(sim.probe_force)))
    assert np.mean(held[-100:]) == pytest.approx(f[2], rel=0.03)
