"""Reduced (modal) linear models (core/reduced.py) against physics and against their full models."""
from __future__ import annotations

import math

import numpy as np
import pytest
import scipy.linalg as sla

from deform_sim_ros.core import SceneError, Simulation, scene_from_dict
from deform_sim_ros.bench import scenes


@pytest.fixture(autouse=True)
def _tmp_cache(tmp_path, monkeypatch):
    monkeypatch.setenv("DEFORM_SIM_CACHE", str(tmp_path / "cache"))


def modal_scene(level, modes=None, damping=5.0, model="navier_fd", **red):
    d = scenes.sphere(level, damping=damping)
    d["model"]["type"] = model
    if model == "linear_fem":
        d["model"]["layers"] = level + 1
    d["model"]["reduction"] = {"type": "modal", **({"modes": modes} if modes else {}), **red}
    return d


def _free_system(sim):
    """Dense (S, M) of the full linear model on its free DOFs."""
    free = np.repeat(~sim.pinned, 3)
    S = -sim.linear_stiffness().toarray()[np.ix_(free, free)]
    return S, np.repeat(sim.mass, 3)[free], free


@pytest.mark.parametrize("model", ["navier_fd", "linear_fem"])
def test_all_modes_reproduce_the_exact_linear_response(model):
    """With every mode kept, the reduced body is the full linear ODE M ü + c M u̇ + S u = 0,
    compared with its exact solution exp(t A) (dense matrix exponential) after 40 ms."""
    sim = Simulation(modal_scene(1, modes=5000, damping=3.0, model=model))
    S, m, free = _free_system(sim)
    n = len(m)
    assert sim.n_modes == n
    rng = np.random.default_rng(1)
    X = np.asarray(sim.rest_positions)
    u0 = np.zeros_like(X)
    u0[~sim.pinned] = 1e-4 * rng.standard_normal((int((~sim.pinned).sum()), 3))
    sim.set_displacement(u0)
    sim.step(40)
    A = np.block([[np.zeros((n, n)), np.eye(n)], [-S / m[:, None], -3.0 * np.eye(n)]])
    y = sla.expm(0.040 * A) @ np.concatenate([u0.reshape(-1)[free], np.zeros(n)])
    got = (np.asarray(sim.positions) - X).reshape(-1)[free]
    assert np.linalg.norm(got - y[:n]) <= 1e-8 * np.linalg.norm(y[:n])


def test_a_single_mode_oscillates_with_the_full_models_lowest_frequency():
    """z₀ alone, no damping: its period is 2π/ω₁, ω₁² the lowest eigenvalue of M⁻¹S of the full
    (non-symmetric Navier) model, from a dense eigen-solve."""
    sim = Simulation(modal_scene(2, modes=12, damping=0.0))
    S, m, _ = _free_system(sim)
    lam = np.sort(np.linalg.eigvals(S / m[:, None]).real)
    omega = math.sqrt(lam[0])
    st = sim.get_state()
    st.modal[:] = 0.0
    st.modal[0, 0] = 1e-4
    sim.set_state(st)
    z, zd = [], []
    for _ in range(800):
        sim.step(1)
        st = sim.get_state()
        z.append(st.modal[0, 0])
        zd.append(st.modal[1, 0])
    z, zd = np.array(z), np.array(zd)
    k = np.flatnonzero((z[:-1] > 0) & (z[1:] <= 0))                     # downward zero crossings
    t = (k + z[k] / (z[k] - z[k + 1]) + 1) * sim.dt
    period = float(np.mean(np.diff(t)))
    assert len(k) >= 3
    assert period == pytest.approx(2 * math.pi / omega, rel=1e-3)
    w_m = math.sqrt(sim.basis.lam[0])
    amp = np.sqrt(z ** 2 + (zd / w_m) ** 2)
    np.testing.assert_allclose(amp, 1e-4, rtol=1e-9)                      # exact: no numerical damping


def test_unconditionally_stable_at_1ms_on_the_level5_sphere():
    """Level 5 (10 242 vertices; the full model needs substeps at dt = 1 ms): pressed, released,
    1 s undamped: the energy after release stays constant, nothing diverges."""
    sim = Simulation(modal_scene(5, modes=60, damping=0.0))
    assert sim.stability_margin() == 1.0 and sim.substeps == 1
    X = np.asarray(sim.rest_positions)
    top = X[np.argmax(X[:, 2])]
    for k in range(100):
        sim.set_probe(top + np.array([0.0, 0.0, 0.01 - 3e-3 * (k + 1) / 100]))
        sim.step(1)
    assert sim.probe_force[2] > 0.0
    sim.set_probe(None)
    sim.step(1)
    e0 = sim.energy()
    assert e0 > 0.0

    def modal_invariant():                  # Σ ż_m² + λ_m z_m²: each mode's energy, exactly kept
        z, zd = sim.get_state().modal
        return float(np.sum(zd ** 2 + sim.basis.lam * z ** 2))

    i0 = modal_invariant()
    energies, invariants = [], []
    for _ in range(10):
        sim.step(100)
        energies.append(sim.energy())
        invariants.append(modal_invariant())
    assert np.all(np.isfinite(np.asarray(sim.positions)))
    assert max(abs(i - i0) for i in invariants) <= 1e-9 * i0
    assert max(abs(e - e0) for e in energies) <= 0.02 * e0      # V is not orthogonal for Navier: bounded


