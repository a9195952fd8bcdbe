"""Mass-spring model (paper eqs. 4–8, after Bourg 2002).

Spring s between particles 1 and 2, x = x1 − x2, v_r = v1 − v2 (SI: m, m/s, N):

    F1 = −[ k (|x| − l) + β (v_r·x)/|x| ] x/|x|,   F2 = −F1          (4, 5)

each spring with its own rest length l (m), stiffness k (N/m) and viscous coefficient β (N·s/m).
Per particle F_p = ΣF_r + F_g + F_w (6), F_g = m g (7), F_w = −C_a |v − w| (v − w) (8, with the
wind velocity w; zero relative velocity gives zero drag). The compiled loop is
:func:`.kernels.spring_forces`; this module builds the arrays and evaluates energy and the
Jacobians used by implicit Euler (Baraff & Witkin 1998, §5).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
from numpy.typing import NDArray


@dataclass(frozen=True)
class SpringSet:
    """Immutable spring topology and parameters."""

    idx: NDArray[np.int32]      # (S,2) particle indices
    par: NDArray[np.float64]    # (S,3) columns: rest length l (m), k (N/m), β (N·s/m)

    @staticmethod
    def from_edges(rest: NDArray, edges: NDArray, stiffness, damping) -> "SpringSet":
        """Springs along ``edges`` with rest lengths taken from ``rest`` positions (m)."""
        edges = np.ascontiguousarray(edges, dtype=np.int32)
        length = np.linalg.norm(rest[edges[:, 0]] - rest[edges[:, 1]], axis=1)
        par = np.empty((len(edges), 3))
        par[:, 0] = length
        par[:, 1] = stiffness
        par[:, 2] = damping
        return SpringSet(edges, par)

    def energy(self, x: NDArray) -> float:
        """Elastic energy Σ ½ k (|x1 − x2| − l)² in J (buckling springs: past the plateau, P·δ)."""
        d = np.linalg.norm(x[self.idx[:, 0]] - x[self.idx[:, 1]], axis=1)
        return float(np.sum(_spring_energy_terms(d, self.par)))

    def jacobians(self, x: NDArray, n: int):
        """Sparse ∂f/∂x and ∂f/∂v (3n×3n) of eqs. 4–5 at positions ``x``.

        ∂f1/∂x1 = −k[(1 − l/L)₊ (I − x̂x̂ᵀ) + x̂x̂ᵀ] (the compressive part clamped at zero so the
        matrix stays negative semi-definite, Choi & Ko 2002), ∂f1/∂v1 = −β x̂x̂ᵀ; the blocks for
        particle 2 follow from F2 = −F1.
        """
        i, j = self.idx[:, 0], self.idx[:, 1]
        dx = x[i] - x[j]
        L = np.linalg.norm(dx, axis=1)
        ok = L > 1e-12
        xh = np.zeros_like(dx)
        xh[ok] = dx[ok] / L[ok, None]
        outer = xh[:, :, None] * xh[:, None, :]
        eye = np.eye(3)[None]
        l, k, b = self.par[:, 0], self.par[:, 1], self.par[:, 2]
        ratio = np.where(ok, np.clip(1.0 - l / np.where(ok, L, 1.0), 0.0, None), 0.0)
        axial = np.ones_like(L)
        if self.par.shape[1] > 3:            # buckled (on the plateau): no axial stiffness
            axial = np.where(k * (l - L) > self.par[:, 3], 0.0, 1.0)
        Kb = -k[:, None, None] * (ratio[:, None, None] * (eye - outer) + axial[:, None, None] * outer)
        Db = -b[:, None, None] * outer
        return _assemble(Kb, i, j, n), _assemble(Db, i, j, n)


def _spring_energy_terms(d, par):
    """Per-spring energy (J) at lengths d: ½ k δ² (δ = d − l), or for a buckling spring past its
    plateau (k(l − d) > P): P²/(2k) + P (l − d − P/k), whose derivative is the constant force P."""
    dl = d - par[:, 0]
    e = 0.5 * par[:, 1] * dl ** 2
    if par.shape[1] > 3:
        k, P = par[:, 1], par[:, 3]
        over = k * (-dl) > P
        kk = np.where(k > 0, k, 1.0)
        e = np.where(over, P * P / (2 * kk) + P * (-dl - P / kk), e)
    return e


def _assemble(blocks, i, j, n):
    """Sparse 3n×3n matrix from per-spring 3×3 blocks B: (i,i)+=B, (j,j)+=B, (i,j)−=B, (j,i)−=B."""
    r3 = np.arange(3)
    rows, cols, vals = [], [], []
    for a, b_, sgn in ((i, i, 1.0), (j, j, 1.0), (i, j, -1.0), (j, i, -1.0)):
        rows.append((3 * a[:, None, None] + r3[None, :, None]).repeat(3, axis=2).reshape(-1))
        cols.append((3 * b_[:, None, None] + r3[None, None, :]).repeat(3, axis=1).reshape(-1))
        vals.append((sgn * blocks).reshape(-1))
    return sp.csr_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))), shape=(3 * n, 3 * n))


def _grid_shape(X):
    """(rows, cols) of a grid body's rest positions (row-major, x along columns)."""
    cols = int(np.argmax(np.abs(np.diff(X[:, 2])) > 0)) + 1 if np.any(np.abs(np.diff(X[:, 2])) > 0) else len(X)
    return len(X) // cols, cols


