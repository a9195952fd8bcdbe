#!/usr/bin/env python3
"""The controller comparison of docs/teleop.md in one go: delays × motions × controllers.

    .venv/bin/python scripts/sweep_teleop.py [--loop rosfree|ros] [--delays 0,10,50,100,200] \\
        [--motions press,stroke] [--controllers mmt,tdpa_er,tdpa] [--seconds 8] \\
        [--json docs/teleop_sweep.json] [--table docs/teleop_table.md] [--plot docs/img/teleop_feel.png]

``--loop rosfree`` (default) runs deform_sim_ros.bench.teleop_loop: the bench's loop without ROS —
the same core, device model, controllers, delay lines, local models and force shaper, one
thread, the order of the ROS graph (its docstring says what it leaves out); about 10 s of CPU
per 8 s run. ``--loop ros`` runs scripts/bench_teleop.py's ROS session per point (sim_node,
probe_node, channel, virtual_device: ~40–60 s each with start-up on this machine).

Every run: one-way delay D (jitter 0.2·D, loss 1 %) on sphere_fem, a press or a stroke with a
4 s period, 8 s. The table has one row per (motion, delay) and, per controller, ripple / max
step / transparency / pop-through / min energy and the issue's goals checked (✓ / ✗):
stable; pop_through_s 0; ripple_rel ≤ 3 % at 0–10 ms, ≤ 8 % at 200 ms; max_step_n ≤ 0.1 N at
0–10 ms; transparency_rel ≤ 10 % at 0–50 ms. The plot shows the device's force against the
quasi-static force at its depth for each controller at 0, 50 and 200 ms.
"""
from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

LABELS = {"mmt": "MMT + tdpa_er", "tdpa_er": "TDPA-ER", "tdpa": "TDPA", "none": "none"}


def goals(r: dict) -> dict:
    """The issue's goals for one run: name → bool (None where the goal does not apply)."""
    d = r["delay_ms"]
    rip, step, tr = r.get("ripple_rel"), r.get("max_step_n"), r.get("transparency_rel")
    g = {"stable": bool(r["stable"]), "pop": r.get("pop_through_s", 1.0) == 0.0}
    g["ripple"] = (rip is not None and rip <= 0.03) if d <= 10 else ((rip is not None and rip <= 0.08)
                                                                      if d >= 200 else None)
    g["step"] = (step is not None and step <= 0.1) if d <= 10 else None
    g["transparency"] = (tr is not None and tr <= 0.10) if d <= 50 else None
    return g


def run_rosfree(controller, delay, motion, seconds, sim, curves):
    from deform_sim_ros.bench.feel import stable, trace_feel
    from deform_sim_ros.bench.teleop_loop import LoopConfig, run_loop

    mediated = controller == "mmt"
    cfg = LoopConfig(scene="sphere_fem", motion=motion, seconds=seconds, delay_ms=delay,
                     controller="tdpa_er" if mediated else controller, network_at="sim" if mediated else "device")
    out = run_loop(cfg, sim=sim)
    m = out["motion"]
    fe = trace_feel(out["trace"], out["columns"], m.center, m.radius, m.probe_radius, curves, f_max=3.3)
    tr = out["trace"]
    v = np.diff(tr[:, 4:7], axis=0) * 1000.0
    k = 100
    sm = np.stack([np.convolve(v[:, i], np.ones(k) / k, mode="same") for i in range(3)], axis=1)
    tail = slice(max(len(v) - 2000, k), len(v) - k)
    vel_rms = float(np.sqrt(np.mean(np.sum((v[tail] - sm[tail]) ** 2, axis=1))))
    r = {"delay_ms": delay, "controller": controller, "motion": motion, "loop": "rosfree",
         **fe.as_dict(), "poses_sent": out["sent"], "poses_relayed": out["relayed"],
         "poses_lost": out["sent"] - out["relayed"], "valid": True, "vel_rms_mps": vel_rms,
         "stable": bool(stable(fe) and vel_rms < 0.02)}
    return r, tr


def run_ros(controller, delay, motion, seconds, trace_dir):
    import importlib.util
    spec = importlib.util.spec_from_file_location("bench_teleop", REPO / "scripts" / "bench_teleop.py")
    bt = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(bt)
    path = trace_dir / f"{controller}_{delay:g}_{motion}.npz"
    r = bt.run(delay, controller != "none", 0.2, 0.01, "sphere_fem", motion, seconds, trace=path,
               controller=controller)
    r["loop"] = "ros"
    tr = np.load(path)["trace"] if path.is_file() else None
    return r, tr


def fmt(v, pct=False, digits=3):
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "–"
    return f"{100 * v:.1f} %" if pct else f"{v:.{digits}g}"


