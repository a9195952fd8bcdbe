"""deform_sim_ros.bench: the pieces of `deform-sim bench` and a --quick end-to-end run."""
import io
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from deform_sim_ros.bench import analytic, plots, progress, report, scenes, speed, sweep
from deform_sim_ros.core import Simulation, scene_from_dict

REPO = Path(__file__).resolve().parents[1]


def test_progress_bar_writes_to_its_stream_and_finishes():
    buf = io.StringIO()
    with progress.Progress(3, "t", stream=buf) as p:
        for i in range(3):
            p.update(f"item {i}")
    out = buf.getvalue()
    assert "3/3" in out and out.endswith("\n") and "done" in out


def test_pareto_front_keeps_only_non_dominated_points():
    pts = [(1, 10), (2, 5), (3, 6), (4, 1), (0.5, 20), (5, 1)]
    assert [pts[i] for i in sweep.pareto(pts)] == [(0.5, 20), (1, 10), (2, 5), (4, 1)]


def test_modal_solution_solves_the_damped_oscillator():
    w, c = 30.0, 4.0
    t = np.linspace(0, 1, 2001)
    x = analytic.modal(t, w, c)
    h = t[1] - t[0]
    acc = (x[2:] - 2 * x[1:-1] + x[:-2]) / h ** 2
    vel = (x[2:] - x[:-2]) / (2 * h)
    assert np.max(np.abs(acc + c * vel + w * w * x[1:-1])) < 1e-3 * w * w
    assert x[0] == 1.0


def test_sphere_mode_is_an_eigenmode_of_the_discrete_model():
    a = analytic.sphere_mode_case(2, periods=1.0)
    sim = Simulation(scene_from_dict(a.scene_dict))
    f = scenes.free_operator(sim.linear_stiffness(), sim.mass, a.free) @ a.d0[a.free].reshape(-1)
    assert np.allclose(f, -a.omega ** 2 * a.d0[a.free].reshape(-1), rtol=0, atol=1e-8 * a.omega ** 2 * np.abs(a.d0).max())


def test_numpy_spring_forces_baseline_is_minus_the_energy_gradient():
    sim = Simulation(scene_from_dict(scenes.flag(3, 4)))
    s = sim._springs
    rng = np.random.default_rng(1)
    x = np.asarray(sim.rest_positions) + rng.standard_normal((12, 3)) * 1e-3
    f = speed.numpy_spring_forces(x, np.zeros_like(x), s.idx, s.par * [1, 1, 0])
    g = np.zeros_like(x)
    eps = 1e-7
    for i in range(12):
        for k in range(3):
            xp, xm = x.copy(), x.copy()
            xp[i, k] += eps
            xm[i, k] -= eps
            g[i, k] = (s.energy(xp) - s.energy(xm)) / (2 * eps)
    assert np.allclose(f, -g, atol=1e-5)


def test_small_sweep_measures_cost_and_error_and_converges_with_dt():
    cases = [sweep.Case("spring", "mass_spring", "analytic", "spring", False, analytic.spring_dict(0.0),
                        0.1, 10, exact=analytic.spring_case(0.0), repeats=1),
             sweep.Case("flag_8x10", "mass_spring", "flag", "8x10", True, scenes.flag(8, 10), 0.02, 4, repeats=1)]
    rows = sweep.run_sweep(methods=("symplectic_euler", "rk4", "forward_euler"), dts=(1e-3, 5e-4), cases=cases,
                           progress=False)
    assert len(rows) == 2 * 3 * 2
    ok = [r for r in rows if r["status"] == "ok"]
    assert all(r["cost_us_per_sim_s"] > 0 and math.isfinite(r["error"]) for r in ok)
    rk = {r["dt"]: r["error"] for r in ok if r["case"] == "spring" and r["method"] == "rk4"}
    assert rk[5e-4] < rk[1e-3] / 8            # fourth order: ×16 ideally
    se = {r["dt"]: r["error"] for r in ok if r["case"] == "spring" and r["method"] == "symplectic_euler"}
    assert se[5e-4] < se[1e-3]
    flag_rows = [r for r in rows if r["case"] == "flag_8x10"]
    assert {r["status"] for r in flag_rows} <= {"ok", "refused", "diverged"}
    for r in flag_rows:
        if r["status"] == "refused":
            assert "integrator.dt" in r["message"]


def test_tables_and_plots_are_written(tmp_path):
    rows = [{"case": "c", "probe": 0, "body": "analytic", "method": m, "dt": dt, "status": "ok",
             "cost_us_per_sim_s": 1e3 / dt * (4 if m == "rk4" else 1), "error": dt ** (4 if m == "rk4" else 1)}
            for m in ("symplectic_euler", "rk4") for dt in (1e-3, 2e-3, 4e-3)]
    p = plots.pareto_plot(rows, tmp_path / "p.png")
    assert p.stat().st_size > 1000
    csv = report.write_csv(rows, tmp_path / "x.csv")
    assert csv.read_text().splitlines()[0].startswith("case,")
    md = report.markdown_table(rows, [("method", "method"), ("dt", "dt")])
    assert md.count("\n") == 2 + len(rows)
    st = [{"body": "b", "method": m, "stiffness": k, "measured_dt": 1 / math.sqrt(k), "theory_dt": 1.01 / math.sqrt(k),
           "two_over_omega": 1 / math.sqrt(k), "status": "ok", "censored": False}
          for m in ("symplectic_euler", "rk4", "forward_euler") for k in (1.0, 10.0, 100.0)]
    assert plots.stability_plot(st, tmp_path / "s.png").stat().st_size > 1000


