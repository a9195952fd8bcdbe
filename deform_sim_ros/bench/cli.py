"""``deform-sim bench``: the speed / accuracy / stability study.

    deform-sim bench [--quick] [--out DIR]             accuracy sweep (default)
    deform-sim bench --stability [--quick]             largest stable dt vs stiffness, beside dt_max
    deform-sim bench --speed [--quick]                 µs per step (issue #2 table) with baselines
    deform-sim bench --components [--quick]            cost of each force component per step
    deform-sim bench --all [--quick]                   all four
    deform-sim bench --fidelity [--quick] [--models M ...] [--levels L ...]
                                                       model error vs continuum references (Hertz,
                                                       Lamb, rigid rotation, probe location) and cost
    deform-sim bench --reduced [--quick] [--models navier_fd linear_fem] [--levels L ...]
                                                       reduced (modal) models against their full
                                                       models: probe force / displacement error,
                                                       cost per step, precompute and cache load

Writes CSV, Markdown and PNG files into ``--out`` (default ``bench_out/``) and prints the Markdown
tables. Also ``python -m deform_sim_ros.bench.cli ...``.
"""
from __future__ import annotations

import argparse
import math
import os
import sys
import time
from pathlib import Path

from . import report

HAPTIC_DT = 1e-3
HAPTIC_BUDGET_US = 250.0      # a 1 kHz loop leaves ~1 ms per tick; keep the physics to a quarter of it
OFFLINE_ERROR = 1e-3


def _say(msg: str) -> None:
    print(msg, flush=True)


def recommend(rows: list[dict]) -> str:
    """Per case: the most accurate setting a 1 kHz haptic loop can afford, and the cheapest
    setting reaching the offline accuracy target."""
    lines = ["| case | probe | 1 kHz haptic (dt = 1 ms, step ≤ 250 µs): method → error, step µs | "
             f"offline (error ≤ {OFFLINE_ERROR:g}): cheapest method, dt → CPU µs per sim s |", "|---|---|---|---|"]
    cases = []
    for r in rows:
        if (r["case"], r["probe"]) not in cases:
            cases.append((r["case"], r["probe"]))
    for c, p in cases:
        pts = [r for r in rows if (r["case"], r["probe"]) == (c, p) and r.get("status") == "ok"]
        hap = [r for r in pts if abs(r["dt"] - HAPTIC_DT) < 1e-12 and r["step_us"] <= HAPTIC_BUDGET_US]
        hap = min(hap, key=lambda r: r["error"]) if hap else None
        off = [r for r in pts if r["error"] <= OFFLINE_ERROR]
        off = min(off, key=lambda r: r["cost_us_per_sim_s"]) if off else None
        h = f"{hap['method']} → {hap['error']:.2g}, {hap['step_us']:.3g} µs" if hap else "none within budget"
        o = f"{off['method']}, dt={off['dt']:g} → {off['cost_us_per_sim_s']:.3g}" if off else "none reaches it"
        lines.append(f"| {c} | {'yes' if p else 'no'} | {h} | {o} |")
    return "\n".join(lines) + "\n"


def run_sweep(args, out: Path) -> None:
    from . import plots, sweep

    t0 = time.monotonic()
    rows = sweep.run_sweep(quick=args.quick, progress=not args.no_progress,
                           deadline_s=50.0 if args.quick else args.budget)
    report.write_csv(rows, out / "sweep.csv")
    cols = [("case", "case"), ("resolution", "resolution"), ("probe", "probe"), ("method", "method"),
            ("dt", "dt s"), ("substeps", "substeps"), ("step_us", "µs/step"),
            ("cost_us_per_sim_s", "CPU µs per sim s"), ("error", "error"), ("force_error", "force error"),
            ("reference", "reference"), ("status", "status")]
    md = ["# deform-sim bench: speed vs accuracy\n",
          f"`deform-sim bench{' --quick' if args.quick else ''}`: {len(rows)} points in {time.monotonic() - t0:.0f} s. "
          "Cost: CPU µs per simulated second (median of repeats); error: relative RMS trajectory error against "
          "the reference (closed form, or RK4 at dt_min/16).\n",
          "## Recommendation per case\n", recommend(rows), "\n## All points\n", report.markdown_table(rows, cols)]
    (out / "sweep.md").write_text("\n".join(md))
    groups = {"bench_pareto_analytic.png": lambda r: r["body"] == "analytic",
              "bench_pareto_sphere.png": lambda r: r["body"] == "sphere",
              "bench_pareto_flag.png": lambda r: r["body"] == "flag"}
    for name, sel in groups.items():
        sub = [r for r in rows if sel(r)]
        if sub:
            plots.pareto_plot(sub, out / name, title=f"error vs cost: {name[13:-4]} cases (point labels: dt in ms)")
    _say((out / "sweep.md").read_text())


