"""The core's floor: the explicit step against a minimal compiled loop of the same physics.

For the shipped flag (a cloth: buckling springs with damping β, bending and the aero load held over
each step's substeps, gravity, viscous c, pins, the pole collider on particles and springs; probe
contact listed but off) and the Navier sphere (stencil, viscous c, pinned cap; probe off), one
symplectic-Euler step of ``sim.substeps`` substeps of ``dt / substeps``, with the same parameters and
the substep counts the simulation's state-following bound chose on the same run from rest, is
written here as the shortest compiled loop that computes it: forces, update, pole, nothing else
(no status, no displacement bound, no guard, no state-following bound, no Python per step).
:class:`~deform_sim_ros.core.simulation.Simulation` pays on top of it for what keeps a session
safe (the finiteness / displacement check, the energy guard, the adaptive bound, snapshots) and
for its dispatch. Both are timed interleaved in one process (CPU time, ``sim.step(n)`` per step,
median over repeats) so the ratio holds on a shared machine; the floor is checked to compute the
same trajectory (positions within 1e-9 m after the timed steps) so it is a floor of the same work.

    .venv/bin/python scripts/bench_core_floor.py [--quick] [--out docs/core_floor.md]
"""
from __future__ import annotations

import math
import statistics
import time

import numpy as np
from numba import njit

from deform_sim_ros.core import Simulation
from deform_sim_ros.core import kernels as kn
from deform_sim_ros.core.aero import aero_forces
from deform_sim_ros.core.bending import bending_add

GOAL = 1.15          # explicit step ≤ GOAL × floor (issue: "the core back at its floor")
GUARD_GOAL = 0.05    # energy guard + adaptive bound ≤ 5 % of the step


@njit(cache=True, nogil=True, fastmath=kn.FAST)
def _springs(x, v, f, sp_idx, sp_par):
    """f += buckling springs with damping β (paper eqs. 4–5; the elastic part capped at −P)."""
    for s in range(sp_idx.shape[0]):
        i, j = sp_idx[s, 0], sp_idx[s, 1]
        dx = x[i, 0] - x[j, 0]
        dy = x[i, 1] - x[j, 1]
        dz = x[i, 2] - x[j, 2]
        L = math.sqrt(dx * dx + dy * dy + dz * dz)
        if L < 1e-12:
            continue
        dvx = v[i, 0] - v[j, 0]
        dvy = v[i, 1] - v[j, 1]
        dvz = v[i, 2] - v[j, 2]
        el = sp_par[s, 1] * (L - sp_par[s, 0])
        if el < -sp_par[s, 3]:
            el = -sp_par[s, 3]
        mag = -(el + sp_par[s, 2] * (dvx * dx + dvy * dy + dvz * dz) / L) / L
        f[i, 0] += mag * dx
        f[i, 1] += mag * dy
        f[i, 2] += mag * dz
        f[j, 0] -= mag * dx
        f[j, 1] -= mag * dy
        f[j, 2] -= mag * dz


