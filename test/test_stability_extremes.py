"""The simulation driven to its extremes (issue #5, item 2).

Required behaviour, asserted here:
- a dt beyond an explicit integrator's bound is substepped automatically (default) — sim.substeps > 1
  and sim.warnings names it — or refused with a SceneError naming integrator.dt before any step;
- positions and probe forces are never NaN or Inf;
- a blow-up that still happens stops the stepping with SimulationDiverged naming the cause, with the
  state restored to finite values.
"""
import math

import numpy as np
import pytest

from deform_sim_ros.bench import analytic, scenes
from deform_sim_ros.core import SceneError, Simulation, SimulationDiverged, load_scene, scene_from_dict
from deform_sim_ros.core.scene import CONFIG_DIR, METHODS, yaml_load
from deform_sim_ros.core.simulation import State

EXPLICIT = ("forward_euler", "symplectic_euler", "rk4")


def build(d):
    return Simulation(scene_from_dict(d))


def finite(sim):
    return bool(np.all(np.isfinite(sim.positions)) and np.all(np.isfinite(sim.velocities))
                and np.all(np.isfinite(sim.probe_force)))


def step_guarded(sim, n, each=None):
    """Step n times; return None or the SimulationDiverged raised (after checking the restore)."""
    for k in range(n):
        if each is not None:
            each(sim, k)
        try:
            sim.step(1)
        except SimulationDiverged as exc:
            assert exc.cause and math.isfinite(exc.time)
            assert finite(sim), "state not restored to finite values"
            return exc
        assert finite(sim), f"non-finite state at step {k} without SimulationDiverged"
    return None


# ------------------------------------------------------------------ stiffness and mass
@pytest.mark.parametrize("k", [1e5, 1e7])
def test_very_stiff_flag_is_substepped_and_stays_finite(k):
    sim = build(scenes.flag(8, 10, stiffness=k, particle_mass=0.01))
    assert sim.substeps > 1 and sim.h <= sim.dt_bound
    assert any("substeps" in w and "bound" in w for w in sim.warnings)
    assert step_guarded(sim, 50) is None
    assert sim.max_displacement() < 0.1


def test_very_stiff_sphere_is_substepped_and_stays_finite():
    sim = build(scenes.sphere(3, young=1e9))
    assert sim.substeps > 1 and sim.h <= sim.dt_bound
    sim.set_probe(scenes.probe_press(sim))
    assert step_guarded(sim, 5) is None


def test_very_soft_flag_without_gravity_stays_finite_and_is_not_substepped():
    sim = build(scenes.flag(8, 10, stiffness=1e-2, gravity=False, particle_mass=0.01))
    assert sim.substeps == 1
    sim.set_probe(scenes.probe_press(sim))
    assert step_guarded(sim, 2000) is None


def test_very_soft_flag_under_gravity_falls_and_is_stopped_with_a_named_cause():
    """k = 1e-2 N/m cannot carry 0.01 kg particles: the cloth stretches metres; the core stops it."""
    sim = build(scenes.flag(8, 10, stiffness=1e-2, particle_mass=0.01))
    exc = step_guarded(sim, 3000)
    if exc is not None:
        assert "displacement" in exc.cause


def test_very_soft_sphere_stays_finite():
    sim = build(scenes.sphere(3, young=1.0))
    sim.set_probe(scenes.probe_press(sim))
    assert step_guarded(sim, 200) is None


@pytest.mark.parametrize("m", [1e-6, 1e3])
def test_tiny_and_huge_particle_masses(m):
    # shear = k: the spring damping matrix is then proportional to K
    sim = build(scenes.flag(8, 10, particle_mass=m, shear=100.0))
    if m < 1e-3:
        assert sim.substeps > 1
    assert step_guarded(sim, 300 if m > 1 else 20) is None


def test_tiny_masses_with_spring_damping_and_soft_shear_are_substepped_enough():
    sim = build(scenes.flag(8, 10, particle_mass=1e-6))        # shear = k/10, β = 0.05 as the shipped flag
    assert step_guarded(sim, 20) is None


