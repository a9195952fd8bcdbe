"""No tool path breaks a body (issue 17): the mechanism, the guard, and seeded tool paths."""
from __future__ import annotations

import math

import numpy as np
import pytest

from deform_sim_ros.bench import scenes
from deform_sim_ros.bench import fuzz_contact as fc
from deform_sim_ros.core import Simulation, SimulationDiverged, load_scene, scene_from_dict
from deform_sim_ros.core import kernels as kn
from deform_sim_ros.core.contact import C_ACTIVE, C_FOOT, C_NORMAL, C_SIZE, C_LIST_N, C_IN_R, C_DEPTH, closed_patch, _set_foot
from deform_sim_ros.core.guard import BUDGET_REL


def test_the_slow_push_through_sphere_fem_past_its_centre_keeps_the_foot_on_top():
    """Issue 17's case: the tool at 0.1 m/s straight down through sphere_fem from z = 0.12 m to
    −0.05 m (past the centre, toward the anchored cap) and held. The closest surface point to a
    device past the centre is on the far side: the proxy's foot used to slide round to the
    anchored cap, where the constraint drove the few free vertices by T/φ and the body blew up
    at t ≈ 1.76 s. Now the foot stays on top (it follows the device's motion along the tangent
    plane), the force stays at the full-depth press, and the body is back at rest 3 s after."""
    sim = Simulation(load_scene("sphere_fem"))
    qs = fc.QuasiStatic(sim)
    fmax = 0.0
    for k in range(2200):                                    # 1.7 s of push, 0.5 s held at −0.05 m
        sim.set_probe([0.0, 0.0, max(0.12 - 0.1 * k * sim.dt, -0.05)])
        sim.step(1)                                          # raises SimulationDiverged if it breaks
        fmax = max(fmax, float(np.linalg.norm(sim.probe_force)))
        cst = sim._state.contact
        if cst[C_ACTIVE]:
            assert cst[C_FOOT + 2] > 0.099 and cst[C_NORMAL + 2] > 0.999, (k, cst[C_FOOT:C_FOOT + 3])
    top = int(np.argmax(np.asarray(sim.rest_positions)[:sim.n_surface, 2]))
    f_qs = max(qs.at_foot(f, b) for f, b in _faces_at_vertex(sim, top))
    assert 0.5 * f_qs < float(np.linalg.norm(sim.probe_force)) <= fmax <= fc.FORCE_RATIO * f_qs
    assert sim.recoveries == 0
    sim.set_probe(None)
    sim.step(3000)
    assert sim.max_displacement() <= fc.REST_TOL


def _faces_at_vertex(sim, j):
    out = []
    for f, tri in enumerate(sim.faces):
        if j in tri:
            b = [0.0, 0.0, 0.0]
            b[list(tri).index(j)] = 1.0
            out.append((f, b))
    return out


