"""Simulation: every integrator on every scene, determinism, reset/state, stability guard."""
import numpy as np
import pytest

from deform_sim_ros.core import SceneError, Simulation, SimulationDiverged, load_scene
from deform_sim_ros.core.scene import METHODS


@pytest.mark.parametrize("method", METHODS)
@pytest.mark.parametrize("name", ["sphere", "flag_wind"])
def test_any_scene_runs_with_any_integrator(name, method):
    """Every pair runs. Forward Euler on a cloth needs h < c_m/ω_m² for modes that only c and β
    damp (bending has no β), hundreds of substeps: it either runs with them (the cloth's buckling
    springs build no geometric stiffness in compression) or is stopped with that cause, before
    anything blows up."""
    sim = Simulation(load_scene(name).with_integrator(method=method))
    if sim.has_contact:
        sim.set_probe(sim.rest_positions[np.argmax(sim.rest_positions[:, 2])] + [0.0, 0.0, 0.005])
    if method == "forward_euler" and name.startswith("flag"):
        assert sim.substeps > 100
        try:
            sim.step(100)
        except SimulationDiverged as exc:
            assert "symplectic_euler" in str(exc)
    else:
        sim.step(100)
    assert np.all(np.isfinite(sim.positions)) and np.all(np.isfinite(sim.probe_force))
    assert np.isfinite(sim.energy())


def test_runs_are_deterministic_bit_for_bit():
    def run():
        sim = Simulation("sphere")
        out = []
        for k in range(300):
            sim.set_probe([0.001 * np.sin(k / 30), 0.0, 0.105 - 1e-5 * k])
            sim.step(1)
            out.append(sim.probe_force)
        return np.array(out), np.array(sim.positions)
    (f1, x1), (f2, x2) = run(), run()
    assert np.array_equal(f1, f2) and np.array_equal(x1, x2)


def test_reset_and_state_round_trip():
    sim = Simulation("flag")
    sim.step(100)
    st = sim.get_state()
    sim.step(100)
    after = np.array(sim.positions)
    sim.set_state(st)
    assert sim.steps == 100
    sim.step(100)
    assert np.array_equal(sim.positions, after)
    sim.reset()
    assert sim.time == 0.0 and np.array_equal(sim.positions, sim.rest_positions)


def test_positions_are_read_only_views():
    sim = Simulation("flag")
    with pytest.raises(ValueError):
        sim.positions[0, 0] = 1.0


def test_a_dt_beyond_the_bound_is_substepped_by_default_or_refused_when_asked():
    sc = load_scene("sphere").with_integrator(dt=5e-3)
    sim = Simulation(sc)
    assert sim.substeps > 1 and sim.h <= sim.dt_bound and any("substeps" in w for w in sim.warnings)
    assert sim.stability_margin() > 0
    with pytest.raises(SceneError, match="integrator.dt"):
        Simulation(sc.with_integrator(on_unstable="refuse"))


def test_a_blow_up_stops_with_the_cause_named_and_the_last_good_state_restored():
    sim = Simulation(load_scene("sphere").with_integrator(dt=5e-3, on_unstable="ignore"))
    sim.set_probe([0.0, 0.0, 0.1])
    with pytest.raises(SimulationDiverged, match="diverged") as err:
        for _ in range(2000):
            sim.step(1)
    assert "displacement" in err.value.cause or "non-finite" in err.value.cause
    assert np.all(np.isfinite(sim.positions)) and sim.max_displacement() < 10 * sim.size


def test_implicit_euler_is_stable_far_beyond_the_explicit_bound():
    sim = Simulation(load_scene("sphere").with_integrator(method="implicit_euler", dt=0.02))
    assert sim.substeps == 1 and sim.stability_margin() == 1.0
    sim.set_probe([0.0, 0.0, 0.105])
    sim.step(100)
    assert np.all(np.isfinite(sim.positions)) and sim.probe_force[2] > 0


def test_large_bodies_get_a_quick_conservative_omega_max():
    from deform_sim_ros.core.stability import omega_max
    sim = Simulation("sphere")
    K, free = sim.linear_stiffness(), ~sim.pinned
    exact = omega_max(K, sim.mass, free)                          # ARPACK
    quick = omega_max(K, sim.mass, free, arpack_max_dof=100)     # power iteration + margin, Gershgorin cap
    assert exact == pytest.approx(sim.omega_elastic)
    assert 1.0 <= quick / exact <= 1.03                           # never optimistic, at most 2.5 % in ω


@pytest.mark.timeout(240)
def test_a_level_5_sphere_builds_without_a_long_eigen_solve():
    from deform_sim_ros.core import scene_from_dict
    sim = Simulation(scene_from_dict({"body": {"shape": "icosphere", "level": 5, "radius": 0.1},
                                      "model": {"type": "navier_fd", "young": 4e4, "poisson": 0.3, "damping": 5.0},
                                      "constraints": [{"pin": {"below_z": -0.08}}]}))
    assert len(sim.positions) == 10242 and sim.h <= sim.dt_bound
    sim.step(5)
    assert np.all(np.isfinite(sim.positions))
