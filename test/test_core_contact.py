"""Probe contact: zero when away, opposing the press, growing with depth, continuous when sliding."""
import numpy as np
import pytest

from deform_sim_ros.core import SceneError, Simulation
from deform_sim_ros.core.contact import probe_force


@pytest.fixture(scope="module")
def sphere():
    return Simulation("sphere")


def press(sim, depth, ramp=200, hold=400):
    """Lower the tool onto the top of the sphere to ``depth`` (m) and average the last 100 steps."""
    sim.reset()
    r = sim.scene.body.radius + sim.scene.contact.probe_radius
    for k in range(1, ramp + 1):
        sim.set_probe([0.0, 0.0, r - depth * k / ramp])
        sim.step(1)
    sim.step(hold - 100)
    f = np.zeros(3)
    for _ in range(100):
        sim.step(1)
        f += sim.probe_force / 100
    return f


def test_a_probe_that_never_touches_gets_zero_wrench(sphere):
    np.testing.assert_array_equal(press(sphere, -0.001), 0.0)
    assert sphere.max_displacement() == 0.0


def test_pressing_the_sphere_gives_a_force_opposing_the_press_that_grows_with_depth(sphere):
    forces = [press(sphere, d) for d in (0.001, 0.003, 0.006, 0.01)]
    fz = [f[2] for f in forces]
    assert all(f > 0 for f in fz)                                  # pressing down (−z) → pushed up (+z)
    assert all(b > a for a, b in zip(fz, fz[1:]))
    for f in forces:
        assert np.hypot(f[0], f[1]) < 1e-6 * f[2]                  # along the press axis (symmetric cap)
    assert sphere.max_displacement() > 0.005                        # the body deformed under the tool


def test_contact_force_is_continuous_as_the_tool_slides_across_vertices_and_edges(sphere):
    x = np.array(sphere.rest_positions)
    R, r = sphere.scene.body.radius, sphere.scene.contact.probe_radius
    kc = sphere.scene.contact.stiffness
    # slide at 2 mm penetration along a great-circle arc through the top vertex, 20 µm a step,
    # crossing vertices, edges and face interiors
    angles = np.linspace(-0.15, 0.15, 1501)
    F = []
    for a in angles:
        direction = np.array([np.sin(a), 0.3 * np.sin(a), np.cos(a)])
        direction /= np.linalg.norm(direction)
        out, f = probe_force(x, sphere.faces, (R + r - 0.002) * direction, r, kc, closed=True)
        F.append(out)
    F = np.array(F)
    mag = np.linalg.norm(F, axis=1)
    assert mag.min() > 0.5 * mag.mean()
    jump = np.max(np.linalg.norm(np.diff(F, axis=0), axis=1))
    assert jump < 0.01 * mag.mean()                                  # no jumps between 20 µm steps
    # and the reaction on the body is the opposite of the probe's force
    np.testing.assert_allclose(f.sum(axis=0), -out, atol=1e-12)


def test_the_flag_can_be_pushed_from_either_side():
    sim = Simulation("flag")
    x0 = sim.rest_positions[45]
    for side in (+1, -1):
        sim.reset()
        sim.set_probe(x0 + [0.0, side * (sim.scene.contact.probe_radius - 0.005), 0.0])
        sim.step(1)                                                    # (a light cloth is soon pushed clear)
        assert side * sim.probe_force[1] > 0                          # the flag pushes back at the tool
        assert side * (sim.positions[45, 1] - x0[1]) < 0                # and is pushed away from it


def test_a_scene_without_contact_refuses_a_probe():
    sim = Simulation("sphere_fig3")
    with pytest.raises(SceneError, match="contact"):
        sim.set_probe([0, 0, 0.1])


def test_a_non_finite_probe_centre_is_refused(sphere):
    with pytest.raises(ValueError, match="probe centre"):
        sphere.set_probe([0.0, float("nan"), 0.1])
