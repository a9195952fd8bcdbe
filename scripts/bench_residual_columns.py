#!/usr/bin/env python3
"""The reduced sphere's residual columns (core/reduced.py, "The residual columns"): cost per vertex
of SuperLU's full solves (the reference, as before the sparse solves) against the sparse
forward / restricted backward solves, side by side in one run, with the sets they touch; and a
paced 1 kHz loop over the bench's press-and-stroke path with the columns computed on first touch
(full or sparse, on the stepping thread) or by a ColumnPrefetcher thread.

    .venv/bin/python scripts/bench_residual_columns.py solve 4 5 6
    .venv/bin/python scripts/bench_residual_columns.py tick 6 [old,sparse,prefetch,prefetch0,bgfactor]

Uses $DEFORM_SIM_CACHE for the modes (computed on the first run; residual columns in it are
deleted before each tick run). 50 modes, Navier FD, the bench sphere (bench/reduced.py).
"""
import glob
import os
import statistics
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from deform_sim_ros.bench import reduced  # noqa: E402
from deform_sim_ros.core import Simulation  # noqa: E402
from deform_sim_ros.core.reduced import ColumnPrefetcher, ReducedSimulation, _reach  # noqa: E402


def _med(f, args):
    ts = []
    for a in args:
        t0 = time.perf_counter()
        f(a)
        ts.append(time.perf_counter() - t0)
    return statistics.median(ts), max(ts)


def solve(levels):
    """Per-vertex cost (3 columns, rows kept) of 12 vertices among the 4000 highest: full vs sparse."""
    for lv in levels:
        sim = Simulation(reduced.reduced_scene(lv, 50), progress=False)
        t0 = time.perf_counter()
        sim._build_factor()
        tb = time.perf_counter() - t0
        f = sim._factor
        S = f.sparse()
        X = np.asarray(sim.rest_positions)[:sim.n_surface]
        cand = [int(j) for j in np.argsort(-X[:, 2])[:4000] if sim._free_v[j]]
        verts = [cand[i] for i in np.random.default_rng(lv).choice(len(cand), 12, replace=False)]
        sim._residual_blocks(verts[:2], batch=2)                                   # compile, first solves
        sim._residual_blocks(verts[:1], method="full")
        full = _med(lambda j: sim._residual_blocks([j], method="full"), verts)
        one = _med(lambda j: sim._residual_blocks([j]), verts)
        sizes = []
        for j in verts:
            sim._residual_blocks([j])
            sizes.append(S.last + (len(sim._keep_rows(j)),))
        s = np.median(np.array(sizes), axis=0)
        rows = sim._keep_rows(verts[0])                                           # where the backward work is
        want = S.perm_c[f.iperm[(3 * sim._dof_of_vertex[rows][:, None] + np.arange(3)).ravel()]]
        C = np.empty(S.n, np.int64)
        nc = _reach(S.Up, S.Uj, S.parU, S.tree, want, np.zeros(S.n, np.int8), 2, C)
        C = C[:nc]
        rl = S.Up[1:] - S.Up[:-1]
        inw = np.isin(C, want)
        print(f"level {lv}: {S.n} DOFs, nnz(L+U) {f.nnz / 1e6:.1f} M, factor {tb:.2f} s (structure {S.build_s:.2f} s), "
              f"tree walk {S.tree}; load {os.getloadavg()[0]:.2f}")
        print(f"  ms per vertex (3 columns), median (max) of 12: full {1e3 * full[0]:.1f} ({1e3 * full[1]:.1f}) | "
              f"sparse {1e3 * one[0]:.2f} ({1e3 * one[1]:.2f}) | full/sparse {full[0] / one[0]:.1f}")
        print(f"  sets (median): kept {s[4]:.0f} vertices = {3 * s[4]:.0f} DOFs, reach {s[0]:.0f}, closure {s[1]:.0f} "
              f"of {S.n}; multiply-adds per column: forward {s[2] / 1e6:.2f} M, backward {s[3] / 1e6:.2f} M "
              f"(full solve {f.nnz / 1e6:.1f} M)")
        print(f"  backward work in the kept rows {rl[C[inw]].sum() / rl[C].sum():.0%}, in the {np.count_nonzero(~inw)} "
              f"separator DOFs above them {rl[C[~inw]].sum() / rl[C].sum():.0%}")
        for bsz in (4, 8, 16):
            groups = [[int(v) for v in sim._tree.query(X[verts[g]], k=3 * bsz)[1] if sim._free_v[v]][:bsz]
                      for g in range(3)]
            b = _med(lambda grp: sim._residual_blocks(grp, batch=len(grp)), groups)
            print(f"  batch of {bsz} neighbours: {1e3 * b[0] / bsz:.2f} ms per vertex ({1e3 * b[0]:.1f} ms per solve), "
                  f"reach {S.last[0]}, closure {S.last[1]}")
        del sim, f, S


