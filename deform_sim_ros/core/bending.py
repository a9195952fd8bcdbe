"""Cloth bending: the isometric quadratic bending energy (Bergou, Wardetzky, Harmon, Zorin &
Grinspun, "A quadratic bending model for inextensible surfaces", SGP 2006).

For every interior edge e = (x0, x1) of a triangle mesh, with x2 and x3 the vertices opposite it
in its two triangles (areas A0, A1 at rest), the discrete mean-curvature vector of the edge's
diamond is s_e = Σ_a K_a x_a with the cotangent weights (cot of the rest angles)

    K = ( c03 + c04,  c01 + c02,  −c01 − c03,  −c02 − c04 )          (dimensionless)

c01 = cot∠(x1 − x0, x2 − x0), c02 = cot∠(x1 − x0, x3 − x0), c03 = cot∠(x0 − x1, x2 − x1),
c04 = cot∠(x0 − x1, x3 − x1), and the energy is

    E = ½ B Σ_e |s_e|² / (A0 + A1)          (J; B the flexural rigidity per unit width, N·m)

Bergou et al. write the edge's weight as 3/(A0 + A1) (one third of the diamond's area per edge)
for their mean-curvature normalisation; the factor here is fixed so that a surface bent
isometrically stores ½ B ∫ H² dA (H = κ1 + κ2): a sheet rolled onto a cylinder of curvature κ
stores ½ B κ² A, measured on a regular grid and on a jittered Delaunay mesh (ratio 1.00 in the
interior; test_core_bending.py checks it). The
energy is quadratic in x with a constant Hessian (the same for x, y, z): the force is linear,
f_a = −w_a Σ_b w_b x_b with w = √(B/(A0+A1)) K folded per edge, and the stiffness matrix is
−Σ_e w wᵀ ⊗ I₃. That makes it exact in the implicit step (:mod:`.implicit_step`), exact in the
explicit stability bound at rest and cheap in the state-following one (:mod:`.simulation`).
The kernels apply L = Σ_e w wᵀ (N×N) as row-sorted pairs (gathers only; on the 100×100 grid
16.6 per row against 23 stencil entries per vertex, scattered).

The model measures bending from the plane, so it needs a flat rest shape (a grid, a flat mesh):
on a curved rest mesh its rest state is not an equilibrium (Bergou §5 adds a cubic term for
that, not provided here) and :func:`build_bending` refuses it.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
from numba import njit
from numpy.typing import NDArray

FLAT_TOL = 1e-9   # rest |s_e| relative to the edge length: flatter than this is "flat"


@dataclass(frozen=True)
class BendingSet:
    """Immutable bending stencils: ``idx`` (E,4) int32 (x0, x1, x2, x3) and ``w`` (E,4) the folded
    weights √(B/(A0+A1))·K (m⁻¹·√(N·m)), so that E = ½ Σ_e |Σ_a w_a x_a|²."""

    idx: NDArray[np.int32]
    w: NDArray[np.float64]
    stiffness_per_width: float       # B, N·m
    pairs: NDArray[np.int32] = None  # (P,2) row-sorted (i, j) of L = Σ_e w wᵀ (N×N, N/m), the kernels' form
    vals: NDArray[np.float64] = None  # (P,1) L_ij

    def __post_init__(self):
        if self.pairs is None:
            n = int(self.idx.max()) + 1 if len(self.idx) else 0
            rows = np.repeat(self.idx, 4, axis=1).reshape(-1)
            cols = np.tile(self.idx, (1, 4)).reshape(-1)
            L = sp.csr_matrix(((self.w[:, :, None] * self.w[:, None, :]).reshape(-1), (rows, cols)), shape=(n, n)).tocoo()
            order = np.lexsort((L.col, L.row))
            object.__setattr__(self, "pairs", np.ascontiguousarray(np.stack([L.row[order], L.col[order]], 1), dtype=np.int32))
            object.__setattr__(self, "vals", np.ascontiguousarray(L.data[order][:, None]))

    def energy(self, x: NDArray) -> float:
        return float(bending_energy(np.ascontiguousarray(x, dtype=np.float64), self.idx, self.w))

    def stiffness(self, n: int) -> sp.csr_matrix:
        """K_b = ∂f/∂x (3n×3n, N/m): −Σ_e w wᵀ ⊗ I₃ (constant)."""
        rows = np.repeat(self.idx, 4, axis=1).reshape(-1)
        cols = np.tile(self.idx, (1, 4)).reshape(-1)
        vals = -(self.w[:, :, None] * self.w[:, None, :]).reshape(-1)
        Ks = sp.csr_matrix((vals, (rows, cols)), shape=(n, n))
        return sp.kron(Ks, sp.eye(3), format="csr")


def _cot(a, b):
    cr = np.linalg.norm(np.cross(a, b), axis=1)
    return np.einsum("ij,ij->i", a, b) / np.maximum(cr, 1e-300)


def interior_edges(faces: NDArray) -> NDArray[np.int64]:
    """(E,4) rows (x0, x1, x2, x3): each edge shared by exactly two faces, with its two opposite
    vertices. Edges of one face (the border) carry no bending; an edge of three or more faces
    (non-manifold) raises ValueError."""
    f = np.asarray(faces, dtype=np.int64)
    e = np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]])
    opp = np.concatenate([f[:, 2], f[:, 0], f[:, 1]])
    e = np.sort(e, axis=1)
    n = int(f.max()) + 1 if len(f) else 1
    key = e[:, 0] * n + e[:, 1]
    order = np.argsort(key, kind="stable")
    key, e, opp = key[order], e[order], opp[order]
    uniq, start, count = np.unique(key, return_index=True, return_counts=True)
    if np.any(count > 2):
        k = int(np.flatnonzero(count > 2)[0])
        raise ValueError(f"edge {tuple(e[start[k]])} is shared by {count[k]} faces (a bending mesh must be manifold)")
    two = start[count == 2]
    return np.stack([e[two, 0], e[two, 1], opp[two], opp[two + 1]], axis=1)


def build_bending(X: NDArray, faces, B: float) -> BendingSet:
    """The stencils of E = ½ B Σ |Σ K_a x_a|²/(A0+A1) on the rest mesh (X m, faces (F,3)).

    ``faces`` may be a list of triangulations of the same surface: each then carries B/len
    (a grid passes both of its diagonal triangulations, :func:`.grid.grid_faces_both`). On one
    triangulation of a regular grid the edge energy lets a narrow strip twist: a Peirce cantilever
    on the grid's single diagonals deflects 1.25× beam theory however fine the grid, while the
    average of the two diagonal triangulations converges to beam theory (the discrete rod's
    (1 + s/L)² ratio, measured at L/s = 4, 10, 40, 160; docs/cloth.md)."""
    if isinstance(faces, (list, tuple)):
        parts = [build_bending(X, f, B / len(faces)) for f in faces]
        return BendingSet(np.ascontiguousarray(np.concatenate([p.idx for p in parts])),
                          np.ascontiguousarray(np.concatenate([p.w for p in parts])), float(B))
    q = interior_edges(faces)
    x0, x1, x2, x3 = (X[q[:, k]] for k in range(4))
    e0, e1, e2 = x1 - x0, x2 - x0, x3 - x0
    e3, e4 = x2 - x1, x3 - x1
    c01, c02 = _cot(e0, e1), _cot(e0, e2)
    c03, c04 = _cot(-e0, e3), _cot(-e0, e4)
    K = np.stack([c03 + c04, c01 + c02, -c01 - c03, -c02 - c04], axis=1)
    A0 = 0.5 * np.linalg.norm(np.cross(e0, e1), axis=1)
    A1 = 0.5 * np.linalg.norm(np.cross(e0, e2), axis=1)
    if np.any(A0 + A1 <= 0):
        raise ValueError("a bending stencil has zero rest area (degenerate triangles)")
    s = np.einsum("ea,eak->ek", K, np.stack([x0, x1, x2, x3], axis=1))
    curv = np.linalg.norm(s, axis=1) / np.maximum(np.linalg.norm(e0, axis=1), 1e-300)
    if len(q) and float(np.max(curv)) > FLAT_TOL * max(1.0, float(np.max(np.abs(X)))):
        k = int(np.argmax(curv))
        raise ValueError(f"the rest mesh is not flat at edge {tuple(q[k, :2])} (|s_e|/|e| = {curv[k]:.3g}): "
                         "the isometric quadratic bending model (Bergou et al. 2006) bends from the plane")
    w = np.sqrt(B / (A0 + A1))[:, None] * K
    return BendingSet(np.ascontiguousarray(q, dtype=np.int32), np.ascontiguousarray(w), float(B))


@njit(cache=True, nogil=True, fastmath={"nsz", "arcp", "contract", "afn", "reassoc"})
def bending_energy(x, b_idx, b_w):
    """½ Σ_e |Σ_a w_a x_a|² (J)."""
    e = 0.0
    for k in range(b_idx.shape[0]):
        sx = 0.0
        sy = 0.0
        sz = 0.0
        for a in range(4):
            i = b_idx[k, a]
            w = b_w[k, a]
            sx += w * x[i, 0]
            sy += w * x[i, 1]
            sz += w * x[i, 2]
        e += 0.5 * (sx * sx + sy * sy + sz * sz)
    return e


@njit(cache=True, nogil=True, fastmath={"nsz", "arcp", "contract", "afn", "reassoc"})
def bending_add(p, y, b_idx, b_w, scale):
    """y_i −= scale · Σ_j L_ij p_j (each coordinate) with L = Σ_e w wᵀ in row-sorted pairs
    (``b_idx`` (P,2) = (i, j), ``b_w`` (P,1) = L_ij; :attr:`BendingSet.pairs`): ``scale`` = 1 adds
    the bending force at positions p (f += K_b p); ``scale`` = −1 with h²L adds h²(−K_b) p to the
    implicit system's A p. Gathers only: each row's sum is kept in registers."""
    n = b_idx.shape[0]
    k = 0
    while k < n:
        i = b_idx[k, 0]
        sx = 0.0
        sy = 0.0
        sz = 0.0
        while k < n and b_idx[k, 0] == i:
            j = b_idx[k, 1]
            L = b_w[k, 0]
            sx += L * p[j, 0]
            sy += L * p[j, 1]
            sz += L * p[j, 2]
            k += 1
        y[i, 0] -= scale * sx
        y[i, 1] -= scale * sy
        y[i, 2] -= scale * sz


@njit(cache=True, nogil=True, fastmath={"nsz", "arcp", "contract", "afn", "reassoc"})
def bending_force_and_rhs(x, v, f, b, b_idx, b_w, h2):
    """One pass for the implicit step: f += K_b x (the force) and b += h² K_b v (its right-hand
    side term), K_b = −L ⊗ I₃ from the pairs of :func:`bending_add`."""
    n = b_idx.shape[0]
    k = 0
    while k < n:
        i = b_idx[k, 0]
        sx = 0.0
        sy = 0.0
        sz = 0.0
        ux = 0.0
        uy = 0.0
        uz = 0.0
        while k < n and b_idx[k, 0] == i:
            j = b_idx[k, 1]
            L = b_w[k, 0]
            sx += L * x[j, 0]
            sy += L * x[j, 1]
            sz += L * x[j, 2]
            ux += L * v[j, 0]
            uy += L * v[j, 1]
            uz += L * v[j, 2]
            k += 1
        f[i, 0] -= sx
        f[i, 1] -= sy
        f[i, 2] -= sz
        b[i, 0] -= h2 * ux
        b[i, 1] -= h2 * uy
        b[i, 2] -= h2 * uz


def bending_length(B: float, weight_per_area: float) -> float:
    """Peirce's bending length c = (B/w)^(1/3) (m), w = ρ_A g (N/m²)."""
    return (B / weight_per_area) ** (1.0 / 3.0) if weight_per_area > 0 else math.inf
