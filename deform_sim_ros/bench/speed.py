"""µs per step (issue #2): the 8×10 flag, a 100×100 cloth and the level-4 sphere, each integrator.

One core, CPU time of this process, median over repeats. The flag and the sphere are measured
twice: free, and with the probe pressed in and held ("+ probe"). Two costs per point:

- ``step1_us``: a Python loop of ``sim.step(1)`` (what a 1 kHz node pays per tick), per call;
- ``stepn_us``: one ``sim.step(n)`` call divided by n (the compiled loop amortised).

Every point is stepped with one substep and ``on_unstable: ignore`` (the cost of one step of that
integrator at dt = 1 ms, whatever its bound; a block that diverges is reset and retried).
In-run baselines, measured in the same process so ratios are meaningful on a shared machine:

- ``csr_matvec``: scipy CSR product K·d with the body's linear stiffness (``sim.linear_stiffness()``,
  the same matrix for the sphere), 3N×3N;
- ``numpy_forces``: a plain-numpy vectorised force evaluation (springs: gather, eq. 4, scatter with
  ``np.bincount``; Navier: the core's numpy reference ``NavierStencil.forces``).
"""
from __future__ import annotations

import statistics
import time

import numpy as np

from deform_sim_ros.core import SimulationDiverged, load_scene, scene_from_dict

from . import scenes
from .progress import Progress

METHODS = ("forward_euler", "symplectic_euler", "rk4", "implicit_euler")
TARGETS_US = {"flag_8x10": 5.0, "cloth_100x100": 500.0, "sphere_l4": 60.0}   # symplectic Euler, issue #2
IMPLICIT_GOALS = {"flag_8x10": "≤ 10× symplectic", "cloth_100x100": "≤ 1500 µs (PyBullet implicit cloth: 31900)",
                  "sphere_l4": "≤ 10× symplectic"}   # issue 11 part 3
MEASURED_ELSEWHERE = {   # issue #2, same work on this machine (µs): PyBullet, MuJoCo flex, numpy, numba
    "flag_8x10": "PyBullet 6.9, MuJoCo 29–40, numpy 43, compiled 2–3",
    "cloth_100x100": "PyBullet 19600, MuJoCo 4600, numpy 1400, compiled 300",
    "sphere_l4": "Navier step: numpy gather/scatter 390, scipy CSR 102, compiled stencil 55",
}


BENDING_B = 1.0e-5   # N·m: the flag's polyester (config/flag.yaml), for the "+ bending" cloth row


def cloth_dict(method="symplectic_euler", dt=1e-3, bending: float = 0.0) -> dict:
    """The 100×100 cloth of issue #2; ``bending`` B (N·m) > 0 adds core/bending.py (issue 18)."""
    d = {"name": "cloth_100x100",
            "body": {"shape": "grid", "rows": 100, "cols": 100, "spacing": 0.01},
            "model": {"type": "mass_spring", "particle_mass": 0.001, "stiffness": 100.0},
            "forces": ["gravity"], "constraints": [{"pin": {"grid": [[0, 0], [0, -1]]}}],
            "integrator": {"method": method, "dt": dt}}
    if bending > 0:
        d["model"]["bending_stiffness"] = bending
    return d


def speed_scenes():
    """(row name, scene for a method, probe setup or None): the three bodies, and the flag and
    the sphere again with the probe pressed in and held (:func:`.scenes.probe_press`)."""
    fl = load_scene("flag")
    sp = load_scene("sphere")

    def press(sim):
        sim.set_probe(scenes.probe_press(sim))
    flag = lambda m: fl.with_integrator(method=m, dt=1e-3, substeps=1, on_unstable="ignore")
    sphere = lambda m: sp.with_integrator(method=m, dt=1e-3, substeps=1, on_unstable="ignore")
    return [("flag_8x10", flag, None),
            ("flag_8x10 + probe", flag, press),
            ("cloth_100x100", lambda m: scene_from_dict(cloth_dict(m)).with_integrator(substeps=1, on_unstable="ignore"), None),
            ("cloth_100x100 + bending", lambda m: scene_from_dict(cloth_dict(m, bending=BENDING_B)).with_integrator(
                substeps=1, on_unstable="ignore"), None),
            ("sphere_l4", sphere, None),
            ("sphere_l4 + probe", sphere, press)]


