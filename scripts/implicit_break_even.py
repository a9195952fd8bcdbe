#!/usr/bin/env python3
"""Run from the repository root: PYTHONPATH=$PWD python scripts/implicit_break_even.py

E vs substeps on the level-4 sphere at dt = 1 ms: symplectic (core's automatic substeps) vs implicit, µs per step, median of 5 blocks of 20 steps, probe pressed 3 mm and held; same run."""
import statistics, time, numpy as np
from deform_sim_ros.core import Simulation, scene_from_dict
from deform_sim_ros.bench import scenes
def blk(sim, n=20, reps=5):
    out=[]
    for _ in range(reps):
        sim.reset(); sim.set_probe(scenes.probe_press(sim)); sim.step(3)
        t=time.process_time_ns(); sim.step(n); out.append((time.process_time_ns()-t)/1e3/n)
    return statistics.median(out)
with scenes.omega_cache():
    for E in (4e4, 1e7, 1e9):
        r={}
        for m in ("symplectic_euler","implicit_euler"):
            sim = Simulation(scene_from_dict(scenes.sphere(4, young=E, method=m, dt=1e-3)))
            r[m]=(sim.substeps, blk(sim), sim._implicit.mean_iterations if sim._implicit else None)
        print(f"| {E:g} | {r['symplectic_euler'][0]} | {r['symplectic_euler'][1]:.0f} | {r['implicit_euler'][1]:.0f} | {r['implicit_euler'][2]:.1f} | {r['symplectic_euler'][1]/r['implicit_euler'][1]:.2f} |", flush=True)
