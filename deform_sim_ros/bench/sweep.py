"""Speed versus accuracy: model × integrator × dt × resolution, with and without the probe.

For every point the scene is built with the requested (method, dt) and the core's default
``on_unstable: substep`` (so a dt beyond an explicit bound costs its substeps, as a user would pay),
stepped to the case's horizon T, and measured:

- cost: CPU µs per simulated second (``time.process_time``), median over repeats;
- error: relative RMS trajectory error over n_samples equally spaced instants,
  e = √(Σ_t Σ_i |x_i(t) − x*_i(t)|²) / √(Σ_t Σ_i |x*_i(t) − X_i|²),
  against x* = the closed form (:mod:`.analytic`) or the same scene with RK4 at a step 16× smaller
  than the smallest dt of the sweep (one reference per case, at least as accurate as dt/16 for each);
- with the probe: the relative RMS error of the probe force as well.

A point the core refuses (SceneError: e.g. forward Euler needing more than max_substeps) or that
diverges (SimulationDiverged) is kept with its status and message.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np

from deform_sim_ros.core import SceneError, Simulation, SimulationDiverged, scene_from_dict
from deform_sim_ros.core.simulation import State

from . import analytic, scenes
from .progress import Progress

METHODS = ("forward_euler", "symplectic_euler", "rk4", "implicit_euler")
DTS_FULL = (2.5e-4, 5e-4, 1e-3, 2e-3, 4e-3, 8e-3, 1.6e-2)
DTS_QUICK = (5e-4, 1e-3, 4e-3)


@dataclass
class Case:
    name: str
    model: str
    body: str
    resolution: str
    probe: bool
    scene: dict
    T: float
    n_samples: int = 10
    exact: object = None          # analytic.Analytic or None (RK4 reference)
    repeats: int = 3
    ref_dt: float | None = None
    _ref: tuple | None = field(default=None, repr=False)


def _prepare(sim, case: Case):
    if case.exact is not None:
        x0, v0 = case.exact.initial()
        sim.set_state(State(x0, v0, 0, np.zeros(3)))
    if case.probe:
        sim.set_probe(scenes.probe_press(sim))


class TooSlow(Exception):
    """A point whose projected run time exceeds the per-point budget (reported as skipped)."""


POINT_BUDGET_S = 12.0


def _run(case: Case, method: str, dt: float, repeats: int):
    """(samples (S,N,3), probe forces (S,3), cost µs/sim s, sim) for one point."""
    d = scenes.with_integrator(case.scene, method=method, dt=float(dt))
    sim = Simulation(scene_from_dict(d))
    n_total = max(1, int(round(case.T / dt)))
    _prepare(sim, case)
    sim.step(1)                                  # warm-up (first-call dispatch, caches)
    t0 = time.process_time()
    sim.step(1)                                  # a projection of the point's cost
    one = time.process_time() - t0
    if one * n_total * repeats > POINT_BUDGET_S:
        repeats = 1
        if one * n_total > POINT_BUDGET_S:
            raise TooSlow(f"projected {one * n_total:.0f} s for {n_total} steps of {one * 1e3:.3g} ms "
                          f"(> {POINT_BUDGET_S:g} s per point)")
    every = max(1, n_total // case.n_samples)
    chunks = [every] * (n_total // every) + ([n_total % every] if n_total % every else [])
    costs = []
    xs = fs = None
    for r in range(repeats):
        sim.reset()
        _prepare(sim, case)
        xs_r, fs_r = [], []
        cpu = 0
        for c in chunks:
            t0 = time.process_time_ns()
            sim.step(c)
            cpu += time.process_time_ns() - t0
            xs_r.append(np.array(sim.positions))
            fs_r.append(sim.probe_force)
        costs.append(cpu / 1e3 / (n_total * dt))
        xs, fs = xs_r, fs_r
    times = np.cumsum(chunks) * dt
    return times, np.stack(xs), np.stack(fs), float(np.median(costs)), sim


def _reference(case: Case, dts):
    if case._ref is not None:
        return case._ref
    if case.exact is not None:
        case._ref = ("analytic", None)
        return case._ref
    ref_dt = case.ref_dt or min(dts) / 16.0
    d = scenes.with_integrator(case.scene, method="rk4", dt=ref_dt)
    sim = Simulation(scene_from_dict(d))
    _prepare(sim, case)
    samples = {}
    t_need = {}
    case._ref = ("rk4", {"sim": sim, "dt": ref_dt, "x": samples, "f": {}, "t_need": t_need})
    return case._ref


def _ref_at(case: Case, times):
    """Reference positions and probe forces at ``times`` (advancing the RK4 reference lazily)."""
    kind, ref = case._ref
    if kind == "analytic":
        return np.stack([case.exact.positions(t) for t in times]), None
    sim, rdt = ref["sim"], ref["dt"]
    xs, fs = [], []
    for t in times:
        key = round(t / rdt)
        if key not in ref["x"]:
            if key < sim.steps:     # rewind (a different dt grid asked for an earlier time)
                sim.reset()
                _prepare(sim, case)
            sim.step(key - sim.steps)
            ref["x"][key] = np.array(sim.positions)
            ref["f"][key] = sim.probe_force
        xs.append(ref["x"][key])
        fs.append(ref["f"][key])
    return np.stack(xs), np.stack(fs)


def default_cases(quick: bool) -> list[Case]:
    """Closed forms first, then flags and spheres interleaved from cheap to expensive (so that a
    time budget cuts the largest bodies, not a whole model)."""
    T_sp, T_fl = (0.03, 0.1) if quick else (0.1, 0.2)
    rep = 2 if quick else 3
    cases = []
    for a in (analytic.spring_case(0.0), analytic.spring_case(20.0),
              analytic.sphere_mode_case(2 if quick else 3, periods=1.0 if quick else 3.0)):
        model = "navier_fd" if "sphere" in a.name else "mass_spring"
        cases.append(Case(a.name, model, "analytic", a.name, False, a.scene_dict, a.T, 20, exact=a, repeats=rep))

    def flag_cases(r, c):
        d = scenes.flag(r, c)
        big = r * c > 2500
        return [Case(d["name"], "mass_spring", "flag", f"{r}x{c}", p, d, T_fl / 3 if big else T_fl,
                     repeats=1 if big else rep) for p in (False, True)]

    def sphere_cases(lv):
        out = []
        for p in (False, True):
            d = scenes.sphere(lv, initial=None if p else 0.005)
            T = T_sp if lv <= 4 else T_sp / (2 if lv == 5 else 4)
            out.append(Case(d["name"], "navier_fd", "sphere", f"level {lv}", p, d, T, repeats=rep if lv <= 4 else 1))
        return out

    order = ([("f", (8, 10)), ("s", 2), ("s", 3)] if quick else
             [("f", (8, 10)), ("s", 2), ("s", 3), ("s", 4), ("f", (20, 20)), ("s", 5), ("f", (50, 50)),
              ("f", (100, 100)), ("s", 6)])
    for kind, arg in order:
        cases += flag_cases(*arg) if kind == "f" else sphere_cases(arg)
    return cases


def run_sweep(quick: bool = False, methods=METHODS, dts=None, cases=None, progress: bool = True,
              deadline_s: float | None = None) -> list[dict]:
    """Run the sweep; returns one row (dict) per point."""
    dts = tuple(dts or (DTS_QUICK if quick else DTS_FULL))
    rows = []
    t_start = time.monotonic()
    with scenes.omega_cache():
        cases = cases if cases is not None else default_cases(quick)
        total = len(cases) * len(methods) * len(dts)
        with Progress(total, "bench sweep", enabled=progress) as bar:
            for case in cases:
                _reference(case, dts)
                for method in methods:
                    for dt in dts:
                        row = {"case": case.name, "model": case.model, "body": case.body,
                               "resolution": case.resolution, "probe": int(case.probe), "method": method,
                               "dt": dt, "reference": "analytic" if case.exact is not None else "rk4_dt/16"}
                        if deadline_s is not None and time.monotonic() - t_start > deadline_s:
                            row.update(status="skipped", message="time budget exhausted")
                            rows.append(row)
                            bar.update(f"{case.name} skipped")
                            continue
                        try:
                            times, xs, fs, cost, sim = _run(case, method, dt, case.repeats)
                            xr, fr = _ref_at(case, times)
                            X = np.asarray(sim.rest_positions)
                            den = math.sqrt(float(np.sum((xr - X) ** 2)))
                            err = math.sqrt(float(np.sum((xs - xr) ** 2))) / max(den, 1e-300)
                            ferr = float("nan")
                            if case.probe and fr is not None and np.linalg.norm(fr) > 0:
                                ferr = float(np.linalg.norm(fs - fr) / np.linalg.norm(fr))
                            row.update(status="ok", n_vertices=len(X), substeps=sim.substeps, h=sim.h,
                                       cost_us_per_sim_s=cost, step_us=cost * dt, error=err, force_error=ferr,
                                       message="; ".join(sim.warnings))
                        except SceneError as exc:
                            row.update(status="refused", message=str(exc))
                        except SimulationDiverged as exc:
                            row.update(status="diverged", message=str(exc))
                        except TooSlow as exc:
                            row.update(status="skipped", message=str(exc))
                        rows.append(row)
                        bar.update(f"{case.name} {method} dt={dt:g}")
    return rows


def pareto(points):
    """Indices of the non-dominated (cost, error) points, sorted by cost (lower is better in both)."""
    order = sorted(range(len(points)), key=lambda i: (points[i][0], points[i][1]))
    best = math.inf
    front = []
    for i in order:
        if points[i][1] < best:
            front.append(i)
            best = points[i][1]
    return front