def table(results: list, controllers: list) -> str:
    lines = ["| motion | delay (ms) | controller | stable | ripple_rel | max_step_n (N) | transparency_rel | "
             "pop_through_s | energy_min_j (mJ) | goals |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    for r in sorted(results, key=lambda r: (r["motion"], r["delay_ms"], controllers.index(r["controller"]))):
        g = goals(r)
        mark = " ".join(f"{k}{'✓' if ok else '✗'}" for k, ok in g.items() if ok is not None)
        em = r.get("energy_min_j")
        lines.append(f"| {r['motion']} | {r['delay_ms']:g} | {LABELS.get(r['controller'], r['controller'])} | "
                     f"{'yes' if r['stable'] else 'NO'} | {fmt(r.get('ripple_rel'), True)} | "
                     f"{fmt(r.get('max_step_n'))} | {fmt(r.get('transparency_rel'), True)} | "
                     f"{fmt(r.get('pop_through_s'))} | {fmt(None if em is None else 1e3 * em)} | {mark} |")
    return "\n".join(lines) + "\n"


def plot(traces: dict, curves, out: Path, delays=(0.0, 50.0, 200.0), motions=("press", "stroke")):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from deform_sim_ros.bench.feel import reference_force, sphere_angle, sphere_depth

    ctls = sorted({k[0] for k in traces}, key=list(LABELS).index)
    delays = [d for d in delays if any(k[1] == d for k in traces)]
    fig, axes = plt.subplots(len(motions) * len(ctls), len(delays), figsize=(4.6 * len(delays), 1.9 * len(motions) * len(ctls)),
                             sharex=True, squeeze=False)
    for i, (mo, c) in enumerate([(mo, c) for mo in motions for c in ctls]):
        for j, d in enumerate(delays):
            ax = axes[i, j]
            tr = traces.get((c, d, mo))
            if tr is None:
                ax.set_visible(False)
                continue
            x = tr[:, 4:7]
            dep = sphere_depth(x, (0.0, 0.0, 0.0), 0.1, 0.01)
            ref = np.minimum(reference_force(dep, sphere_angle(x, (0.0, 0.0, 0.0)), curves), 3.3)
            ax.plot(tr[:, 0], ref, color="0.6", lw=1.6, label="quasi-static at the device's depth")
            ax.plot(tr[:, 0], np.linalg.norm(tr[:, 13:16], axis=1), color="C0", lw=0.7, label="force at the device")
            ax.set_ylim(0, 3.5)
            if j == 0:
                ax.set_ylabel(f"{mo}\n{LABELS.get(c, c)}\n|F| (N)", fontsize=8)
            if i == 0:
                ax.set_title(f"one-way delay {d:g} ms", fontsize=9)
    axes[0, 0].legend(fontsize=7, loc="upper right")
    for ax in axes[-1]:
        ax.set_xlabel("t (s)")
    fig.suptitle("sphere_fem through a network (jitter 20 % of the delay, loss 1 %): force at the device", fontsize=10)
    fig.tight_layout()
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=80)
    print(f"wrote {out}")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--loop", default="rosfree", choices=("rosfree", "ros"))
    ap.add_argument("--delays", default="0,10,50,100,200")
    ap.add_argument("--motions", default="press,stroke")
    ap.add_argument("--controllers", default="mmt,tdpa_er,tdpa")
    ap.add_argument("--seconds", type=float, default=8.0)
    ap.add_argument("--json", type=Path, default=None)
    ap.add_argument("--table", type=Path, default=None)
    ap.add_argument("--plot", type=Path, default=None)
    ap.add_argument("--trace-dir", type=Path, default=None,
                    help="keep the runs' traces here (.npy; default: a temporary folder); the plot reads every "
                         "trace there, so a sweep of some controllers can be plotted with the others")
    ap.add_argument("--update", action="store_true",
                    help="merge into --json: keep its results of the controllers not run now")
    a = ap.parse_args(argv)
    delays = [float(x) for x in a.delays.split(",")]
    motions = a.motions.split(",")
    ctls = a.controllers.split(",")
    from deform_sim_ros.bench.feel import sphere_curves
    from deform_sim_ros.core.simulation import Simulation
    import tempfile
    trace_dir = a.trace_dir or Path(tempfile.mkdtemp(prefix="sweep_teleop_"))
    trace_dir.mkdir(parents=True, exist_ok=True)
    cache = trace_dir / "quasi_static_curves.json"     # once per trace folder, from the core
    if cache.is_file():
        curves = [(c["angle"], np.array(c["depth_m"]), np.array(c["force_n"])) for c in json.loads(cache.read_text())]
    else:
        curves = sphere_curves("sphere_fem")
        cache.write_text(json.dumps([{"angle": a_, "depth_m": list(map(float, d_)), "force_n": list(map(float, f_))}
                                     for a_, d_, f_ in curves]))
    sim = Simulation("sphere_fem") if a.loop == "rosfree" else None
    results, traces = [], {}
    for c in ctls:
        for d in delays:
            for mo in motions:
                t0 = time.perf_counter()
                if a.loop == "rosfree":
                    r, tr = run_rosfree(c, d, mo, a.seconds, sim, curves)
                else:
                    r, tr = run_ros(c, d, mo, a.seconds, trace_dir)
                results.append(r)
                if tr is not None:
                    np.save(trace_dir / f"{c}_{d:g}_{mo}.npy", tr)
                print(json.dumps({k: r.get(k) for k in ("controller", "delay_ms", "motion", "stable", "ripple_rel",
                                                          "max_step_n", "transparency_rel", "pop_through_s",
                                                          "energy_min_j", "valid")}),
                      f"{time.perf_counter() - t0:.1f} s", flush=True)
    if a.update and a.json and a.json.is_file():
        results = [r for r in json.loads(a.json.read_text()) if r["controller"] not in ctls] + results
    ctls = [c for c in LABELS if any(r["controller"] == c for r in results)]
    for f in trace_dir.glob("*.npy"):
        c, d, mo = f.stem.split("_", 2) if not f.stem.startswith("tdpa_er") else ("tdpa_er", *f.stem[8:].split("_", 1))
        traces[(c, float(d), mo)] = np.load(f)
    t = table(results, ctls)
    print(t)
    if a.json:
        a.json.write_text(json.dumps(results, indent=1) + "\n")
    if a.table:
        a.table.write_text(t)
    if a.plot:
        plot(traces, curves, a.plot)


if __name__ == "__main__":
    main()