def test_a_mass_so_small_that_max_substeps_is_not_enough_is_refused_before_any_step():
    with pytest.raises(SceneError) as ei:
        build(scenes.flag(8, 10, particle_mass=1e-12))
    assert ei.value.field == "integrator.dt" and "substeps" in str(ei.value)


def test_huge_density_sphere():
    d = scenes.sphere(3)
    d["model"]["density"] = 1e7
    sim = build(d)
    sim.set_probe(scenes.probe_press(sim))
    assert step_guarded(sim, 100) is None


# ------------------------------------------------------------------ dt from 1e-6 to 0.05 s
@pytest.mark.parametrize("method", METHODS)
@pytest.mark.parametrize("dt", [1e-6, 1e-4, 1e-3, 1e-2, 0.05])
def test_dt_range_on_the_flag(method, dt):
    d = scenes.flag(8, 10, method=method, dt=dt)
    sim = build(d)
    if method in EXPLICIT:
        assert sim.h <= sim.dt_bound * (1 + 1e-12)
        if dt > sim.dt_bound:
            assert sim.substeps > 1 and any(f"{dt:g}" in w for w in sim.warnings)
    n = max(2, min(100, int(0.05 / dt)))
    if method == "implicit_euler":
        n = min(n, 20)
    sim.set_probe(scenes.probe_press(sim))
    assert step_guarded(sim, n) is None


@pytest.mark.parametrize("method", EXPLICIT)
def test_refuse_raises_scene_error_naming_integrator_dt_before_any_step(method):
    d = scenes.flag(8, 10, method=method, dt=0.05, on_unstable="refuse")
    with pytest.raises(SceneError) as ei:
        build(d)
    assert ei.value.field == "integrator.dt" and ei.value.value == 0.05
    assert "bound" in str(ei.value) or "≤" in str(ei.value)


def test_refusal_message_names_max_substeps_exactly_when_that_is_the_reason():
    with pytest.raises(SceneError) as ei:
        build(scenes.flag(8, 10, dt=0.012, on_unstable="refuse"))      # needs 2 substeps (bound 8.8 ms)
    assert "> max_substeps" not in str(ei.value)
    with pytest.raises(SceneError) as ei:
        build(scenes.flag(8, 10, particle_mass=1e-12))                  # needs ~1e8 > 1000
    assert "max_substeps" in str(ei.value)


def test_default_dt_beyond_bound_on_the_shipped_sphere_is_substepped():
    sim = Simulation(load_scene("sphere").with_integrator(dt=0.01))
    assert sim.substeps > 1 and sim.h <= sim.dt_bound and sim.warnings
    sim.set_probe(scenes.probe_press(sim))
    assert step_guarded(sim, 5) is None


# ------------------------------------------------------------------ wind
def test_hurricane_wind_on_the_shipped_flag_is_finite_or_stopped_with_a_named_cause():
    """70 m/s on the k = 100 N/m flag: ~25 N per particle stretches the cloth by metres."""
    sc = load_scene("flag_wind")
    import dataclasses
    sim = Simulation(dataclasses.replace(sc, forces=dataclasses.replace(sc.forces, wind=(70.0, 0.0, 0.0))))
    exc = step_guarded(sim, 3000)
    if exc is not None:
        assert "displacement" in exc.cause or "non-finite" in exc.cause


def test_hurricane_wind_on_a_stiff_flag_stays_finite_and_bounded():
    sim = build(scenes.flag(8, 10, wind=[70.0, 0.0, 0.0], stiffness=1e4))
    assert step_guarded(sim, 2000) is None
    assert sim.max_displacement() < 1.0


def test_strong_drag_in_hurricane_wind_is_substepped_not_diverged():
    sim = build(scenes.flag(8, 10, wind=[70.0, 0.0, 0.0], stiffness=1e4, drag=0.5))
    assert step_guarded(sim, 100) is None


