"""Continuum Navier FD model (paper eqs. 1–3): sign, invariances, Fig. 3, kernel vs reference."""
import numpy as np
import pytest

from deform_sim_ros.core import Simulation, kernels as kn
from deform_sim_ros.core.icosphere import icosphere
from deform_sim_ros.core.navier import NavierStencil, lame_from_young
from deform_sim_ros.core.topology import edges_from_faces


def stencil(sign=1.0, lam=1.0, mu=1.0, level=4):
    v, f = icosphere(level, 1.0)
    return v, NavierStencil.build(v, edges_from_faces(f), np.ones(len(v)), lam, mu, sign=sign)


def test_lame_parameters_from_young_and_poisson():
    lam, mu = lame_from_young(1.0e4, 0.25)
    assert mu == pytest.approx(4000.0) and lam == pytest.approx(4000.0)


def test_a_uniform_translation_gives_zero_navier_force():
    v, st = stencil()
    d = np.tile([0.01, -0.02, 0.03], (len(v), 1))
    assert np.max(np.abs(st.forces(d))) < 1e-12
    assert np.max(np.abs(st.stiffness_matrix() @ d.reshape(-1))) < 1e-12


def test_a_rigid_rotation_gives_spurious_forces_as_the_paper_concludes():
    v, st = stencil()
    c, s = np.cos(0.1), np.sin(0.1)
    R = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])
    assert np.max(np.abs(st.forces(v @ R.T - v))) > 1e-3


def test_the_compiled_stencil_matches_the_reference_and_the_matrix():
    v, st = stencil(lam=2.0, mu=0.7)
    d = np.random.default_rng(1).normal(scale=1e-3, size=v.shape)
    f = np.zeros_like(v)
    kn.navier_forces(v + d, f, v, *st.edge_arrays(), st.mu, st.lam + st.mu)
    ref = st.forces(d)
    np.testing.assert_allclose(f, ref, rtol=1e-9, atol=1e-15)
    np.testing.assert_allclose((st.stiffness_matrix() @ d.reshape(-1)).reshape(-1, 3), ref, rtol=1e-9, atol=1e-15)


def _integrate(st, n_steps=2000, dt=1e-3):
    """Symplectic Euler on ρ a = μΔd + (λ+μ)∇(∇·d) with ρ = 1, V = 1 (the paper-notes check)."""
    K = st.stiffness_matrix()
    d = np.random.default_rng(0).normal(scale=1e-6, size=K.shape[0])
    v = np.zeros_like(d)
    with np.errstate(over="ignore", invalid="ignore"):
        for _ in range(n_steps):
            v += dt * (K @ d)
            d += dt * v
    return np.max(np.abs(d))


def test_the_printed_sign_diverges_where_the_restoring_sign_does_not():
    _, ours = stencil(sign=1.0)
    _, printed = stencil(sign=-1.0)
    grow = _integrate(printed)
    assert not np.isfinite(grow) or grow > 1e6
    assert _integrate(ours) < 1e-5
    # the printed sign is a negative stiffness: M⁻¹K has positive eigenvalues
    assert np.max((printed.stiffness_matrix().diagonal())) > 0 > np.min(ours.stiffness_matrix().diagonal())


def test_fig3_a_pulled_vertex_spreads_to_its_neighbours_and_dies_out():
    sim = Simulation("sphere_fig3")
    top = int(np.argmax(sim.rest_positions[:, 2]))
    nb = [j for e in sim.edges for j in e if top in e and j != top]
    far = np.argsort(np.linalg.norm(sim.rest_positions - sim.rest_positions[top], axis=1))[-100:]
    e0 = sim.energy()
    assert e0 > 0
    disp = lambda: np.linalg.norm(sim.positions - sim.rest_positions, axis=1)
    assert np.all(disp()[nb] == 0.0)
    sim.step(3)
    d = disp()
    assert np.all(d[nb] > 1e-4) and np.all(d[far] < 1e-9)          # reached the neighbours, not the far side
    energies = []
    for _ in range(10):
        sim.step(50)
        energies.append(sim.energy())
    assert np.all(np.diff(energies) < 0)                              # attenuated, steadily:
    assert energies[-1] < 1.5 * np.exp(-sim.scene.model.damping * sim.time) * e0   # ~ e^(−c t)
    assert np.all(np.isfinite(sim.positions))


def test_an_unsupported_navier_body_is_refused():
    from deform_sim_ros.core import SceneError, scene_from_dict
    with pytest.raises(SceneError, match="translation invariant"):
        Simulation(scene_from_dict({"body": {"shape": "icosphere", "level": 2},
                                    "model": {"type": "navier_fd", "young": 1e4, "poisson": 0.3}}))


def test_either_model_on_either_body():
    from deform_sim_ros.core import scene_from_dict
    sphere_springs = scene_from_dict({"body": {"shape": "icosphere", "level": 3, "radius": 0.1},
                                      "model": {"type": "mass_spring", "particle_mass": 0.001, "stiffness": 50.0, "damping": 2.0},
                                      "constraints": [{"pin": {"below_z": -0.08}}], "contact": {}})
    flag_navier = scene_from_dict({"body": {"shape": "grid", "rows": 8, "cols": 10, "spacing": 0.05},
                                   "model": {"type": "navier_fd", "young": 1e5, "poisson": 0.3, "thickness": 0.002, "damping": 2.0},
                                   "forces": ["gravity"], "constraints": [{"pin": {"grid": [[0, 0], [-1, 0]]}}]})
    for sc in (sphere_springs, flag_navier):
        sim = Simulation(sc)
        if sim.has_contact:
            sim.set_probe([0, 0, 0.105])
        sim.step(300)
        assert np.all(np.isfinite(sim.positions)) and sim.max_displacement() > 0


def test_the_compiled_elastic_energy_matches_the_reference_quadratic_form():
    v, st = stencil(lam=2.0, mu=0.7)
    d = np.random.default_rng(2).normal(scale=1e-3, size=v.shape)
    e = kn.navier_energy(v + d, v, *st.edge_arrays(), st.mu, st.lam + st.mu)
    assert e == pytest.approx(st.energy(d), rel=1e-9) and e > 0