def test_probe_force_within_3_percent_of_the_full_model_over_a_press_and_a_stroke():
    """Level-4 sphere, R = 50 modes: press 3 mm, hold, stroke 20 mm along the surface, hold; RMS
    force error against the full model in the same run (bench/reduced.py)."""
    from deform_sim_ros.bench import reduced

    rows = reduced.compare(4, (50,), scale=0.5, progress=False)
    full, red = rows
    assert full["modes"] == 0 and red["modes"] == 50
    assert red["force_rms_error_rel"] < 0.03
    assert red["residual_columns"] > 0                   # the static correction was used
    # without the static correction the force is far off (the modes alone are too stiff): the
    # bench would show it; here the compliance the correction adds is checked to matter
    sim = Simulation(reduced.reduced_scene(4, 50))
    path = reduced.probe_path(scale=0.5)
    F, _, _ = reduced.run_path(sim, path)
    sim._res_start[:] = -1                                # drop the residual columns...
    sim._ensure_columns = lambda idx: None                # ...and never compute them again
    F0, _, _ = reduced.run_path(sim, path)
    assert np.sqrt(np.mean(np.sum((F0 - F) ** 2, axis=1))) > 0.2 * np.sqrt(np.mean(np.sum(F ** 2, axis=1)))


def test_the_second_build_loads_the_modes_from_the_cache(monkeypatch, tmp_path):
    from deform_sim_ros.core import reduced

    d = modal_scene(3, modes=20)
    a = Simulation(d)
    assert not a.basis.from_cache
    assert any((tmp_path / "cache").glob("modal-*.npz"))

    def no_eigensolve(*args, **kw):
        raise AssertionError("eigensolve on a cache hit")

    monkeypatch.setattr(reduced, "_eigs", no_eigensolve)
    b = Simulation(scene_from_dict(d))
    assert b.basis.from_cache
    np.testing.assert_array_equal(a.basis.lam, b.basis.lam)
    # a different body (other stiffness) is another key: it must solve again
    d2 = modal_scene(3, modes=20)
    d2["model"]["young"] = 5.0e4
    with pytest.raises(AssertionError, match="eigensolve on a cache hit"):
        Simulation(d2)


def test_tolerance_chooses_the_modes_below_its_cut():
    sim = Simulation(modal_scene(2, tolerance=0.2, bandwidth_hz=10.0))
    cut = 2 * math.pi * 10.0 / math.sqrt(0.2)
    assert 1 <= sim.n_modes < 400
    assert np.all(sim.basis.omega < cut)
    S, m, _ = _free_system(sim)
    lam = np.sort(np.linalg.eigvals(S / m[:, None]).real)
    assert sim.n_modes == int(np.count_nonzero(np.sqrt(lam) < cut))


@pytest.mark.parametrize("red, field, allowed", [
    ({"type": "modal", "modes": 10, "tolerance": 0.1}, "model.reduction", "exactly one of"),
    ({"type": "modal"}, "model.reduction", "exactly one of"),
    ({"type": "pod", "modes": 10}, "model.reduction.type", "modal"),
    ({"type": "modal", "modes": 0}, "model.reduction.modes", "an integer from 1"),
    ({"type": "modal", "tolerance": 1.5}, "model.reduction.tolerance", "(0, 1)"),
    ({"type": "modal", "modes": 10, "shift": 1.0}, "model.reduction.shift", "a known key"),
    ("modal", "model.reduction", "a mapping"),
])
def test_bad_reduction_settings_are_refused_by_name(red, field, allowed):
    d = scenes.sphere(2)
    d["model"]["reduction"] = red
    with pytest.raises(SceneError) as e:
        scene_from_dict(d)
    assert e.value.field == field and allowed in str(e.value)


@pytest.mark.parametrize("model, why", [("corotational_fem", "modal warping"), ("mass_spring", "not linear")])
def test_nonlinear_models_are_not_reduced(model, why):
    d = scenes.flag(3, 4) if model == "mass_spring" else scenes.sphere(2)
    d["model"]["type"] = model
    d["model"]["reduction"] = {"type": "modal", "modes": 10}
    with pytest.raises(SceneError) as e:
        scene_from_dict(d)
    assert e.value.field == "model.reduction" and why in str(e.value)


