"""Reduced (modal) models against their full models (``deform-sim bench --reduced``).

For each scene (the bench sphere, :func:`scenes.sphere`, Navier FD — or ``linear_fem`` with
``--models`` — at a level) and each modal count R, the reduced model (``model.reduction: {type: modal, modes: R}``) and the full model run
the same probe path through the public :class:`~deform_sim_ros.core.Simulation` API: a press to
``DEPTH`` below the top of the sphere over ``PRESS_S``, a hold, a stroke of ``STROKE_RAD`` rad
along the surface (x–z plane, the depth kept) over ``STROKE_S``, and a hold (:func:`probe_path`).

Columns of ``reduced.csv``:

- ``cost_us_per_step``: median CPU µs (``time.process_time``) of one ``step(1)`` over the whole
  path (the full model's row: its own, measured in the same run); ``cost_mean_us``, ``cost_max_us``
  also (the reduced model computes S⁻¹ columns when the patch first reaches a vertex: that is in
  the mean and the max); ``cost_ratio`` = reduced median / full median.
- ``force_rms_error_rel``: RMS over all steps of |F_red − F_full| over RMS |F_full| (N/N).
- ``displacement_rms_error_rel``: RMS over ``FRAMES`` frames along the path of ‖u_red − u_full‖
  over RMS ‖u_full‖ (all vertices).
- ``cost_warm_*``: the same path run again on the same reduced simulation (every residual column
  it needs already computed: what a run finds whose cache holds the touched vertices).
- ``precompute_s`` (wall) / ``precompute_cpu_s``: the eigensolve (0 for the full model);
  ``cache_load_s``: a second build of the same scene from the disk cache (whole
  ``Simulation(...)``, wall s); ``residual_solve_s``: wall s spent on S⁻¹ columns in the cold run.
"""
from __future__ import annotations

import math
import os
import statistics
import tempfile
import time

import numpy as np

from deform_sim_ros.core import Simulation, scene_from_dict

from . import scenes
from .progress import Progress

COLUMNS = ("scene", "level", "modes", "cost_us_per_step", "force_rms_error_rel", "displacement_rms_error_rel",
           "precompute_s")
EXTRA = ("cost_mean_us", "cost_max_us", "cost_ratio", "cost_warm_us", "cost_warm_mean_us", "cost_warm_max_us",
         "precompute_cpu_s", "cache_load_s", "residual_columns", "residual_solve_s", "n_vertices")
DEPTH = 3e-3           # m
PRESS_S, HOLD_S, STROKE_S, END_S = 0.3, 0.2, 0.8, 0.2
STROKE_RAD = 0.2       # rad along the sphere (20 mm at R = 0.1 m)
FRAMES = 6


def probe_path(dt: float = 1e-3, radius: float = scenes.SPHERE_R, probe_r: float = 0.01, depth: float = DEPTH,
               scale: float = 1.0) -> np.ndarray:
    """(steps, 3) probe centres (m): press at the top, hold, stroke along the surface, hold.
    ``scale`` shortens every phase (tests)."""
    n = [max(1, int(round(s * scale / dt))) for s in (PRESS_S, HOLD_S, STROKE_S, END_S)]
    d = np.concatenate([np.linspace(0, depth, n[0] + 1)[1:], np.full(n[1] + n[2] + n[3], depth)])
    ang = np.concatenate([np.zeros(n[0] + n[1]), np.linspace(0, STROKE_RAD, n[2] + 1)[1:], np.full(n[3], STROKE_RAD)])
    rho = radius + probe_r - d
    return np.stack([rho * np.sin(ang), np.zeros_like(ang), rho * np.cos(ang)], axis=1)


