"""The device-side local contact model: the simulation's force where the simulation computed it,
a stiffer push deeper, never a pull, nothing when stale — and, rendered a few steps late, within
5 % of the simulation's force at the same instant over a press and a stroke."""
import numpy as np
import pytest

from deform_sim_ros.bench.local_model import run
from deform_sim_ros.ros.local_model import LocalContactModel


def model_at(depth=0.002, f=0.5):
    m = LocalContactModel(depth_max=0.01)
    m.update(1.0, True, [0.0, 0.0, 1.0], depth, [0.0, 0.0, f], [0.0, 0.0, 0.108])
    return m


def test_at_the_simulated_pose_it_is_the_simulations_force():
    m = model_at()
    np.testing.assert_array_equal(m.render(1.0005, [0.0, 0.0, 0.108]), [0.0, 0.0, 0.5])


def test_deeper_pushes_harder_along_the_power_law_and_it_never_pulls():
    m = model_at()
    k = 0.5 / 0.002                                           # F = K δ^p, p = 1: K in N/m
    np.testing.assert_allclose(m.render(1.0, [0.0, 0.0, 0.1079]), [0.0, 0.0, 0.5 + k * 1e-4])
    m15 = LocalContactModel(depth_max=0.01, exponent=1.5)
    m15.update(1.0, True, [0.0, 0.0, 1.0], 0.002, [0.0, 0.0, 0.5], [0.0, 0.0, 0.108])
    np.testing.assert_allclose(m15.render(1.0, [0.0, 0.0, 0.1079])[2], 0.5 * (0.0021 / 0.002) ** 1.5)
    assert m.render(1.0, [0.0, 0.0, 0.2])[2] == 0.0            # withdrawn beyond the proxy depth: zero
    assert m.render(1.0, [0.0, 0.0, 0.0])[2] <= k * 0.01 + 1e-12   # capped at depth_max


def test_out_of_contact_it_renders_the_touch_before_the_simulation_sees_it():
    m = model_at()                                            # K measured: 250 N/m
    m.update(1.001, False, [0.0, 0.0, 1.0], -0.003, [0.0, 0.0, 0.0], [0.0, 0.0, 0.113])   # 3 mm clear
    assert np.all(m.render(1.0015, [0.0, 0.0, 0.112]) == 0.0)   # still 2 mm clear
    f = m.render(1.0015, [0.0, 0.0, 0.113 - 0.0035])           # 0.5 mm in
    np.testing.assert_allclose(f, [0.0, 0.0, 250.0 * 0.0005])


def test_depth_grows_no_faster_than_the_proxy_may():
    m = LocalContactModel(depth_max=0.01, v_max=0.5)
    m.update(1.0, True, [0.0, 0.0, 1.0], 0.002, [0.0, 0.0, 0.5], [0.0, 0.0, 0.108])
    jump = [0.0, 0.0, 0.108 - 0.005]                          # 5 mm deeper at once
    np.testing.assert_allclose(m.render(1.0, jump)[2], 250.0 * (0.002 + 0.5 * 1e-3))   # one step: 0.5 mm
    np.testing.assert_allclose(m.render(1.004, jump)[2], 250.0 * (0.002 + 0.5 * 5e-3))  # 2.5 mm after 4 ms
    assert m.render(1.0, [0.0, 0.0, 0.2])[2] == 0.0           # withdrawal is immediate


def test_a_non_finite_update_renders_zero():
    m = model_at()
    m.update(1.001, True, [0.0, 0.0, 1.0], 0.002, [np.nan, 0.0, 0.5], [0.0, 0.0, 0.108])
    assert np.all(m.render(1.001, [0.0, 0.0, 0.108]) == 0.0)


def test_a_stale_or_contactless_update_renders_no_push():
    m = model_at()
    assert np.all(m.render(1.2, [0.0, 0.0, 0.108]) == 0.0)    # 0.2 s old > stale_s
    m.update(2.0, False, [0, 0, 0], 0.0, [0.0, 0.0, 0.0], [0.0, 0.0, 0.2])
    assert np.all(m.render(2.001, [0.0, 0.0, 0.1]) == 0.0)


def test_bad_settings_are_refused():
    with pytest.raises(ValueError, match="k_max"):
        LocalContactModel(k_max=0.0)


@pytest.mark.parametrize("kind", ["press", "stroke"])
def test_rendered_late_it_stays_within_5_percent_of_the_simulation(kind):
    r = run("sphere_fem", kind, lag=2, seconds=1.5)           # 2 ms of transport and physics
    assert r["rms_local"] <= 0.05 * r["peak"], r
    late = run("sphere_fem", kind, lag=10, seconds=1.5)       # a physics 10× slower than the device
    assert late["rms_local"] < late["rms_hold"]               # the model beats holding the last force


def test_a_cloth_contact_has_no_depth_and_holds_the_simulations_force():
    m = LocalContactModel()
    m.update(1.0, True, [0.0, 0.6, 0.8], 0.0, [0.0, 0.3, 0.4], [0.1, 0.0, 0.7])   # open body: δ = 0
    np.testing.assert_array_equal(m.render(1.001, [0.1, 0.0, 0.7]), [0.0, 0.3, 0.4])
    np.testing.assert_array_equal(m.render(1.001, [0.1, 0.001, 0.7]), [0.0, 0.3, 0.4])


def test_the_simulations_contact_info_gives_the_clearance_before_the_touch():
    from deform_sim_ros.core import Simulation, load_scene

    sim = Simulation(load_scene("sphere_fem"))
    sim.set_probe([0.0, 0.0, 0.1 + 0.01 + 0.003])              # 3 mm above the top
    sim.step(2)
    active, n, depth, f = sim.contact_info()
    assert not active and np.all(f == 0.0)
    np.testing.assert_allclose(n, [0.0, 0.0, 1.0], atol=0.05)
    assert -0.0035 < depth < -0.0025, depth                  # minus the clearance from the tangent plane