def test_omega_cache_returns_the_cores_value_and_restores_the_function():
    from deform_sim_ros.core import simulation as simmod
    orig = simmod.omega_max
    d = scenes.sphere(2)
    w0 = Simulation(scene_from_dict(d)).omega_elastic
    with scenes.omega_cache():
        assert simmod.omega_max is not orig
        w1 = Simulation(scene_from_dict(d)).omega_elastic
        w2 = Simulation(scene_from_dict(scenes.with_integrator(d, dt=5e-4))).omega_elastic
    assert simmod.omega_max is orig
    assert w1 == w2 and w1 == pytest.approx(w0, rel=1e-9)      # ARPACK itself varies at ~1e-11


def test_bench_subcommand_is_registered_in_deform_sim():
    from deform_sim_ros.cli import build_parser
    args = build_parser().parse_args(["bench", "--quick", "--speed", "--out", "x"])
    assert args.quick and args.speed and args.out == "x" and callable(args.func)


@pytest.mark.timeout(400)
def test_quick_sweep_end_to_end(tmp_path):
    """`python -m deform_sim_ros.bench.cli --quick` writes CSV, Markdown and PNGs (< 1 min on this box)."""
    r = subprocess.run([sys.executable, "-m", "deform_sim_ros.bench.cli", "--quick", "--out", str(tmp_path)],
                       cwd=REPO, capture_output=True, text=True, timeout=380, env={**__import__("os").environ, "MPLBACKEND": "Agg"})
    assert r.returncode == 0, r.stderr[-2000:]
    assert "bench sweep [" in r.stderr                       # progress bar on stderr
    for name in ("sweep.csv", "sweep.md", "bench_pareto_sphere.png", "bench_pareto_flag.png", "bench_pareto_analytic.png"):
        assert (tmp_path / name).is_file(), name
    md = (tmp_path / "sweep.md").read_text()
    assert "1 kHz haptic" in md and "| flag_8x10 |" in md


# ----------------------------------------------------------------------------- --fidelity
def test_elastic_forces_are_the_stiffness_at_rest_for_small_displacements():
    from deform_sim_ros.bench import fidelity
    rng = np.random.default_rng(3)
    for d in (fidelity.sphere_scene("navier_fd", 2), scenes.flag(3, 4)):
        sim = Simulation(scene_from_dict(d))
        X = np.asarray(sim.rest_positions)
        assert np.max(np.abs(sim.elastic_forces(X))) < 1e-12          # rest is an equilibrium
        u = rng.standard_normal(X.shape) * 1e-7
        lin = (sim.linear_stiffness() @ u.reshape(-1)).reshape(-1, 3)
        f = sim.elastic_forces(X + u)
        assert np.allclose(f, lin, rtol=0, atol=1e-6 * np.max(np.abs(lin))), d["name"]
    with pytest.raises(ValueError, match="elastic_forces x"):
        sim.elastic_forces(np.zeros((2, 3)))


def test_hertz_reference_is_the_rigid_probe_formula():
    from deform_sim_ros.bench import fidelity
    e_star = 4.0e4 / (1 - 0.09)
    assert fidelity.hertz_force(2e-3) == pytest.approx(4 / 3 * e_star * math.sqrt(1 / 110) * 2e-3 ** 1.5, rel=1e-12)
    assert fidelity.hertz_force(4e-3) / fidelity.hertz_force(1e-3) == pytest.approx(8.0)


def test_mode_character_tells_spheroidal_l2_torsional_and_breathing_fields_apart():
    from deform_sim_ros.bench import fidelity
    from deform_sim_ros.core.icosphere import icosphere
    X, _ = icosphere(3, 0.1)
    m = np.full(len(X), 1e-3)
    n = X / np.linalg.norm(X, axis=1)[:, None]
    y2 = (3 * n[:, 2] ** 2 - 1)[:, None]
    radial, d2, proj = fidelity.mode_character(y2 * n, X, m)               # spheroidal ℓ = 2 (radial part)
    assert radial == pytest.approx(1.0) and d2 > 0.99 and proj < 1e-6
    tors = np.cross(n, [0.0, 0.0, 1.0]) * n[:, 2:3]                         # toroidal ℓ = 2: tangential
    assert fidelity.mode_character(tors, X, m)[0] < 1e-12
    assert fidelity.mode_character(n, X, m)[2] == pytest.approx(1.0)       # breathing


