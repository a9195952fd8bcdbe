"""Controllers that keep a delayed haptic loop passive without chattering, and the operator-side
contact model of model-mediated teleoperation (ros/passivity.py, ros/local_model.py), checked on
closed forms, on the 1-D delayed wall of test_passivity and on the bench's ROS-free loop."""
import math

import numpy as np
import pytest
from test_passivity import ALPHA_MAX, DT, delayed_wall

from deform_sim_ros.ros.local_model import MediatedContactModel, surface_prior
from deform_sim_ros.ros.passivity import (CONTROLLERS, EnergyFollowingController, PassivityController,
                                          make_controller)


def test_energy_following_stays_idle_on_a_passive_port():
    pc = EnergyFollowingController(DT, alpha_max=ALPHA_MAX)
    x, v, f = delayed_wall(0.0, pc)
    assert pc.dissipated < 1e-4 and np.sqrt(np.mean(v[-1000:] ** 2)) < 1e-3


def test_energy_following_does_not_chatter_where_tdpa_does():
    """10 ms one way: TDPA switches α between 0 and its maximum (1 % of its samples step by more
    than 0.5 N); the energy-following controller damps continuously (its 99th percentile step
    is below 0.05 N) and both keep the hand from shaking."""
    steps = {}
    for name, pc in (("tdpa", PassivityController(DT, alpha_max=ALPHA_MAX)),
                     ("er", EnergyFollowingController(DT, alpha_max=ALPHA_MAX))):
        x, v, f = delayed_wall(0.01, pc)
        assert np.sqrt(np.mean(v[-1000:] ** 2)) < 0.02
        steps[name] = np.percentile(np.abs(np.diff(f)), 99)
    assert steps["tdpa"] > 0.5 and steps["er"] < 0.05


@pytest.mark.parametrize("one_way", [0.05, 0.1, 0.2])
def test_energy_following_settles_a_delayed_wall_with_bounded_energy(one_way):
    pc = EnergyFollowingController(DT, alpha_max=ALPHA_MAX)
    x, v, f = delayed_wall(one_way, pc)
    assert np.sqrt(np.mean(v[-1000:] ** 2)) < 0.02 and pc.energy_min >= -0.02
    assert pc.e_in >= 0 and pc.e_out >= 0 and pc.energy == pytest.approx(pc.e_in - pc.e_out)


def test_make_controller_names_and_refusals():
    assert set(CONTROLLERS) == {"none", "tdpa", "tdpa_er"}
    assert not make_controller("none", DT).enabled
    assert isinstance(make_controller("tdpa_er", DT), EnergyFollowingController)
    assert make_controller("tdpa", DT, mass_kg=0.045).alpha_max == pytest.approx(45.0)
    with pytest.raises(ValueError, match="controller"):
        make_controller("wave", DT)
    with pytest.raises(ValueError, match="tau"):
        EnergyFollowingController(DT, tau=0.0)


# ------------------------------------------------------------------ the mediated contact model
R = 0.11          # m: radius of the surface of tool centres of a sphere (0.1 m body, 1 cm tool)


def sphere_update(m, t, angle, depth, k=6000.0):
    """Feed ``m`` the simulation's answer for a tool at polar ``angle`` (x–z plane), ``depth``
    below the rest surface of a sphere at the origin with a Hertz law K δ^1.5."""
    n = np.array([math.sin(angle), 0.0, math.cos(angle)])
    x0 = (R - depth) * n
    f = k * max(depth, 0.0) ** 1.5 * n
    m.update(t, depth > 0, n, depth, f, x0)


def test_the_mediated_model_learns_the_curvature_and_the_hertz_law():
    m = MediatedContactModel(prior_stiffness=1000.0)
    for i in range(600):                                        # a stroke over 0.3 rad at 3 mm
        sphere_update(m, i * 1e-3, 0.3 * i / 600, 3e-3)
    assert m.rho == pytest.approx(R, rel=0.05) and m.stiffness == pytest.approx(6000.0, rel=0.02)
    n = np.array([math.sin(0.5), 0.0, math.cos(0.5)])           # further along, deeper: not yet seen
    f = m.render(0.6, (R - 5e-3) * n)
    assert np.linalg.norm(f) == pytest.approx(6000.0 * 5e-3 ** 1.5, rel=0.1)
    assert float(f @ n) / np.linalg.norm(f) > 0.99              # along the sphere's normal there