def test_reduced_state_round_trips_through_get_and_set_state():
    sim = Simulation(modal_scene(3, modes=20))
    X = np.asarray(sim.rest_positions)
    top = X[np.argmax(X[:, 2])]
    for k in range(60):
        sim.set_probe(top + np.array([0.0, 0.0, 0.01 - 2e-3 * min(1.0, (k + 1) / 40)]))
        sim.step(1)
    st = sim.get_state()
    sim.step(30)
    later = np.array(sim.positions)
    sim.set_state(st)
    sim.step(30)
    np.testing.assert_allclose(np.asarray(sim.positions), later, rtol=0, atol=1e-15)
    active, n, depth, f = sim.contact_info()
    assert active and n[2] > 0.99 and depth > 0 and f[2] > 0


def test_a_deep_copy_evaluates_the_same_energy_and_steps_alone():
    """sim_node keeps a deep copy for energy diagnostics: it must copy (the LU is not picklable)
    and give the original's energy for the original's state."""
    import copy
    sim = Simulation(modal_scene(3, modes=20))
    X = np.asarray(sim.rest_positions)
    sim.set_probe(X[np.argmax(X[:, 2])] + np.array([0.0, 0.0, 0.008]))
    sim.step(50)
    shadow = copy.deepcopy(sim)
    shadow.set_state(sim.get_state())
    assert shadow.energy() == pytest.approx(sim.energy(), rel=1e-12)
    shadow.step(10)
    assert shadow.steps == sim.steps + 10 and sim.steps == 50


def test_reduced_linear_fem_tracks_its_full_model_under_the_probe():
    """linear_fem (tetrahedra filling the ball, interior nodes): the reduced model's probe force
    against the full FEM model's over a shortened press and stroke (bench/reduced.py)."""
    from deform_sim_ros.bench import reduced

    full, red = reduced.compare(2, (30,), scale=0.5, progress=False, model="linear_fem")
    assert full["scene"] == red["scene"] == "sphere_l2_linear_fem" and red["modes"] == 30
    assert 0.0 < red["force_rms_error_rel"] < 0.1


def test_sparse_residual_columns_equal_the_full_solves():
    """The residual columns by the sparse forward / restricted backward solves (Gilbert–Peierls
    reach, closure in U; core/reduced.py, sparse_solve_rows) equal those from SuperLU's full solves
    of the same factor to round-off: alone, batched, with the tree walk and with the graph search;
    and _ensure_columns stores them."""
    from deform_sim_ros.core import reduced

    sim = Simulation(modal_scene(4, modes=20))
    X = np.asarray(sim.rest_positions)
    top = np.argsort(-X[:, 2])
    need = [int(j) for j in top[:60:6]] + [int(np.argmax(X[:, 0]))]        # near the top, and one far away
    sim._build_factor()
    sc = sim._factor.sparse()
    assert sc.tree                                          # the elimination-tree walk is used
    ref = sim._residual_blocks(need, method="full")
    runs = [sim._residual_blocks(need, batch=1), sim._residual_blocks(need, batch=len(need))]
    sim._factor._sparse = reduced.SparseColumns(sim._factor.lu, tree=False)   # the graph search instead
    assert not sim._factor.sparse().tree
    runs.append(sim._residual_blocks(need, batch=3))
    sim._factor._sparse = sc
    for got in runs:
        for (j, rows, blk), (j0, rows0, blk0) in zip(got, ref):
            assert j == j0
            np.testing.assert_array_equal(rows, rows0)
            assert np.abs(blk - blk0).max() <= 1e-10 * np.abs(blk0).max()
    sim._ensure_columns(np.array(need))
    for j, rows, blk in ref:
        s, n = sim._res_start[j], sim._res_len[j]
        o = np.argsort(rows)                       # stored nearest vertex j first
        so = np.argsort(sim._res_rows[s:s + n])
        np.testing.assert_array_equal(sim._res_rows[s:s + n][so], rows[o])
        assert np.abs(sim._res_blk[s:s + n][so] - blk[o]).max() <= 1e-10 * np.abs(blk).max()
        d = np.linalg.norm(np.asarray(sim.rest_positions)[sim._res_rows[s:s + n]] - np.asarray(sim.rest_positions)[j], axis=1)
        assert np.all(np.diff(d) >= -1e-15)


