"""Reduced (modal) linear models: the lowest vibration modes plus a static correction at the probe.

A linear body (the paper's Navier FD, linear FEM), anchored DOFs removed, obeys

    M ü + c M u̇ + S u = f                                                   (N)

with u the displacement (m), M the lumped mass (kg), c the mass-proportional damping (1/s), S = −K
the stiffness (N/m; K = ∂f/∂x of the model, :meth:`Simulation.linear_stiffness`) and f the probe's
load (N). ``model.reduction: {type: modal, modes: R}`` keeps R vectors Φ (3n×R, ΦᵀMΦ = I): the
lowest modes of the symmetric part S_s = (S + Sᵀ)/2, S_s φ = ω² M φ, from ARPACK in shift-invert
mode (``scipy.sparse.linalg.eigsh``, σ = 0, OPinv a sparse LU of S_s under a geometric nested-
dissection ordering). The body is the Galerkin projection onto span Φ: S_r = Φᵀ S Φ (R×R), which is
diagonal for a symmetric S (FEM) and nearly so for the Navier stencil (its weights are not
symmetric, ‖S − Sᵀ‖/‖S‖ ≈ 0.5 % on the level-6 sphere); S_r = V Λ V⁻¹ gives modal coordinates z
(u = U z, U = Φ V) driven by the loads Lᵀ f (L = Φ V⁻ᵀ):

    z̈_m + c ż_m + λ_m z_m = L_mᵀ f                                        (1)

integrated exactly between contact impulses: [z, ż](t+dt) = E_m [z, ż](t), E_m =
exp(dt [[0, 1], [−λ_m, −c]]) — unconditionally stable at any dt and any R (the exact integration
of modal superposition, e.g. Hughes, *The Finite Element Method*, §9.3). The probe's load acts as
the full model's does (:mod:`.contact`: a Position-Based-Dynamics projection after the free
update, i.e. an impulse F·dt at the end of the step, ż += dt·Lᵀf, z += dt²·Lᵀf), so that the
proxy's constraint holds at every step's end without the ±1 oscillation a load held constant over
the step would start (a dead-beat position target reached with end velocity twice the mean).

**Contact: modes plus static correction (Maddox 1975's mode-acceleration / modal-truncation
augmentation; the Green's-function capacitance idea of James & Pai 1999, ArtDefo).** The probe is
the proxy of :mod:`.contact` unchanged: :func:`.contact.closed_patch` gives the foot, normal n, the
Hertz patch weights G_i (Σ G_i = 1) and the constraint's target T of the full model,
C = Σ G_i (X_i − x_i)·n − T ≥ 0. The load is f = −F w, w = Σ_i G_i n e_i (F ≥ 0, N, the force on
the tool). The omitted modes answer quasi-statically through the residual flexibility

    G_res = S⁻¹ − U Λ⁻¹ Lᵀ                                                  (m/N)

so the patch displacement at the end of a step is u_P = U_P z + G_res,P f. The step solves the
scalar complementarity exactly: with z_f the free (F = 0) update,

    F = max(0, (T − (−wᵀ U z_f)) / (dt² wᵀ U Lᵀ w + wᵀ G_res w + 1/k_t))          (N)

(dt² wᵀULᵀw is the impulse's compliance, dt² wᵀM⁻¹w with all modes: the full model's PBD step);

1/k_t only for a compliant tool. At rest this is the full model's static force exactly: with
the residual term the compliance is wᵀ S⁻¹ w whatever R. The columns of S⁻¹ for the patch's
vertices come from a sparse LU of S (factorised on first contact), three per vertex, computed when
the patch first reaches a vertex and kept (rows within the largest patch's diameter) for the rest
of the run.

Positions are reconstructed (x = X + U z + G_res f) only when asked for (mesh publish, snapshots,
energy): :attr:`ReducedSimulation.positions`.

The precomputation (Φ, V, Λ) is cached on disk, in ``$DEFORM_SIM_CACHE`` or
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
from scipy.spatial import cKDTree

from . import kernels as kn
from .contact import C_ACTIVE, C_NORMAL, closed_patch
from .errors import SceneError
from .simulation import Simulation

CODE_VERSION = "reduced-1"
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
    """The precomputation: M-orthonormal Φ (nf×R) of S_s, and S_r = Φᵀ S Φ = V Λ V⁻¹."""

    phi: np.ndarray
    lam: np.ndarray          # (R,) eigenvalues of S_r, 1/s² (ω_m²)
    V: np.ndarray            # (R,R)
    precompute_s: float
    from_cache: bool
    key: str

    @property
    def omega(self) -> np.ndarray:
        return np.sqrt(self.lam)


def content_key(S: sp.spmatrix, M: np.ndarray, free: np.ndarray, red) -> str:
    """SHA-256 (hex) of everything the precomputation depends on."""
    S = sp.csr_matrix(S)
    S.sort_indices()
    h = hashlib.sha256(CODE_VERSION.encode())
    for a in (S.indptr, S.indices, S.data, np.asarray(M, np.float64), np.asarray(free, np.bool_)):
        h.update(np.ascontiguousarray(a).tobytes())
    h.update(repr((red.type, red.modes, red.tolerance, red.bandwidth_hz, red.max_modes)).encode())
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
    k = min(k, n - 2) if n > 3 else n
    if n <= 600 or k >= n - 2:                       # small: dense generalised eigenproblem
        w, Phi = sla.eigh(S_sym.toarray(), np.diag(M))
        return w[:k], Phi[:, :k]
    ncv = min(n, max(2 * k + 1, k + 32))
    show = progress and n > PROGRESS_ABOVE
    with Progress(3 * ncv, f"modal precompute: {k} modes of {n} DOFs", enabled=show) as bar:
        op = _CountingSolve(factor, bar if show else None)
        OPinv = spla.LinearOperator((n, n), matvec=op, dtype=np.float64)
        w, Phi = spla.eigsh(S_sym, k=k, M=sp.diags(M).tocsc(), sigma=0.0, which="LM", OPinv=OPinv, ncv=ncv, tol=1e-10)
    order = np.argsort(w)
    return w[order], Phi[:, order]


def modal_basis(S: sp.spmatrix, M: np.ndarray, free: np.ndarray, points: np.ndarray, red,
                progress: bool = True, use_cache: bool = True) -> tuple[ModalBasis, SparseFactor | None]:
    """The precomputation for ``red`` (a :class:`.scene.Reduction`), from the disk cache when it
    holds it. Returns (basis, the LU of S_s when it was computed here, else None)."""
    key = content_key(S, M, free, red)
    path = cache_dir() / f"modal-{key[:32]}.npz"
    if use_cache and path.exists():
        try:
            t0 = time.perf_counter()
            with np.load(path) as z:
                basis = ModalBasis(z["phi"], z["lam"], z["V"], float(z["precompute_s"]), True, key)
            basis.load_s = time.perf_counter() - t0
            return basis, None
        except (OSError, KeyError, ValueError):
            pass                                       # unreadable: recompute and overwrite
    t0 = time.perf_counter()
    S = sp.csr_matrix(S)
    S_sym = ((S + S.T) * 0.5).tocsr()
    factor = SparseFactor(S_sym, points)
    if red.modes is not None:
        w, Phi = _eigs(S_sym, M, red.modes, factor, progress)
    else:
        w_cut = (2.0 * math.pi * red.bandwidth_hz) ** 2 / red.tolerance
        k = min(64, red.max_modes)
        while True:
            w, Phi = _eigs(S_sym, M, k, factor, progress)
            if w[-1] >= w_cut or k >= red.max_modes or k >= S.shape[0] - 2:
                break
            k = min(2 * k, red.max_modes)
        keep = max(1, int(np.count_nonzero(w < w_cut)))
        w, Phi = w[:keep], Phi[:, :keep]
    # Galerkin projection of the true (possibly non-symmetric) S, diagonalised
    Sr = Phi.T @ (S @ Phi)
    if np.allclose(Sr, Sr.T, rtol=0, atol=1e-12 * np.max(np.abs(Sr))):
        lam, V = np.linalg.eigh(0.5 * (Sr + Sr.T))
    else:
        lam_c, V_c = np.linalg.eig(Sr)
        if np.max(np.abs(lam_c.imag)) > 1e-8 * np.max(np.abs(lam_c.real)):
            raise SceneError("model.reduction", red, "a body whose reduced stiffness has real eigenvalues "
                                                      f"(got |Im λ| up to {np.max(np.abs(lam_c.imag)):.3g})")
        order = np.argsort(lam_c.real)
        lam, V = lam_c.real[order], np.real(V_c[:, order])
    if np.any(lam <= 0):
        raise SceneError("model.reduction", red, "an anchored body (a mode with ω² ≤ 0 was found: pin it)")
    basis = ModalBasis(np.ascontiguousarray(Phi), lam, V, time.perf_counter() - t0, False, key)
    if use_cache:
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
            tmp = path.with_suffix(".tmp.npz")
            np.savez(tmp, phi=basis.phi, lam=basis.lam, V=basis.V, precompute_s=basis.precompute_s)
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
        free = np.repeat(self._free_v, 3)
        self._dof_of_vertex = -np.ones(n, dtype=np.int64)
        self._dof_of_vertex[self._free_v] = np.arange(int(self._free_v.sum()))
        S = (-sp.csr_matrix(self.linear_stiffness()))[free][:, free].tocsr()
        M = np.repeat(self._mass, 3)[free]
        pts = self._X[self._free_v]
        self.basis, self._factor_sym = modal_basis(S, M, free, pts, s.model.reduction, progress, use_cache)
        self._S = S
        self._pts = pts
        b = self.basis
        R = len(b.lam)
        U = b.phi @ b.V
        L = b.phi @ np.linalg.inv(b.V).T
        self._U3 = np.zeros((n, 3, R))
        self._U3[self._free_v] = U.reshape(-1, 3, R)
        self._L3 = np.zeros((n, 3, R))
        self._L3[self._free_v] = L.reshape(-1, 3, R)
        self._U3.setflags(write=False)
        self._L3.setflags(write=False)
        self.n_modes = R
        self._trans = modal_transition(b.lam, s.model.damping, self.dt)
        self.omega_max = float(np.sqrt(b.lam[-1]))
        self.omega_elastic = self.omega_max
        # residual columns (filled on demand)
        self._factor = self._factor_sym if self._model.symmetric else None
        self._res_start = -np.ones(n, dtype=np.int64)
        self._res_len = np.zeros(n, dtype=np.int64)
        self._res_rows = np.zeros(0, dtype=np.int64)
        self._res_blk = np.zeros((0, 3, 3))
        self._res_used = 0
        self._wpos = np.zeros(n)
        self.residual_columns = 0
        self.residual_solve_s = 0.0
        a_bound = max(math.sqrt(2.0 * self._prm[kn.P_PR] * self._prm[kn.P_DEPTH_MAX]), self._prm[kn.P_AMIN])
        self._keep_radius = 2.0 * (a_bound + 2.0 * self._prm[kn.P_LREST])
        self._tree = cKDTree(self._X[:self.n_surface])
        # the modal state lives in the State (snapshots, restore and get_state carry it)
        for st in (self._state, self._rest_state):
            st.modal = np.zeros((3, R + 1))   # rows z, ż (R) and [last constraint target, active]
            st.patch = None
        self._good = self._state.copy()
        self._x_step = -1
        self.setup_s = time.perf_counter() - t0

    # ------------------------------------------------------------------ build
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
            self._factor = SparseFactor(self._S, self._pts)
        nf = self._S.shape[0]
        B = np.zeros((nf, 3 * len(need)))
        for k, j in enumerate(need):
            d = 3 * self._dof_of_vertex[j]
            B[d:d + 3, 3 * k:3 * k + 3] = np.eye(3)
        X = self._factor.solve(B)
        inv_lam = 1.0 / self.basis.lam
        Xs = self._X[:self.n_surface]
        for k, j in enumerate(need):
            rows = np.array(self._tree.query_ball_point(Xs[j], self._keep_radius), dtype=np.int64)
            rows = rows[self._free_v[rows]]
            dofs = 3 * self._dof_of_vertex[rows]
            col = X[:, 3 * k:3 * k + 3]
            blk = np.stack([col[dofs], col[dofs + 1], col[dofs + 2]], axis=1)          # (m,3,3) S⁻¹[i, j]
            blk -= np.einsum("iar,r,br->iab", self._U3[rows], inv_lam, self._L3[j])    # − U Λ⁻¹ Lᵀ
            self._append_column(j, rows, blk)
        self.residual_columns += len(need)
        self.residual_solve_s += time.perf_counter() - t0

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
        z, zd = st.modal[0, :-1], st.modal[1, :-1]
        T = self._trans
        e00, e01, e10, e11 = T[:, 0], T[:, 1], T[:, 2], T[:, 3]
        prm, flg, cst = self._prm, self._flg, st.contact
        kt = prm[kn.P_KT]
        for _ in range(n):
            zf = e00 * z + e01 * zd
            zdf = e10 * z + e11 * zd
            force = 0.0
            patch = None
            if flg[kn.F_PROBE]:
                nt, target, wsum, touched = closed_patch(
                    self._X, self._faces, self._ct_v, self._ct_q, self._flist, cst, prm[kn.P_PROBE:kn.P_PROBE + 3],
                    prm[kn.P_PR], prm[kn.P_VMAX], prm[kn.P_WACQ], prm[kn.P_DEPTH_MAX], prm[kn.P_AMIN],
                    prm[kn.P_LREST], prm[kn.P_BBOX:kn.P_BBOX + 6], self.h)
                if nt:
                    idx = touched[:nt].copy()
                    G = self._ct_v[idx, 4] / wsum
                    self._ct_v[idx, 4] = 0.0
                    nrm = cst[C_NORMAL:C_NORMAL + 3].copy()
                    wn = G[:, None] * nrm                                  # (nt,3) w on the patch
                    a_u = np.einsum("ia,iar->r", wn, self._U3[idx])
                    a_l = np.einsum("ia,iar->r", wn, self._L3[idx])
                    un_free = -float(a_u @ zf)
                    if un_free < target:
                        self._ensure_columns(idx)
                        c_uu = float(a_u @ a_l)
                        g_res = residual_compliance(idx, G, nrm, self._res_start, self._res_len, self._res_rows,
                                                    self._res_blk, self._wpos)
                        # S⁻¹ − Φ S_r⁻¹ Φᵀ ⪰ 0 for a symmetric S; the Navier stencil's slight asymmetry
                        # can leave a basis that spans nearly everything a few 1e-3 below zero
                        g_res = max(g_res, 0.0)
                        if kt > 0.0:
                            g_res += 1.0 / kt
                        # velocity condition: the patch moves as the constraint did (PBD's v = Δx/h)
                        rate = (target - st.modal[2, 0]) / self.h if st.modal[2, 1] else 0.0
                        vn_free = -float(a_u @ zdf)
                        force = max((rate - vn_free) / (self.h * c_uu), 0.0) if c_uu > 0.0 else 0.0
                        # position condition: the constraint holds at the step's end (a projection
                        # that moves no momentum; either way while the tool pushes, else only inward)
                        shift = (target - un_free - force * g_res) / c_uu if c_uu > 0.0 else 0.0
                        if force <= 0.0:
                            shift = max(shift, 0.0)
                        zdf -= (self.h * force) * a_l
                        zf -= shift * a_l
                        if force > 0.0:
                            patch = (idx, -force * wn)
                        st.modal[2, 0] = target
                        st.modal[2, 1] = 1.0
                    else:
                        st.modal[2, 1] = 0.0
                else:
                    st.modal[2, 1] = 0.0
            else:
                st.modal[2, 1] = 0.0
                cst[C_ACTIVE] = 0.0
                cst[kn.C_LIST_N] = -1.0
                cst[kn.C_LAST] = math.nan
            z[:] = zf
            zd[:] = zdf
            st.patch = patch
            st.probe[:] = force * cst[C_NORMAL:C_NORMAL + 3] if force > 0.0 else 0.0
        if not (np.all(np.isfinite(z)) and np.all(np.isfinite(zd))):
            t = (st.steps + n) * self.dt
            self._restore()
            from .errors import SimulationDiverged
            raise SimulationDiverged("non-finite modal coordinates", t)
        st.steps += n
        self._since_snapshot += n

    # ------------------------------------------------------------------ reconstruction
    def displacement(self, state=None) -> np.ndarray:
        """u = U z + G_res f (N,3) m for ``state`` (default the current one)."""
        st = self._state if state is None else state
        u = (self._U3.reshape(-1, self.n_modes) @ st.modal[0, :-1]).reshape(-1, 3)
        if st.patch is not None:
            idx, fvec = st.patch
            add_residual_displacement(u, idx, fvec, self._res_start, self._res_len, self._res_rows, self._res_blk)
        return u

    def _sync(self):
        st = self._state
        if self._x_step != st.steps or st.patch is not getattr(self, "_x_patch", None):
            np.add(self._X, self.displacement(), out=st.x)
            st.v[:] = (self._U3.reshape(-1, self.n_modes) @ st.modal[1, :-1]).reshape(-1, 3)
            self._x_step, self._x_patch = st.steps, st.patch

    @property
    def positions(self) -> np.ndarray:
        self._sync()
        return super().positions

    @property
    def velocities(self) -> np.ndarray:
        self._sync()
        return super().velocities

    def get_state(self):
        self._sync()
        return super().get_state()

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
        """½ q̇ᵀ q̇ with q̇ = V ż (Φ is M-orthonormal), J."""
        qd = self.basis.V @ self._state.modal[1, :-1]
        return float(0.5 * qd @ qd)

    def elastic_energy(self) -> float:
        self._sync()
        return super().elastic_energy()

    def max_displacement(self) -> float:
        self._sync()
        return super().max_displacement()

    def stability_margin(self) -> float:
        return 1.0