def test_late_corrections_drift_at_most_df_max_per_update():
    m = MediatedContactModel(df_max=0.05)
    x = (R - 3e-3) * np.array([0.0, 0.0, 1.0])
    for i in range(300):
        sphere_update(m, i * 1e-3, 0.0, 3e-3)
        f_prev = np.linalg.norm(m.render(i * 1e-3, x))
    forces = []
    for i in range(300, 600):                                   # the body turns twice as stiff
        sphere_update(m, i * 1e-3, 0.0, 3e-3, k=12000.0)
        forces.append(np.linalg.norm(m.render(i * 1e-3, x)))
    steps = np.abs(np.diff([f_prev, *forces]))
    assert steps.max() <= 0.05 + 1e-9
    assert forces[-1] == pytest.approx(12000.0 * 3e-3 ** 1.5, rel=0.02)   # ... and gets there


def test_a_first_surface_arriving_with_the_tool_inside_is_not_a_kick():
    m = MediatedContactModel(df_max=0.05)
    x = (R - 6e-3) * np.array([0.0, 0.0, 1.0])                  # the device is already 6 mm in
    assert np.linalg.norm(m.render(0.0, x)) == 0.0
    sphere_update(m, 0.0, 0.0, -5e-3)                           # a late answer: the tool still outside
    f = [np.linalg.norm(m.render(0.0, x))]
    for i in range(1, 400):
        sphere_update(m, i * 1e-3, 0.0, 6e-3)
        f.append(np.linalg.norm(m.render(i * 1e-3, x)))
    assert f[0] == pytest.approx(0.0, abs=1e-9) and np.abs(np.diff(f)).max() <= 0.05 + 1e-9
    assert f[-1] == pytest.approx(6000.0 * 6e-3 ** 1.5, rel=0.02)


def test_a_stale_or_broken_mediated_model_renders_zero():
    m = MediatedContactModel(stale_s=0.1)
    sphere_update(m, 0.0, 0.0, 3e-3)
    x = (R - 3e-3) * np.array([0.0, 0.0, 1.0])
    assert np.linalg.norm(m.render(0.05, x)) > 0
    assert np.linalg.norm(m.render(0.2, x)) == 0.0
    m.update(0.06, True, (np.nan, 0, 1), 3e-3, (0, 0, 1), (0, 0, 0.1))       # ignored
    assert np.isfinite(m.render(0.07, x)).all()
    with pytest.raises(ValueError, match="df_max"):
        MediatedContactModel(df_max=0.0)


def on_sphere(angle, depth, radius=R):
    """A tool centre at polar ``angle`` (x–z plane), ``depth`` inside the sphere of tool centres."""
    return (radius - depth) * np.array([math.sin(angle), 0.0, math.cos(angle)])


def test_the_prior_renders_the_first_touch_before_any_surface_update():
    """The rest surface known before contact (deformable/scene): the first touch anywhere on it is
    felt at once with the prior's law, along the sphere's normal, once the simulation answers."""
    m = MediatedContactModel(prior_stiffness=6000.0, stale_s=0.5)
    assert m.set_prior((0.0, 0.0, 0.0), R)
    x = on_sphere(0.4, 4e-3)
    assert np.linalg.norm(m.render(0.0, x)) == 0.0                  # the simulation not heard yet
    m.alive(0.0)                                                    # a wrench: sim_node is there
    f = m.render(0.01, x)
    assert np.linalg.norm(f) == pytest.approx(6000.0 * 4e-3 ** 1.5, rel=1e-9)
    assert float(f @ x) / (np.linalg.norm(f) * np.linalg.norm(x)) == pytest.approx(1.0)
    assert np.linalg.norm(m.render(0.02, on_sphere(0.4, -1e-3))) == 0.0     # outside: nothing
    assert np.linalg.norm(m.render(0.6, x)) == 0.0                  # silent for stale_s: zero