@njit(cache=True, nogil=True)
def floor_flag(n_steps, step0, n_sub, h, x, v, mass, inv_mass, sp_idx, sp_par, f, fs, g, c, b_idx, b_w, faces,
               table, gdt, wind, qn, qt, pole, eps, e, mus, muk, vth):
    """Symplectic Euler on the cloth flag: buckling springs (paper eqs. 4–5, the elastic part
    capped at −P), gravity m g, viscous −c m v; bending (:func:`.bending.bending_add`) and the
    aero load (:func:`.aero.aero_forces`) at the step's start held over its substeps (the scene's
    multirate, ``F_SLOW``); the pole's impact restitution and Coulomb friction
    (:func:`.kernels.contact_response`) inline, then its springs (:func:`.kernels.pole_edges`).
    Compiled with the step's own floating-point rules (strict here, the spring pass with
    :data:`.kernels.FAST` as :func:`.kernels.spring_forces`): the cloth on its pole amplifies a
    rounding difference to millimetres within two seconds, so only the same rounding gives the
    same trajectory to compare."""
    n = x.shape[0]
    ax, ay = pole[0], pole[1]
    for _s in range(n_steps):
        fs[:, :] = 0.0
        bending_add(x, fs, b_idx, b_w, 1.0)
        aero_forces(x, v, fs, faces, table, (step0 + _s) * (n_sub * h), gdt, wind[0], wind[1], wind[2], qn, qt)
        for _k in range(n_sub):
            for i in range(n):
                m = mass[i]
                f[i, 0] = m * g[0] - c * m * v[i, 0]
                f[i, 1] = m * g[1] - c * m * v[i, 1]
                f[i, 2] = m * g[2] - c * m * v[i, 2]
            _springs(x, v, f, sp_idx, sp_par)
            for i in range(n):
                him = h * inv_mass[i]
                x0x, x0y, x0z = x[i, 0], x[i, 1], x[i, 2]
                v0x, v0y, v0z = v[i, 0], v[i, 1], v[i, 2]
                vx = v0x + him * (f[i, 0] + fs[i, 0])
                vy = v0y + him * (f[i, 1] + fs[i, 1])
                vz = v0z + him * (f[i, 2] + fs[i, 2])
                px = x0x + h * vx
                py = x0y + h * vy
                pz = x0z + h * vz
                if inv_mass[i] != 0.0:
                    ox, oy = px - ax, py - ay
                    d = math.sqrt(ox * ox + oy * oy)
                    if d < eps:
                        nx, ny = (ox / d, oy / d) if d > 1e-12 else (1.0, 0.0)
                        vn = vx * nx + vy * ny
                        vn0 = v0x * nx + v0y * ny
                        target = -e * vn0 if vn0 < -vth else 0.0
                        vnn = vn if vn > target else target
                        jn = vnn - vn
                        tx, ty, tz = vx - vn * nx, vy - vn * ny, vz
                        vt = math.sqrt(tx * tx + ty * ty + tz * tz)
                        sc = 0.0 if vt <= mus * jn else 1.0 - muk * jn / vt
                        vx, vy, vz = vnn * nx + sc * tx, vnn * ny + sc * ty, sc * tz
                        px, py, pz = x0x + h * vx, x0y + h * vy, x0z + h * vz
                        ox, oy = px - ax, py - ay
                        d = math.sqrt(ox * ox + oy * oy)
                        if d < eps:
                            if d > 1e-12:
                                nx, ny = ox / d, oy / d
                            px, py = ax + eps * nx, ay + eps * ny
                v[i, 0], v[i, 1], v[i, 2] = vx, vy, vz
                x[i, 0], x[i, 1], x[i, 2] = px, py, pz
            for s in range(sp_idx.shape[0]):          # the pole against the springs
                a, b = sp_idx[s, 0], sp_idx[s, 1]
                pax, pay = x[a, 0] - ax, x[a, 1] - ay
                dx, dy = x[b, 0] - x[a, 0], x[b, 1] - x[a, 1]
                l2 = dx * dx + dy * dy
                if l2 <= 1e-24:
                    continue
                t = -(pax * dx + pay * dy) / l2
                if t <= 0.0 or t >= 1.0:
                    continue
                px, py = pax + t * dx, pay + t * dy
                r = math.sqrt(px * px + py * py)
                if r >= eps:
                    continue
                if r > 1e-12:
                    nx, ny = px / r, py / r
                else:
                    nn = math.sqrt(l2)
                    nx, ny = -dy / nn, dx / nn
                wa = (1.0 - t) if inv_mass[a] != 0.0 else 0.0
                wb = t if inv_mass[b] != 0.0 else 0.0
                den = wa * wa + wb * wb
                if den == 0.0:
                    continue
                lam = (eps - r) / den
                x[a, 0] += wa * lam * nx
                x[a, 1] += wa * lam * ny
                x[b, 0] += wb * lam * nx
                x[b, 1] += wb * lam * ny
                for i in (a, b):
                    vn = v[i, 0] * nx + v[i, 1] * ny
                    if vn < 0.0 and inv_mass[i] != 0.0:
                        v[i, 0] -= vn * nx
                        v[i, 1] -= vn * ny


