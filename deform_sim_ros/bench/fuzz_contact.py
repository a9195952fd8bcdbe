"""Seeded tool paths against a body: the property "no path breaks any body" (issue 17).

Each path is a list of legs (the tool centre c(t), m, world frame, or None for no tool) drawn
from a seeded generator:

* ``push``     straight through the body and out of the far side (line through a point near the
               centre, random direction);
* ``graze``    onto the rim of the anchored (pinned) region, pressed 0 … r deep, slid across it;
* ``circle``   into the body, one circle inside it, back out;
* ``teleport`` pressed, then 1 m away in one step, held, back in one step, held;
* ``inside``   starts inside the body (no approach), then leaves in a random direction;

at speeds log-uniform in [``SPEED_MIN``, ``SPEED_MAX``] = [1 mm/s, 2 m/s] (a leg longer than
``max_leg_s`` at its speed is shortened to that time: the suite's budget; the CLI's long runs
lift it). After the last leg the tool is removed and the body is left alone ``SETTLE_S`` = 3 s.

Per path it measures: the number of :class:`SimulationDiverged` raised; the largest probe force
against the quasi-static force of the proxy's deepest allowed press (:class:`QuasiStatic`: the
constraint's T at δ = δ_max over the body's static compliance gᵀ K⁻¹ g, K the linear stiffness
on the free DOFs): the largest of that force at the scene's reference press (its topmost free
vertex) and at the feet the proxy has held on the path so far (ratio ≤ ``FORCE_RATIO`` = 1.5
expected). Per foot the dynamic force can exceed the local full press: a body that springs back
against the proxy over the anchor, or sphere_fem pressed at its equator over about half the
period of its rocking mode (ω ≈ 30 rad/s, damping ratio ≈ 8 %): 1.6× the local press there,
0.8× the top's;
and the largest distance of a vertex from rest ``SETTLE_S`` after the tool left (≤ 1 mm
expected; for a body under gravity "rest" is the same body left alone as long without a tool).
``deform-sim fuzz-contact --scene S --paths N --seed K`` prints these counts.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

SPEED_MIN, SPEED_MAX = 1e-3, 2.0     # m/s
SETTLE_S = 3.0                       # s after the tool leaves
REST_TOL = 1e-3                      # m
FORCE_RATIO = 1.5                    # × the quasi-static force at the deepest allowed press
KINDS = ("push", "graze", "circle", "teleport", "inside")


@dataclass
class Leg:
    """The tool centre moving from a to b (m) in ``duration`` s; b None: a hold at a; a None: no tool."""

    a: np.ndarray | None
    b: np.ndarray | None
    duration: float

    def at(self, s: float):
        if self.a is None:
            return None
        if self.b is None or self.duration <= 0:
            return self.a
        return self.a + (self.b - self.a) * min(max(s / self.duration, 0.0), 1.0)


@dataclass
class ToolPath:
    kind: str
    speed: float                 # m/s
    legs: list = field(default_factory=list)

    @property
    def duration(self) -> float:
        return sum(l.duration for l in self.legs)


@dataclass
class PathResult:
    kind: str
    speed: float
    diverged: int
    force_max: float             # N
    force_ratio: float           # max over the path of |F| / F_qs(foot)
    rest_error: float            # m, SETTLE_S after the tool left
    recoveries: int = 0

    @property
    def ok(self) -> bool:
        return self.diverged == 0 and self.force_ratio <= FORCE_RATIO and self.rest_error <= REST_TOL


class QuasiStatic:
    """F_qs at a foot: the proxy's force when it presses δ_max there and the body has settled.

    Closed bodies: the patch of :func:`.contact.closed_patch` at depth δ_max (weights g on the
    free vertices, target T) against the linear stiffness K on the free DOFs: the static
    indentation under a unit load is gᵀ K⁻¹ g (m/N), so F_qs = T / gᵀ K⁻¹ g (N). One sparse LU,
    one solve per face met (cached). Open bodies (cloth) have no depth limit: F_qs is the force
    that stretches the springs next to the pins by a tool radius, Σ k over the pinned particles'
    springs × r (an upper scale, documented as such)."""

    def __init__(self, sim):
        import scipy.sparse as sp
        import scipy.sparse.linalg as spla
        from ..core import kernels as kn

        self.sim = sim
        self.kn = kn
        self._cache = {}
        self.closed = bool(sim.closed)
        if not self.closed:
            sp_idx, par = sim._model.idx, sim._model.par
            pinned = np.flatnonzero(sim.pinned)
            near = np.isin(sp_idx[:, 0], pinned) | np.isin(sp_idx[:, 1], pinned)
            self._open = float(np.sum(par[near, 1])) * float(sim._prm[kn.P_PR])
            return
        free = np.repeat(~sim.pinned, 3)
        K = sp.csc_matrix(sim.linear_stiffness())[free][:, free]
        self._lu = spla.splu(-K.tocsc())
        self._dof = -np.ones(len(sim.pinned), dtype=np.int64)
        self._dof[~sim.pinned] = np.arange(int((~sim.pinned).sum()))

    def reference(self) -> float:
        """F_qs of the scene's reference press: at the topmost free surface vertex (the shipped
        scenes are pressed from above; cloth: :attr:`_open`)."""
        if not self.closed:
            return self._open
        sim = self.sim
        X = np.asarray(sim.rest_positions)[:sim.n_surface]
        free = np.flatnonzero(~sim.pinned[:sim.n_surface])
        j = int(free[np.argmax(X[free, 2])])
        best = 0.0
        for f, tri in enumerate(sim.faces):
            if j in tri:
                b = [0.0, 0.0, 0.0]
                b[list(tri).index(j)] = 1.0
                best = max(best, self.at_foot(f, b))
        return best

    def at_foot(self, face: int, bary=(1 / 3, 1 / 3, 1 / 3)) -> float:
        """F_qs (N) with the foot at barycentrics ``bary`` of ``face`` (cached on a 1/8 grid)."""
        if not self.closed:
            return self._open
        b = np.clip(np.round(np.asarray(bary, dtype=float) * 8) / 8, 0.0, 1.0)
        if b.sum() <= 0:
            b = np.full(3, 1 / 3)
        b = b / b.sum()
        key = (int(face), tuple(b))
        if key in self._cache:
            return self._cache[key]
        from ..core.contact import C_ACTIVE, C_DEPTH, C_LIST_N, C_SIZE, C_IN_R, C_NORMAL, closed_patch, _set_foot

        sim, kn = self.sim, self.kn
        X, F = sim._X, sim._faces
        cst = np.zeros(C_SIZE)
        cst[C_LIST_N] = -1.0
        cst[C_IN_R] = -1.0
        ct_v = sim._ct_v.copy()
        _set_foot(X, F, ct_v, cst, face, b[0], b[1], b[2])
        p = sim._prm
        r, dmax = p[kn.P_PR], p[kn.P_DEPTH_MAX]
        n = cst[C_NORMAL:C_NORMAL + 3]
        cst[C_ACTIVE] = 1.0
        cst[C_DEPTH] = dmax
        c = b @ X[F[face]] + n * (r - dmax)
        nt, target, wsum, touched = closed_patch(X, F, ct_v, sim._ct_q, np.zeros(len(F), dtype=np.int32), cst, c, r,
                                                 p[kn.P_VMAX], p[kn.P_WACQ], dmax, p[kn.P_AMIN], p[kn.P_LREST],
                                                 p[kn.P_BBOX:kn.P_BBOX + 6], sim.h)
        val = math.inf
        if nt:
            idx = touched[:nt]
            g = ct_v[idx, 4] / wsum
            n = cst[C_NORMAL:C_NORMAL + 3]
            b = np.zeros(3 * int((~sim.pinned).sum()))
            for gi, i in zip(g, idx):
                b[3 * self._dof[i]:3 * self._dof[i] + 3] = gi * n
            u = self._lu.solve(b)
            comp = float(b @ u)
            val = target / comp if comp > 0 else math.inf
        self._cache[key] = val
        return val


def _body_frame(sim):
    X = np.asarray(sim.rest_positions)[:sim.n_surface]
    c0 = X.mean(axis=0)
    R = float(np.max(np.linalg.norm(X - c0, axis=1)))
    return X, c0, R


def _unit(rng, d=3):
    v = rng.standard_normal(d)
    return v / np.linalg.norm(v)


def _perp(rng, u):
    w = _unit(rng)
    w -= (w @ u) * u
    return w / np.linalg.norm(w)


def make_path(sim, rng, kind: str, speed: float, max_leg_s: float = math.inf) -> ToolPath:
    """One seeded tool path of ``kind`` at ``speed`` (m/s) against ``sim``'s rest body."""
    X, c0, R = _body_frame(sim)
    r = float(sim._prm[sim_kn().P_PR])
    normals = sim._ct_v[:sim.n_surface, 0:3] if sim.closed else None
    path = ToolPath(kind, speed)

    def move(a, b):
        d = float(np.linalg.norm(b - a))
        t = d / speed
        if t > max_leg_s:                      # the suite's budget: shorten the leg to max_leg_s
            b = a + (b - a) * (max_leg_s / t)
            t = max_leg_s
        path.legs.append(Leg(a, b, t))
        return b

    def hold(a, t):
        path.legs.append(Leg(a, None, t))

    free_s = np.flatnonzero(~sim.pinned[:sim.n_surface])
    pinned_s = np.flatnonzero(sim.pinned[:sim.n_surface])
    if kind == "push":
        u = _unit(rng)
        o = _perp(rng, u) * rng.uniform(0.0, 0.5) * R
        a = c0 + o - (R + 2 * r) * u
        move(a, c0 + o + (R + 3 * r) * u)
    elif kind == "graze":
        if len(pinned_s) == 0:
            return make_path(sim, rng, "push", speed, max_leg_s)
        # a pinned surface vertex next to a free one: the rim of the anchor
        e = sim.edges
        rim = np.unique(np.concatenate([e[sim.pinned[e[:, 0]] & ~sim.pinned[e[:, 1]], 0],
                                        e[sim.pinned[e[:, 1]] & ~sim.pinned[e[:, 0]], 1]]))
        j = int(rng.choice(rim if len(rim) else pinned_s))
        n = normals[j] if normals is not None else np.array([0.0, 1.0, 0.0]) * rng.choice([-1, 1])
        t = _perp(rng, n)
        depth = rng.uniform(0.0, r)
        p0 = X[j] + n * (r - depth) - t * 2 * r
        hold(X[j] + n * 3 * r - t * 2 * r, 0.02)
        a = move(X[j] + n * 3 * r - t * 2 * r, p0)
        a = move(a, a + t * rng.uniform(4, 8) * r)
        move(a, a + n * 4 * r)
    elif kind == "circle":
        j = int(rng.choice(free_s))
        n = normals[j] if normals is not None else np.array([0.0, 1.0, 0.0])
        inner = X[j] - n * rng.uniform(0.2, 0.5) * R
        a = move(X[j] + n * 2 * r, inner)
        u, w = _perp(rng, n), None
        w = np.cross(n, u)
        rho = rng.uniform(0.2, 0.4) * R
        k = 24
        centre = inner - u * rho
        for i in range(1, k + 1):
            ang = 2 * math.pi * i / k
            a = move(a, centre + rho * (math.cos(ang) * u + math.sin(ang) * w))
        move(a, X[j] + n * 3 * r)
    elif kind == "teleport":
        j = int(rng.choice(free_s))
        n = normals[j] if normals is not None else np.array([0.0, 1.0, 0.0])
        a = move(X[j] + n * 2 * r, X[j] - n * 0.5 * r)
        hold(a, 0.2)
        far = a + _unit(rng) * 1.0
        hold(far, rng.uniform(0.1, 0.5))
        hold(a, 0.2)
        move(a, a + n * 4 * r)
    elif kind == "inside":
        p = c0 + _unit(rng) * rng.uniform(0.0, 0.6) * R
        if not sim.closed:
            p = X[int(rng.choice(free_s))] + _unit(rng) * 0.5 * r
        hold(p, 0.2)
        move(p, p + _unit(rng) * (2 * R + 4 * r))
    else:
        raise ValueError(f"path kind: got {kind!r}; allowed: {', '.join(KINDS)}")
    return path


