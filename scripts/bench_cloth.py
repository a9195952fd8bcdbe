#!/usr/bin/env python3
"""Issue 18 part 5: what the cloth components cost, side by side in one run.

    .venv/bin/python scripts/bench_cloth.py [--reps 9] [--json docs/cloth_bench.json]

Rows (CPU µs per step at dt = 1 ms, median over interleaved blocks: every repeat runs one block
of every row in turn, so a busy machine slows all rows alike):

- ``flag (today)``: the paper's model of the 8×10 flag before issue 18 (config/flag_paper.yaml
  without its drag: what config/flag.yaml was), and ``flag_paper`` (with drag and wind);
- ``flag`` and ``flag_wind``: bending, buckling springs, the aero load (gusts in the wind), the
  springs colliding with the pole. Each flag row steps with its own substep count (symplectic
  Euler, the state-following bound), from rest, blocks of 1000 steps;
- ``cloth_100x100`` implicit Euler without and with bending (B = 1e-5 N·m), blocks of 20 steps.

Goals: flag / flag_wind ≤ 2 × flag (today); cloth with bending ≤ 2000 µs.
"""
from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from deform_sim_ros.core import Simulation, SimulationDiverged, load_scene, scene_from_dict  # noqa: E402
from deform_sim_ros.core.scene import CONFIG_DIR, yaml_load  # noqa: E402
from deform_sim_ros.bench.speed import BENDING_B, cloth_dict  # noqa: E402


def today_flag():
    d = yaml_load((CONFIG_DIR / "flag_paper.yaml").read_text())
    d["forces"] = ["gravity"]
    d["name"] = "flag_today"
    return scene_from_dict(d)


def block(sim, n):
    sim.reset()
    t0 = time.process_time_ns()
    try:
        sim.step(n)
    except SimulationDiverged:
        return float("nan")
    return (time.process_time_ns() - t0) / 1e3 / n


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--reps", type=int, default=9)
    ap.add_argument("--json", type=Path)
    a = ap.parse_args(argv)
    rows = [("flag (today)", today_flag(), 1000), ("flag_paper", load_scene("flag_paper"), 1000),
            ("flag", load_scene("flag"), 1000), ("flag_wind", load_scene("flag_wind"), 1000),
            ("cloth_100x100 implicit", scene_from_dict(cloth_dict("implicit_euler")).with_integrator(
                substeps=1, on_unstable="ignore"), 20),
            ("cloth_100x100 implicit + bending", scene_from_dict(cloth_dict("implicit_euler", bending=BENDING_B))
             .with_integrator(substeps=1, on_unstable="ignore"), 20)]
    sims = [(name, Simulation(sc), n) for name, sc, n in rows]
    for _, sim, n in sims:
        sim.step(3)                      # compile, warm caches
    samples = {name: [] for name, _, _ in sims}
    for _ in range(a.reps):
        for name, sim, n in sims:
            samples[name].append(block(sim, n))
    out = []
    base = None
    for name, sim, n in sims:
        med = statistics.median(x for x in samples[name] if x == x)
        if name == "flag (today)":
            base = med
        row = {"row": name, "us_per_step": round(med, 2), "substeps_end": sim.substeps,
               "ratio_to_today_flag": round(med / base, 2) if name.startswith("flag") else None}
        if sim._implicit is not None:
            row["cg_iterations"] = round(sim._implicit.mean_iterations, 2)
            row["bending_in_matrix"] = bool(getattr(sim._implicit, "bending_in_matrix", False))
        out.append(row)
    w = max(len(r["row"]) for r in out)
    print(f"{'row':<{w}}  µs/step  substeps  × today's flag")
    for r in out:
        ratio = "" if r["ratio_to_today_flag"] is None else f"{r['ratio_to_today_flag']:.2f}"
        print(f"{r['row']:<{w}}  {r['us_per_step']:7.1f}  {r['substeps_end']:8d}  {ratio}")
    if a.json:
        a.json.parent.mkdir(parents=True, exist_ok=True)
        a.json.write_text(json.dumps({"reps": a.reps, "rows": out}, indent=1) + "\n")
        print(f"wrote {a.json}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
