"""Mass-spring model (paper eqs. 4–14): a spring's period, energy per integrator, damping, the flag."""
import math

import numpy as np
import pytest

from deform_sim_ros.core import Simulation, load_scene, scene_from_dict

K, M, L = 10.0, 0.1, 0.1          # N/m, kg, m  → ω = 10 rad/s


def one_spring(method="symplectic_euler", dt=1e-3, beta=0.0, amplitude=0.01, energy_guard=True):
    """One free particle on a spring to a pinned one, stretched by ``amplitude`` along x."""
    return Simulation(scene_from_dict({
        "body": {"shape": "grid", "rows": 1, "cols": 2, "spacing": L},
        "model": {"type": "mass_spring", "particle_mass": M, "stiffness": K, "spring_damping": beta},
        "constraints": [{"pin": {"indices": [0]}}],
        "initial": {"vertex": 1, "radial_offset": amplitude},
        "integrator": {"method": method, "dt": dt, "on_unstable": "ignore", "energy_guard": energy_guard}}))


def trace(sim, seconds):
    n = int(round(seconds / sim.dt))
    u, e = np.empty(n + 1), np.empty(n + 1)
    u[0], e[0] = sim.positions[1, 0] - L, sim.energy()
    for k in range(1, n + 1):
        sim.step(1)
        u[k], e[k] = sim.positions[1, 0] - L, sim.energy()
    return np.arange(n + 1) * sim.dt, u, e


def test_a_single_spring_oscillates_at_sqrt_k_over_m():
    t, u, _ = trace(one_spring(dt=1e-4), 5.0)
    up = np.flatnonzero((u[:-1] < 0) & (u[1:] >= 0))          # upward zero crossings
    tc = t[up] - u[up] * (t[up + 1] - t[up]) / (u[up + 1] - u[up])
    period = np.mean(np.diff(tc))
    assert period == pytest.approx(2 * math.pi / math.sqrt(K / M), rel=1e-3)


def test_energy_stays_bounded_under_symplectic_euler_and_grows_under_forward_euler():
    _, _, e_sym = trace(one_spring("symplectic_euler", dt=5e-3), 20.0)
    _, _, e_fwd = trace(one_spring("forward_euler", dt=5e-3, energy_guard=False), 20.0)
    assert np.max(np.abs(e_sym / e_sym[0] - 1)) < 0.03          # bounded oscillation ~ ωdt/2
    assert e_fwd[-1] / e_fwd[0] > 5.0                             # (1 + ω²dt²)^n growth
    assert np.all(np.diff(e_fwd[::200]) > 0)


def test_forward_euler_energy_growth_is_stopped_by_the_energy_guard():
    from deform_sim_ros.core import SimulationDiverged
    sim = one_spring("forward_euler", dt=5e-3)
    with pytest.raises(SimulationDiverged, match="energy grew"):
        sim.step(4000)
    assert sim.energy() < 20 * 0.5 * K * 0.01 ** 2          # restored to a good state


def test_forward_euler_on_an_undamped_body_warns_that_no_step_is_stable():
    sim = one_spring("forward_euler")
    sc = sim.scene.with_integrator(on_unstable="substep")
    assert any("no stable step" in w for w in Simulation(sc).warnings)


def test_a_damped_spring_decays_at_the_analytic_rate():
    beta = 0.2                                                    # N·s/m → decay rate β/(2m) = 1 /s
    t, u, _ = trace(one_spring("rk4", dt=1e-3, beta=beta), 4.0)
    peaks = np.flatnonzero((u[1:-1] > u[:-2]) & (u[1:-1] >= u[2:])) + 1
    rate = -np.polyfit(t[peaks], np.log(u[peaks]), 1)[0]
    assert rate == pytest.approx(beta / (2 * M), rel=0.01)


def test_rk4_and_implicit_euler_follow_the_spring():
    for method, tol in (("rk4", 1e-6), ("implicit_euler", 0.1)):
        t, u, _ = trace(one_spring(method, dt=1e-3), 1.0)
        exact = 0.01 * np.cos(10.0 * t)
        assert np.max(np.abs(u - exact)) < tol * 0.01 + 1e-9, method


def test_the_flag_hangs_below_its_pins_and_settles():
    sim = Simulation("flag")
    top = sim.rest_positions[sim.pinned, 2].max()
    sim.step(8000)
    ke = sim.kinetic_energy()
    sim.step(2000)
    x = sim.positions
    free = ~sim.pinned
    assert np.all(x[free, 2] < top + 1e-3)
    assert x[free, 2].mean() < sim.rest_positions[free, 2].mean() - 0.05   # it sagged
    assert sim.kinetic_energy() < 1e-4 and ke < 1e-3                       # and came to rest


def test_with_wind_the_flag_streams_downwind():
    still, windy = Simulation("flag"), Simulation("flag_wind")
    still.step(4000)
    windy.step(4000)
    wind = np.array(load_scene("flag_wind").forces.wind)
    free = ~windy.pinned
    d_still = (still.positions[free] - still.rest_positions[free]) @ wind / np.linalg.norm(wind)
    d_wind = (windy.positions[free] - windy.rest_positions[free]) @ wind / np.linalg.norm(wind)
    assert d_wind.mean() > d_still.mean() + 0.02
    assert windy.positions[free, 2].mean() > still.positions[free, 2].mean() + 0.05   # held up by the wind


def test_zero_relative_velocity_gives_zero_drag_not_nan():
    sc = scene_from_dict({"body": {"shape": "grid", "rows": 2, "cols": 2, "spacing": 0.1},
                          "model": {"type": "mass_spring", "particle_mass": 0.01, "stiffness": 10.0},
                          "forces": [{"drag": {"coefficient": 0.1, "wind": [0.0, 0.0, 0.0]}}]})
    sim = Simulation(sc)
    sim.step(10)
    assert np.all(np.isfinite(sim.positions)) and sim.kinetic_energy() == 0.0


def test_no_particle_ends_inside_the_pole_tolerance():
    sim = Simulation("flag")
    eps = sim.scene.pole.radius
    free = ~sim.pinned
    closest = np.inf
    for _ in range(3000):
        sim.step(1)
        d = np.hypot(sim.positions[free, 0], sim.positions[free, 1])
        closest = min(closest, d.min())
    assert closest >= eps - 1e-12
    assert closest < eps + 0.01     # the flag did come to the pole: the collider was exercised


def test_the_pole_reflects_the_normal_velocity_and_scales_the_tangential():
    from deform_sim_ros.core import kernels as kn
    sim = Simulation("flag")
    x = np.array([[0.005, 0.0, 0.0]])
    v = np.array([[-1.0, 0.5, 0.2]])
    kn.apply_colliders(x, v, np.array([1.0]), sim._prm, sim._flg)
    e, k, b = sim.scene.pole.radius, -sim.scene.pole.restitution, sim.scene.pole.friction
    np.testing.assert_allclose(x[0], [e, 0.0, 0.0])
    np.testing.assert_allclose(v[0], [k * -1.0, b * 0.5, b * 0.2])
