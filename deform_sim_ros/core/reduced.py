"""Reduced (modal) linear models: the lowest vibration modes plus a static correction at the probe.

A linear body (the paper's Navier FD, linear FEM), anchored DOFs removed, obeys

    M ü + c M u̇ + S u = f                                                   (N)

with u the displacement (m), M the lumped mass (kg), c the mass-proportional damping (1/s), S = −K
the stiffness (N/m; K = ∂f/∂x of the model, :meth:`Simulation.linear_stiffness`) and f the probe's
load (N). ``model.reduction: {type: modal, modes: R}`` keeps the R lowest modes. The Navier
stencil's S is not symmetric (its weights are V_i·2/(Σ_j l_ij·l_ij)), but diag(s)·S is, for the
per-vertex s_i ∝ Σ_j l_ij / V_i (:func:`symmetrizer` finds s from S and checks it; FEM: s = 1), so
S φ = λ M φ is the symmetric-definite problem S_s φ = λ D φ, S_s = diag(s)·S, D = s ⊙ M: ARPACK in
shift-invert mode (``scipy.sparse.linalg.eigsh``, σ = 0, OPinv a sparse LU of S_s under a geometric
nested-dissection ordering) gives exact modes of the full model, ΦᵀDΦ = I. With u = Φ z and the
loads scaled by s (L = s ⊙ Φ),

    z̈_m + c ż_m + λ_m z_m = L_mᵀ f                                        (1)

integrated exactly over each step for a load held constant over it: [z, ż](t+dt) =
E_m [z − p/λ_m, ż] + [p/λ_m, 0], E_m = exp(dt [[0, 1], [−λ_m, −c]]), p = L_mᵀ f — unconditionally
stable at any dt and any R (the exact integration of modal superposition, e.g. Hughes, *The
Finite Element Method*, §9.3).

**Contact: modes plus static correction (Maddox 1975's mode-acceleration / modal-truncation
augmentation; the Green's-function capacitance idea of James & Pai 1999, ArtDefo).** The probe is
the proxy of :mod:`.contact` unchanged: :func:`.contact.closed_patch` gives the foot, normal n, the
Hertz patch weights G_i (Σ G_i = 1) and the constraint's target T of the full model,
C = Σ G_i (X_i − x_i)·n − T ≥ 0. The load is f = −F w, w = Σ_i G_i n e_i (F ≥ 0, N, the force on
the tool). The omitted modes answer quasi-statically through the residual flexibility

    G_res = S⁻¹ − Φ Λ⁻¹ Lᵀ = (S_s⁻¹ − Φ Λ⁻¹ Φᵀ) diag(s)  ⪰ 0 in the D-inner product   (m/N)

so the patch displacement at the end of a step is u_P = Φ_P z + G_res,P f. The step solves the
scalar complementarity: with z_f the free (F = 0) update and β_m = (1 − E_m,00)/λ_m the
response of mode m to a unit constant load over dt (g_step = Σ_m (wᵀΦ_m) β_m (L_mᵀw), m/N),

    F = max(0, (T − (−wᵀ Φ z_f)) / (κ g_step + wᵀ G_res w + 1/k_t))            (N)

The residual acts as a massless spring 1/(wᵀG_res w) between the tool and the modal body (the
mode-acceleration picture); the solve is implicit in it, so any R is stable. κ = 1 would reach
the target exactly at each step's end, but where G_res is small (R near the full count) that is a
dead-beat target on an inertia under a held load, whose discrete poles are 0 and −1 (a ±F
oscillation at 500 Hz); κ = :data:`STEP_COMPLIANCE` = 2 puts them at |0.71| (rigid limit: poles
of z² − (2 − 3/κ) z + (1 − 1/κ)) and changes the held force by (κ − 1)·g_step/(total compliance):
−0.45 % on the level-2 sphere (κ = 1.25: −0.1 %, poles |0.45|, but a larger first-touch
transient; both measured), less on finer meshes, whose patch vertices are lighter. 1/k_t only for a compliant tool. At rest the modal static
compliance plus the residual is wᵀ S⁻¹ w whatever R: the full model's held force. The columns of S⁻¹ for the patch's
vertices come from the same sparse LU of S_s (refactorised on first contact after a start from
the cache, when a column is first missing), three per vertex, computed when
the patch first reaches a vertex and kept (rows within the largest patch's diameter) for the rest
of the run.

Positions are reconstructed (x = X + Φ z + G_res f) only when asked for (mesh publish, snapshots,
energy): :attr:`ReducedSimulation.positions`.

The precomputation (Φ, Λ, s, ΦᵀMΦ, ΦᵀSΦ) is cached on disk, in ``$DEFORM_SIM_CACHE`` or
``$XDG_CACHE_HOME/deform_sim_ros`` or ``~/.cache/deform_sim_ros``, keyed by a SHA-256 of what
determines it: S, M, the anchored DOFs, the reduction's settings and :data:`CODE_VERSION`.
"""
from __future__ import annotations