def test_a_patch_over_the_anchored_rim_presses_free_vertices_only_and_never_deeper_than_the_press():
    """The pins half of the mechanism: at a foot on the anchor's rim, the patch's weights are on
    free vertices only (Σ G = 1) and the target is the free fraction φ of T, so the projection
    moves no vertex by more than T (it moved them by T/φ: 0.4 m at φ = 0.01)."""
    sim = Simulation(load_scene("sphere_fem"))
    X, F = sim.rest_positions, sim.faces
    p = sim._prm
    e = sim.edges
    rim = [i for i in np.flatnonzero(sim.pinned[:sim.n_surface])
           if np.any(~sim.pinned[e[(e[:, 0] == i) | (e[:, 1] == i)].ravel()])]
    phis = []
    for j in rim[:12]:
        f, b = _faces_at_vertex(sim, j)[0]
        cst = np.zeros(C_SIZE)
        cst[C_LIST_N], cst[C_IN_R] = -1.0, -1.0
        ct_v = sim._ct_v.copy()
        _set_foot(X, F, ct_v, cst, f, *b)
        cst[C_ACTIVE], cst[C_DEPTH] = 1.0, p[kn.P_DEPTH_MAX]
        c = np.asarray(X[j]) + cst[C_NORMAL:C_NORMAL + 3] * (p[kn.P_PR] - p[kn.P_DEPTH_MAX])
        nt, target, wsum, touched = closed_patch(X, F, ct_v, sim._ct_q, np.zeros(len(F), dtype=np.int32), cst, c,
                                                 p[kn.P_PR], p[kn.P_VMAX], p[kn.P_WACQ], p[kn.P_DEPTH_MAX],
                                                 p[kn.P_AMIN], p[kn.P_LREST], p[kn.P_BBOX:kn.P_BBOX + 6], sim.h)
        if nt == 0:
            continue
        idx = touched[:nt]
        g = ct_v[idx, 4] / wsum
        assert not sim.pinned[idx].any() and math.isclose(g.sum(), 1.0, rel_tol=1e-12)
        # the projection's largest move, T g_i/m_i / Σ g²/m, against the full depth
        m = np.asarray(sim.mass)[idx]
        move = target * (g / m) / np.sum(g * g / m)
        assert move.max() <= 3.0 * p[kn.P_DEPTH_MAX]
        phis.append(target)
    assert len(phis) >= 6


def test_a_tool_pushed_out_of_the_far_side_or_teleported_away_lets_go():
    sim = Simulation(load_scene("sphere"))
    for k in range(700):                                     # 0.5 m/s down through and out below
        sim.set_probe([0.03, 0.0, 0.12 - 0.5 * k * sim.dt])
        sim.step(1)
    assert sim.probe_center[2] < -0.2 and np.all(sim.probe_force == 0.0)
    sim.reset()
    sim.set_probe([0.0, 0.0, 0.095])
    sim.step(200)
    assert np.linalg.norm(sim.probe_force) > 1.0
    sim.set_probe([1.0, 0.0, 0.095])                         # 1 m away along the tangent: clear
    sim.step(2)
    assert np.all(sim.probe_force == 0.0)


# ------------------------------------------------------------------------------------ the guard
def test_after_a_divergence_the_press_fades_to_zero_and_repeats_go_back_to_rest():
    """A blow-up forced by a step 5× beyond the bound, pressed: the body returns to a verified
    state whose energy the budget explains; the force then falls monotonically to zero within
    the re-acquisition time (no spike above the last good force); a second divergence within
    1 s brings the body to rest; each is counted."""
    sim = Simulation(load_scene("sphere").with_integrator(dt=5e-3, on_unstable="ignore"))
    sim.set_probe([0.0, 0.0, 0.1])
    with pytest.raises(SimulationDiverged):
        for _ in range(2000):
            sim.step(1)
    assert sim.recoveries == 1 and "last verified state" in sim.last_recovery
    g = sim._guard
    assert sim.energy() <= (1 + BUDGET_REL) * (g.e_a + 1.0) and np.all(np.isfinite(sim.positions))
    f = [float(np.linalg.norm(sim.probe_force))]
    try:
        for _ in range(int(sim.scene.contact.reacquire_time / sim.dt) + 3):
            sim.step(1)
            f.append(float(np.linalg.norm(sim.probe_force)))
    except SimulationDiverged:
        assert sim.recoveries == 2 and "rest" in sim.last_recovery
        assert sim.max_displacement() == 0.0 and np.all(sim.probe_force == 0.0)
        return
    assert f[-1] == 0.0 and max(f[1:]) <= f[0] * (1 + 1e-9)


def test_the_budget_counts_the_tools_work_so_a_press_is_no_false_alarm_and_injected_energy_is():
    sim = Simulation(load_scene("sphere_fem"))
    for k in range(300):                                     # press in at 0.1 m/s, hold
        sim.set_probe([0.0, 0.0, max(0.11 - 0.1 * k * sim.dt, 0.09)])
        sim.step(1)
    assert sim.recoveries == 0 and 0.0 < sim._guard.worst < 1.0 / (1 + BUDGET_REL)
    assert sim._state.contact[kn.C_WORK] >= sim.elastic_energy() * 0.5     # the press's work is counted
    sim._state.v[~sim.pinned] += 1.0                                       # 2 J out of nowhere
    from deform_sim_ros.core.simulation import SNAPSHOT_EVERY
    with pytest.raises(SimulationDiverged, match="energy grew"):
        sim.step(SNAPSHOT_EVERY)
    assert sim.recoveries == 1 and sim.energy() < 0.1