def _block_us(sim, n: int, per_call: bool, repeats: int, setup=None) -> float:
    samples = []
    tries = 0
    while len(samples) < repeats and tries < 4 * repeats:
        tries += 1
        sim.reset()
        if setup is not None:
            setup(sim)
        try:
            t0 = time.process_time_ns()
            if per_call:
                for _ in range(n):
                    sim.step(1)
            else:
                sim.step(n)
            samples.append((time.process_time_ns() - t0) / 1e3 / n)
        except SimulationDiverged:
            continue
    return float(statistics.median(samples)) if samples else float("nan")


def numpy_spring_forces(x, v, idx, par):
    """Plain-numpy eq. 4–5 for all springs (gather, per-spring force, bincount scatter), N."""
    i, j = idx[:, 0], idx[:, 1]
    dx = x[i] - x[j]
    L = np.sqrt(np.einsum("ij,ij->i", dx, dx))
    L = np.where(L < 1e-12, np.inf, L)
    dv = v[i] - v[j]
    mag = -(par[:, 1] * (L - par[:, 0]) + par[:, 2] * np.einsum("ij,ij->i", dv, dx) / L) / L
    fs = mag[:, None] * dx
    n = len(x)
    out = np.empty((n, 3))
    for k in range(3):
        out[:, k] = np.bincount(i, fs[:, k], n) - np.bincount(j, fs[:, k], n)
    return out


def baselines(sim, repeats: int = 7) -> dict:
    X = np.asarray(sim.rest_positions)
    rng = np.random.default_rng(0)
    d = rng.standard_normal(X.shape) * 1e-4
    K = sim.linear_stiffness().tocsr()
    df = d.reshape(-1).copy()
    inner = 20
    out = {"csr_matvec_us": _med(lambda: K @ df, repeats, inner)}
    if getattr(sim, "_springs", None) is not None:
        s = sim._springs
        x = X + d
        v = np.zeros_like(X)
        out["numpy_forces_us"] = _med(lambda: numpy_spring_forces(x, v, s.idx, s.par), repeats, inner)
    elif getattr(sim, "_navier", None) is not None:
        nv = sim._navier
        out["numpy_forces_us"] = _med(lambda: nv.forces(d), repeats, inner)
    return out


def _med(fn, repeats, inner):
    fn()
    ts = []
    for _ in range(repeats):
        t0 = time.process_time_ns()
        for _ in range(inner):
            fn()
        ts.append((time.process_time_ns() - t0) / 1e3 / inner)
    return float(statistics.median(ts))


def speed_table(quick: bool = False, methods=METHODS, progress: bool = True) -> list[dict]:
    """One row per (scene, method). ``implicit_over_explicit``: the implicit row's step(n)/n over
    the symplectic row's of the same scene, both measured in this run (issue 11 part 3: ≤ 10 on
    the flag and the sphere, with and without the probe; the cloth: ≤ 1.5 ms per step)."""
    from deform_sim_ros.core import Simulation

    rows = []
    reps = 5 if quick else 11
    items = speed_scenes()
    with scenes.omega_cache(), Progress(len(items) * len(methods), "bench speed", enabled=progress) as bar:
        for name, make, setup in items:
            base = None
            explicit = None
            body = name.split(" ")[0]
            for m in methods:
                sim = Simulation(make(m))
                if base is None:
                    base = baselines(sim, repeats=reps)
                n_call = {"flag_8x10": 500, "cloth_100x100": 20, "sphere_l4": 50}[body]
                if setup is not None:
                    setup(sim)
                sim.step(2)           # compile / warm caches
                s1 = _block_us(sim, n_call, True, reps, setup)
                sn = _block_us(sim, n_call, False, reps, setup)
                dt_used = sim.dt
                if m != "implicit_euler" and not sn == sn:
                    # every block diverged at dt = 1 ms (the fabric flag's bound is 0.17 ms): one
                    # explicit step costs the same at any dt, so time it at 0.9 × its bound
                    sim = Simulation(make(m).with_integrator(dt=0.9 * sim.dt_bound))
                    dt_used = sim.dt
                    if setup is not None:
                        setup(sim)
                    sim.step(2)
                    s1 = _block_us(sim, n_call, True, reps, setup)
                    sn = _block_us(sim, n_call, False, reps, setup)
                if m == "symplectic_euler":
                    explicit = sn
                row = {"scene": name, "method": m, "n_vertices": len(sim.positions), "dt": dt_used,
                       "step1_us": s1, "stepn_us": sn, **base,
                       "step_over_csr": sn / base["csr_matvec_us"],
                       "step_over_numpy": sn / base.get("numpy_forces_us", float("nan")),
                       "target_us": TARGETS_US[body] if m == "symplectic_euler" and setup is None else float("nan"),
                       "implicit_over_explicit": (sn / explicit if m == "implicit_euler" and explicit else float("nan")),
                       "implicit_goal": (IMPLICIT_GOALS[body] if m == "implicit_euler" else ""),
                       "elsewhere_us": MEASURED_ELSEWHERE[body]}
                if m == "implicit_euler" and sim._implicit is not None:
                    row["cg_iterations"] = sim._implicit.mean_iterations
                rows.append(row)
                bar.update(f"{name} {m}")
    return rows