def test_updates_correct_a_wrong_prior_without_a_step():
    """A prior 2 mm too large and half as stiff, the device held 3 mm inside the true surface:
    the updates drift the model to the truth by at most df_max per update, and re-expressing the
    sphere where the update is never moves the force by itself."""
    m = MediatedContactModel(prior_stiffness=3000.0, df_max=0.05)
    m.set_prior((0.0, 0.0, 0.0), R + 2e-3)
    x = on_sphere(0.3, 3e-3)
    m.alive(0.0)
    forces = [np.linalg.norm(m.render(0.0, x))]
    assert forces[0] == pytest.approx(3000.0 * 5e-3 ** 1.5)
    for i in range(1, 800):
        sphere_update(m, i * 1e-3, 0.3, 3e-3)
        forces.append(np.linalg.norm(m.render(i * 1e-3, x)))
    assert np.abs(np.diff(forces)).max() <= 0.05 + 1e-9
    assert forces[-1] == pytest.approx(6000.0 * 3e-3 ** 1.5, rel=0.02)
    assert m.depth_normal(x)[0] == pytest.approx(3e-3, abs=5e-5)   # the surface moved to where it is


def test_a_prior_arriving_with_the_tool_inside_starts_through_it():
    m = MediatedContactModel(df_max=0.05)
    x = on_sphere(0.0, 5e-3)
    m.alive(0.0)
    m.render(0.0, x)                                                # the device is 5 mm in already
    assert m.set_prior((0.0, 0.0, 0.0), R)
    f = [np.linalg.norm(m.render(0.0, x))]
    for i in range(1, 400):
        sphere_update(m, i * 1e-3, 0.0, 5e-3)
        f.append(np.linalg.norm(m.render(i * 1e-3, x)))
    assert f[0] == pytest.approx(0.0, abs=1e-12) and np.abs(np.diff(f)).max() <= 0.05 + 1e-9
    assert f[-1] == pytest.approx(6000.0 * 5e-3 ** 1.5, rel=0.02)


def test_a_prior_is_taken_only_before_the_first_surface_and_only_from_a_sphere():
    from deform_sim_ros.core.scene import load_scene
    m = MediatedContactModel()
    sphere_update(m, 0.0, 0.0, -2e-3)
    assert not m.set_prior((0.0, 0.0, 0.0), R) and m.prior is None
    assert not MediatedContactModel().set_prior((0.0, 0.0, math.nan), R)
    c, rho = surface_prior(load_scene("sphere_fem"))
    assert c == (0.0, 0.0, 0.0) and rho == pytest.approx(0.11)
    assert surface_prior(load_scene("sphere_fem"), probe_radius=0.02)[1] == pytest.approx(0.12)
    assert surface_prior(load_scene("flag")) is None                # a cloth: no rest surface to press
    from deform_sim_ros.core.scene import CONFIG_DIR, scene_from_dict, yaml_load
    coarse = yaml_load((CONFIG_DIR / "sphere_fem.yaml").read_text())
    coarse["body"]["level"] = 2                                     # faces 1.5 mm inside the sphere
    assert surface_prior(scene_from_dict(coarse)) is None           # ... the prior would press too early


def test_a_cloth_contact_is_held_as_the_tracking_model_holds_it():
    """An open body reports contact with no depth (n₀ the force's direction): the mediated model
    holds F₀ (capped at f_max) while that contact lasts and renders zero once it ends."""
    m = MediatedContactModel(f_max=50.0)
    m.update(0.0, True, (0.0, 1.0, 0.0), 0.0, (0.0, 0.7, 0.0), (0.0, 0.1, 0.7))
    assert tuple(m.render(0.001, (0.0, 0.3, 0.7))) == pytest.approx((0.0, 0.7, 0.0))
    m.update(0.002, True, (0.0, 1.0, 0.0), 0.0, (0.0, 80.0, 0.0), (0.0, 0.1, 0.7))
    assert tuple(m.render(0.003, (0.0, 0.1, 0.7))) == pytest.approx((0.0, 50.0, 0.0))
    m.update(0.004, False, (0.0, 0.0, 0.0), 0.0, (0.0, 0.0, 0.0), (0.0, 0.2, 0.7))
    assert tuple(m.render(0.005, (0.0, 0.1, 0.7))) == (0.0, 0.0, 0.0)