@njit(cache=True, nogil=True, fastmath=kn.FAST)
def floor_navier(n_steps, n_sub, h, x, v, X, inv_mass, nv_e, nv_p, mu, lm, f, c):
    """Symplectic Euler on the Navier stencil (paper eqs. 1–3, :func:`.kernels.navier_forces`)
    with viscous −c m v (as an acceleration: −c v)."""
    n = x.shape[0]
    for _s in range(n_steps):
        for _k in range(n_sub):
            f[:, :] = 0.0
            for k in range(nv_e.shape[0]):
                i, j = nv_e[k, 0], nv_e[k, 1]
                ddx = (x[j, 0] - X[j, 0]) - (x[i, 0] - X[i, 0])
                ddy = (x[j, 1] - X[j, 1]) - (x[i, 1] - X[i, 1])
                ddz = (x[j, 2] - X[j, 2]) - (x[i, 2] - X[i, 2])
                ux, uy, uz = nv_p[k, 0], nv_p[k, 1], nv_p[k, 2]
                proj = lm * (ddx * ux + ddy * uy + ddz * uz)
                gx = mu * ddx + proj * ux
                gy = mu * ddy + proj * uy
                gz = mu * ddz + proj * uz
                wi, wj = nv_p[k, 3], nv_p[k, 4]
                f[i, 0] += wi * gx
                f[i, 1] += wi * gy
                f[i, 2] += wi * gz
                f[j, 0] -= wj * gx
                f[j, 1] -= wj * gy
                f[j, 2] -= wj * gz
            for i in range(n):
                im = inv_mass[i]
                if im == 0.0:
                    continue
                for d in range(3):
                    vd = v[i, d] + h * (f[i, d] * im - c * v[i, d])
                    v[i, d] = vd
                    x[i, d] += h * vd


def _segment(schedule, steps: int, end: int):
    """(last step of the run from ``steps`` with one substep count, that count): the schedule's
    (first step, substeps) pair in force at ``steps``, up to its next pair or ``end``."""
    k = len(schedule) - 1
    while schedule[k][0] > steps:
        k -= 1
    return (end if k + 1 == len(schedule) else min(end, schedule[k + 1][0])), schedule[k][1]


class Floor:
    """The minimal loop for one simulation's scene, on its own copy of the rest state."""

    def __init__(self, sim: Simulation):
        self.sim = sim
        s = sim.scene
        self.x = np.array(sim.positions)
        self.v = np.array(sim.velocities)
        self.f = np.zeros_like(self.x)
        self.mass = np.ascontiguousarray(sim.mass)
        self.inv_mass = np.ascontiguousarray(sim._inv_mass)
        self.dt = sim.dt
        self.schedule = [(0, sim.substeps)]    # (first step, substeps): the sim's, see follow()
        self.steps = 0
        u = sim._model
        if u.code == kn.MODEL_SPRINGS:
            g = np.zeros(3) if s.forces.gravity is None else np.asarray(s.forces.gravity, float)
            pole = s.pole
            if (pole is None or not pole.edges or pole.response == "paper" or s.floor is not None
                    or s.forces.drag is not None or s.forces.aero is None or u.par.shape[1] < 4
                    or not sim._flg[kn.F_SLOW]):
                raise ValueError("floor: a buckling-spring cloth with bending and aero held over the step, gravity, "
                                 "viscous damping and a pole with edges (the shipped flag)")
            prm = sim._prm
            self.fs = np.zeros_like(self.x)
            args = (self.x, self.v, self.mass, self.inv_mass, u.idx, u.par, self.f, self.fs, g, s.model.damping,
                    sim._b_idx, sim._b_w, sim._faces, sim._aero_table, prm[kn.P_GUST_DT],
                    np.array(prm[kn.P_AERO_W:kn.P_AERO_W + 3]), prm[kn.P_AERO_QN], prm[kn.P_AERO_QT],
                    np.asarray(pole.axis_xy, float), pole.radius, pole.restitution, pole.static_friction,
                    pole.kinetic_friction, pole.bounce_threshold)

            self._run = lambda n, n_sub, h: floor_flag(n, self.steps, n_sub, h, *args)
        elif u.code == kn.MODEL_NAVIER:
            if s.forces.gravity is not None or s.pole is not None or s.floor is not None:
                raise ValueError("floor: a Navier body with viscous damping and pins only (the shipped sphere)")
            X = np.ascontiguousarray(sim.rest_positions)
            args = (self.x, self.v, X, self.inv_mass, u.idx, u.par, sim._prm[kn.P_MU], sim._prm[kn.P_LM],
                    self.f, s.model.damping)
            self._run = lambda n, n_sub, h: floor_navier(n, n_sub, h, *args)
        else:
            raise ValueError(f"floor: no minimal loop for model {s.model.type}")

    def reset(self):
        self.x[:] = self.sim.rest_positions
        self.v[:] = 0.0
        self.steps = 0

    def follow(self, schedule):
        """Step with the substep counts the simulation's state-following bound chose on its run from
        rest (``schedule``: (first step, substeps) pairs): the same physics, without the choosing."""
        self.schedule = list(schedule)

    def step(self, n: int):
        end = self.steps + n
        while self.steps < end:
            stop, n_sub = _segment(self.schedule, self.steps, end)
            self._run(stop - self.steps, n_sub, self.dt / n_sub)
            self.steps = stop


