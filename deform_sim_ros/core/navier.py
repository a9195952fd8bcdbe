"""Continuum Navier model discretised by finite differences (paper eqs. 1–3, after Debunne et al.).

Navier's equation of linear elasticity per unit volume (Pa/m = N/m³):

    ρ a = μ Δd + (λ + μ) ∇(∇·d)                                          (1)

with d = x − X the displacement from rest, λ, μ Lamé's coefficients (Pa), ρ the density
(kg/m³). Over each vertex's neighbours j, edge lengths l_ij = |X_i − X_j| taken at rest,
u_ij = (X_i − X_j)/l_ij:

    Δd_i     = 2/Σ_j l_ij · Σ_j (d_j − d_i)/l_ij                          (2)
    ∇(∇·d)_i = 2/Σ_j l_ij · Σ_j [(d_j − d_i)·u_ij] u_ij / l_ij            (3)

Sign: the paper prints (d_i − d_j), a negative stiffness under which every perturbation grows
exponentially; we use Debunne's neighbour-minus-self form (d_j − d_i), which restores
(``sign=-1`` reproduces the printed variant for the test that shows why). Vertex i carries the
volume V_i = m_i/ρ, so its force is f_i = V_i (μ Δd_i + (λ+μ) ∇(∇·d)_i) in N. A uniform
translation gives zero force; a rigid rotation does not, at first order in the angle, because the
stencil is a surface operator (Δ_S X = −2X/R² on a sphere) while a rotation field is harmonic in
3-D (paper's conclusion: bodies that deform in place). ``test/test_navier_defects.py`` measures
this and the stencil's other defects (README: "The paper's Navier model").
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
from numpy.typing import NDArray

from .errors import SceneError
from .topology import neighbour_csr


def lame_from_young(young: float, poisson: float) -> tuple[float, float]:
    """(λ, μ) in Pa from Young's modulus E (Pa) and Poisson's ratio ν (−1 < ν < 0.5).

    λ = E ν / ((1 + ν)(1 − 2ν)),  μ = E / (2 (1 + ν)).
    """
    if not young > 0:
        raise SceneError("model.young", young, "> 0 Pa")
    if not -1.0 < poisson < 0.5:
        raise SceneError("model.poisson", poisson, "-1 < poisson < 0.5")
    return young * poisson / ((1 + poisson) * (1 - 2 * poisson)), young / (2 * (1 + poisson))


@dataclass(frozen=True)
class NavierStencil:
    """Finite-difference stencil of eqs. 2–3, precomputed at rest (CSR over neighbours)."""

    indptr: NDArray[np.int64]
    indices: NDArray[np.int32]
    weight: NDArray[np.float64]   # V_i · 2/(Σ_j l_ij · l_ij), m² (force per Pa of stress per m of d)
    u: NDArray[np.float64]        # (nnz,3) unit rest edge directions u_ij
    mu: float
    lam: float

    @staticmethod
    def build(rest: NDArray, edges: NDArray, volume: NDArray, lam: float, mu: float, sign: float = 1.0):
        """Stencil for vertices ``rest`` (N,3) m joined by ``edges``, vertex volumes (N,) m³.

        ``sign=-1`` gives the paper's printed (d_i − d_j) variant (diverges; for tests only).
        """
        n = len(rest)
        indptr, indices = neighbour_csr(n, edges)
        row = np.repeat(np.arange(n), np.diff(indptr))
        e = rest[row] - rest[indices]
        length = np.linalg.norm(e, axis=1)
        if np.any(length <= 0):
            k = int(np.argmin(length))
            raise SceneError("body", f"zero-length edge {row[k]}-{indices[k]}", "distinct rest positions for joined vertices")
        sum_l = np.add.reduceat(length, indptr[:-1]) if len(length) else np.zeros(n)
        sum_l = np.where(np.diff(indptr) > 0, sum_l, 1.0)
        w = sign * volume[row] * 2.0 / (sum_l[row] * length)
        return NavierStencil(indptr.astype(np.int64), indices.astype(np.int32), w, e / length[:, None], float(mu), float(lam))

    def edge_arrays(self):
        """Per undirected edge (i < j): indices (E,2) int32 and (E,5) [u_ij, w_ij, w_ji]."""
        n = len(self.indptr) - 1
        row = np.repeat(np.arange(n), np.diff(self.indptr))
        col = self.indices.astype(np.int64)
        fwd = np.flatnonzero(row < col)
        key = row * n + col
        order = np.argsort(key)
        rev = order[np.searchsorted(key[order], col[fwd] * n + row[fwd])]   # position of (j, i)
        par = np.empty((len(fwd), 5))
        par[:, 0:3] = self.u[fwd]                                             # (X_i − X_j)/l
        par[:, 3] = self.weight[fwd]
        par[:, 4] = self.weight[rev]
        return np.stack([row[fwd], col[fwd]], axis=1).astype(np.int32), par

    def stiffness_matrix(self) -> sp.csr_matrix:
        """K (3N×3N, N/m) with f = K d; not symmetric in general (the stencil weights are not)."""
        n = len(self.indptr) - 1
        row = np.repeat(np.arange(n), np.diff(self.indptr))
        col = self.indices
        B = self.weight[:, None, None] * (self.mu * np.eye(3)[None] + (self.lam + self.mu) * self.u[:, :, None] * self.u[:, None, :])
        r3 = np.arange(3)
        R = (3 * row[:, None, None] + r3[None, :, None]).repeat(3, axis=2)
        C = (3 * col[:, None, None] + r3[None, None, :]).repeat(3, axis=1)
        Cd = (3 * row[:, None, None] + r3[None, None, :]).repeat(3, axis=1)
        rows = np.concatenate([R.reshape(-1), R.reshape(-1)])
        cols = np.concatenate([C.reshape(-1), Cd.reshape(-1)])
        vals = np.concatenate([B.reshape(-1), -B.reshape(-1)])
        return sp.csr_matrix((vals, (rows, cols)), shape=(3 * n, 3 * n))

    def forces(self, d: NDArray) -> NDArray:
        """f (N,3) in N for displacements d (N,3) m (numpy reference of the compiled kernel)."""
        n = len(self.indptr) - 1
        row = np.repeat(np.arange(n), np.diff(self.indptr))
        dd = d[self.indices] - d[row]
        proj = np.sum(dd * self.u, axis=1)
        contrib = self.weight[:, None] * (self.mu * dd + (self.lam + self.mu) * proj[:, None] * self.u)
        out = np.zeros_like(d)
        np.add.at(out, row, contrib)
        return out

    def energy(self, d: NDArray) -> float:
        """Elastic energy −½ Σ_i d_i·f_i (J): the quadratic form of the (near-symmetric) stencil."""
        return float(-0.5 * np.sum(d * self.forces(d)))


def build_model(body, m):
    """The paper's Navier FD :class:`~.model.ElasticModel` on the body's surface vertices.

    Closed bodies: each vertex carries the enclosed volume in proportion to its area
    (V_i = V·A_i/ΣA); open bodies: V_i = thickness·A_i. m_i = ρ V_i."""
    from . import kernels as kn
    from .model import ElasticModel, lazy

    X, F = body.vertices, body.faces
    if np.any(body.vertex_area <= 0):
        i = int(np.argmin(body.vertex_area))
        raise SceneError("body", f"vertex {i} with zero area",
                         "a body whose every vertex touches a face of positive area (navier_fd masses need it)")
    if body.closed:
        a, b, c = X[F[:, 0]], X[F[:, 1]], X[F[:, 2]]
        vol = float(np.sum(np.einsum("ij,ij->i", a, np.cross(b, c))) / 6.0)
        volume = vol * body.vertex_area / body.vertex_area.sum()
    else:
        volume = m.thickness * body.vertex_area
    st = NavierStencil.build(X, body.edges, volume, m.lam, m.mu)
    stiffness = lazy(st.stiffness_matrix)              # built on first use (a reduced model loaded from its cache never needs it)
    idx, par = st.edge_arrays()
    return ElasticModel("navier_fd", kn.MODEL_NAVIER, X, m.density * volume, idx, par, mu=st.mu, lam=st.lam,
                        stiffness=stiffness, energy=lambda x: kn.navier_energy(np.ascontiguousarray(x), X, idx, par, st.mu, st.lam + st.mu),
                        symmetric=False,
                        extra={"stencil": st})
