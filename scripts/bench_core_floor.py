#!/usr/bin/env python3
"""The explicit step against its floor, a minimal compiled loop of the same physics (flag and
Navier sphere, probe off), interleaved in one run; prints the table and writes it to --out.
See deform_sim_ros/bench/floor.py for what each column measures.

    .venv/bin/python scripts/bench_core_floor.py [--quick] [--out docs/core_floor.md]
"""
import argparse
import os
import platform
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from deform_sim_ros.bench.floor import GOAL, GUARD_GOAL, measure, table  # noqa: E402


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="fewer steps and repeats (a smoke run)")
    ap.add_argument("--out", type=Path, default=None, help="write the table (markdown) here")
    ap.add_argument("--repeats", type=int, default=15)
    a = ap.parse_args(argv)
    n, rep = (300, 3) if a.quick else (2000, a.repeats)
    rows = [measure(s, n, rep) for s in ("flag", "sphere")]
    t = table(rows)
    print(t)
    ok = all(r["ratio"] <= GOAL and r["guard_bound_share"] <= GUARD_GOAL for r in rows)
    print(f"goal: ratio ≤ {GOAL}, guard + bound ≤ {GUARD_GOAL:.0%}: {'met' if ok else 'NOT met'}")
    if a.out is not None:
        load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
        a.out.parent.mkdir(parents=True, exist_ok=True)
        a.out.write_text(
            "# The core against its floor\n\n"
            "Written by `scripts/bench_core_floor.py` (deform_sim_ros/bench/floor.py): the shipped `flag` and\n"
            "`sphere` scenes (probe off), `Simulation.step(n)` from rest against a minimal compiled loop of the\n"
            "same physics (forces, symplectic update, the pole; nothing else), CPU time per step, medians over\n"
            f"{rep} interleaved repeats of {n} steps, one process. *without guard + bound*: the same simulation\n"
            "with the energy guard and the adaptive bound switched off (stepped with the substep counts the bound\n"
            "chose on the same run: the floor follows them too); their share is (step − that) / step.\n"
            "*step(1)*: a Python loop of single steps (what a 1 kHz node pays per tick). *agree*: largest\n"
            "|x_step − x_floor| after one run of n steps from rest (the floor computes the same trajectory).\n\n"
            + t + "\n\n"
            f"Goal: ratio ≤ {GOAL} and guard + bound ≤ {GUARD_GOAL:.0%}: {'met' if ok else 'not met'}. "
            f"Run on {platform.machine()}, {os.cpu_count()} CPUs, load average {load:.1f}.\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