def test_an_unknown_model_type_is_refused_by_name_before_anything_runs():
    from deform_sim_ros.bench import fidelity
    from deform_sim_ros.core import SceneError
    with pytest.raises(SceneError) as exc:
        fidelity.run_fidelity(("navier_fd", "no_such_model"), levels=(2,), progress=False)
    assert exc.value.field == "--models" and exc.value.value == "no_such_model"
    assert "navier_fd" in str(exc.value)                                     # what is allowed
    r = subprocess.run([sys.executable, "-m", "deform_sim_ros.bench.cli", "--fidelity", "--quick", "--models",
                        "no_such_model", "--out", "/nonexistent-not-written"], cwd=REPO, capture_output=True, text=True,
                       timeout=120)
    assert r.returncode == 2 and "--models: got 'no_such_model'" in r.stderr


def test_fidelity_cases_on_navier_show_the_stencils_defects():
    """Task-1 direction through the bench: a rotation force ~0.29 of a stretch's; the proxy
    contact's d^1.5 growth (the patch is wider than Hertz's contact at these levels, so the depth
    law is the contact's and only the magnitude is the stencil's); no location dependence; ℓ = 2
    below ℓ = 0."""
    from deform_sim_ros.bench import fidelity
    rows = {r["case"]: r for r in fidelity.measure("navier_fd", 3, quick=True)}
    assert tuple(rows) == fidelity.CASES
    assert rows["rotation"]["reference"] == 0.0
    assert rows["rotation"]["measured"] == rows["rotation"]["rel_error"] == pytest.approx(0.289, abs=0.01)
    f1, f2, f4 = (rows[f"hertz_{k}mm"]["measured"] for k in (1, 2, 4))
    assert 0 < f1 < f2 < f4
    assert f4 / f2 == pytest.approx(2 ** 1.5, rel=0.05) and f2 / f1 == pytest.approx(2 ** 1.5, rel=0.05)
    loc = rows["location"]
    assert loc["reference"] == f2 and abs(loc["rel_error"]) <= 0.03
    assert 0 < rows["lamb_l2"]["measured"] < rows["lamb_l0"]["measured"]
    assert all(r["cost_us_per_step"] > 0 for r in rows.values())


@pytest.mark.timeout(200)
def test_quick_fidelity_end_to_end_on_navier(tmp_path):
    import csv
    from deform_sim_ros.bench import fidelity
    r = subprocess.run([sys.executable, "-m", "deform_sim_ros.bench.cli", "--fidelity", "--quick", "--models",
                        "navier_fd", "--no-progress", "--out", str(tmp_path)], cwd=REPO, capture_output=True,
                       text=True, timeout=180, env={**__import__("os").environ, "MPLBACKEND": "Agg"})
    assert r.returncode == 0, r.stderr[-2000:]
    with open(tmp_path / "fidelity.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
        header = tuple(rows[0].keys())
    assert header == ("model", "resolution", "case", "reference", "measured", "rel_error", "cost_us_per_step")
    assert len(rows) == 2 * len(fidelity.CASES)
    assert {(x["resolution"], x["case"]) for x in rows} == {(str(lv), c) for lv in (2, 3) for c in fidelity.CASES}
    for x in rows:
        assert x["model"] == "navier_fd" and float(x["cost_us_per_step"]) > 0 and math.isfinite(float(x["measured"]))
        if x["case"].startswith("hertz") or x["case"] == "location":
            ref, meas, rel = float(x["reference"]), float(x["measured"]), float(x["rel_error"])
            assert ref > 0 and meas > 0 and rel == pytest.approx((meas - ref) / ref, rel=1e-9)
    for name in ("bench_fidelity.png", "bench_pareto_models.png", "fidelity.md"):
        assert (tmp_path / name).stat().st_size > 1000, name
    assert "| navier_fd | 3 | rotation |" in r.stdout


# ----------------------------------------------------------------------------- --reduced
@pytest.mark.timeout(300)
def test_quick_reduced_bench_writes_the_table_and_the_pareto_plot(tmp_path):
    """`--reduced --quick`: reduced.csv with the issue's columns (full model row measured in the same
    run, modes 0), errors measured (not assumed zero), and the Pareto plot."""
    import csv
    env = {**__import__("os").environ, "MPLBACKEND": "Agg", "DEFORM_SIM_CACHE": str(tmp_path / "cache")}
    r = subprocess.run([sys.executable, "-m", "deform_sim_ros.bench.cli", "--reduced", "--quick", "--out", str(tmp_path)],
                       cwd=REPO, capture_output=True, text=True, timeout=280, env=env)
    assert r.returncode == 0, r.stderr[-2000:]
    rows = list(csv.DictReader(open(tmp_path / "reduced.csv")))
    assert list(rows[0])[:7] == ["scene", "level", "modes", "cost_us_per_step", "force_rms_error_rel",
                                 "displacement_rms_error_rel", "precompute_s"]
    full = [x for x in rows if x["modes"] == "0"]
    red = [x for x in rows if x["modes"] != "0"]
    assert len(full) == 1 and len(red) >= 2
    for x in red:
        assert 0.0 < float(x["force_rms_error_rel"]) < 0.1
        assert float(x["displacement_rms_error_rel"]) > 0.0
        assert float(x["precompute_s"]) > 0.0 and float(x["cost_us_per_step"]) > 0.0
    assert (tmp_path / "bench_reduced_pareto.png").is_file()