def sim_kn():
    from ..core import kernels as kn
    return kn


def draw_paths(sim, n: int, seed: int, kinds=KINDS, max_leg_s: float = math.inf,
               speeds=(SPEED_MIN, SPEED_MAX)) -> list:
    """``n`` seeded paths, kinds in turn, speeds log-uniform in ``speeds`` (m/s)."""
    rng = np.random.default_rng(seed)
    out = []
    for i in range(n):
        kind = kinds[i % len(kinds)]
        speed = float(math.exp(rng.uniform(math.log(speeds[0]), math.log(speeds[1]))))
        out.append(make_path(sim, rng, kind, speed, max_leg_s))
    return out


def run_path(sim, path: ToolPath, qs: QuasiStatic | None = None, rest=None) -> PathResult:
    """Drive ``sim`` (from its rest state) along ``path``, then remove the tool for SETTLE_S."""
    from ..core import SimulationDiverged
    from ..core.contact import C_ACTIVE, C_BARY, C_FACE

    sim.reset()
    qs = qs or QuasiStatic(sim)
    dt = sim.dt
    div = 0
    fmax = 0.0
    ratio = 0.0
    rec0 = getattr(sim, "recoveries", 0)
    qmax = qs.reference()     # the largest F_qs at the feet held on this path, or the top's press
    for leg in path.legs:
        k = max(int(round(leg.duration / dt)), 1)
        for i in range(k):
            c = leg.at((i + 1) * dt)
            sim.set_probe(c)
            try:
                sim.step(1)
            except SimulationDiverged:
                div += 1
            f = float(np.linalg.norm(sim.probe_force))
            if f > 0.0:
                fmax = max(fmax, f)
                cst = sim._state.contact
                if sim.closed:
                    q = qs.at_foot(int(cst[C_FACE]), cst[C_BARY:C_BARY + 3])
                else:
                    q = qs.at_foot(-1)
                qmax = max(qmax, q)
                ratio = max(ratio, f / qmax)
    sim.set_probe(None)
    n_settle = int(round(SETTLE_S / dt))
    try:
        sim.step(n_settle)
    except SimulationDiverged:
        div += 1
    x = np.asarray(sim.positions)
    ref = np.asarray(sim.rest_positions) if rest is None else rest
    if sim.scene.pole is not None:
        x = align_about_pole(x, ref, sim.scene.pole.axis_xy)
    err = float(np.max(np.linalg.norm(x - ref, axis=1)))
    return PathResult(path.kind, path.speed, div, fmax, ratio, err, getattr(sim, "recoveries", 0) - rec0)