# ------------------------------------------------------------------ the bench's loop
def test_the_shipped_loop_feels_clean_on_sphere_fem_and_tdpa_chatters_through_a_delay():
    """One 4 s press on sphere_fem through the ROS-free loop (scripts/bench_teleop.py's parts):
    the shipped configuration (mediated model beside the device, tdpa_er) at zero delay meets the
    issue's 0–10 ms numbers — ripple ≤ 3 %, steps ≤ 0.1 N, transparency ≤ 10 %, no pop-through;
    TDPA at the device through a 10 ms link does not (force steps > 0.5 N)."""
    from deform_sim_ros.bench.feel import stable, trace_feel
    from deform_sim_ros.bench.teleop_loop import LoopConfig, run_loop
    from deform_sim_ros.core.simulation import Simulation

    curves = [(0.0, np.array([0.0, 1e-3, 2e-3, 3e-3, 4e-3, 6e-3]),      # sphere_fem's quasi-static
               np.array([0.0, 0.195, 0.549, 1.007, 1.547, 2.828]))]      # curve (feel.quasi_static_curve)
    sim = Simulation("sphere_fem")
    feel = {}
    for name, cfg in (("mmt", LoopConfig(controller="tdpa_er", network_at="sim", delay_ms=0.0, seconds=4.0)),
                      ("tdpa", LoopConfig(controller="tdpa", network_at="device", delay_ms=10.0, seconds=4.0))):
        out = run_loop(cfg, sim=sim)
        m = out["motion"]
        feel[name] = trace_feel(out["trace"], out["columns"], m.center, m.radius, m.probe_radius, curves, f_max=3.3)
    f = feel["mmt"]
    assert stable(f) and f.ripple_rel <= 0.03 and f.max_step_n <= 0.1 and f.transparency_rel <= 0.10
    assert f.pop_through_s == 0.0 and f.hold_s > 0.5
    assert feel["tdpa"].max_step_n > 0.5


def test_the_first_touch_at_200_ms_does_not_pop_through():
    """The shipped layout through a 200 ms link (jitter 20 %, loss 1 %): the stroke's first touch
    comes 0.37 s after the device starts, before the simulation's first surface report can have
    come back (2 × 200 ms); with the rest surface known beforehand it is felt at once — no time
    > 2 mm inside with < 10 % of the force — and without it, the tool goes in with no force."""
    from deform_sim_ros.bench.feel import trace_feel
    from deform_sim_ros.bench.teleop_loop import LoopConfig, run_loop
    from deform_sim_ros.core.simulation import Simulation

    curves = [(0.0, np.array([0.0, 1e-3, 2e-3, 3e-3, 4e-3, 6e-3]),
               np.array([0.0, 0.195, 0.549, 1.007, 1.547, 2.828]))]
    sim = Simulation("sphere_fem")
    pop = {}
    for prior in (True, False):
        cfg = LoopConfig(controller="tdpa_er", network_at="sim", delay_ms=200.0, motion="stroke", seconds=1.2,
                         mediated_prior=prior)
        out = run_loop(cfg, sim=sim)
        m = out["motion"]
        f = trace_feel(out["trace"], out["columns"], m.center, m.radius, m.probe_radius, curves, f_max=3.3)
        pop[prior] = f.pop_through_s
        if prior:
            assert f.contact_s > 0.5 and f.max_step_n <= 0.1 and f.energy_min_j >= -5e-3
    assert pop[True] == 0.0 and pop[False] > 0.05