def implicit_solvers(repeats: int = 7, h: float = 1e-3) -> list[dict]:
    """Issue #5 item 3: the linear solve of one implicit-Euler step of the level-4 sphere.

    A = M(1 + h c) − h² K on the free DOF (Baraff & Witkin eq. 16 with the Navier stiffness) and a
    right-hand side from a probe-pressed state; times (CPU µs, median) of: the direct SuperLU solve
    with a factorisation made once (what the core does for Navier bodies), the factorisation
    itself, and Jacobi-preconditioned CG warm-started from the previous step's solution (rtol
    1e-10 and 1e-6), against one explicit symplectic step of the same body, measured in this run.
    """
    import scipy.sparse as sp
    import scipy.sparse.linalg as spla

    from deform_sim_ros.core import Simulation

    sim = Simulation(load_scene("sphere").with_integrator(substeps=1, on_unstable="ignore"))
    free = ~sim.pinned
    dof = np.repeat(free, 3)
    K = sim.linear_stiffness().tocsr()[dof][:, dof]
    m = np.repeat(sim.mass[free], 3)
    c = sim.scene.model.damping
    A = (sp.diags(m * (1.0 + h * c)) - (h * h) * K).tocsc()
    sim.set_probe(scenes.probe_press(sim))
    sim.step(20)
    bs = []
    for _ in range(3):
        x, v = np.asarray(sim.positions), np.asarray(sim.velocities)
        d = (x - np.asarray(sim.rest_positions)).reshape(-1)[dof]
        bs.append(h * (K @ d + h * (K @ v.reshape(-1)[dof])))
        sim.step(1)
    t_expl = _med(lambda: sim.step(1), repeats, 20)
    t_fact = _med(lambda: spla.splu(A), max(3, repeats // 2), 1)
    lu = spla.splu(A)
    t_solve = _med(lambda: lu.solve(bs[1]), repeats, 10)
    diag = A.diagonal()
    pre = spla.LinearOperator(A.shape, matvec=lambda r: r / diag)
    x_prev = lu.solve(bs[0])
    Acsr = A.tocsr()
    rows = [{"solver": "explicit symplectic step (whole step)", "us": t_expl},
            {"solver": "SuperLU factorisation (once per dt)", "us": t_fact},
            {"solver": "SuperLU solve (factorised)", "us": t_solve}]
    for rtol in (1e-10, 1e-6):
        its = []

        def cg():
            it = [0]
            spla.cg(Acsr, bs[1], x0=x_prev, rtol=rtol, atol=0.0, maxiter=500, M=pre,
                    callback=lambda _x: it.__setitem__(0, it[0] + 1))
            its.append(it[0])
        rows.append({"solver": f"PCG (Jacobi, warm start, rtol {rtol:g})", "us": _med(cg, repeats, 5),
                     "iterations": float(np.median(its))})
    imp = Simulation(load_scene("sphere").with_integrator(method="implicit_euler", substeps=1, on_unstable="ignore"))
    imp.set_probe(scenes.probe_press(imp))
    imp.step(20)
    imp._implicit.stats[:] = 0
    rows.append({"solver": "compiled implicit step (whole step: PCG on diag(s)·A, warm start)",
                 "us": _med(lambda: imp.step(1), repeats, 20), "iterations": imp._implicit.mean_iterations})
    for r in rows:
        r["over_explicit"] = r["us"] / t_expl
    return rows