def run_stability(args, out: Path) -> None:
    from . import plots, scenes, stability

    rows = stability.stiffness_sweep(quick=args.quick, progress=not args.no_progress)
    checks = []
    if not args.quick:
        for c in (5.0, 200.0):
            r = stability.measure(scenes.sphere(4, damping=c), "symplectic_euler", h_min=1e-5)
            r.update(body="sphere_l4", model="navier_fd", damping=c, status="ok")
            checks.append(r)
    report.write_csv(rows + checks, out / "stability.csv")
    cols = [("body", "body"), ("stiffness", "k N/m"), ("young", "E Pa"), ("method", "method"),
            ("omega_max", "ω_max rad/s"), ("mode_damping", "c 1/s"), ("two_over_omega", "2/ω s"),
            ("theory_dt", "dt_max(ω,c) s"), ("measured_dt", "measured s"), ("ratio", "measured/theory"),
            ("censored", "≥ cap"), ("finite_horizon", "finite run"), ("trials", "trials")]
    md = ["# deform-sim bench --stability\n",
          "Largest stable dt by bisection (on_unstable=ignore, one substep, random 1e-6·edge perturbation, "
          "2000 steps, unstable = diverged or energy > 100× initial) beside dt_max(method, ω_max, c).\n",
          report.markdown_table(rows, cols, digits=5)]
    if checks:
        md += ["\n## Level-4 sphere, symplectic Euler\n",
               report.markdown_table(checks, [("damping", "c 1/s"), ("omega_max", "ω_max"), ("two_over_omega", "2/ω s"),
                                              ("theory_dt", "(−c+√(c²+4ω²))/ω² s"), ("measured_dt", "measured s"),
                                              ("ratio", "measured/theory")], digits=6)]
    (out / "stability.md").write_text("\n".join(md))
    plots.stability_plot(rows, out / "bench_stability.png")
    _say((out / "stability.md").read_text())


def run_speed(args, out: Path) -> None:
    from . import speed

    rows = speed.speed_table(quick=args.quick, progress=not args.no_progress)
    report.write_csv(rows, out / "speed.csv")
    cols = [("scene", "scene"), ("method", "method"), ("n_vertices", "N"), ("dt", "dt s"), ("step1_us", "step(1) µs"),
            ("stepn_us", "step(n)/n µs"), ("csr_matvec_us", "CSR K·d µs"), ("numpy_forces_us", "numpy forces µs"),
            ("step_over_csr", "step/CSR"), ("step_over_numpy", "step/numpy"), ("target_us", "target µs"),
            ("implicit_over_explicit", "implicit/symplectic"), ("cg_iterations", "CG its/step"), ("implicit_goal", "implicit goal")]
    md = ["# deform-sim bench --speed\n",
          "CPU µs per step, dt = 1 ms (an explicit method that diverges there on every block: at 0.9 × its bound, "
          "the dt column), one substep, median of repeats; baselines and the implicit/symplectic ratio measured "
          "in the same run.\n",
          report.markdown_table(rows, cols),
          "\nMeasured elsewhere for the same work (issue #2): "
          + "; ".join(f"{k}: {v} µs" for k, v in speed.MEASURED_ELSEWHERE.items()) + "\n"]
    solv = speed.implicit_solvers(repeats=5 if args.quick else 9)
    report.write_csv(solv, out / "implicit_solvers.csv")
    md += ["\n## Implicit Euler's linear solve, level-4 sphere (h = 1 ms)\n",
           report.markdown_table(solv, [("solver", "solver"), ("us", "CPU µs"), ("iterations", "CG iterations"),
                                        ("over_explicit", "× explicit step")])]
    (out / "speed.md").write_text("\n".join(md))
    _say((out / "speed.md").read_text())


def run_components(args, out: Path) -> None:
    from . import components

    rows = components.component_table(quick=args.quick, progress=not args.no_progress)
    report.write_csv(rows, out / "components.csv")
    cols = [("body", "body"), ("component", "component"), ("step_us", "µs/step"), ("delta_us", "Δ µs"),
            ("delta_pct", "Δ %"), ("kernel_us", "elastic force kernel called alone from Python µs")]
    md = ["# deform-sim bench --components\n",
          "One symplectic-Euler step (dt = 1 ms; 0.25 ms for the 100×100 cloth), one substep, CPU µs, median of "
          "interleaved repeats; Δ against the base (differences below ~10 % are within this machine's noise).\n",
          report.markdown_table(rows, cols)]
    (out / "components.md").write_text("\n".join(md))
    _say((out / "components.md").read_text())