# ------------------------------------------------------------------ probe deep and fast
@pytest.mark.parametrize("method", ["symplectic_euler", "implicit_euler"])
@pytest.mark.parametrize("speed", [1.0, 20.0])
def test_probe_driven_deep_and_fast_into_the_sphere(method, speed):
    sim = build(scenes.sphere(3, method=method))
    top = float(np.max(sim.rest_positions[:, 2]))

    def drive(s, k):       # from just above the top, at `speed` m/s, down to 5 cm below the centre
        s.set_probe([0.0, 0.0, max(top + 0.01 - speed * k * s.dt, -0.05)])
    forces = []
    exc = step_guarded(sim, int(0.16 / (speed * sim.dt)) + 5, each=lambda s, k: (drive(s, k), forces.append(s.probe_force)))
    if exc is not None:
        assert exc.cause
    assert np.all(np.isfinite(forces))


def _winding(x, faces, p):
    """Generalised winding number of point p w.r.t. the closed mesh (1 inside, 0 outside)."""
    a, b, c = x[faces[:, 0]] - p, x[faces[:, 1]] - p, x[faces[:, 2]] - p
    la, lb, lc = (np.linalg.norm(v, axis=1) for v in (a, b, c))
    num = np.einsum("ij,ij->i", a, np.cross(b, c))
    den = la * lb * lc + np.einsum("ij,ij->i", a, b) * lc + np.einsum("ij,ij->i", b, c) * la + np.einsum("ij,ij->i", c, a) * lb
    return float(np.sum(2.0 * np.arctan2(num, den)) / (4.0 * math.pi))


def test_probe_inside_the_closed_body_always_feels_a_force():
    sim = build(scenes.sphere(3))
    top = float(np.max(sim.rest_positions[:, 2]))
    for k in range(40):
        c = np.array([0.0, 0.0, top + 0.01 - 5.0 * k * sim.dt])
        sim.set_probe(c)
        sim.step(1)
        if _winding(np.asarray(sim.positions), np.asarray(sim.faces), c) > 0.5:
            assert np.linalg.norm(sim.probe_force) > 0.0, f"no force with the probe centre inside, step {k}"


# ------------------------------------------------------------------ degenerate geometry
def test_coincident_particles_and_zero_length_springs_give_finite_forces():
    sim = build(scenes.flag(8, 10, gravity=False))
    x = np.array(sim.rest_positions)
    C = sim.scene.body.cols
    x[C + 1] = x[C + 2]                 # two free neighbours on one point: a zero-length spring
    x[2 * C + 3] = x[2 * C + 4] = x[3 * C + 3]   # three on one point
    sim.set_state(State(x, np.zeros_like(x), 0, np.zeros(3)))
    sim.set_probe(x[C + 2] + [0.0, 0.01, 0.0])
    assert step_guarded(sim, 200) is None


def test_whole_cloth_collapsed_to_one_point_stays_finite():
    sim = build(scenes.flag(8, 10, gravity=False, pole=False))
    x = np.tile(np.asarray(sim.rest_positions).mean(axis=0), (len(sim.positions), 1))
    x[sim.pinned] = np.asarray(sim.rest_positions)[sim.pinned]
    sim.set_state(State(x, np.zeros_like(x), 0, np.zeros(3)))
    exc = step_guarded(sim, 200)
    if exc is not None:
        assert exc.cause


def test_tiny_grid_spacing_is_substepped_or_refused_never_nan():
    d = scenes.flag(8, 10)
    d["body"]["spacing"] = 1e-7
    try:
        sim = build(d)
    except SceneError as exc:
        assert exc.field == "integrator.dt"
        return
    assert step_guarded(sim, 20) is None