import hashlib
import math
import os
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import scipy.linalg as sla
import scipy.sparse as sp
import scipy.sparse.linalg as spla
from numba import njit
from scipy.sparse import csgraph
from scipy.spatial import cKDTree

from . import kernels as kn
from .contact import C_ACTIVE, C_NORMAL, closed_patch
from .errors import SceneError
from .simulation import Simulation

CODE_VERSION = "reduced-2"
STEP_COMPLIANCE = 2.0   # κ: the contact solve's weight on the modes' one-step compliance (see above)
RESIDUAL_SAVE_EVERY_S = 5.0   # at most this often, the residual columns are written to the cache
EIG_TOL = 1e-8          # ARPACK relative tolerance (the Galerkin projection absorbs the rest)
ND_LEAF = 96            # vertices per nested-dissection leaf
PROGRESS_ABOVE = 20000  # show a progress bar for the eigensolve above this many DOFs


def cache_dir() -> Path:
    """Where precomputed modes live: $DEFORM_SIM_CACHE, else $XDG_CACHE_HOME/deform_sim_ros, else
    ~/.cache/deform_sim_ros."""
    env = os.environ.get("DEFORM_SIM_CACHE")
    if env:
        return Path(env)
    xdg = os.environ.get("XDG_CACHE_HOME")
    return Path(xdg if xdg else Path.home() / ".cache") / "deform_sim_ros"


# ----------------------------------------------------------------------------- sparse factor
def nested_dissection(points: np.ndarray, graph: sp.csr_matrix, leaf: int = ND_LEAF) -> np.ndarray:
    """A fill-reducing vertex order by geometric nested dissection (George 1973): split at the
    median of the widest coordinate, the split side's vertices joined to the other side are the
    separator, ordered last; recursively. ``graph`` (n×n) is the vertex adjacency."""
    n = len(points)
    out = []

    def rec(idx):
        if len(idx) <= leaf:
            out.append(idx)
            return
        p = points[idx]
        ax = int(np.argmax(np.ptp(p, axis=0)))
        left = p[:, ax] < np.median(p[:, ax])
        if left.all() or not left.any():
            out.append(idx)
            return
        right_mask = np.zeros(n)
        right_mask[idx[~left]] = 1.0
        sep = np.asarray(graph[idx[left]] @ right_mask).ravel() > 0
        rec(idx[left][~sep])
        rec(idx[~left])
        out.append(idx[left][sep])

    rec(np.arange(n))
    return np.concatenate(out)


