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
the patch first reaches a vertex (or earlier, by :meth:`ReducedSimulation.prefetch_columns` on
another thread) and kept (rows within the largest patch's diameter) for the rest of the run.

**The residual columns: sparse right-hand side, restricted rows.** Column j of S⁻¹ is needed only
on the kept rows K_j (the free vertices within that diameter of j), and its right-hand side
s_j e_j has three nonzeros. With the factor P_r S_s P_c = L U (SuperLU, diagonal pivots, L unit
lower), :func:`sparse_solve_rows` solves L w = P_r b only on the reach of j's 3 DOFs in the graph
of L (Gilbert & Peierls, "Sparse partial pivoting in time proportional to arithmetic
operations", SIAM J. Sci. Stat. Comput. 9, 1988; Davis, *Direct Methods for Sparse Linear Systems*, SIAM 2006, ch. 3), and U y = w
only on the closure of K_j's DOFs in the graph of U's rows (y_i needs y_k for U_ik ≠ 0 only).
Both sets are paths to the root of the factors' elimination trees (Davis §4.1; checked when the
factor is built, else found by graph search), i.e. under the nested-dissection order the vertex's
own leaf and the separators above it. Measured on this 2-core machine
(``scripts/bench_residual_columns.py solve 4 5 6``, one run; full = SuperLU's solve of three whole
right-hand sides, as before; ms per vertex, median of 12 vertices near the top):

=====  =======  ==========  ==============  ================  ==========  ==========  ===========
level  DOFs     nnz(L + U)  kept rows       reach / closure   full        sparse      sparse, 16
                            (DOFs)          (DOFs)                                    neighbours
=====  =======  ==========  ==============  ================  ==========  ==========  ===========
4      6 915    1.5 M       720             519 / 1 544       3.4         1.28        0.39
5      27 639   7.4 M       1 545           1 108 / 3 492     21.7        4.74        1.78
6      110 547  35.1 M      4 064           2 258 / 8 882     124.9       16.6        3.79
=====  =======  ==========  ==============  ================  ==========  ==========  ===========

At level 6 that is 1.6 M multiply-adds per column forward and 3.5 M backward against 35 M for a
full solve (values equal to round-off: ``test_core_reduced.py``). What bounds it is not the search
but the separators: 84 % of the backward work is in the 5241 separator DOFs above the kept rows,
whose rows of U are long (16 % in the kept rows themselves; level 4: 55 %). Neighbours share
those separators, so a batch of neighbours in one solve (m right-hand sides, the union of their
sets) costs little more than one vertex: 6.1 / 4.3 / 3.8 ms per vertex for 4 / 8 / 16 (closure
8 334–8 730 DOFs). The kernels run at 1–4 G multiply-adds/s on one core (the wider the batch, the
faster), near what this method can do there, and still above a 1 ms tick: hence :meth:`ReducedSimulation.prefetch_columns`
and :class:`ColumnPrefetcher`, a thread that fills the columns around and ahead of the probe
while the stepping thread runs (the kernels are ``nogil``; the column store is appended under a
lock; a vertex both threads want is computed once).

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
import threading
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
        self.iperm = np.empty_like(self.perm)
        self.iperm[self.perm] = np.arange(len(self.perm))
        self._sparse = None

    def solve(self, b: np.ndarray) -> np.ndarray:
        x = np.empty_like(b)
        x[self.perm] = self.lu.solve(np.ascontiguousarray(b[self.perm]))
        return x

    def sparse(self) -> "SparseColumns":
        """The triangular factors' structure for :meth:`rows` (extracted on the first call: ~1 s at
        level 6)."""
        if self._sparse is None:
            self._sparse = SparseColumns(self.lu)
        return self._sparse

    def rows(self, src, val, col, m, want) -> np.ndarray:
        """(len(want), m): rows ``want`` of A⁻¹ B for the sparse B[src[t], col[t]] = val[t] (m
        columns), A's own DOF numbering; :func:`sparse_solve_rows` (equal to :meth:`solve` up to
        round-off)."""
        return self.sparse().rows(self.iperm[np.asarray(src)], val, col, m, self.iperm[np.asarray(want)])


# ----------------------------------------------------------------------------- sparse columns
@njit(cache=True, nogil=True)
def split_triangular(ptr, idx, val, lower):
    """A triangular factor in CSC (``lower``: L, else U) as (its strict part — L in CSC, U in CSR,
    by a counting transpose, column indices ascending — and its diagonal, NaN where absent;
    ok = False if an entry lies on the wrong side of the diagonal). O(n + nnz)."""
    n = ptr.shape[0] - 1
    diag = np.full(n, np.nan)
    cnt = np.zeros(n + 1, np.int64)
    ok = True
    for k in range(n):
        for p in range(ptr[k], ptr[k + 1]):
            i = idx[p]
            if i == k:
                diag[k] = val[p]
            elif (i > k) == lower:
                cnt[(k if lower else i) + 1] += 1
            else:
                ok = False
    for k in range(n):
        cnt[k + 1] += cnt[k]
    p2 = cnt.copy()
    nz = cnt[n]
    i2 = np.empty(nz, idx.dtype)
    x2 = np.empty(nz)
    fill = cnt[:n].copy()
    for k in range(n):
        for p in range(ptr[k], ptr[k + 1]):
            i = idx[p]
            if i == k or (i > k) != lower:
                continue
            r = k if lower else i                # L: column k; U: row i
            q = fill[r]
            i2[q] = i if lower else k
            x2[q] = val[p]
            fill[r] = q + 1
    return p2, i2, x2, diag, ok


@njit(cache=True, nogil=True)
def tree_parents(ptr, idx):
    """parent[k] = min(idx[ptr[k]:ptr[k+1]]) (−1 where empty): the elimination tree of a strictly
    lower factor in CSC (L: parent(k) = min{i > k : L_ik ≠ 0}), or of a strictly upper one in CSR
    (U: min{k > i : U_ik ≠ 0}); Davis 2006, §4.1."""
    n = ptr.shape[0] - 1
    parent = np.full(n, -1, np.int64)
    for k in range(n):
        best = n
        for p in range(ptr[k], ptr[k + 1]):
            if idx[p] < best:
                best = idx[p]
        if best < n:
            parent[k] = best
    return parent


@njit(cache=True, nogil=True)
def tree_covers(ptr, idx, parent):
    """True when every entry i of struct(k) is an ancestor of k in the tree ``parent`` (for all
    k). parent(k) ∈ struct(k) is an edge of the factor's graph, so k's path to its root is always
    within the reach of k; with this property every edge also goes to an ancestor, so the reach of
    k is exactly its path to the root (Davis 2006, §4.1, for Cholesky; SuperLU's L and U of a
    symmetric matrix under diagonal pivots drop exact zeros, so the stronger "struct(k) ⊆
    struct(parent(k)) ∪ {parent(k)}" need not hold). Checked with a postorder: i is an ancestor of
    k iff post[i] − size[i] < post[k] ≤ post[i]. O(n + nnz)."""
    n = ptr.shape[0] - 1
    head = np.full(n, -1, np.int64)             # children lists (Davis' cs_post)
    nxt = np.full(n, -1, np.int64)
    for k in range(n - 1, -1, -1):
        q = parent[k]
        if q >= 0:
            if q <= k:
                return False
            nxt[k] = head[q]
            head[q] = k
    post = np.empty(n, np.int64)
    size = np.ones(n, np.int64)
    for k in range(n):                           # parent(k) > k: children come first
        if parent[k] >= 0:
            size[parent[k]] += size[k]
    stack = np.empty(n, np.int64)
    cnt = 0
    for r in range(n):
        if parent[r] >= 0:
            continue
        top = 0
        stack[0] = r
        while top >= 0:
            v = stack[top]
            c = head[v]
            if c == -1:
                top -= 1
                post[v] = cnt
                cnt += 1
            else:
                head[v] = nxt[c]
                top += 1
                stack[top] = c
    for k in range(n):
        pk = post[k]
        for p in range(ptr[k], ptr[k + 1]):
            i = idx[p]
            if not (post[i] - size[i] < pk <= post[i]):
                return False
    return True


@njit(cache=True, nogil=True)
def _reach(ptr, idx, parent, tree, seeds, state, bit, out):
    """The nodes reachable from ``seeds`` in the graph of a strictly triangular factor (edge
    k → idx[p] for p in ptr[k]:ptr[k+1]), sorted ascending, in out[:count]; returns count.
    ``tree``: by walking up ``parent`` (O(|reach|); valid where :func:`tree_covers` holds), else
    by graph search (O(edges of the reach)). Marks ``state`` with ``bit``."""
    cnt = 0
    if tree:
        for s in seeds:
            k = s
            while k >= 0 and not (state[k] & bit):
                state[k] |= bit
                out[cnt] = k
                cnt += 1
                k = parent[k]
    else:
        stack = np.empty(ptr.shape[0] - 1, np.int64)
        for s in seeds:
            if state[s] & bit:
                continue
            state[s] |= bit
            top = 0
            stack[0] = s
            while top >= 0:
                k = stack[top]
                top -= 1
                out[cnt] = k
                cnt += 1
                for p in range(ptr[k], ptr[k + 1]):
                    i = idx[p]
                    if not (state[i] & bit):
                        state[i] |= bit
                        top += 1
                        stack[top] = i
    out[:cnt] = np.sort(out[:cnt])
    return cnt


@njit(cache=True, nogil=True)
def sparse_solve_rows(Lp, Li, Lx, Up, Uj, Ux, Ud, parL, parU, tree, src, val, col, m, want):
    """Rows ``want`` of Y = U⁻¹ L⁻¹ B for a sparse B (m columns, B[src[t], col[t]] = val[t]), in the
    factor's own (permuted) numbering; L unit lower triangular as its strict part in CSC (Lp, Li,
    Lx), U upper triangular as its strict part in CSR (Up, Uj, Ux) and its diagonal Ud; parL,
    parU their trees (:func:`tree_parents`), used where ``tree`` (:func:`tree_covers` holds for
    both).

    1. Forward, W = L⁻¹ B (Gilbert & Peierls 1988; Davis, *Direct Methods for Sparse Linear
       Systems*, 2006, §3.2 ``cs_reach``/``cs_spsolve``): W is nonzero only on the reach R of src
       in the graph of L (edge k → i for L_ik ≠ 0, i > k) — where the tree covers the graph,
       src's paths to the root (Davis §4.1) — and w_i −= L_ik w_k, column by column for k ∈ R in increasing
       order (a topological order: every edge goes to a larger index), touches only L's columns R.
    2. Backward, restricted: y_i = (w_i − Σ_{k>i} U_ik y_k) / U_ii needs y_k only for the k of row
       i of U, so rows ``want`` need y on the closure C of want in the graph of U's rows (edge
       i → k for U_ik ≠ 0) and nowhere else: C solved in decreasing order (every k of row i is in
       C and larger). Under a nested-dissection order C is ``want``'s own nodes plus the
       separators above them in the tree, far fewer than n.

    Returns (Y[want] (len(want), m), |R|, |C|, Σ_{k∈R} nnz L_:k, Σ_{i∈C} nnz U_i:) — the last two
    are the multiply-adds per column. Work: O(m (those sums) + |R| + |C|) with the tree, plus the
    allocation of O(n) marks."""
    n = Lp.shape[0] - 1
    state = np.zeros(n, np.int8)               # bit 1: in R; bit 2: in C
    R = np.empty(n, np.int64)
    nr = _reach(Lp, Li, parL, tree, src, state, 1, R)
    x = np.empty((n, m))
    for t in range(nr):
        x[R[t], :] = 0.0
    for t in range(src.shape[0]):
        x[src[t], col[t]] += val[t]
    nnz_l = 0
    for t in range(nr):                          # 1. forward, increasing k
        k = R[t]
        nnz_l += Lp[k + 1] - Lp[k]
        if m == 3:
            a0, a1, a2 = x[k, 0], x[k, 1], x[k, 2]
            for p in range(Lp[k], Lp[k + 1]):
                i = Li[p]
                lv = Lx[p]
                x[i, 0] -= lv * a0
                x[i, 1] -= lv * a1
                x[i, 2] -= lv * a2
        else:
            for p in range(Lp[k], Lp[k + 1]):
                i = Li[p]
                lv = Lx[p]
                for c in range(m):
                    x[i, c] -= lv * x[k, c]
    C = np.empty(n, np.int64)
    nc = _reach(Up, Uj, parU, tree, want, state, 2, C)
    for t in range(nc):
        i = C[t]
        if not (state[i] & 1):
            x[i, :] = 0.0                        # w_i = 0 off the reach
    nnz_u = 0
    acc = np.empty(m)
    for t in range(nc - 1, -1, -1):              # 2. backward, decreasing i
        i = C[t]
        nnz_u += Up[i + 1] - Up[i]
        d = Ud[i]
        if m == 3:
            a0, a1, a2 = x[i, 0], x[i, 1], x[i, 2]
            for p in range(Up[i], Up[i + 1]):
                k = Uj[p]
                u = Ux[p]
                a0 -= u * x[k, 0]
                a1 -= u * x[k, 1]
                a2 -= u * x[k, 2]
            x[i, 0], x[i, 1], x[i, 2] = a0 / d, a1 / d, a2 / d
        else:
            for c in range(m):
                acc[c] = x[i, c]
            for p in range(Up[i], Up[i + 1]):
                k = Uj[p]
                u = Ux[p]
                for c in range(m):
                    acc[c] -= u * x[k, c]
            for c in range(m):
                x[i, c] = acc[c] / d
    out = np.empty((want.shape[0], m))
    for t in range(want.shape[0]):
        out[t, :] = x[want[t], :]
    return out, nr, nc, nnz_l, nnz_u


class SparseColumns:
    """Selected rows of A⁻¹ B for a sparse B from a SuperLU factor (``scipy.sparse.linalg.splu``),
    by :func:`sparse_solve_rows`: the structure (strict L in CSC, strict U in CSR, diag U, the
    permutations, both elimination trees and whether they cover the graphs) is extracted once here.

    SuperLU factors Pr A Pc = L U (scipy: ``A = Pr.T @ L @ U @ Pc.T``, (Pr v)[perm_r[i]] = v[i],
    (Pc v)[i] = v[perm_c[i]]), so A x = b is L U y = Pr b, x = Pc y: b_i enters the forward solve at
    perm_r[i] and x_i = y[perm_c[i]]. L must have a unit diagonal (SuperLU's does: checked).
    ``tree=False`` always searches the graphs (the reference for the tree walk)."""

    def __init__(self, lu, tree: bool = True):
        t0 = time.perf_counter()
        n = lu.shape[0]
        L = sp.csc_matrix(lu.L)
        U = sp.csc_matrix(lu.U)
        self.n = n
        self.Lp, self.Li, self.Lx, ld, okl = split_triangular(L.indptr.astype(np.int64), L.indices, L.data, True)
        self.Up, self.Uj, self.Ux, self.Ud, oku = split_triangular(U.indptr.astype(np.int64), U.indices, U.data, False)
        if not (okl and oku):
            raise ValueError("SparseColumns: got factors that are not triangular; allowed: SuperLU's L (lower) and U (upper)")
        if not np.array_equal(ld, np.ones(n)):
            raise ValueError("SparseColumns: got an L without a unit diagonal; allowed: SuperLU's unit lower factor")
        if not np.all(np.isfinite(self.Ud)) or np.any(self.Ud == 0.0):
            raise ValueError("SparseColumns: got a singular U (zero, missing or non-finite diagonal); "
                             "allowed: a nonsingular factor")
        self.perm_r = np.asarray(lu.perm_r, dtype=np.int64)
        self.perm_c = np.asarray(lu.perm_c, dtype=np.int64)
        self.parL = tree_parents(self.Lp, self.Li)
        self.parU = tree_parents(self.Up, self.Uj)
        self.tree = bool(tree and tree_covers(self.Lp, self.Li, self.parL) and tree_covers(self.Up, self.Uj, self.parU))
        self.last = (0, 0, 0, 0)                 # |R|, |C|, nnz L over R, nnz U over C of the last solve
        self.build_s = time.perf_counter() - t0

    def rows(self, src, val, col, m, want):
        """(len(want), m): rows ``want`` of A⁻¹ B, B[src[t], col[t]] = val[t] (A's own numbering)."""
        out, nr, nc, nl, nu = sparse_solve_rows(self.Lp, self.Li, self.Lx, self.Up, self.Uj, self.Ux, self.Ud,
                                                self.parL, self.parU, self.tree, self.perm_r[np.asarray(src)],
                                                np.asarray(val, dtype=np.float64), np.asarray(col, dtype=np.int64),
                                                int(m), self.perm_c[np.asarray(want)])
        self.last = (nr, nc, nl, nu)
        return out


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
def residual_compliance(idx, G, n, start, length, rows, blk, wpos, X):
    """wᵀ G_res w for w = Σ_k G_k n e_idx[k] (m/N), from the cached residual columns
    (``blk[t]`` = G_res[rows[t], j] (3×3) for t in start[j] … start[j] + length[j]).

    A column's rows are stored nearest j first (:meth:`ReducedSimulation._append_column`), so
    its walk stops at the first row farther from X_j than any patch vertex can be: |X_j − c| +
    r_P, c the patch's centroid and r_P its largest distance from c (rest positions X, m). A
    patch of a few mm reads a few % of a level-6 column's 1354 rows; the sum is unchanged."""
    nt = idx.shape[0]
    cx = cy = cz = 0.0
    for k in range(nt):
        wpos[idx[k]] = G[k]
        cx += X[idx[k], 0]
        cy += X[idx[k], 1]
        cz += X[idx[k], 2]
    cx, cy, cz = cx / nt, cy / nt, cz / nt
    r_p = 0.0
    for k in range(nt):
        d = math.sqrt((X[idx[k], 0] - cx) ** 2 + (X[idx[k], 1] - cy) ** 2 + (X[idx[k], 2] - cz) ** 2)
        r_p = max(r_p, d)
    g = 0.0
    for q in range(nt):
        j = idx[q]
        s = start[j]
        if s < 0:
            continue
        xj, yj, zj = X[j, 0], X[j, 1], X[j, 2]
        lim = math.sqrt((xj - cx) ** 2 + (yj - cy) ** 2 + (zj - cz) ** 2) + r_p
        lim2 = lim * lim * (1.0 + 1e-9) + 1e-30
        for t in range(s, s + length[j]):
            i = rows[t]
            if (X[i, 0] - xj) ** 2 + (X[i, 1] - yj) ** 2 + (X[i, 2] - zj) ** 2 > lim2:
                break
            gi = wpos[i]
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
def residual_block(Y, at, k, U3, rows, inv_lam, lj):
    """G_res[rows, j] (len(rows),3,3) m/N: S⁻¹[rows, j] = Y[at, :, 3k:3k+3] (from a batched solve,
    Y (vertices, 3, columns)) less the kept modes' static part Φ_rows Λ⁻¹ L_jᵀ (lj = (s ⊙ Φ)_j,
    (3,R))."""
    R = inv_lam.shape[0]
    out = np.empty((rows.shape[0], 3, 3))
    for t in range(rows.shape[0]):
        i = rows[t]
        for a in range(3):
            for b in range(3):
                acc = 0.0
                for r in range(R):
                    acc += U3[i, a, r] * inv_lam[r] * lj[b, r]
                out[t, a, b] = Y[at[t], a, 3 * k + b] - acc
    return out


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
                 start, length, rows, blk, wpos, fvec, X):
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
    g_res = max(residual_compliance(touched[:nt], G, nrm, start, length, rows, blk, wpos, X), 0.0)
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
    _guard_at_init = False          # the guard's energy needs the modal state: anchored below

    def __init__(self, scene, progress: bool = True, use_cache: bool = True, max_memory_mb: float | None = None):
        self._progress, self._use_cache = progress, use_cache
        super().__init__(scene, max_memory_mb)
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
        if self._factor is not None:
            self._factor.sparse()                 # the triangular solves' structure, once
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
        self.residual_columns_prefetched = 0
        #: the stepping thread writes new residual columns to the cache every RESIDUAL_SAVE_EVERY_S;
        #: with a ColumnPrefetcher they are written at its stop instead (a write of the store,
        #: 80 MB after a few strokes at level 6, holds the GIL for tens of ms in numpy's copies)
        self.save_while_stepping = True
        self.residual_prefetch_s = 0.0
        self._col_lock = threading.Lock()       # the column store (_res_*), see prefetch_columns
        self._col_done = threading.Condition(self._col_lock)   # a vertex's columns were stored
        self._res_busy = set()                  # vertices some thread is computing now
        self._factor_lock = threading.Lock()    # building the LU (once)
        a_bound = max(math.sqrt(2.0 * self._prm[kn.P_PR] * self._prm[kn.P_DEPTH_MAX]), self._prm[kn.P_AMIN])
        self._a_bound = a_bound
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
        from .guard import EnergyBudget
        self._guard = EnergyBudget(self)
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
            elif k in ("_col_lock", "_factor_lock", "_col_done", "_res_busy"):
                continue
            elif k in self._SHARED:
                setattr(new, k, v)
            else:
                setattr(new, k, copy.deepcopy(v, memo))
        new._col_lock, new._factor_lock = threading.Lock(), threading.Lock()
        new._col_done = threading.Condition(new._col_lock)
        new._res_busy = set()
        with self._col_lock:
            new._res_start = self._res_start.copy()
            new._res_len = self._res_len.copy()
            # views exactly as long as what is filled: an append on either side then reallocates
            # instead of writing into the other's buffer
            new._res_rows = self._res_rows[:self._res_used]
            new._res_blk = self._res_blk[:self._res_used]
            new._res_used = self._res_used
        return new

    # ------------------------------------------------------------------ build
    def _free_system(self):
        """(S = −K on the free DOFs, M per free DOF, free vertices' rest positions), built once."""
        if self._S_free is None:
            free = np.repeat(self._free_v, 3)
            S = (-sp.csr_matrix(self.linear_stiffness()))[free][:, free].tocsr()
            self._S_free = (S, np.repeat(self._mass, 3)[free], self._X[self._free_v])
        return self._S_free

    def prepare_columns(self) -> float:
        """Build now the sparse LU that residual columns are solved from (after a start from the
        cache there is none until a column is first missing): seconds at level 6, part of it in
        scipy code that holds the GIL — so a node does it before it starts stepping, not while a
        prefetch thread runs beside its physics thread. Returns the seconds it took (0: built)."""
        t0 = time.perf_counter()
        if self._factor is None:
            self._build_factor()
        return time.perf_counter() - t0

    def _build_factor(self):
        with self._factor_lock:
            if self._factor is None:
                self._build_factor_locked()

    def _build_factor_locked(self):
        S, _, pts = self._free_system()
        sc = self.basis.scale3[self._free_v].reshape(-1)
        Ss = (sp.diags(sc) @ S).tocsr()
        factor = SparseFactor((Ss + Ss.T) * 0.5, pts)
        factor.sparse()                           # before it is published to other threads
        self._factor = factor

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
        """Residual columns for the patch's free vertices ``idx`` that have none, on the stepping
        thread: one batched sparse solve (:meth:`_residual_blocks`), those a prefetch thread is
        computing too (:meth:`prefetch_columns`; not waited for, see below)."""
        need = [int(j) for j in idx if self._res_start[j] < 0 and self._free_v[j]]
        if not need:
            return
        t0 = time.perf_counter()
        mine, theirs = self._claim(need)
        # those a prefetch thread is computing are computed here too, not waited for: that thread
        # runs at a low priority (ColumnPrefetcher.nice), and a stepping thread that waited for it
        # on a busy machine was held for 7 s (priority inversion); whichever finishes first is
        # stored, the other is dropped (_compute_and_store stores a vertex once)
        added = self._compute_and_store(mine, also=theirs)
        self.residual_columns += added
        self.residual_solve_s += time.perf_counter() - t0
        if self.save_while_stepping and time.monotonic() - self._res_saved_at > RESIDUAL_SAVE_EVERY_S:
            self.save_residual_cache()

    def _claim(self, need):
        """(those of ``need`` this thread now computes, those another thread is computing)."""
        with self._col_lock:
            mine = [j for j in need if self._res_start[j] < 0 and j not in self._res_busy]
            theirs = [j for j in need if j in self._res_busy]
            self._res_busy.update(mine)
        return mine, theirs

    def _compute_and_store(self, mine, also=()) -> int:
        """Compute the claimed vertices ``mine`` (and ``also``, claimed by another thread) in one
        batch and store those still missing under the lock (released whatever happens); returns how
        many were added."""
        blocks = []
        todo = list(mine) + [j for j in also if j not in mine]
        if not todo:
            return 0
        try:
            blocks = self._residual_blocks(todo, batch=len(todo))
            self._reserve(sum(len(rows) for _, rows, _ in blocks))
        finally:
            added = 0
            with self._col_done:
                for j, rows, blk in blocks:
                    if self._res_start[j] < 0:
                        self._append_column(j, rows, blk)
                        added += 1
                self._res_busy.difference_update(mine)
                self._col_done.notify_all()
        return added

    def _reserve(self, extra: int) -> None:
        """Room for ``extra`` more rows in the column store, the growth copied outside the lock
        (filled slots never change: only what was appended meanwhile is copied under it), so a
        stepping thread waits for no large copy (level 6: 280 vertices × 1354 rows are 27 MB)."""
        while True:
            with self._col_lock:
                used, rows, blk = self._res_used, self._res_rows, self._res_blk
                if used + extra <= len(rows):
                    return
            cap = max(2 * len(rows), used + extra, 4096)
            r2 = np.empty(cap, dtype=np.int64)
            b2 = np.empty((cap, 3, 3))
            r2[:used] = rows[:used]
            b2[:used] = blk[:used]
            with self._col_lock:
                if self._res_rows is rows:                 # nobody grew it meanwhile
                    u = self._res_used
                    r2[used:u] = rows[used:u]
                    b2[used:u] = blk[used:u]
                    self._res_rows, self._res_blk = r2, b2
                    if u + extra <= cap:
                        return

    def prefetch_columns(self, center, radius: float, budget_s: float = 0.02, batch: int = 8) -> int:
        """Compute the residual columns of the free surface vertices within ``radius`` (m) of
        ``center`` (m, the body's frame) that have none, nearest first, ``batch`` vertices per
        sparse solve, until ``budget_s`` (s, wall) is spent — checked between batches, so one call
        overruns it by at most one batch, and a budget > 0 always buys the first batch (a thread
        starved while it picks the candidates still makes progress) (level-6 sphere: 4.3 / 3.8 ms per vertex in a batch of 8 /
        16 neighbours, 17 ms alone). Returns how many of those vertices still lack columns (0: all
        known).

        For a thread beside the one that steps: e.g. a loop ``while running:
        sim.prefetch_columns(probe_centre, 3 * probe_radius, 0.05)`` ahead of the probe. The solves
        (:func:`sparse_solve_rows`, :func:`residual_block`) release the GIL, so on a second core
        they run beside :meth:`step`; the column store is appended under a lock that
        :meth:`step` and :meth:`positions` also take (held for microseconds); a vertex both threads
        compute at once is stored once. The first call builds the LU when there is none (after a
        start from the cache: seconds at level 6, mostly in SuperLU)."""
        c = np.asarray(center, dtype=np.float64).reshape(3)
        if not (np.all(np.isfinite(c)) and math.isfinite(radius) and radius >= 0.0):
            raise ValueError(f"prefetch_columns: got center {c}, radius {radius}; allowed: a finite point and radius ≥ 0 (m)")
        if batch < 1:
            raise ValueError(f"prefetch_columns: got batch {batch}; allowed: an integer ≥ 1")
        t0 = time.perf_counter()
        cand = np.asarray(self._tree.query_ball_point(c, radius), dtype=np.int64)
        if len(cand) == 0:
            return 0
        cand = cand[self._free_v[cand] & (self._res_start[cand] < 0)]
        cand = cand[np.argsort(np.linalg.norm(self._X[cand] - c, axis=1), kind="stable")]
        done = 0
        while done < len(cand) and (done == 0 < budget_s or time.perf_counter() - t0 < budget_s):
            grp = cand[done:done + batch]
            done += batch
            mine, _ = self._claim([int(j) for j in grp])
            if mine:
                t1 = time.perf_counter()
                added = self._compute_and_store(mine)
                with self._col_lock:
                    self.residual_columns_prefetched += added
                    self.residual_prefetch_s += time.perf_counter() - t1
        return int(np.count_nonzero(self._res_start[cand] < 0))

    @property
    def prefetch_radius(self) -> float:
        """A radius (m) for :meth:`prefetch_columns` around the probe's centre that holds every
        vertex a patch can touch: √(r_p² + (a_max + l)²), r_p the probe radius, a_max the largest
        patch radius (at the deepest allowed press), l the mean rest edge length (the patch's
        closing ring). On the bench path (3 mm deep, level 6) the vertices first touched lay within
        10.8 mm of the centre; this gives 19 mm."""
        pr, lr = self._prm[kn.P_PR], self._prm[kn.P_LREST]
        return float(math.hypot(pr, self._a_bound + lr))

    def _keep_rows(self, j):
        """The free surface vertices within :attr:`_keep_radius` of vertex j (the rows kept)."""
        rows = np.array(self._tree.query_ball_point(self._X[j], self._keep_radius), dtype=np.int64)
        return rows[self._free_v[rows]]

    def _residual_blocks(self, need, method="sparse", batch=1):
        """[(j, rows, blk)] for the free vertices ``need``: blk[t] = G_res[rows[t], j] (3×3, m/N),
        G_res = S⁻¹ − Φ Λ⁻¹ Lᵀ, S⁻¹ e = S_s⁻¹ (s ⊙ e). ``method``: "sparse" (rows only, by
        :meth:`SparseFactor.rows`, ``batch`` vertices per solve) or "full" (three whole columns
        per vertex by SuperLU's solve; the reference)."""
        if self._factor is None:
            self._build_factor()
        sc = self.basis.scale3[self._free_v].reshape(-1)
        inv_lam = 1.0 / self.basis.lam
        rows_of = [self._keep_rows(j) for j in need]
        cols = {}
        if method == "full":
            nf = len(sc)
            B = np.zeros((nf, 3 * len(need)))
            for k, j in enumerate(need):
                d = 3 * self._dof_of_vertex[j]
                B[d:d + 3, 3 * k:3 * k + 3] = np.diag(sc[d:d + 3])
            X = self._factor.solve(B)                                   # columns of S⁻¹
            for k, j in enumerate(need):
                dofs = 3 * self._dof_of_vertex[rows_of[k]]
                col = X[:, 3 * k:3 * k + 3]
                cols[j] = np.stack([col[dofs], col[dofs + 1], col[dofs + 2]], axis=1)   # (m,3,3) S⁻¹[i, j]
        elif method == "sparse":
            for b0 in range(0, len(need), batch):
                grp = need[b0:b0 + batch]
                src = (3 * self._dof_of_vertex[np.array(grp)][:, None] + np.arange(3)).ravel()
                want_v = np.unique(np.concatenate(rows_of[b0:b0 + batch]))
                want = (3 * self._dof_of_vertex[want_v][:, None] + np.arange(3)).ravel()
                Y = self._factor.rows(src, sc[src], np.arange(len(src)), len(src), want).reshape(len(want_v), 3, -1)
                for k, j in enumerate(grp):
                    rows = rows_of[b0 + k]
                    lj = self._U3[j] * self._S3[j][:, None]
                    cols[j] = residual_block(Y, np.searchsorted(want_v, rows), k, self._U3, rows, inv_lam, lj)
            return [(j, rows_of[k], cols[j]) for k, j in enumerate(need)]
        else:
            raise ValueError(f"method: got {method!r}; allowed: 'sparse', 'full'")
        out = []
        for k, j in enumerate(need):
            rows = rows_of[k]
            blk = cols[j] - np.einsum("iar,r,br->iab", self._U3[rows], inv_lam,
                                      self._U3[j] * self._S3[j][:, None])               # − Φ Λ⁻¹ Lᵀ, L = s ⊙ Φ
            out.append((j, rows, blk))
        return out

    def _load_residual_cache(self):
        try:
            with np.load(self._res_path) as z:
                start, length, rows, blk = z["start"], z["length"], z["rows"], z["blk"]
        except (OSError, KeyError, ValueError):
            return
        if start.shape != self._res_start.shape:
            return
        self._res_start, self._res_len = start.astype(np.int64), length.astype(np.int64)
        rows, blk = rows.astype(np.int64), np.array(blk)
        for j in np.flatnonzero(self._res_start >= 0):          # nearest first (a cache written before)
            a, b = self._res_start[j], self._res_start[j] + self._res_len[j]
            o = np.argsort(np.sum((self._X[rows[a:b]] - self._X[j]) ** 2, axis=1), kind="stable")
            rows[a:b], blk[a:b] = rows[a:b][o], blk[a:b][o]
        self._res_rows, self._res_blk = rows, blk
        self._res_used = len(rows)
        self.residual_columns_loaded = int(np.count_nonzero(start >= 0))
        self._res_saved_n = self.residual_columns_loaded

    def save_residual_cache(self) -> None:
        """Write the residual columns computed so far next to the modes (a later run that touches
        the same vertices needs no LU solve for them)."""
        with self._col_lock:
            n_known = int(np.count_nonzero(self._res_start >= 0))
            if not self._use_cache or n_known == self._res_saved_n:
                return
            u = self._res_used
            start, length = self._res_start.copy(), self._res_len.copy()
            rows, blk = self._res_rows[:u].copy(), self._res_blk[:u].copy()
        try:
            self._res_path.parent.mkdir(parents=True, exist_ok=True)
            tmp = self._res_path.with_suffix(".tmp.npz")
            np.savez(tmp, start=start, length=length, rows=rows, blk=blk)
            os.replace(tmp, self._res_path)
        except OSError as exc:
            print(f"deform_sim_ros: residual cache not written ({exc})", file=sys.stderr)
            return
        self._res_saved_n = n_known
        self._res_saved_at = time.monotonic()

    def _append_column(self, j, rows, blk):
        """Store column j's rows (nearest X_j first: :func:`residual_compliance` stops early)."""
        order = np.argsort(np.sum((self._X[rows] - self._X[j]) ** 2, axis=1), kind="stable")
        rows, blk = rows[order], blk[order]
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
                cst[kn.C_IN_R] = -1.0
            fvec = np.empty((max(nt, 1), 3))
            with self._col_lock:                          # a prefetch thread may be appending columns
                force, e_res = modal_update(z, zd, self._trans, self._U3, self._S3, touched, nt, self._ct_v, wsum,
                                            cst[C_NORMAL:C_NORMAL + 3], target, kt, STEP_COMPLIANCE, self._res_start,
                                            self._res_len, self._res_rows, self._res_blk, self._wpos, fvec, self._X)
            if force > 0.0:
                if target > cst[kn.C_TPREV]:            # the tool's work (core/guard.py)
                    cst[kn.C_WORK] += force * (target - cst[kn.C_TPREV])
                st.patch = (touched[:nt].copy(), fvec[:nt], e_res)
                st.probe[:] = force * cst[C_NORMAL:C_NORMAL + 3]
            else:
                st.patch = None
                st.probe[:] = 0.0
            cst[kn.C_TPREV] = target if nt else 0.0
        if not (np.all(np.isfinite(z)) and np.all(np.isfinite(zd))):
            t = (st.steps + n) * self.dt
            self._restore("non-finite modal coordinates", t)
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
        self._guard.anchor(self)
        self._snapshot()

    # ------------------------------------------------------------------ reconstruction
    def displacement(self, state=None) -> np.ndarray:
        """u = U z + G_res f (N,3) m for ``state`` (default the current one)."""
        st = self._state if state is None else state
        u = (self._U3.reshape(-1, self.n_modes) @ st.modal[0]).reshape(-1, 3)
        if st.patch is not None:
            idx, fvec, _ = st.patch
            with self._col_lock:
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

    def _restore(self, cause: str = "divergence", t=None):
        super()._restore(cause, t)
        self._x_step = -1

    def _is_good(self) -> bool:
        return bool(np.all(np.isfinite(self._state.modal)))

    def kinetic_energy(self) -> float:
        """½ u̇ᵀ M u̇ with u̇ = Φ ż, J."""
        zd = self._state.modal[1]
        return float(0.5 * zd @ (self.basis.Mr @ zd))

    def _kinetic_gravity(self) -> tuple[float, float]:
        """(the modal kinetic energy, gravity's potential of the positions), J."""
        return self.kinetic_energy(), super()._kinetic_gravity()[1]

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


