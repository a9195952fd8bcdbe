"""The compiled implicit Euler step (core/implicit_step.py): closed form, reference, stiff bodies, probe."""
import math

import numpy as np
import pytest

from deform_sim_ros.bench import scenes
from deform_sim_ros.core import Simulation, load_scene, scene_from_dict
from deform_sim_ros.core.integrators import ImplicitEulerReference

M, K = 0.01, 1.0        # kg, N/m: ω = 10 rad/s


def one_spring(dt, k=K, beta=0.0, c=0.0):
    """One free particle on a spring to a pinned one, 1 cm out along x (rest length 0.1 m)."""
    return Simulation(scene_from_dict({
        "body": {"shape": "grid", "rows": 1, "cols": 2, "spacing": 0.1},
        "model": {"type": "mass_spring", "particle_mass": M, "stiffness": k, "spring_damping": beta, "damping": c},
        "constraints": [{"pin": {"indices": [0]}}],
        "initial": {"vertex": 1, "radial_offset": 0.01},
        "integrator": {"method": "implicit_euler", "dt": dt}}))


@pytest.mark.parametrize("dt", [1e-3, 0.05, 0.1])
def test_a_spring_decays_by_the_closed_form_backward_euler_factor(dt):
    """Along the spring the system is linear: (u, w) ← T (u, w) per step with
    T = [[1, h], [−ω²h, 1 − ch]]⁻¹-form of backward Euler: w' = (w − ω²h u)/(1 + ch + ω²h²),
    u' = u + h w', so the amplitude shrinks by |λ| = 1/√(1 + ch + ω²h²) per step (c = 0)."""
    sim = one_spring(dt)
    if sim.rest_positions[1, 0] == sim.rest_positions[0, 0]:
        pytest.skip("grid along another axis")
    h, w2 = sim.h, K / M
    u = np.array([sim.positions[1, 0] - sim.rest_positions[1, 0], 0.0])
    T = np.array([[1.0 - h * h * w2 / (1 + h * h * w2), h / (1 + h * h * w2)],
                  [-w2 * h / (1 + h * h * w2), 1.0 / (1 + h * h * w2)]])
    for _ in range(20):
        u = T @ u
        sim.step(1)
        got = np.array([sim.positions[1, 0] - sim.rest_positions[1, 0], sim.velocities[1, 0]])
        np.testing.assert_allclose(got, u, rtol=1e-5, atol=1e-9 * 0.01)
    assert abs(np.linalg.eigvals(T)[0]) == pytest.approx(1.0 / math.sqrt(1.0 + w2 * h * h), rel=1e-12)


def _pair(scene, probe: bool):
    a, r = Simulation(scene), Simulation(scene)
    r._implicit = ImplicitEulerReference(r, r.h)
    if probe:
        for s in (a, r):
            s.set_probe(scenes.probe_press(s))
    return a, r


@pytest.mark.parametrize("name,probe", [("flag", False), ("flag", True), ("sphere", True)])
def test_the_compiled_step_agrees_with_the_python_reference(name, probe):
    sc = load_scene(name).with_integrator(method="implicit_euler", dt=1e-3, substeps=1, on_unstable="ignore")
    a, r = _pair(sc, probe)
    a.step(60)
    r.step(60)
    disp = float(np.max(np.abs(r.positions - r.rest_positions)))
    assert disp > 1e-6
    assert float(np.max(np.abs(a.positions - r.positions))) <= 1e-4 * disp
    assert float(np.max(np.abs(a.velocities - r.velocities))) <= 1e-4 * max(float(np.max(np.abs(r.velocities))), 1e-9)
    if probe:
        np.testing.assert_allclose(a.probe_force, r.probe_force, rtol=1e-4, atol=1e-9)
    assert a._implicit.unconverged == 0 and a._implicit.mean_iterations > 0


def test_a_very_stiff_flag_at_a_large_step_stays_bounded_and_comes_to_rest():
    sim = Simulation(scene_from_dict(scenes.flag(8, 10, stiffness=1e6, method="implicit_euler", dt=0.05)))
    sim.set_probe(scenes.probe_press(sim))
    sim.step(40)
    assert np.all(np.isfinite(sim.positions)) and sim.max_displacement() < 0.5
    sim.set_probe(None)
    sim.step(200)
    assert sim.kinetic_energy() < 1e-3


def test_a_stiff_sphere_at_a_large_step_is_stable():
    sim = Simulation(scene_from_dict(scenes.sphere(3, young=1e9, method="implicit_euler", dt=0.02)))
    sim.set_probe(scenes.probe_press(sim))
    sim.step(50)
    assert np.all(np.isfinite(sim.positions)) and sim.probe_force[2] > 0
    assert sim._implicit.unconverged == 0


def test_the_held_probe_force_matches_the_explicit_one_at_a_small_step():
    """The sphere pressed 3 mm and held (a cloth only swings away from a held probe: no force)."""
    forces = {}
    for m in ("symplectic_euler", "implicit_euler"):
        sim = Simulation(load_scene("sphere").with_integrator(method=m, dt=2.5e-4))
        sim.set_probe(scenes.probe_press(sim))
        sim.step(int(0.6 / sim.dt))            # settled against the held probe
        forces[m] = sim.probe_force
    assert np.linalg.norm(forces["implicit_euler"]) > 0
    np.testing.assert_allclose(forces["implicit_euler"], forces["symplectic_euler"], rtol=0.02,
                               atol=0.02 * np.linalg.norm(forces["symplectic_euler"]))
