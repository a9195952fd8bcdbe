"""Largest stable dt against stiffness, measured, beside the theoretical bound.

Measurement (per body, integrator, stiffness):

- the scene is built once with ``on_unstable: ignore`` and one substep (so the core does not
  substep), with the linear parts only: pins and damping kept; gravity, drag, pole and probe
  removed (they do not change the stiffest mode, and the pole projection is not linear);
- a trial at step h builds the scene at dt = h (the eigen-solve is memoised by
  :func:`.scenes.omega_cache`, not repeated per trial), starts from a seeded random
  displacement of 1e-6 × the mean edge length on the free vertices (it contains every mode, the
  stiffest included) and runs ``steps`` steps (default 2000: ≥ 300 periods of the stiffest mode for
  symplectic Euler and RK4 near their bounds), checking the energy every 100 steps;
- unstable = SimulationDiverged (non-finite or runaway displacement), non-finite energy, or energy
  above ``growth`` (default 100) × its initial value; the bracket [stable, unstable] is found by
  doubling from 1e-7 s and closed by bisection to a relative width ``rtol`` (default 1e-4).

Theory: dt_max(method, ω_max, c) of :mod:`deform_sim_ros.core.stability` with the core's ω_max
(ARPACK ``eigs`` on M⁻¹K over the free DOF; power iteration is reported beside it as a check)
and c the stiffest mode's damping rate (``sim.mode_damping``). For symplectic Euler the step
matrix of x'' = −ω²x − c x' has trace 2 − ch − ω²h² and determinant 1 − ch; Jury's conditions give
ω²h² + 2ch < 4, i.e. h < (−c + √(c² + 4ω²))/ω² (= 2/ω at c = 0).

Forward Euler's bound is c/ω² (no stable step without damping); just above it the instability grows
by e only every ~2/(c h ε) steps, so a finite run *overestimates* it: the measured value for forward
Euler is a finite-horizon one ("stable for ``steps`` steps") and is flagged so.
Implicit Euler has no bound: it is checked at dt up to ``h_cap`` and reported as ≥ the largest dt
that stayed stable.
"""
from __future__ import annotations

import math
import time

import numpy as np

from deform_sim_ros.core import SceneError, Simulation, SimulationDiverged, scene_from_dict
from deform_sim_ros.core.simulation import State
from deform_sim_ros.core.stability import dt_max

from . import scenes
from .progress import Progress

EXPLICIT = ("forward_euler", "symplectic_euler", "rk4")
STIFFNESSES = tuple(10.0 ** e for e in range(-2, 8))        # N/m, 1e-2 … 1e7


def linear_dict(d: dict, method: str = "symplectic_euler") -> dict:
    """The scene's linear part: pins and damping; no gravity, drag, pole, probe, initial offset."""
    d = {k: v for k, v in d.items() if k not in ("forces", "contact", "initial")}
    d["constraints"] = [c for c in d.get("constraints", []) if "pin" in c or "anchor" in c]
    d["integrator"] = {"method": method, "dt": 1e-3, "substeps": 1, "on_unstable": "ignore"}
    return d


class Trial:
    """A built simulation that can be re-timed and started from the same perturbation."""

    def __init__(self, scene_dict: dict, method: str, amp: float = 1e-6, seed: int = 0,
                 steps: int = 2000, growth: float = 100.0, check_every: int = 100):
        self.scene_dict = linear_dict(scene_dict, method)
        self.method, self.steps, self.growth, self.check_every = method, steps, growth, check_every
        self.sim = Simulation(scene_from_dict(self.scene_dict))
        rng = np.random.default_rng(seed)
        X = np.array(self.sim.rest_positions)
        d = rng.standard_normal(X.shape) * amp * scenes.mean_edge(self.sim)
        d[self.sim.pinned] = 0.0
        self.x0 = X + d
        self.trials = 0

    @property
    def theory(self) -> float:
        return dt_max(self.method, self.sim.omega_max, self.sim.mode_damping)

    def _sim_for(self, h: float):
        """A fresh simulation at step h (ω_max comes from the memo of :func:`.scenes.omega_cache`)."""
        d = {**self.scene_dict, "integrator": {**self.scene_dict["integrator"], "dt": float(h)}}
        return Simulation(scene_from_dict(d))

    def stable(self, h: float) -> bool:
        self.trials += 1
        sim = self._sim_for(h)
        sim.set_state(State(self.x0.copy(), np.zeros_like(self.x0), 0, np.zeros(3)))
        e0 = sim.energy()
        try:
            done = 0
            while done < self.steps:
                n = min(self.check_every, self.steps - done)
                sim.step(n)
                done += n
                e = sim.energy()
                if not math.isfinite(e) or e > self.growth * e0:
                    return False
        except SimulationDiverged:
            return False
        return bool(np.all(np.isfinite(sim.positions)))