class SparseFactor:
    """LU of a sparse, nearly symmetric positive definite A (3 DOFs per vertex) under a nested-
    dissection order, diagonal pivots (SuperLU, ``scipy.sparse.linalg.splu``). ``solve(b)``."""

    def __init__(self, A: sp.spmatrix, points: np.ndarray):
        A = sp.csr_matrix(A)
        nv = A.shape[0] // 3
        coo = A.tocoo()
        Av = sp.csr_matrix((np.ones(len(coo.row)), (coo.row // 3, coo.col // 3)), shape=(nv, nv))
        order = nested_dissection(points, Av)
        self.perm = (3 * order[:, None] + np.arange(3)).ravel()
        Ap = A[self.perm][:, self.perm].tocsc()
        self.lu = spla.splu(Ap, permc_spec="NATURAL", diag_pivot_thresh=0.0, options={"SymmetricMode": True})
        self.nnz = self.lu.L.nnz + self.lu.U.nnz

    def solve(self, b: np.ndarray) -> np.ndarray:
        x = np.empty_like(b)
        x[self.perm] = self.lu.solve(np.ascontiguousarray(b[self.perm]))
        return x


# ----------------------------------------------------------------------------- modal basis
@dataclass
class ModalBasis:
    """The precomputation: modes Φ of S_s φ = λ D φ, ΦᵀDΦ = I (S_s = diag(s)·S, D = s⊙M), stored
    per vertex (N,3,R), zero on the pinned ones."""

    U3: np.ndarray
    lam: np.ndarray          # (R,) ω_m², 1/s²
    scale3: np.ndarray       # (N,3) s: diag(s)·S symmetric (1 on pinned vertices)
    Mr: np.ndarray           # (R,R) ΦᵀMΦ (kinetic energy)
    Kr: np.ndarray           # (R,R) ΦᵀSΦ (elastic energy)
    precompute_s: float      # wall-clock s of the eigensolve (when computed; the cached value when loaded)
    from_cache: bool
    key: str
    precompute_cpu_s: float = math.nan
    load_s: float = 0.0

    @property
    def omega(self) -> np.ndarray:
        return np.sqrt(self.lam)


def content_key(scene) -> str:
    """SHA-256 (hex) of what determines K, M, the anchored DOFs and the modes: the scene's body
    (and a mesh file's bytes), its model less damping, its pins, the reduction's settings, the
    solver's settings and :data:`CODE_VERSION`."""
    from dataclasses import replace

    h = hashlib.sha256(CODE_VERSION.encode())
    model = replace(scene.model, damping=0.0, reduction=None)
    h.update(repr((scene.body, model, scene.pins, scene.model.reduction, EIG_TOL, ND_LEAF)).encode())
    if scene.body.shape == "mesh":
        h.update(Path(scene.body.mesh).read_bytes())
    return h.hexdigest()


class _CountingSolve:
    def __init__(self, factor, bar):
        self.factor, self.bar, self.calls = factor, bar, 0

    def __call__(self, b):
        self.calls += 1
        if self.bar is not None and self.calls % 20 == 0:
            self.bar.update("ARPACK", 20)
        return self.factor.solve(np.asarray(b).ravel())


def _eigs(S_sym, M, k, factor, progress):
    from deform_sim_ros.bench.progress import Progress

    n = S_sym.shape[0]
    k = min(k, n)
    if n <= 600 or k >= n - 2:                       # small: dense generalised eigenproblem
        w, Phi = sla.eigh(S_sym.toarray(), np.diag(M))
        return w[:k], Phi[:, :k]
    ncv = min(n, max(2 * k + 1, k + 32))
    show = progress and n > PROGRESS_ABOVE
    with Progress(3 * ncv, f"modal precompute: {k} modes of {n} DOFs", enabled=show) as bar:
        op = _CountingSolve(factor, bar if show else None)
        OPinv = spla.LinearOperator((n, n), matvec=op, dtype=np.float64)
        w, Phi = spla.eigsh(S_sym, k=k, M=sp.diags(M).tocsc(), sigma=0.0, which="LM", OPinv=OPinv, ncv=ncv, tol=EIG_TOL)
    order = np.argsort(w)
    return w[order], Phi[:, order]


def symmetrizer(S: sp.spmatrix) -> np.ndarray | None:
    """Per-DOF s > 0 with diag(s)·S symmetric (vertex-wise, 3 DOFs each), or None when there is
    none. FEM: s = 1. The paper's Navier stencil: s_i ∝ Σ_j l_ij / V_i (its weights are
    V_i·2/(Σ_j l_ij·l_ij), so diag(s)·S has the symmetric weights 1/l_ij), found here from S itself:
    s_i/s_j = ‖S_ji‖/‖S_ij‖ along a breadth-first tree of the vertex graph, then checked."""
    S = sp.csr_matrix(S)
    coo = S.tocoo()
    nv = S.shape[0] // 3
    off = coo.row // 3 != coo.col // 3
    Bn = sp.csr_matrix((coo.data[off] ** 2, (coo.row[off] // 3, coo.col[off] // 3)), shape=(nv, nv))
    Bn.sum_duplicates()
    logs = np.full(nv, np.nan)
    for root in range(nv):
        if not np.isnan(logs[root]):
            continue
        order, pred = csgraph.breadth_first_order(Bn, root, directed=False, return_predecessors=True)
        logs[root] = 0.0
        for v in order[1:]:
            p = pred[v]
            a, b = Bn[p, v], Bn[v, p]                      # ‖S_pv‖², ‖S_vp‖²
            if a <= 0 or b <= 0:
                return None
            logs[v] = logs[p] + 0.5 * math.log(a / b)
    sv = np.exp(logs - np.mean(logs))
    s = np.repeat(sv, 3)
    A = sp.diags(s) @ S
    if spla.norm(A - A.T) > 1e-9 * spla.norm(A):
        return None
    return s


def modal_basis(key: str, system, free_v: np.ndarray, red, progress: bool = True,
                use_cache: bool = True) -> tuple[ModalBasis, SparseFactor | None]:
    """The precomputation for ``red`` (a :class:`.scene.Reduction`), from the disk cache under
    ``key`` when it holds it; else ``system()`` gives (S (nf×nf, free DOFs), M (nf,), the free
    vertices' rest positions). Returns (basis, the LU of S_s = diag(s)·S when it was computed
    here, else None). ``free_v`` (N,) marks the free vertices: the basis is stored per vertex
    (N,3,R), zero on pinned ones."""
    path = cache_dir() / f"modal-{key[:32]}.npz"
    if use_cache and path.exists():
        try:
            t0 = time.perf_counter()
            with np.load(path) as z:
                basis = ModalBasis(z["U3"], z["lam"], z["scale3"], z["Mr"], z["Kr"], float(z["precompute_s"]), True, key,
                                   precompute_cpu_s=float(z["precompute_cpu_s"]))
            if basis.U3.shape[0] != len(free_v):
                raise ValueError("stale cache entry")
            basis.load_s = time.perf_counter() - t0
            return basis, None
        except (OSError, KeyError, ValueError):
            pass                                       # unreadable: recompute and overwrite
    t0 = time.perf_counter()
    c0 = time.process_time()
    S, M, points = system()
    S = sp.csr_matrix(S)
    scale = symmetrizer(S)
    if scale is None:
        raise SceneError("model.reduction", red, "a model whose stiffness a diagonal scaling makes symmetric "
                                                  "(navier_fd, linear_fem); this one has none")
    Ss = (sp.diags(scale) @ S).tocsr()
    Ss = ((Ss + Ss.T) * 0.5).tocsr()
    D = scale * M
    factor = SparseFactor(Ss, points)
    if red.modes is not None:
        w, Phi = _eigs(Ss, D, red.modes, factor, progress)
    else:
        w_cut = (2.0 * math.pi * red.bandwidth_hz) ** 2 / red.tolerance
        k = min(64, red.max_modes)
        while True:
            w, Phi = _eigs(Ss, D, k, factor, progress)
            if w[-1] >= w_cut or k >= red.max_modes or k >= S.shape[0]:
                break
            k = min(2 * k, red.max_modes)
        keep = max(1, int(np.count_nonzero(w < w_cut)))
        w, Phi = w[:keep], Phi[:, :keep]
    if np.any(w <= 0):
        raise SceneError("model.reduction", red, "an anchored body (a mode with ω² ≤ 0 was found: pin it)")
    Phi = np.ascontiguousarray(Phi)
    Mr = Phi.T @ (M[:, None] * Phi)
    Kr = Phi.T @ (S @ Phi)
    R = Phi.shape[1]
    U3 = np.zeros((len(free_v), 3, R))
    U3[free_v] = Phi.reshape(-1, 3, R)
    scale3 = np.ones((len(free_v), 3))
    scale3[free_v] = scale.reshape(-1, 3)
    basis = ModalBasis(U3, w, scale3, Mr, Kr, time.perf_counter() - t0, False, key,
                       precompute_cpu_s=time.process_time() - c0)
    if use_cache:
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
            tmp = path.with_suffix(".tmp.npz")
            np.savez(tmp, U3=U3, lam=basis.lam, scale3=scale3, Mr=Mr, Kr=Kr, precompute_s=basis.precompute_s,
                     precompute_cpu_s=basis.precompute_cpu_s)
            os.replace(tmp, path)
        except OSError as exc:
            print(f"deform_sim_ros: modal cache not written ({exc})", file=sys.stderr)
    return basis, factor


def modal_transition(lam: np.ndarray, c: float, dt: float) -> np.ndarray:
    """(R,6): per mode E00, E01, E10, E11 of exp(dt [[0,1],[−λ,−c]]) and the responses to a unit
    constant load over dt, β = (1 − E00)/λ (m per unit load) and β̇ = −E10/λ (eq. 1)."""
    out = np.empty((len(lam), 6))
    for m, l in enumerate(lam):
        E = sla.expm(dt * np.array([[0.0, 1.0], [-l, -c]]))
        out[m, :4] = E.ravel()
        out[m, 4] = (1.0 - E[0, 0]) / l
        out[m, 5] = -E[1, 0] / l
    return out


# ----------------------------------------------------------------------------- compiled helpers
@njit(cache=True, nogil=True)
def residual_compliance(idx, G, n, start, length, rows, blk, wpos):
    """wᵀ G_res w for w = Σ_k G_k n e_idx[k] (m/N), from the cached residual columns
    (``blk[t]`` = G_res[rows[t], j] (3×3) for t in start[j] … start[j] + length[j])."""
    for k in range(idx.shape[0]):
        wpos[idx[k]] = G[k]
    g = 0.0
    for q in range(idx.shape[0]):
        j = idx[q]
        s = start[j]
        if s < 0:
            continue
        for t in range(s, s + length[j]):
            gi = wpos[rows[t]]
            if gi == 0.0:
                continue
            acc = 0.0
            for a in range(3):
                for b in range(3):
                    acc += n[a] * blk[t, a, b] * n[b]
            g += gi * G[q] * acc
    for k in range(idx.shape[0]):
        wpos[idx[k]] = 0.0
    return g


@njit(cache=True, nogil=True)
def add_residual_displacement(u, idx, fvec, start, length, rows, blk):
    """u[rows] += G_res[:, j] f_j for the patch loads f_j = fvec[k] at vertices idx[k] (m)."""
    for k in range(idx.shape[0]):
        j = idx[k]
        s = start[j]
        if s < 0:
            continue
        for t in range(s, s + length[j]):
            i = rows[t]
            for a in range(3):
                u[i, a] += blk[t, a, 0] * fvec[k, 0] + blk[t, a, 1] * fvec[k, 1] + blk[t, a, 2] * fvec[k, 2]


@njit(cache=True, nogil=True, fastmath=True)
def reconstruct_positions(U2, z, X, out):
    """x = X + Φ z into ``out`` (N,3) m; U2 = Φ as (3N, R), z (R,). No GIL (the mesh thread runs
    it beside the physics thread) and no BLAS call (a threaded BLAS would spin on the physics
    thread's core)."""
    o = out.reshape(-1)
    x0 = X.reshape(-1)
    R = z.shape[0]
    for k in range(o.shape[0]):
        acc = 0.0
        for r in range(R):
            acc += U2[k, r] * z[r]
        o[k] = x0[k] + acc


@njit(cache=True, nogil=True)
def count_missing(touched, nt, start, free_v):
    """How many of the patch's free vertices have no residual column yet."""
    c = 0
    for k in range(nt):
        j = touched[k]
        if free_v[j] and start[j] < 0:
            c += 1
    return c


@njit(cache=True, nogil=True)
def modal_update(z, zd, trans, U3, S3, touched, nt, ct_v, wsum, nrm, target, kt, kappa,
                 start, length, rows, blk, wpos, fvec):
    """One step of eq. 1 with the patch load of the module docstring, in place on z, ż.

    ``touched[:nt]`` and ``ct_v[:, 4]/wsum`` are :func:`.contact.closed_patch`'s patch (its
    weights are zeroed here); ``fvec`` (≥ nt, 3) receives the patch's nodal loads f = −F G n (N).
    Returns (F (N), ½F²·wᵀG_res w (J))."""
    R = z.shape[0]
    for m in range(R):                                  # free update (F = 0)
        a, b = z[m], zd[m]
        z[m] = trans[m, 0] * a + trans[m, 1] * b
        zd[m] = trans[m, 2] * a + trans[m, 3] * b
    if nt == 0:
        return 0.0, 0.0
    G = np.empty(nt)
    for k in range(nt):
        G[k] = ct_v[touched[k], 4] / wsum
        ct_v[touched[k], 4] = 0.0
    a_u = np.zeros(R)
    a_l = np.zeros(R)
    for k in range(nt):
        j = touched[k]
        for c in range(3):
            wc = G[k] * nrm[c]
            for m in range(R):
                a_u[m] += wc * U3[j, c, m]
                a_l[m] += wc * S3[j, c] * U3[j, c, m]          # L = s ⊙ Φ
    un_free = 0.0
    for m in range(R):
        un_free -= a_u[m] * z[m]
    if un_free >= target:
        return 0.0, 0.0
    g_step = 0.0
    for m in range(R):
        g_step += a_u[m] * trans[m, 4] * a_l[m]
    g_res = max(residual_compliance(touched[:nt], G, nrm, start, length, rows, blk, wpos), 0.0)
    g = kappa * g_step + g_res + (1.0 / kt if kt > 0.0 else 0.0)
    force = (target - un_free) / g
    for m in range(R):
        p = -force * a_l[m]
        z[m] += trans[m, 4] * p
        zd[m] += trans[m, 5] * p
    for k in range(nt):
        for c in range(3):
            fvec[k, c] = -force * G[k] * nrm[c]
    return force, 0.5 * force * force * g_res


# ----------------------------------------------------------------------------- the simulation
class ReducedSimulation(Simulation):
    """:class:`Simulation` of a scene with ``model.reduction`` (see the module docstring).

    Same API: ``step``, ``set_probe``, ``probe_force``, ``positions`` (reconstructed on demand),
    ``velocities``, ``get_state``/``set_state``/``reset``, ``contact_info``, ``stability_margin``
    (1: exact modal integration is unconditionally stable), ``energy``. The state carries the
    modal coordinates (``State.modal`` = [z, ż]) and the last patch load (``State.patch``)."""

    method_name = "modal_exact"

    def __init__(self, scene, progress: bool = True, use_cache: bool = True):
        self._progress, self._use_cache = progress, use_cache
        super().__init__(scene)
        s = self.scene
        self._check_scene(s)
        t0 = time.perf_counter()
        n = len(self._X)
        self._free_v = ~self.pinned
        self._dof_of_vertex = -np.ones(n, dtype=np.int64)
        self._dof_of_vertex[self._free_v] = np.arange(int(self._free_v.sum()))
        self._S_free = None
        self.basis, self._factor = modal_basis(content_key(s), self._free_system, self._free_v, s.model.reduction,
                                               progress, use_cache)
        b = self.basis
        R = len(b.lam)
        self._U3 = b.U3
        self._S3 = b.scale3
        self._U3.setflags(write=False)
        self.n_modes = R
        self._trans = modal_transition(b.lam, s.model.damping, self.dt)
        self.omega_max = float(np.sqrt(b.lam[-1]))
        self.omega_elastic = self.omega_max
        # residual columns (filled on demand)
        # self._factor: LU of S_s = diag(s)·S (S⁻¹ b = S_s⁻¹ (s ⊙ b)); None after a start from the cache
        self._res_start = -np.ones(n, dtype=np.int64)
        self._res_len = np.zeros(n, dtype=np.int64)
        self._res_rows = np.zeros(0, dtype=np.int64)
        self._res_blk = np.zeros((0, 3, 3))
        self._res_used = 0
        self._wpos = np.zeros(n)
        self._no_patch = np.zeros(0, dtype=np.int32)
        self.residual_columns = 0
        self.residual_columns_loaded = 0
        self.residual_solve_s = 0.0
        a_bound = max(math.sqrt(2.0 * self._prm[kn.P_PR] * self._prm[kn.P_DEPTH_MAX]), self._prm[kn.P_AMIN])
        self._keep_radius = 2.0 * (a_bound + 2.0 * self._prm[kn.P_LREST])
        self._tree = cKDTree(self._X[:self.n_surface])
        self._res_path = cache_dir() / f"residual-{b.key[:32]}-{self._keep_radius:.6e}.npz"
        self._res_saved_at = time.monotonic()
        self._res_saved_n = 0
        if use_cache:
            self._load_residual_cache()
        # after a start from the cache the LU is factorised when a residual column is first missing
        # (a background factorisation was tried: its GIL-holding conversions stalled sim_node's
        # 1 kHz loop for tens of seconds even when the cache held every column it needed)
        # the modal state lives in the State (snapshots, restore and get_state carry it)
        for st in (self._state, self._rest_state):
            st.modal = np.zeros((2, R))
            st.patch = None
        self._good = self._state.copy()
        self._x_step = -1
        self.setup_s = time.perf_counter() - t0

    # read-only or rebuildable: a copy shares them (the LU is not copied: a copy that needs
    # residual columns refactorises)
    _SHARED = ("_U3", "_S3", "basis", "_trans", "_tree", "_S_free", "_model", "_res_rows", "_res_blk",
               "_res_start", "_res_len")

    def __deepcopy__(self, memo):
        import copy

        new = object.__new__(type(self))
        memo[id(self)] = new
        for k, v in self.__dict__.items():
            if k == "_factor":
                setattr(new, k, None)
            elif k in self._SHARED:
                setattr(new, k, v)
            else:
                setattr(new, k, copy.deepcopy(v, memo))
        new._res_start = self._res_start.copy()
        new._res_len = self._res_len.copy()
        return new

    # ------------------------------------------------------------------ build
    def _free_system(self):
        """(S = −K on the free DOFs, M per free DOF, free vertices' rest positions), built once."""
        if self._S_free is None:
            free = np.repeat(self._free_v, 3)
            S = (-sp.csr_matrix(self.linear_stiffness()))[free][:, free].tocsr()
            self._S_free = (S, np.repeat(self._mass, 3)[free], self._X[self._free_v])
        return self._S_free

    def _build_factor(self):
        S, _, pts = self._free_system()
        sc = self.basis.scale3[self._free_v].reshape(-1)
        Ss = (sp.diags(sc) @ S).tocsr()
        self._factor = SparseFactor((Ss + Ss.T) * 0.5, pts)

    def _check_scene(self, s):
        w = "model.reduction"
        if not self.closed:
            raise SceneError(w, s.model.reduction, "a closed body (the reduced probe contact is the closed-body proxy)")
        if s.forces.gravity is not None or s.forces.drag is not None:
            raise SceneError(w, s.model.reduction, "a scene with no gravity or drag forces (forces: [])")
        if s.pole is not None or s.floor is not None:
            raise SceneError(w, s.model.reduction, "a scene without pole or floor colliders (anchor it with pins)")
        if s.initial is not None and s.initial.radial_offset != 0.0:
            raise SceneError(w, s.model.reduction, "a scene that starts at rest (no initial offset)")

    def _configure_integrator(self, s):
        """Exact modal integration: no stability bound, one substep of dt."""
        self.method = self.method_name
        self.omega_contact = 0.0
        self.omega_elastic = self.omega_max = math.nan      # set from the modes in __init__
        self.omega_elastic_rest = math.nan
        self.mode_damping = s.model.damping
        self.rate_spring_damping = self.rate_drag = 0.0
        self._r_min = None
        self.dt_bound = math.inf
        self.warnings = []
        self.substeps = 1
        self.h = s.integrator.dt
        self._implicit = None
        self.adaptive_bound = False
        self.omega_tangent = None
        self._since_adapt = 0
        self.adapt_every = 1

    # ------------------------------------------------------------------ residual columns
    def _ensure_columns(self, idx):
        need = [int(j) for j in idx if self._res_start[j] < 0 and self._free_v[j]]
        if not need:
            return
        t0 = time.perf_counter()
        if self._factor is None:
            self._build_factor()
        S, _, _ = self._free_system()
        sc = self.basis.scale3[self._free_v].reshape(-1)
        nf = S.shape[0]
        B = np.zeros((nf, 3 * len(need)))
        for k, j in enumerate(need):
            d = 3 * self._dof_of_vertex[j]
            B[d:d + 3, 3 * k:3 * k + 3] = np.diag(sc[d:d + 3])
        X = self._factor.solve(B)                                   # columns of S⁻¹
        inv_lam = 1.0 / self.basis.lam
        Xs = self._X[:self.n_surface]
        for k, j in enumerate(need):
            rows = np.array(self._tree.query_ball_point(Xs[j], self._keep_radius), dtype=np.int64)
            rows = rows[self._free_v[rows]]
            dofs = 3 * self._dof_of_vertex[rows]
            col = X[:, 3 * k:3 * k + 3]
            blk = np.stack([col[dofs], col[dofs + 1], col[dofs + 2]], axis=1)          # (m,3,3) S⁻¹[i, j]
            blk -= np.einsum("iar,r,br->iab", self._U3[rows], inv_lam,
                             self._U3[j] * self._S3[j][:, None])               # − Φ Λ⁻¹ Lᵀ, L = s ⊙ Φ
            self._append_column(j, rows, blk)
        self.residual_columns += len(need)
        self.residual_solve_s += time.perf_counter() - t0
        if time.monotonic() - self._res_saved_at > RESIDUAL_SAVE_EVERY_S:
            self.save_residual_cache()

    def _load_residual_cache(self):
        try:
            with np.load(self._res_path) as z:
                start, length, rows, blk = z["start"], z["length"], z["rows"], z["blk"]
        except (OSError, KeyError, ValueError):
            return
        if start.shape != self._res_start.shape:
            return
        self._res_start, self._res_len = start.astype(np.int64), length.astype(np.int64)
        self._res_rows, self._res_blk = rows.astype(np.int64), blk
        self._res_used = len(rows)
        self.residual_columns_loaded = int(np.count_nonzero(start >= 0))
        self._res_saved_n = self.residual_columns_loaded

    def save_residual_cache(self) -> None:
        """Write the residual columns computed so far next to the modes (a later run that touches
        the same vertices needs no LU solve for them)."""
        if not self._use_cache or int(np.count_nonzero(self._res_start >= 0)) == self._res_saved_n:
            return
        u = self._res_used
        try:
            self._res_path.parent.mkdir(parents=True, exist_ok=True)
            tmp = self._res_path.with_suffix(".tmp.npz")
            np.savez(tmp, start=self._res_start, length=self._res_len, rows=self._res_rows[:u], blk=self._res_blk[:u])
            os.replace(tmp, self._res_path)
        except OSError as exc:
            print(f"deform_sim_ros: residual cache not written ({exc})", file=sys.stderr)
            return
        self._res_saved_n = int(np.count_nonzero(self._res_start >= 0))
        self._res_saved_at = time.monotonic()

    def _append_column(self, j, rows, blk):
        m = len(rows)
        if self._res_used + m > len(self._res_rows):
            cap = max(2 * len(self._res_rows), self._res_used + m, 4096)
            r2 = np.zeros(cap, dtype=np.int64)
            b2 = np.zeros((cap, 3, 3))
            r2[:self._res_used] = self._res_rows[:self._res_used]
            b2[:self._res_used] = self._res_blk[:self._res_used]
            self._res_rows, self._res_blk = r2, b2
        s = self._res_used
        self._res_rows[s:s + m] = rows
        self._res_blk[s:s + m] = blk
        self._res_start[j] = s
        self._res_len[j] = m
        self._res_used += m

    # ------------------------------------------------------------------ stepping
    def _advance(self, n):
        st = self._state
        z, zd = st.modal[0], st.modal[1]
        prm, flg, cst = self._prm, self._flg, st.contact
        kt = prm[kn.P_KT]
        empty = self._no_patch
        for _ in range(n):
            nt, target, wsum, touched = 0, 0.0, 1.0, empty
            if flg[kn.F_PROBE]:
                nt, target, wsum, touched = closed_patch(
                    self._X, self._faces, self._ct_v, self._ct_q, self._flist, cst, prm[kn.P_PROBE:kn.P_PROBE + 3],
                    prm[kn.P_PR], prm[kn.P_VMAX], prm[kn.P_WACQ], prm[kn.P_DEPTH_MAX], prm[kn.P_AMIN],
                    prm[kn.P_LREST], prm[kn.P_BBOX:kn.P_BBOX + 6], self.h)
                if nt and count_missing(touched, nt, self._res_start, self._free_v):
                    self._ensure_columns(touched[:nt])
            else:
                cst[C_ACTIVE] = 0.0
                cst[kn.C_LIST_N] = -1.0
                cst[kn.C_LAST] = math.nan
            fvec = np.empty((max(nt, 1), 3))
            force, e_res = modal_update(z, zd, self._trans, self._U3, self._S3, touched, nt, self._ct_v, wsum,
                                        cst[C_NORMAL:C_NORMAL + 3], target, kt, STEP_COMPLIANCE, self._res_start,
                                        self._res_len, self._res_rows, self._res_blk, self._wpos, fvec)
            if force > 0.0:
                st.patch = (touched[:nt].copy(), fvec[:nt], e_res)
                st.probe[:] = force * cst[C_NORMAL:C_NORMAL + 3]
            else:
                st.patch = None
                st.probe[:] = 0.0
        if not (np.all(np.isfinite(z)) and np.all(np.isfinite(zd))):
            t = (st.steps + n) * self.dt
            self._restore()
            from .errors import SimulationDiverged
            raise SimulationDiverged("non-finite modal coordinates", t)
        st.steps += n
        self._since_snapshot += n

    def set_displacement(self, u, v=None) -> None:
        """Start from displacement ``u`` (N,3) m and velocity ``v`` (N,3) m/s projected onto the
        modes (z = Φᵀ D u: exact for a field in their span), probe contact cleared."""
        d = self.basis.scale3 * self._mass[:, None]                      # D = s ⊙ M (per vertex DOF)
        st = self._state
        for row, f in ((0, u), (1, v)):
            f = np.zeros_like(self._X) if f is None else np.asarray(f, dtype=np.float64)
            if f.shape != self._X.shape or not np.all(np.isfinite(f)):
                raise ValueError(f"displacement: got shape {f.shape}; allowed: finite (N,3) = {self._X.shape}")
            st.modal[row] = np.einsum("iar,ia->r", self._U3, d * f)
        st.patch = None
        self._x_step = -1
        self._snapshot()

    # ------------------------------------------------------------------ reconstruction
    def displacement(self, state=None) -> np.ndarray:
        """u = U z + G_res f (N,3) m for ``state`` (default the current one)."""
        st = self._state if state is None else state
        u = (self._U3.reshape(-1, self.n_modes) @ st.modal[0]).reshape(-1, 3)
        if st.patch is not None:
            idx, fvec, _ = st.patch
            add_residual_displacement(u, idx, fvec, self._res_start, self._res_len, self._res_rows, self._res_blk)
        return u

    def _sync(self):
        st = self._state
        if self._x_step != st.steps or st.patch is not getattr(self, "_x_patch", None):
            np.add(self._X, self.displacement(), out=st.x)
            st.v[:] = (self._U3.reshape(-1, self.n_modes) @ st.modal[1]).reshape(-1, 3)
            self._x_step, self._x_patch = st.steps, st.patch

    @property
    def positions(self) -> np.ndarray:
        self._sync()
        return super().positions

    @property
    def velocities(self) -> np.ndarray:
        self._sync()
        return super().velocities

    def get_state(self, positions: bool = True):
        if positions:
            self._sync()
        return super().get_state()

    def frame(self):
        """(z, the patch load, the residual store) of this instant: a copy of R floats and four
        references. The residual store is append-only (a column, once written, never changes, and a
        grown store is a new array), so the references stay valid while this simulation steps."""
        st = self._state
        return (st.modal[0].copy(), st.patch, self._res_start, self._res_len, self._res_rows, self._res_blk)

    def frame_positions(self, frame, out: np.ndarray) -> np.ndarray:
        """x = X + Φ z + G_res f of a :meth:`frame` into ``out`` (N,3) m, without the GIL: the
        reconstruction runs beside the physics thread, not in it."""
        z, patch, start, length, rows, blk = frame
        reconstruct_positions(self._U3.reshape(-1, self.n_modes), z, self._X, out)
        if patch is not None:
            idx, fvec, _ = patch
            add_residual_displacement(out, idx, fvec, start, length, rows, blk)
        return out

    def set_state(self, state) -> None:
        if getattr(state, "modal", None) is None or state.modal.shape != self._state.modal.shape:
            raise ValueError(f"state: got no modal coordinates of shape {self._state.modal.shape}; "
                             "allowed: a state from this reduced simulation's get_state()")
        super().set_state(state)
        self._x_step = -1

    def reset(self) -> None:
        super().reset()
        self._x_step = -1

    def _restore(self):
        super()._restore()
        self._x_step = -1

    def _is_good(self) -> bool:
        return bool(np.all(np.isfinite(self._state.modal)))

    def kinetic_energy(self) -> float:
        """½ u̇ᵀ M u̇ with u̇ = Φ ż, J."""
        zd = self._state.modal[1]
        return float(0.5 * zd @ (self.basis.Mr @ zd))

    def elastic_energy(self) -> float:
        """½ zᵀ ΦᵀSΦ z + ½ F² wᵀG_res w of the last patch load, J (the reduced model's own
        energy; :meth:`Simulation.elastic_energy` of the reconstructed positions differs from it by
        the truncation of the residual columns)."""
        st = self._state
        z = st.modal[0]
        e = 0.5 * float(z @ (self.basis.Kr @ z))
        if st.patch is not None:
            e += st.patch[2]
        return e

    def max_displacement(self) -> float:
        self._sync()
        return super().max_displacement()

    def stability_margin(self) -> float:
        return 1.0
