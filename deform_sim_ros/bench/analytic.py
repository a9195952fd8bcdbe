"""Closed-form references for the accuracy sweep.

All three are linear systems x'' = −ω² x − c x' whose exact solution from (x0, v0 = 0) is

    x(t) = x0 · e^{−ct/2} (cos ω_d t + c/(2 ω_d) sin ω_d t),   ω_d = √(ω² − c²/4)

- ``spring``: one spring (k = 100 N/m, m = 0.01 kg, ω = 100 rad/s) from a pinned particle,
  stretched axially by 1 mm: the force −k(|x| − l) x̂ is exactly linear along the axis.
- ``damped``: the same with mass-proportional damping c = 20/s (paper's −c m v term).
- ``sphere_mode``: the softest vibration mode φ of the discretised Navier sphere (M⁻¹K φ = −ω² φ,
  shift-invert ARPACK at σ = 0), started as d = 1 mm · φ/max|φ|; the model is linear in d, so the
  modal solution above is exact for the discrete system with the scene's damping c.
"""
from __future__ import annotations

import math

import numpy as np
import scipy.sparse.linalg as spla

from deform_sim_ros.core import SceneError, scene_from_dict

from . import scenes


def modal(t, omega: float, c: float):
    """x(t)/x0 for x'' = −ω²x − c x', x(0) = x0, x'(0) = 0 (underdamped)."""
    wd = math.sqrt(omega * omega - c * c / 4.0)
    t = np.asarray(t, dtype=float)
    return np.exp(-0.5 * c * t) * (np.cos(wd * t) + c / (2.0 * wd) * np.sin(wd * t))


def spring_dict(damping: float = 0.0, k: float = 100.0, m: float = 0.01, **integ) -> dict:
    """One spring between a pinned particle and a free one (1×2 grid; falls back to a 2×2 grid with
    no shear springs and three pins if the core refuses a single row)."""
    d = {"name": "spring" if damping == 0 else "damped_oscillator",
         "body": {"shape": "grid", "rows": 1, "cols": 2, "spacing": 0.05},
         "model": {"type": "mass_spring", "particle_mass": m, "stiffness": k, "shear_stiffness": 0.0,
                   "damping": float(damping)},
         "constraints": [{"pin": {"grid": [[0, 0]]}}],
         "integrator": {"method": "symplectic_euler", "dt": 1e-3, **integ}}
    try:
        scene_from_dict(d)
    except SceneError:
        d["body"].update(rows=2, cols=2)
        d["constraints"] = [{"pin": {"grid": [[0, 0], [0, 1], [1, 0]]}}]
    return d


class Analytic:
    """A reference: ``initial(sim)`` → (x0, v0); ``positions(t)`` → exact (N,3) at time t."""

    def __init__(self, name, scene_dict, T, omega, c, X, d0, free):
        self.name, self.scene_dict, self.T = name, scene_dict, T
        self.omega, self.c, self.X, self.d0, self.free = omega, c, X, d0, free

    def initial(self):
        return self.X + self.d0, np.zeros_like(self.X)

    def positions(self, t):
        return self.X + self.d0 * modal(t, self.omega, self.c)


def spring_case(damping: float = 0.0, amp: float = 1e-3, periods: float = 8.0) -> Analytic:
    from deform_sim_ros.core import Simulation

    d = spring_dict(damping)
    sim = Simulation(scene_from_dict(d))
    X = np.array(sim.rest_positions)
    i = int(np.flatnonzero(~sim.pinned)[-1])
    d0 = np.zeros_like(X)
    d0[i, 0] = amp                        # along the horizontal spring's axis
    k, m = d["model"]["stiffness"], d["model"]["particle_mass"]
    omega = math.sqrt(k / m)
    return Analytic(d["name"], d, periods * 2 * math.pi / omega, omega, float(damping), X, d0, ~sim.pinned)


def sphere_mode_case(level: int = 3, amp: float = 1e-3, periods: float = 3.0) -> Analytic:
    from deform_sim_ros.core import Simulation

    d = scenes.sphere(level, contact=False)
    d["name"] = f"sphere_l{level}_mode"
    sim = Simulation(scene_from_dict(d))
    free = ~sim.pinned
    A = scenes.free_operator(sim.linear_stiffness(), sim.mass, free)
    lam, vec = spla.eigs(A.tocsc(), k=1, sigma=0.0, which="LM", tol=1e-12)
    lam, phi = float(lam[0].real), np.real(vec[:, 0])
    # refine: one Rayleigh quotient on the real vector (ARPACK's is already at ~1e-12)
    omega = math.sqrt(-lam)
    X = np.array(sim.rest_positions)
    d0 = np.zeros_like(X)
    d0[free] = phi.reshape(-1, 3)
    d0 *= amp / np.max(np.linalg.norm(d0, axis=1))
    c = float(d["model"]["damping"])
    return Analytic(d["name"], d, periods * 2 * math.pi / omega, omega, c, X, d0, free)