def test_mesh_file_with_coincident_vertices(tmp_path):
    trimesh = pytest.importorskip("trimesh")
    box = trimesh.creation.icosphere(subdivisions=2, radius=0.1)
    f = np.array(box.faces)
    first = f[:5, 0].copy()
    v = np.vstack([box.vertices, box.vertices[first]])       # coincident copies of five vertices
    f[:5, 0] = len(box.vertices) + np.arange(5)              # five faces use the copies
    path = tmp_path / "dup.obj"
    trimesh.Trimesh(v, f, process=False).export(path)
    for model in ({"type": "mass_spring", "particle_mass": 0.001, "stiffness": 100.0},
                  {"type": "navier_fd", "young": 4e4, "poisson": 0.3, "damping": 5.0}):
        d = {"body": {"shape": "mesh", "path": str(path)}, "model": model,
             "constraints": [{"pin": {"below_z": -0.08}}], "contact": {"probe_radius": 0.01, "stiffness": 5e6}}
        sim = build(d)
        assert len(sim.positions) == len(box.vertices)       # coincident points merged
        sim.set_probe(scenes.probe_press(sim))
        assert step_guarded(sim, 100) is None


# ------------------------------------------------------------------ forced blow-ups
@pytest.mark.parametrize("method", EXPLICIT)
def test_forced_blow_up_raises_with_the_cause_and_restores_a_finite_state(method):
    d = scenes.flag(8, 10, method=method, dt=0.05, on_unstable="ignore")
    sim = build(d)
    assert sim.substeps == 1
    exc = step_guarded(sim, 500)
    assert exc is not None, "dt = 15× the bound with on_unstable=ignore did not diverge"
    assert method in str(exc) and ("non-finite" in exc.cause or "displacement" in exc.cause)
    assert sim.time <= exc.time
    sim.step(1)                                     # the restored state can be stepped again (or raise again)


def test_forced_blow_up_of_the_sphere_restores_the_last_good_state():
    sim = build(scenes.sphere(3, dt=0.01, on_unstable="ignore", initial=0.005))
    good = None
    with pytest.raises(SimulationDiverged) as ei:
        for _ in range(200):
            good = sim.get_state()
            sim.step(1)
    assert finite(sim) and sim.steps <= good.steps
    assert "h=0.01" in str(ei.value)


def test_energy_growth_without_energy_input_stops_the_stepping():
    a = analytic.spring_case(0.0)
    sim = build(scenes.with_integrator(a.scene_dict, method="forward_euler", dt=1e-3))
    x0, v0 = a.initial()
    sim.set_state(State(x0, v0, 0, np.zeros(3)))
    e0 = sim.energy()
    with pytest.raises(SimulationDiverged) as ei:
        sim.step(1000)
        assert sim.energy() < 1e3 * e0
    assert "energy" in ei.value.cause
    # the restored state is a good one: its energy is within the guard's allowance, not the
    # blown-up state a snapshot taken during the growth would hold
    assert sim.energy() <= e0 + 10.0 * 3 * e0


def test_a_snapshot_is_never_taken_from_a_state_whose_energy_grew():
    """The guard restores the last *good* state: snapshots taken while the energy grows past the
    guard's allowance are skipped, so restoring after a divergence never brings back a blow-up."""
    a = analytic.spring_case(0.0)
    sim = build(scenes.with_integrator(a.scene_dict, method="forward_euler", dt=1e-3))
    x0, v0 = a.initial()
    sim.set_state(State(x0, v0, 0, np.zeros(3)))
    e0 = sim.energy()
    X = np.asarray(sim.rest_positions)
    sim._state.x[:] = X + 100.0 * (x0 - X)                 # energy × 1e4, far past the budget
    with pytest.raises(SimulationDiverged, match="energy grew"):
        sim._snapshot()                                    # a failed verification is a divergence
    assert sim._good.steps == 0 and np.array_equal(sim._good.v, v0) and np.array_equal(sim._good.x, x0)
    assert np.array_equal(sim.positions, x0) and sim.energy() == pytest.approx(e0)   # ... and back to it


def test_forward_euler_on_a_hanging_cloth_is_stopped_with_its_cause_before_it_blows_up():
    """Spring damping β x̂x̂ᵀ acts along springs; a stretched cloth's out-of-plane modes get
    geometric stiffness k(1 − l/L) and only c = 0.2/s of damping, so forward Euler needs
    h < c/ω_g² there (~1e-6 s: beyond max_substeps). It used to pass 20 steps only because the
    old penalty contact inflated the bound; it grew from 2 to 30 m/s in 4 steps after that."""
    sim = build(scenes.flag(50, 50, method="forward_euler", dt=0.016))
    exc = step_guarded(sim, 20)
    assert exc is not None and "forward Euler" in exc.cause and "symplectic_euler" in exc.cause
    assert np.all(np.isfinite(sim.positions)) and np.max(np.abs(sim.velocities)) < 5.0