def buckling_load(rest_length, bending_stiffness):
    """Euler's buckling load of the strip a spring stands for, P = π² B w / l² with the strip taken
    square (width w = l): P = π² B / l (N). Choi & Ko 2002 (§4) show that a compressed cloth strip
    buckles and its post-buckling force stays near this load: under compression a ``buckling``
    spring follows k(l − L) until it reaches P and stays at P (a plateau), instead of resisting at
    the tensile k. Stretching is unchanged (eqs. 4–5)."""
    return math.pi ** 2 * bending_stiffness / np.asarray(rest_length)


def build_model(body, m):
    """The mass-spring :class:`~.model.ElasticModel`: one spring per edge (shear springs of a
    grid get ``shear_stiffness``), every particle of mass ``particle_mass`` (or ρ_A × its vertex
    area with ``areal_density``). With ``bending_stiffness`` B > 0 the isometric bending energy
    of :mod:`.bending` is part of the model (``extra["bending"]``: its forces, stiffness and
    energy); with ``compression: buckling`` each spring's compressive force is capped at its
    buckling load (a fourth column of ``par``, :func:`buckling_load`)."""
    from . import kernels as kn
    from .model import ElasticModel

    X = body.vertices
    k = np.full(len(body.edges), m.stiffness)
    if body.springs_kind is not None:
        k[body.springs_kind == 1] = m.shear_stiffness
    springs = SpringSet.from_edges(X, body.edges, k, m.spring_damping)
    if m.compression == "buckling":
        par = np.empty((len(springs.par), 4))
        par[:, :3] = springs.par
        par[:, 3] = buckling_load(springs.par[:, 0], m.bending_stiffness)
        springs = SpringSet(springs.idx, par)
    if m.areal_density is not None:
        mass = m.areal_density * np.asarray(body.vertex_area, dtype=np.float64)
        if np.any(mass <= 0):
            from .errors import SceneError
            raise SceneError("model.areal_density", m.areal_density,
                             "a body whose every particle touches a face (its mass is ρ_A × its vertex area)")
    else:
        mass = np.full(len(X), m.particle_mass)
    bending = None
    if m.bending_stiffness > 0:
        from .bending import build_bending
        from .errors import SceneError
        try:
            faces = body.faces
            if body.shape == "grid" and body.springs_kind is not None:
                from .grid import grid_faces_other
                rows, cols = _grid_shape(X)
                faces = [body.faces, grid_faces_other(rows, cols)]
            bending = build_bending(np.asarray(X), faces, m.bending_stiffness)
        except ValueError as exc:
            raise SceneError("model.bending_stiffness", m.bending_stiffness, f"a flat manifold rest mesh: {exc}") from None
    n = len(X)

    def stiffness():
        K = springs.jacobians(np.asarray(X), n)[0]
        return K if bending is None else (K + bending.stiffness(n)).tocsr()

    def energy(x):
        x = np.ascontiguousarray(x)
        e = kn.spring_energy(x, springs.idx, springs.par)
        return e if bending is None else e + bending.energy(x)
    return ElasticModel("mass_spring", kn.MODEL_SPRINGS, X, mass, springs.idx, springs.par,
                        stiffness=stiffness, energy=energy, springs=springs,
                        extra={} if bending is None else {"bending": bending})