PREFETCH_MOVE = 0.25    # ColumnPrefetcher: a pass when the centre moved this many mean edges
PREFETCH_NICE = 19      # the prefetch thread's nice value: a contended core goes to the stepping thread


def set_thread_nice(nice: int) -> bool:
    """Raise the calling thread's nice value to ``nice`` (Linux: a thread's priority is its own;
    raising it needs no privilege). Under CFS a nice-19 thread gets ~1.5 % of a core that a nice-0
    thread also wants (weights 15 vs 1024), so work done "beside" a real-time loop stays beside it
    on a busy machine. False where the platform refuses."""
    try:
        tid = threading.get_native_id()
        os.setpriority(os.PRIO_PROCESS, tid, max(os.getpriority(os.PRIO_PROCESS, tid), int(nice)))
        return True
    except (AttributeError, OSError):
        return False


class ColumnPrefetcher:
    """A daemon thread that fills a :class:`ReducedSimulation`'s residual columns ahead of the
    probe: for the latest centre c (m) given to :meth:`update` and its velocity v (m/s, from the
    last two updates), first the vertices within ``radius`` (default
    :attr:`ReducedSimulation.prefetch_radius`) of c, then those within it of c + v·``lead_s``,
    nearest first, by :meth:`ReducedSimulation.prefetch_columns` in calls of ``budget_s`` each;
    it waits ``idle_s`` when both are known. For a node stepping at 1 kHz on one thread:
    ``pf = ColumnPrefetcher(sim)``; ``pf.update(probe_centre)`` each tick; ``pf.stop()``. The
    solves release the GIL, and the thread runs at nice ``nice`` (19: a contended core goes to
    the stepping thread). A vertex the stepping thread needs while this thread computes it is
    computed there too rather than waited for (waiting on a low-priority thread is a priority
    inversion: 7 s once in sim_node on a busy machine); the first result is stored. ``batch`` =
    8 vertices (~35 ms at level 6): in a paced 1 kHz loop over the bench path batches of 8 kept
    ahead of the probe better than 4, and 2 fell behind. An exception in the thread stops it and
    is kept in :attr:`error`."""

    def __init__(self, sim: ReducedSimulation, radius: float | None = None, lead_s: float = 0.2,
                 budget_s: float = 0.05, batch: int = 8, idle_s: float = 0.005, nice: int = PREFETCH_NICE):
        self.sim, self.lead_s, self.budget_s, self.batch, self.idle_s = sim, lead_s, budget_s, batch, idle_s
        self.nice = int(nice)
        self.radius = sim.prefetch_radius if radius is None else float(radius)
        self.error: BaseException | None = None
        self._c = None                         # (time, centre) of the latest update
        self._idle_since_none = True
        self._wake = threading.Event()
        self._stop = threading.Event()
        sim.save_while_stepping = False        # the cache is written at stop() (a 10-100 MB write)
        self._thread = threading.Thread(target=self._run, name="residual-prefetch", daemon=True)
        self._thread.start()

    def update(self, center) -> None:
        """The probe's centre (m, the body's frame), or None (nothing to prefetch). Cheap enough to
        call at every pose (a tuple stored; no lock, no wake-up): the thread samples it every
        ``idle_s`` and works only when the centre has moved by more than :data:`PREFETCH_MOVE`
        of the mean edge since its last pass, or when columns are still missing."""
        self._c = None if center is None else (time.monotonic(), tuple(float(x) for x in center))
        if self._idle_since_none:
            self._idle_since_none = False
            self._wake.set()                   # a new approach: start at once

    def _run(self):
        try:
            set_thread_nice(self.nice)
            last = None                        # (time, centre) of the previous sample
            v = np.zeros(3)
            done_at = None                     # the centre of the last pass that left nothing missing
            tol = PREFETCH_MOVE * float(self.sim._prm[kn.P_LREST])
            while not self._stop.is_set():
                sample = self._c
                left = 0
                if sample is None:
                    last, done_at = None, None
                    v[:] = 0.0
                    self._idle_since_none = True
                else:
                    t, c = sample[0], np.array(sample[1])
                    if last is not None and t - last[0] > 1e-4:
                        v = 0.8 * v + 0.2 * (c - last[1]) / (t - last[0])       # smoothed over ~5 samples
                    last = (t, c)
                    if done_at is None or np.linalg.norm(c - done_at) > tol:
                        left = self.sim.prefetch_columns(c, self.radius, self.budget_s, self.batch)
                        if left == 0 and np.any(v != 0.0):
                            left = self.sim.prefetch_columns(c + v * self.lead_s, self.radius, self.budget_s, self.batch)
                        done_at = c if left == 0 else None
                if left == 0:
                    self._wake.wait(self.idle_s)
                    self._wake.clear()
        except BaseException as exc:          # kept for the owner; the simulation is untouched
            self.error = exc

    def stop(self, timeout: float = 5.0) -> None:
        """Stop the thread and write the columns computed so far to the cache (the next start
        from the cache has them); the stepping thread saves again from then on."""
        self._stop.set()
        self._wake.set()
        self._thread.join(timeout)
        self.sim.save_residual_cache()
        self.sim.save_while_stepping = True

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.stop()