def run_fidelity(args, out: Path) -> None:
    from . import fidelity, plots

    t0 = time.monotonic()
    models = tuple(args.models) if args.models else fidelity.MODELS
    rows = fidelity.run_fidelity(models, levels=args.levels, quick=args.quick, progress=not args.no_progress)
    rows = [{k: r[k] for k in fidelity.COLUMNS} for r in rows]
    report.write_csv(rows, out / "fidelity.csv")
    cols = [(k, k) for k in fidelity.COLUMNS]
    md = ["# deform-sim bench --fidelity\n",
          f"`deform-sim bench --fidelity{' --quick' if args.quick else ''} --models {' '.join(models)}`: "
          f"{len(rows)} rows in {time.monotonic() - t0:.0f} s. Sphere r = 0.1 m, E = 40 kPa, ν = 0.3, ρ = 1000 kg/m³, "
          "pinned below z = −0.08 m, probe r = 0.01 m; resolution = icosphere level. hertz_*: N, quasi-static probe "
          "force vs Hertz; lamb_*: rad/s, free sphere vs Lamb; rotation: |f(rigid 0.1 rad)| / |f(same-RMS stretch)| "
          "(reference 0, rel_error = the ratio); location: face-centre vs vertex force at 2 mm; rel_error = "
          "(measured − reference)/reference; cost: median CPU µs of one step(1) with the probe pressing 2 mm "
          "(docs/bench.md).\n",
          report.markdown_table(rows, cols, digits=4)]
    md += [f"\nNote: {n}\n" for n in fidelity.notes(rows)]
    (out / "fidelity.md").write_text("\n".join(md))
    plots.fidelity_plot(rows, out / "bench_fidelity.png")
    plots.fidelity_pareto_plot(rows, out / "bench_pareto_models.png")
    _say((out / "fidelity.md").read_text())


def run_reduced(args, out: Path) -> None:
    from . import plots, reduced

    t0 = time.monotonic()
    rows = reduced.run_reduced(quick=args.quick, progress=not args.no_progress, levels=args.levels,
                               models=tuple(args.models) if args.models else ("navier_fd",))
    cols = list(reduced.COLUMNS) + list(reduced.EXTRA)
    report.write_csv([{k: r[k] for k in cols} for r in rows], out / "reduced.csv")
    md = ["# deform-sim bench --reduced\n",
          f"`deform-sim bench --reduced{' --quick' if args.quick else ''}`: {len(rows)} rows in "
          f"{time.monotonic() - t0:.0f} s. Navier FD sphere (r = 0.1 m, E = 40 kPa, c = 5/s, pinned below z = −0.08 m), "
          "probe r = 0.01 m pressed 3 mm at the top, held, stroked 0.2 rad along the surface, held "
          "(bench/reduced.py). modes 0 = the full model, measured in the same run; Navier FD unless the scene "
          "name says linear_fem. Costs: CPU µs of one "
          "step(1) (median, mean, max); errors: relative RMS against the full model.\n",
          report.markdown_table(rows, [(k, k) for k in cols], digits=4)]
    (out / "reduced.md").write_text("\n".join(md))
    plots.reduced_pareto_plot(rows, out / "bench_reduced_pareto.png")
    _say((out / "reduced.md").read_text())


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("mode", nargs="?", default="sweep", choices=("sweep", "stability", "speed", "components", "fidelity", "reduced", "all"),
                   help="what to run (default sweep); the flags below do the same")
    p.add_argument("--quick", action="store_true", help="small version (the sweep finishes within a minute)")
    p.add_argument("--stability", action="store_true", help="largest stable dt vs stiffness per integrator")
    p.add_argument("--speed", action="store_true", help="µs per step table (issue #2) with baselines")
    p.add_argument("--components", action="store_true", help="per-component cost per step")
    p.add_argument("--fidelity", action="store_true",
                   help="model error against Hertz, Lamb, rigid rotation and probe location, with cost per step")
    p.add_argument("--reduced", action="store_true",
                   help="reduced (modal) models against their full models: error, cost, precompute")
    p.add_argument("--models", nargs="+", metavar="MODEL",
                   help="--fidelity: model types (default navier_fd linear_fem corotational_fem); "
                        "--reduced: navier_fd (default) and/or linear_fem")
    p.add_argument("--levels", nargs="+", type=int, metavar="L",
                   help="--fidelity: icosphere levels (default 2 3 4 5; --quick: 2 3); --reduced: levels (default 4 6)")
    p.add_argument("--all", action="store_true", help="sweep, stability, speed and components")
    p.add_argument("--out", default="bench_out", help="output directory (default bench_out/)")
    p.add_argument("--budget", type=float, default=900.0, help="sweep time budget, s (points past it are skipped)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar on stderr")


def run(args) -> int:
    os.environ.setdefault("MPLBACKEND", "Agg")
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    todo = []
    if args.all or args.mode == "all":
        todo = ["sweep", "stability", "speed", "components"]
    else:
        todo = [m for m in ("stability", "speed", "components", "fidelity", "reduced") if getattr(args, m)]
        if not todo:
            todo = [args.mode]
    fns = {"sweep": run_sweep, "stability": run_stability, "speed": run_speed, "components": run_components,
           "fidelity": run_fidelity, "reduced": run_reduced}
    for m in todo:
        fns[m](args, out)
    _say(f"wrote {out}/")
    return 0


def register(subparsers) -> argparse.ArgumentParser:
    p = subparsers.add_parser("bench", help="speed / accuracy / stability study (see deform-sim bench -h)",
                              description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    add_arguments(p)
    p.set_defaults(func=run)
    return p


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m deform_sim_ros.bench.cli", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    add_arguments(ap)
    from deform_sim_ros.core import SceneError
    try:
        return run(ap.parse_args(argv))
    except SceneError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