def path_steps(path: ToolPath, dt: float) -> int:
    """Steps :func:`run_path` takes along ``path`` (before the SETTLE_S without the tool)."""
    return sum(max(int(round(leg.duration / dt)), 1) for leg in path.legs)


def align_about_pole(x, ref, axis_xy):
    """x turned about the vertical pole axis (through ``axis_xy``) onto ref (least squares).

    A cloth hung from a vertical pole has a neutral mode: gravity does not restore a turn about
    the pole, so a flag pushed round it rests turned. Its shape is what returns to rest."""
    o = np.array([axis_xy[0], axis_xy[1], 0.0])
    a, b = x - o, ref - o
    num = float(np.sum(a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]))
    den = float(np.sum(a[:, 0] * b[:, 0] + a[:, 1] * b[:, 1]))
    th = math.atan2(num, den)
    c, s_ = math.cos(th), math.sin(th)
    out = a.copy()
    out[:, 0] = c * a[:, 0] - s_ * a[:, 1]
    out[:, 1] = s_ * a[:, 0] + c * a[:, 1]
    return out + o


def rest_reference(sim, seconds: float) -> np.ndarray | None:
    """For a body under gravity: its positions after ``seconds`` alone (the rest it settles to)."""
    if sim.scene.forces.gravity is None:
        return None
    sim.reset()
    sim.set_probe(None)
    sim.step(int(round(seconds / sim.dt)))
    x = np.array(sim.positions)
    sim.reset()
    return x


