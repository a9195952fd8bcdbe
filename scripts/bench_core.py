#!/usr/bin/env python3
"""The core's speed benchmark (issue #2): µs per step for the 8×10 flag, a 100×100 cloth and the
level-4 sphere with each integrator, one core, median of repeats, with in-run baselines (scipy CSR
matvec of the stiffness matrix, plain-numpy vectorised forces) so that ratios are measured side by
side on a shared machine. Same as ``deform-sim bench --speed``.

    .venv/bin/python scripts/bench_core.py [--quick] [--out DIR] [--components]
"""
import os
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
os.environ.setdefault("MPLBACKEND", "Agg")

from deform_sim_ros.bench.cli import main  # noqa: E402

if __name__ == "__main__":
    argv = sys.argv[1:]
    if "--components" not in argv:
        argv = ["--speed"] + argv
    sys.exit(main(argv))