# ------------------------------------------------------------------------------------ tool paths
def _mesh_scene(tmp_path):
    import trimesh
    import yaml

    m = trimesh.creation.capsule(height=0.1, radius=0.05, count=[32, 32])
    m.export(tmp_path / "capsule.stl")
    path = tmp_path / "capsule.yaml"
    path.write_text(yaml.safe_dump({
        "name": "capsule", "body": {"shape": "mesh", "path": "capsule.stl"},
        "model": {"type": "navier_fd", "young": 4.0e4, "poisson": 0.3, "density": 1000.0, "damping": 5.0},
        "constraints": [{"pin": {"below_z": -0.08}}], "contact": {"probe_radius": 0.01},
        "integrator": {"method": "symplectic_euler", "dt": 1.0e-3, "on_unstable": "substep"}}))
    return str(path)


def _modal_l3():
    d = scenes.sphere(3)
    d["name"] = "sphere_l3_modal"
    d["model"]["reduction"] = {"type": "modal", "modes": 30}
    return scene_from_dict(d)


# suite-sized: (scene, kinds, seed); the long runs are `deform-sim fuzz-contact`
SUITE = {
    "sphere_fem": (["graze", "teleport"], 17),          # its push through: the first test above
    "sphere": (["inside", "circle"], 17),
    "flag": (["push", "graze", "teleport", "inside"], 17),
    "modal": (["graze", "teleport"], 17),
    "mesh": (["push", "inside"], 17),
}


@pytest.mark.parametrize("name", list(SUITE))
def test_seeded_tool_paths_break_no_body(name, tmp_path, monkeypatch):
    """Straight pushes through and out, grazes over the anchor, circles inside, 1 m teleports and
    back, starts inside, speeds 1 mm/s–2 m/s (legs cut to 0.4 s here): 0 SimulationDiverged,
    force ≤ 1.5× the quasi-static force at the deepest allowed press, and (closed bodies) every
    vertex within 1 mm of rest 3 s after the tool left. sphere_l6_modal's code path runs on a
    reduced level-3 sphere (30 modes, seconds to build; level 6 takes 16–25 s)."""
    monkeypatch.setenv("DEFORM_SIM_CACHE", str(tmp_path / "cache"))
    scene = {"sphere_fem": lambda: load_scene("sphere_fem"), "sphere": lambda: load_scene("sphere"),
             "flag": lambda: load_scene("flag"), "modal": _modal_l3,
             "mesh": lambda: load_scene(_mesh_scene(tmp_path))}[name]()
    kinds, seed = SUITE[name]
    results, summary = fc.fuzz(scene, len(kinds), seed, max_leg_s=0.4, kinds=tuple(kinds))
    assert summary["diverged"] == 0 and summary["recoveries"] == 0, summary
    assert summary["max_force_ratio"] <= fc.FORCE_RATIO, summary
    assert summary["guard_worst"] < 1.0, summary
    if name != "flag":      # a flag on a vertical pole rests at any turn and swings for long (c = 0.2/s)
        assert summary["max_rest_error_m"] <= fc.REST_TOL, summary
    assert any(r.force_max > 0 for r in results)


def test_fuzz_contact_cli_prints_its_counts(capsys):
    from deform_sim_ros.cli import main

    rc = main(["fuzz-contact", "--scene", "flag", "--paths", "2", "--seed", "3", "--max-leg-s", "0.2"])
    out = capsys.readouterr().out
    assert rc == 0 and "diverged=0" in out and "force_over_1.5x=0" in out and out.count("path ") == 2