def run_path(sim: Simulation, path: np.ndarray, frames: int = FRAMES):
    """Forces (steps,3) N, CPU µs per step (steps,), displacements at ``frames`` evenly spaced steps."""
    sim.reset()
    F = np.zeros((len(path), 3))
    cost = np.zeros(len(path))
    at = set(np.linspace(len(path) // frames, len(path) - 1, frames).astype(int).tolist())
    X = np.asarray(sim.rest_positions)
    disp = []
    for k, c in enumerate(path):
        sim.set_probe(c)
        t0 = time.process_time_ns()
        sim.step(1)
        cost[k] = (time.process_time_ns() - t0) / 1e3
        F[k] = sim.probe_force
        if k in at:
            disp.append(np.asarray(sim.positions) - X)
    return F, cost, disp


def reduced_scene(level: int, modes: int | None, model: str = "navier_fd") -> dict:
    d = scenes.sphere(level)
    d["model"]["type"] = model
    d["name"] = f"sphere_l{level}" + ("" if model == "navier_fd" else f"_{model}") + (f"_modal{modes}" if modes else "")
    if modes:
        d["model"]["reduction"] = {"type": "modal", "modes": int(modes)}
    return d


def compare(level: int, modes_list, scale: float = 1.0, progress: bool = True, cache: str | None = None,
            model: str = "navier_fd"):
    """Rows for one level: the full model, then each R (see the module docstring)."""
    path = probe_path(scale=scale)
    full = Simulation(reduced_scene(level, None, model))
    name = f"sphere_l{level}" + ("" if model == "navier_fd" else f"_{model}")
    Ff, cf, df = run_path(full, path)
    rms_f = math.sqrt(np.mean(np.sum(Ff ** 2, axis=1)))
    rms_u = math.sqrt(np.mean([np.mean(np.sum(u ** 2, axis=1)) for u in df]))
    med_full = statistics.median(cf)
    rows = [{"scene": name, "level": level, "modes": 0, "cost_us_per_step": med_full,
             "force_rms_error_rel": 0.0, "displacement_rms_error_rel": 0.0, "precompute_s": 0.0,
             "cost_mean_us": float(np.mean(cf)), "cost_max_us": float(np.max(cf)), "cost_ratio": 1.0,
             "cost_warm_us": med_full, "cost_warm_mean_us": float(np.mean(cf)), "cost_warm_max_us": float(np.max(cf)),
             "precompute_cpu_s": 0.0, "cache_load_s": 0.0, "residual_columns": 0, "residual_solve_s": 0.0,
             "n_vertices": len(full.rest_positions), "kind": "full"}]
    old = os.environ.get("DEFORM_SIM_CACHE")
    tmp = None
    if cache is None:
        tmp = tempfile.TemporaryDirectory(prefix="deform_sim_bench_")
        cache = tmp.name
    os.environ["DEFORM_SIM_CACHE"] = cache
    try:
        with Progress(len(modes_list), f"reduced level {level}", enabled=progress) as bar:
            for R in modes_list:
                d = reduced_scene(level, R, model)
                red = Simulation(d)
                pre = red.basis.precompute_s
                t0 = time.perf_counter()
                again = Simulation(scene_from_dict(d))
                load_s = time.perf_counter() - t0
                assert again.basis.from_cache
                del again
                Fr, cr, dr = run_path(red, path)
                _, cw, _ = run_path(red, path)          # again: the residual columns are all known
                ef = math.sqrt(np.mean(np.sum((Fr - Ff) ** 2, axis=1))) / rms_f if rms_f > 0 else math.nan
                eu = math.sqrt(np.mean([np.mean(np.sum((a - b) ** 2, axis=1)) for a, b in zip(dr, df)])) / rms_u
                med = statistics.median(cr)
                rows.append({"scene": name, "level": level, "modes": red.n_modes, "cost_us_per_step": med,
                             "force_rms_error_rel": ef, "displacement_rms_error_rel": eu, "precompute_s": pre,
                             "cost_mean_us": float(np.mean(cr)), "cost_max_us": float(np.max(cr)),
                             "cost_ratio": med / med_full, "cost_warm_us": statistics.median(cw),
                             "cost_warm_mean_us": float(np.mean(cw)), "cost_warm_max_us": float(np.max(cw)),
                             "precompute_cpu_s": red.basis.precompute_cpu_s, "cache_load_s": load_s,
                             "residual_columns": red.residual_columns, "residual_solve_s": red.residual_solve_s,
                             "n_vertices": len(red.rest_positions),
                             "kind": "reduced"})
                bar.update(f"R={R}")
    finally:
        if old is None:
            os.environ.pop("DEFORM_SIM_CACHE", None)
        else:
            os.environ["DEFORM_SIM_CACHE"] = old
        if tmp is not None:
            tmp.cleanup()
    return rows


LEVELS_FULL = {4: (10, 25, 50, 100, 200), 6: (50, 100)}
LEVELS_QUICK = {3: (10, 40)}    # level 2's 28 mm edges make the first-touch transients differ by ~5 %
# FEM fills the ball with tetrahedra: level 4 is 4387 nodes, 17 680 tetrahedra (1.2 ms per full step)
LEVELS_FEM = {3: (25, 100), 4: (50, 100)}
LEVELS_FEM_QUICK = {2: (10, 40)}


def run_reduced(quick: bool = False, progress: bool = True, levels=None, models=("navier_fd",)):
    """Rows for each model of ``models`` (linear ones: core.scene.REDUCED_MODELS) and level."""
    from deform_sim_ros.core import SceneError
    from deform_sim_ros.core.scene import REDUCED_MODELS

    rows = []
    for model in models:
        if model not in REDUCED_MODELS:
            raise SceneError("--models", model, f"a model with a reduction: one of {list(REDUCED_MODELS)}")
        fem = model != "navier_fd"
        plan = (LEVELS_FEM_QUICK if quick else LEVELS_FEM) if fem else (LEVELS_QUICK if quick else LEVELS_FULL)
        if levels:
            plan = {lv: plan.get(lv, (25, 50, 100)) for lv in levels}
        for lv, modes in plan.items():
            rows += compare(lv, modes, scale=0.5 if quick else 1.0, progress=progress, model=model)
    return rows