def test_sparse_rows_handle_superlus_row_and_column_permutations():
    """SparseColumns.rows against a dense solve for an unsymmetric matrix factorised with COLAMD
    and partial pivoting (perm_r, perm_c not the identity; the trees do not cover: graph search)."""
    import scipy.sparse as sp
    import scipy.sparse.linalg as spla
    from deform_sim_ros.core.reduced import SparseColumns

    rng = np.random.default_rng(3)
    n = 200
    A = sp.csc_matrix(sp.random(n, n, density=0.03, random_state=4) + sp.diags(rng.uniform(1.0, 2.0, n)))
    lu = spla.splu(A, permc_spec="COLAMD", diag_pivot_thresh=0.5)
    assert not np.array_equal(lu.perm_c, np.arange(n)) and not np.array_equal(lu.perm_r, np.arange(n))
    src, col, val = np.array([3, 50, 50, 199]), np.array([0, 1, 0, 1]), np.array([1.0, -2.0, 0.5, 3.0])
    B = np.zeros((n, 2))
    np.add.at(B, (src, col), val)
    want = np.array([0, 3, 77, 150, 199])
    got = SparseColumns(lu).rows(src, val, col, 2, want)
    np.testing.assert_allclose(got, np.linalg.solve(A.toarray(), B)[want], rtol=0, atol=1e-12 * np.abs(got).max())


def test_prefetch_columns_from_a_second_thread_while_stepping():
    """A thread prefetching the residual columns ahead of the probe while the main thread presses
    and strokes: same forces as a run that computes them on first touch, and the prefetch call
    honours its time budget (one batch over at most)."""
    import threading
    import time
    from deform_sim_ros.bench import reduced

    path = reduced.probe_path(scale=0.3)
    ref = Simulation(modal_scene(4, modes=20))
    F0, _, _ = reduced.run_path(ref, path)
    sim = Simulation(modal_scene(4, modes=20))
    sim._build_factor()
    assert sim.prefetch_columns(path[0], 0.0, budget_s=0.0) == 0
    left = sim.prefetch_columns(path[0], 0.03, budget_s=0.0, batch=2)     # budget 0: no batch at all
    assert left > 0 and sim.residual_columns_prefetched == 0
    assert 0 < sim.prefetch_columns(path[0], 0.03, budget_s=1e-4, batch=1) == left - 1   # one batch, then stop
    stop = threading.Event()
    probe = {"c": path[0]}

    def worker():
        while not stop.is_set():
            if sim.prefetch_columns(probe["c"], 0.03, budget_s=0.005, batch=4) == 0:
                stop.wait(0.001)

    th = threading.Thread(target=worker, daemon=True)
    th.start()
    try:
        t_end = time.monotonic() + 10.0
        while sim.residual_columns_prefetched == 0 and time.monotonic() < t_end:    # the probe's approach
            time.sleep(0.001)
        sim.reset()
        F = np.zeros_like(F0)
        for k, c in enumerate(path):
            probe["c"] = c
            sim.set_probe(c)
            sim.step(1)
            F[k] = sim.probe_force
    finally:
        stop.set()
        th.join(10.0)
    assert not th.is_alive()
    assert sim.residual_columns_prefetched > 0
    np.testing.assert_allclose(F, F0, rtol=0, atol=1e-10 * np.abs(F0).max())
    with pytest.raises(ValueError, match="radius"):
        sim.prefetch_columns([0.0, 0.0, math.nan], 0.01)


def test_column_prefetcher_runs_ahead_of_the_probe_and_stops():
    """ColumnPrefetcher (the thread a node would run): fed the probe's centre each step, it fills
    columns (the forces are those of a run without it) and stops cleanly."""
    import time
    from deform_sim_ros.bench import reduced
    from deform_sim_ros.core.reduced import ColumnPrefetcher

    path = reduced.probe_path(scale=0.2)
    ref = Simulation(modal_scene(4, modes=20))
    F0, _, _ = reduced.run_path(ref, path)
    sim = Simulation(modal_scene(4, modes=20))
    assert 0.01 < sim.prefetch_radius < 0.03
    with ColumnPrefetcher(sim) as pf:
        pf.update(path[0])
        # builds the LU, then columns: the thread runs at nice 19, so beside two busy neighbours it
        # gets ~1.5 % of a core (tens of seconds for what takes half a second alone)
        t_end = time.monotonic() + 120.0
        while sim.residual_columns_prefetched == 0 and time.monotonic() < t_end:
            time.sleep(0.002)
        sim.reset()
        F = np.zeros_like(F0)
        for k, c in enumerate(path):
            pf.update(c)
            sim.set_probe(c)
            sim.step(1)
            F[k] = sim.probe_force
    assert not pf._thread.is_alive() and pf.error is None
    assert sim.residual_columns_prefetched > 0
    np.testing.assert_allclose(F, F0, rtol=0, atol=1e-10 * np.abs(F0).max())