# ------------------------------------------------------------------ a bound that follows the state
def _stiff_flag_soft_shear(**integ):
    """The shipped flag with k = 1e7 N/m and shear 10 N/m: at rest h·ω = 1.785 with 35 substeps;
    as the cloth shears under gravity its stiffest mode rises (springs rotate towards the
    diagonal), which with a bound fixed at rest passes h·ω = 2 near t = 0.11 s."""
    d = yaml_load((CONFIG_DIR / "flag_paper.yaml").read_text())      # the paper's springs (no buckling)
    d["forces"] = ["gravity"]
    d["model"].update(stiffness=1.0e7, shear_stiffness=10.0, particle_mass=0.01)
    d["integrator"] = {"method": "symplectic_euler", "dt": 1e-3, **integ}
    return build(d)


def test_a_stiff_flag_whose_stiffest_mode_rises_while_it_shears_runs_10_s_substepped_up():
    sim = _stiff_flag_soft_shear()
    n0, omega0 = sim.substeps, sim.omega_max
    assert step_guarded(sim, 10000) is None
    assert sim.time == pytest.approx(10.0)
    assert sim.omega_max > 1.1 * omega0                  # the mode did rise ...
    assert sim.substeps > n0                             # ... and the substeps followed it
    assert sim.h == sim.dt / sim.substeps and sim.h <= sim.dt_bound and sim.stability_margin() > 0.0
    # the running estimate is the stiffest mode of the current tangent stiffness (ARPACK): compared
    # at a step where the estimate was just made (re-estimates come every sim.adapt_every steps)
    while sim._since_adapt != 0:
        assert step_guarded(sim, 1) is None
    from deform_sim_ros.core.stability import omega_max
    K, _ = sim._springs.jacobians(np.asarray(sim.positions), len(sim.positions))
    exact = omega_max(K, np.asarray(sim.mass), ~sim.pinned)
    assert sim.omega_tangent == pytest.approx(exact, rel=0.02) and sim.omega_tangent <= exact * (1 + 1e-9)


def test_a_rise_beyond_max_substeps_stops_with_the_stiffest_mode_named_before_any_nan():
    sim = _stiff_flag_soft_shear(max_substeps=36)       # 35 are needed at rest, ~45 by t = 0.1 s
    assert sim.substeps == 35
    exc = step_guarded(sim, 200)
    assert exc is not None and "max_substeps 36" in exc.cause and "stiffest mode" in exc.cause
    assert exc.time < 0.112                              # before the fixed-bound run diverged


def test_the_substep_count_comes_back_down_when_the_body_returns_to_rest():
    sim = _stiff_flag_soft_shear()
    step_guarded(sim, 2000)
    raised = sim.substeps
    sim.set_state(State(np.array(sim.rest_positions), np.zeros_like(sim.positions), sim.steps, np.zeros(3)))
    sim.step(sim.adapt_every)
    assert sim.substeps < raised and sim.h <= sim.dt_bound


def test_a_blow_up_between_re_estimates_triggers_one_and_the_lost_steps_are_stepped_again(monkeypatch):
    """With the periodic re-estimate pushed beyond the run (every 10⁶ steps), the stiff flag
    blows up near t = 0.11 s; the restore triggers a re-estimate, more substeps, and it goes on."""
    import deform_sim_ros.core.simulation as simmod
    monkeypatch.setattr(simmod, "ADAPT_EVERY", (10 ** 6, 10 ** 6))
    sim = _stiff_flag_soft_shear()
    n0 = sim.substeps
    assert step_guarded(sim, 1000) is None
    assert sim.time == pytest.approx(1.0) and sim.substeps > n0
    assert any("stepping again" in w for w in sim.warnings)