class _Scheduled:
    """The same simulation with its energy guard and adaptive bound off, stepped with the substep
    counts ``schedule`` that the bound chose on the run from rest (what the guard + bound cost is
    measured against: the substeps are the physics' need, the bound's cost is choosing them). The
    same object as the timed step, so that both read the same arrays (two simulations of one scene
    differ by a few per cent in where their arrays lie, more than the share measured)."""

    def __init__(self, sim: Simulation, schedule):
        self.sim, self.schedule = sim, list(schedule)

    def reset(self):
        self.sim.reset()

    def step(self, n: int):
        sim = self.sim
        guard, bound = sim._guard.enabled, sim.adaptive_bound
        sim._guard.enabled, sim.adaptive_bound = False, False
        try:
            end = sim.steps + n
            while sim.steps < end:
                stop, n_sub = _segment(self.schedule, sim.steps, end)
                if n_sub != sim.substeps:
                    sim.substeps, sim.h = n_sub, sim.dt / n_sub
                    sim._kernel_tail = (n_sub, sim.h) + sim._kernel_tail[2:]
                sim.step(stop - sim.steps)
        finally:
            sim._guard.enabled, sim.adaptive_bound = guard, bound
            sim.reset()                          # back to the bound's rest substeps


def _cpu_us_per_step(fn, n):
    t = time.process_time_ns()
    fn(n)
    return (time.process_time_ns() - t) / 1e3 / n


def measure(scene: str, n: int = 2000, repeats: int = 15) -> dict:
    """Interleaved medians (µs per step, CPU) of ``sim.step(n)`` from rest and of the floor's n
    steps; also the same simulation with the energy guard and the adaptive bound off (what they
    cost), the per-tick ``sim.step(1)`` and the agreement of the trajectories."""
    sim = Simulation(scene)
    fl = Floor(sim)
    sim.step(2), fl.step(2)                      # compile / load the caches
    # the floor computes the same steps: one run of n from rest on both, the floor with the substep
    # counts the simulation's adaptive bound chose on it (reset returns the sim to its rest bound)
    sim.reset(), fl.reset()
    schedule = []
    for _ in range(n):
        if not schedule or schedule[-1][1] != sim.substeps:
            schedule.append((sim.steps, sim.substeps))
        sim.step(1)
    fl.follow(schedule)
    fl.step(n)
    sim.reset()
    sim.step(n)                                  # the timed call: the same run, in one piece
    agree = float(np.max(np.abs(np.asarray(sim.positions) - fl.x)))
    bare_run = _Scheduled(sim, schedule)
    rows = {"sim": [], "floor": [], "bare": [], "tick": []}
    for _ in range(repeats):
        for key, obj in (("floor", fl), ("sim", sim), ("bare", bare_run)):
            obj.reset()
            rows[key].append(_cpu_us_per_step(obj.step, n))
        sim.reset()
        k = min(n, 500)
        t = time.process_time_ns()
        for _ in range(k):
            sim.step(1)
        rows["tick"].append((time.process_time_ns() - t) / 1e3 / k)
    med = {k: statistics.median(v) for k, v in rows.items()}
    ratios = [s / f for s, f in zip(rows["sim"], rows["floor"])]
    guard = [(s - b) / s for s, b in zip(rows["sim"], rows["bare"])]
    subs = " → ".join(f"{k}" if i == 0 else f"{k} (step {s0})" for i, (s0, k) in enumerate(schedule))
    return {"scene": scene, "substeps": subs, "n": n, "repeats": repeats,
            "floor_us": med["floor"], "step_us": med["sim"], "bare_us": med["bare"], "tick_us": med["tick"],
            "ratio": statistics.median(ratios), "guard_bound_share": statistics.median(guard),
            "max_dx_m": agree, "schedule": schedule, "adaptive_bound": sim.adaptive_bound, "energy_guard": sim._guard.enabled}


def table(rows) -> str:
    head = ("| scene | substeps | floor µs/step | step(n) µs/step | ratio (goal ≤ 1.15) | without guard + bound µs | "
            "guard + bound share (goal ≤ 5 %) | step(1) µs/call | trajectories agree to |")
    out = [head, "|" + "---|" * 9]
    for r in rows:
        out.append(f"| {r['scene']} | {r['substeps']} | {r['floor_us']:.2f} | {r['step_us']:.2f} | {r['ratio']:.3f} | "
                   f"{r['bare_us']:.2f} | {100 * r['guard_bound_share']:.1f} % | {r['tick_us']:.2f} | {r['max_dx_m']:.1e} m |")
    return "\n".join(out)