def tick(lv, configs):
    """A paced 1 kHz loop (sleep to the next ms; a late tick re-anchors) over the bench path."""
    path = reduced.probe_path()
    cache = os.environ.get("DEFORM_SIM_CACHE")
    if not cache:
        raise SystemExit("tick: set DEFORM_SIM_CACHE to a scratch directory (its residual columns are deleted)")
    print(f"level {lv}, {len(path)} ticks of 1 ms; load {os.getloadavg()[0]:.2f}", flush=True)
    for name in configs:
        for p in glob.glob(os.path.join(cache, "residual-*.npz")):
            os.remove(p)
        sim = Simulation(reduced.reduced_scene(lv, 50), progress=False)
        if name == "bgfactor":             # the LU built by the prefetcher while the loop ticks, probe away
            pf = ColumnPrefetcher(sim)
            pf.update(path[0])
            ms = np.zeros(3000)
            t_next = time.perf_counter()
            for k in range(len(ms)):
                t0 = time.perf_counter()
                sim.set_probe([0.0, 0.0, 0.5])
                sim.step(1)
                ms[k] = 1e3 * (time.perf_counter() - t0)
                t_next = max(t_next + 1e-3, time.perf_counter())
                while time.perf_counter() < t_next:
                    time.sleep(0.0002)
            pf.stop()
            print(f"  bgfactor   no contact, LU built on the prefetch thread ({sim._factor is not None}): step ms "
                  f"p50 {np.median(ms):.3f} p99 {np.percentile(ms, 99):.2f} max {ms.max():.1f}, "
                  f"> 1 ms: {int(np.sum(ms > 1.0))}/{len(ms)}", flush=True)
            continue
        sim._build_factor()
        if name == "old":
            sim._residual_blocks = lambda need, batch=1, _s=sim: ReducedSimulation._residual_blocks(_s, need, method="full")
        sim._residual_blocks([int(np.argmax(np.asarray(sim.rest_positions)[:, 0]))])   # warm-up, not stored
        pf = ColumnPrefetcher(sim) if name.startswith("prefetch") else None
        if pf is not None:
            pf.update(path[0])
            if name == "prefetch":
                time.sleep(0.25)           # the probe's approach
        ms = np.zeros(len(path))
        colstep = np.zeros(len(path), bool)
        late = 0
        sim.reset()
        t_next = time.perf_counter()
        for k, c in enumerate(path):
            if pf is not None:
                pf.update(c)
            n0 = sim.residual_columns
            t0 = time.perf_counter()
            sim.set_probe(c)
            sim.step(1)
            t1 = time.perf_counter()
            ms[k] = 1e3 * (t1 - t0)
            colstep[k] = sim.residual_columns > n0
            t_next += 1e-3
            if t1 > t_next:
                late += 1
                t_next = t1
            while time.perf_counter() < t_next:
                time.sleep(0.0002)
        if pf is not None:
            pf.stop()
            if pf.error is not None:
                raise pf.error
        print(f"  {name:10s} step ms p50 {np.median(ms):.3f} p99 {np.percentile(ms, 99):.2f} max {ms.max():.1f}; "
              f"> 1 ms: {int(np.sum(ms > 1.0))}, late ticks {late}/{len(ms)}; columns on the stepping thread "
              f"{sim.residual_columns} ({sim.residual_solve_s:.2f} s incl. waits), prefetched "
              f"{sim.residual_columns_prefetched} ({sim.residual_prefetch_s:.2f} s)", flush=True)


if __name__ == "__main__":
    if len(sys.argv) < 3 or sys.argv[1] not in ("solve", "tick"):
        raise SystemExit(__doc__)
    if sys.argv[1] == "solve":
        solve([int(a) for a in sys.argv[2:]])
    else:
        tick(int(sys.argv[2]), sys.argv[3].split(",") if len(sys.argv) > 3 else
             ["old", "sparse", "prefetch", "prefetch0", "bgfactor"])