def fuzz(scene, n: int, seed: int, max_leg_s: float = math.inf, kinds=KINDS, progress=None):
    """Run ``n`` seeded paths against ``scene``; returns (results, summary dict)."""
    from ..core import Simulation, load_scene

    sim = Simulation(load_scene(scene))
    qs = QuasiStatic(sim)
    paths = draw_paths(sim, n, seed, kinds, max_leg_s)
    results = []
    for i, p in enumerate(paths):
        rest = None
        if sim.scene.forces.gravity is not None:
            # a cloth under gravity never stops swinging from its start: rest is the untouched
            # body at the same time (same steps, no tool)
            rest = rest_reference(sim, path_steps(p, sim.dt) * sim.dt + SETTLE_S)
        res = run_path(sim, p, qs, rest)
        results.append(res)
        if progress:
            progress(i, res)
    summary = {
        "scene": sim.scene.name, "paths": n, "seed": seed,
        "diverged": sum(r.diverged for r in results),
        "recoveries": sum(r.recoveries for r in results),
        "force_over_1.5x": sum(r.force_ratio > FORCE_RATIO for r in results),
        "not_at_rest": sum(r.rest_error > REST_TOL for r in results),
        "max_force_ratio": max((r.force_ratio for r in results), default=0.0),
        "max_rest_error_m": max((r.rest_error for r in results), default=0.0),
        "max_force_n": max((r.force_max for r in results), default=0.0),
        # the guard's largest E / budget on a verified snapshot (1 would be a false alarm)
        "guard_worst": float(getattr(getattr(sim, "_guard", None), "worst", 0.0)),
    }
    return results, summary