H_CAP = 0.1     # the scene schema's largest dt (s); a bound above it is reported as ≥ H_CAP


def largest_stable_dt(trial: Trial, h_min: float = 1e-7, h_cap: float = H_CAP, rtol: float = 1e-4):
    """(h_stable, h_unstable) bracketing the largest stable step; h_unstable = inf if none found ≤ h_cap."""
    if trial.method == "implicit_euler":
        h_cap = min(h_cap, 0.1)
        for h in (1e-3, 1e-2, 0.1):
            if h > h_cap or not trial.stable(h):
                return (h / 10.0, h)
        return (h_cap, math.inf)
    lo, hi = 0.0, h_min
    while trial.stable(hi):
        if hi >= h_cap:
            return (h_cap, math.inf)
        lo, hi = hi, min(hi * 2.0, h_cap)
    if lo == 0.0:
        return (0.0, hi)
    while (hi - lo) > rtol * hi:
        mid = 0.5 * (lo + hi)
        if trial.stable(mid):
            lo = mid
        else:
            hi = mid
    return (lo, hi)


def measure(scene_dict: dict, method: str, **kw) -> dict:
    steps = kw.pop("steps", 2000)
    if method == "implicit_euler":      # no bound to find; 200 steps at each of 1e-3, 1e-2, 0.1 s
        steps = min(steps, 200)
    t0 = time.process_time()
    with scenes.omega_cache():
        tr = Trial(scene_dict, method, steps=steps)
        lo, hi = largest_stable_dt(tr, **kw)
    sim = tr.sim
    th = tr.theory
    return {"method": method, "omega_max": sim.omega_max, "mode_damping": sim.mode_damping,
            "theory_dt": th, "two_over_omega": 2.0 / sim.omega_max if sim.omega_max > 0 else math.inf,
            "measured_dt": lo, "unstable_dt": hi,
            "ratio": lo / th if (math.isfinite(th) and th > 0 and math.isfinite(lo)) else float("nan"),
            "finite_horizon": method == "forward_euler", "censored": not math.isfinite(hi), "steps": steps, "trials": tr.trials,
            "cpu_s": time.process_time() - t0}


def stiffness_sweep(quick: bool = False, methods=EXPLICIT + ("implicit_euler",), progress: bool = True) -> list[dict]:
    """Largest stable dt for the 8×10 flag (spring k) and the level-2 sphere (E = k / mean edge)."""
    ks = STIFFNESSES[::3] if quick else STIFFNESSES
    steps = 1000 if quick else 2000
    rows = []
    bodies = []
    with scenes.omega_cache():
        probe = Simulation(scene_from_dict(linear_dict(scenes.sphere(2))))
        l_edge = scenes.mean_edge(probe)
        for k in ks:
            bodies.append(("flag_8x10", "mass_spring", k, k,
                           scenes.flag(8, 10, stiffness=k, shear=k / 10, spring_damping=0.0, damping=0.2,
                                       particle_mass=0.01)))
            bodies.append(("sphere_l2", "navier_fd", k, k / l_edge, scenes.sphere(2, young=k / l_edge)))
        with Progress(len(bodies) * len(methods), "bench stability", enabled=progress) as bar:
            for name, model, k, param, d in bodies:
                for m in methods:
                    try:
                        r = measure(d, m, steps=steps, rtol=1e-3 if quick else 1e-4)
                        r.update(status="ok")
                    except SceneError as exc:
                        r = {"method": m, "status": "refused", "message": str(exc)}
                    r.update(body=name, model=model, stiffness=k,
                             young=param if model == "navier_fd" else float("nan"))
                    rows.append(r)
                    bar.update(f"{name} k={k:g} {m}")
    return rows
