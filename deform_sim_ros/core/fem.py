"""Linear and co-rotational finite elements on linear (4-node) tetrahedra.

Per tet with rest corners X_0 … X_3 (m) and current corners x_0 … x_3 (m), displacements
u_a = x_a − X_a, the rest edge matrix D_m = [X_1 − X_0, X_2 − X_0, X_3 − X_0] and volume
V = det D_m / 6 (m³). The shape functions' gradients are g_k = row k of D_m⁻¹ (1/m), k = 1…3,
g_0 = −(g_1 + g_2 + g_3), and the displacement gradient (dimensionless) is

    G = Σ_k (u_k − u_0) ⊗ g_k = D_u D_m⁻¹,     F = I + G.

Linear (small strain): ε = ½ (G + Gᵀ), Cauchy stress σ = λ tr(ε) I + 2 μ ε (Pa), nodal forces

    f_a = −V σ g_a   (N),    energy  E = V (μ ε:ε + ½ λ tr²ε)   (J),

i.e. f = −K_e u with the constant 12×12 element stiffness K_e (Zienkiewicz; SOFA
TetrahedronFEMForceField "small"). It is exact for translations but a rigid rotation strains it
(ε = ½(Q + Qᵀ) − I ≠ 0), so rotated bodies grow (Müller et al. 2002, Fig. 2).

Co-rotational (Müller et al. 2002 "Stable real-time deformations", Müller & Gross 2004; SOFA
"large"/"polar"): with R the rotation of F's polar decomposition F = R S,

    f_e = −R K_e (Rᵀ x_e − X_e),

equivalently ε = sym(RᵀF) − I, f_a = −V R σ g_a. Rigid motions x = Q X + t give R = Q, S = I
and zero force (to rounding: |f| ~ 1e-14 of a comparable stretch's). For the polar R, P = R σ = 2 μ (F − R) + λ tr(S − I) R is the first
Piola stress of the corotated energy ψ = μ ‖S − I‖² + ½ λ tr²(S − I) (McAdams et al. 2011), so
the forces are −∂E/∂x with E = V ψ: energy and force agree.

Polar factor: Higham's (1986) Newton iteration with determinant scaling,
X_{k+1} = ½ (γ X_k + γ⁻¹ X_k⁻ᵀ), X_0 = F, γ = (det F)^(−1/3) on the first step when det F ∉ (½, 2)
and 1 otherwise, converges quadratically to R
for det F > 0 (3 iterations for a 1 % stretch, 3–4 at random strains of several %, 1 for a
rigid rotation, on the shipped sphere); no SVD. For crushed or inverted elements (det F ≤ ``DET_MIN``) it would converge to a reflection or
not at all, so there R is the QR rotation of F (Gram–Schmidt of F's first two columns, third =
their cross product; Nesme et al. 2005, SOFA "large"): always a proper rotation, never NaN
(degenerate columns fall back to fixed axes), and it pushes an inverted element back out since
RᵀF then has negative determinant. (Irving et al. 2004's SVD with sign flip would be smoother
through inversion but costs ~10× a Newton step; R switches method at det F = DET_MIN.)

Mass: lumped, m_a = Σ_tets ρ V / 4 (kg). Stiffness matrix at rest: K = ∂f/∂x, 3N×3N (N/m),
negative semi-definite, with K_e[a i, b j] = −V (λ g_ai g_bj + μ g_aj g_bi + μ δ_ij g_a·g_b) — the
same sign as :meth:`NavierStencil.stiffness_matrix` (f = K u). Free vibration: K φ = −ω² M φ.

``par`` (M, P_SIZE) holds per tet D_m⁻¹ row-major (9, 1/m) and V (m³).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
from numba import njit
from numpy.typing import NDArray

from .errors import SceneError

# reassociation and FMA contraction, no finite-math assumptions (as kernels.FAST; kept here so
# that kernels can import this module's kernels)
FAST = {"nsz", "arcp", "contract", "afn", "reassoc"}

P_DMINV = 0        # D_m⁻¹ row-major (9), 1/m
P_VOL = 9          # rest volume V, m³
P_SIZE = 10

DET_MIN = 1e-2     # below this det F the polar Newton iteration gives way to the QR rotation
POLAR_TOL = 1e-6   # Newton stops when Σ|X_{k+1} − X_k| < this; quadratic convergence leaves an
                   # error ≈ ½ (that change)² ≤ 5e-13 in the returned iterate (dimensionless)
POLAR_MAX_ITER = 12


@njit(cache=True, nogil=True, fastmath=FAST, error_model="numpy", inline="always")
def _qr_rotation(a00, a01, a02, a10, a11, a12, a20, a21, a22):
    """Proper rotation (row-major 9-tuple) whose first two columns Gram–Schmidt F's first two."""
    n = math.sqrt(a00 * a00 + a10 * a10 + a20 * a20)
    if n > 1e-30:
        c0, c1, c2 = a00 / n, a10 / n, a20 / n
    else:
        c0, c1, c2 = 1.0, 0.0, 0.0
    d = c0 * a01 + c1 * a11 + c2 * a21
    e0, e1, e2 = a01 - d * c0, a11 - d * c1, a21 - d * c2
    n = math.sqrt(e0 * e0 + e1 * e1 + e2 * e2)
    if n <= 1e-12:
        # any unit vector ⟂ c: cross with the axis least aligned with c
        if abs(c0) < 0.9:
            e0, e1, e2 = 0.0, c2, -c1
        else:
            e0, e1, e2 = -c2, 0.0, c0
        n = math.sqrt(e0 * e0 + e1 * e1 + e2 * e2)
    e0, e1, e2 = e0 / n, e1 / n, e2 / n
    t0, t1, t2 = c1 * e2 - c2 * e1, c2 * e0 - c0 * e2, c0 * e1 - c1 * e0
    return c0, e0, t0, c1, e1, t1, c2, e2, t2


@njit(cache=True, nogil=True, fastmath=FAST, error_model="numpy", inline="always")
def _polar_rotation(a00, a01, a02, a10, a11, a12, a20, a21, a22):
    """Rotation R of F = R S (row-major 9-tuple); see the module docstring."""
    det = a00 * (a11 * a22 - a12 * a21) - a01 * (a10 * a22 - a12 * a20) + a02 * (a10 * a21 - a11 * a20)
    if not det > DET_MIN:
        return _qr_rotation(a00, a01, a02, a10, a11, a12, a20, a21, a22)
    for it in range(POLAR_MAX_ITER):
        # cofactor matrix: X⁻ᵀ = cof(X) / det X
        k00 = a11 * a22 - a12 * a21
        k01 = a12 * a20 - a10 * a22
        k02 = a10 * a21 - a11 * a20
        k10 = a02 * a21 - a01 * a22
        k11 = a00 * a22 - a02 * a20
        k12 = a01 * a20 - a00 * a21
        k20 = a01 * a12 - a02 * a11
        k21 = a02 * a10 - a00 * a12
        k22 = a00 * a11 - a01 * a10
        det = a00 * k00 + a01 * k01 + a02 * k02
        if not det > 0.0:
            return _qr_rotation(a00, a01, a02, a10, a11, a12, a20, a21, a22)
        # Higham's determinant scaling, only where it pays: on the first step of a strongly
        # compressed or dilated element (after one scaled step det X ≈ 1)
        g = det ** (-1.0 / 3.0) if it == 0 and not 0.5 < det < 2.0 else 1.0
        h = 0.5 * g
        w = 0.5 / (g * det)
        b00, b01, b02 = h * a00 + w * k00, h * a01 + w * k01, h * a02 + w * k02
        b10, b11, b12 = h * a10 + w * k10, h * a11 + w * k11, h * a12 + w * k12
        b20, b21, b22 = h * a20 + w * k20, h * a21 + w * k21, h * a22 + w * k22
        change = (abs(b00 - a00) + abs(b01 - a01) + abs(b02 - a02) + abs(b10 - a10) + abs(b11 - a11)
                  + abs(b12 - a12) + abs(b20 - a20) + abs(b21 - a21) + abs(b22 - a22))
        a00, a01, a02, a10, a11, a12, a20, a21, a22 = b00, b01, b02, b10, b11, b12, b20, b21, b22
        if change < POLAR_TOL:
            break
    return a00, a01, a02, a10, a11, a12, a20, a21, a22


@njit(cache=True, nogil=True, fastmath=FAST, error_model="numpy", inline="always")
def _tet_strain(x, X, tets, par, e, corot):
    """Displacement gradient G = D_u D_m⁻¹ of tet e, its rotation R (identity if linear) and the
    strain ε (row-major; linear ½(G+Gᵀ), co-rotational sym(RᵀF) − I)."""
    i0, i1, i2, i3 = tets[e, 0], tets[e, 1], tets[e, 2], tets[e, 3]
    u0x, u0y, u0z = x[i0, 0] - X[i0, 0], x[i0, 1] - X[i0, 1], x[i0, 2] - X[i0, 2]
    d1x, d1y, d1z = x[i1, 0] - X[i1, 0] - u0x, x[i1, 1] - X[i1, 1] - u0y, x[i1, 2] - X[i1, 2] - u0z
    d2x, d2y, d2z = x[i2, 0] - X[i2, 0] - u0x, x[i2, 1] - X[i2, 1] - u0y, x[i2, 2] - X[i2, 2] - u0z
    d3x, d3y, d3z = x[i3, 0] - X[i3, 0] - u0x, x[i3, 1] - X[i3, 1] - u0y, x[i3, 2] - X[i3, 2] - u0z
    m00, m01, m02 = par[e, 0], par[e, 1], par[e, 2]
    m10, m11, m12 = par[e, 3], par[e, 4], par[e, 5]
    m20, m21, m22 = par[e, 6], par[e, 7], par[e, 8]
    g00 = d1x * m00 + d2x * m10 + d3x * m20
    g01 = d1x * m01 + d2x * m11 + d3x * m21
    g02 = d1x * m02 + d2x * m12 + d3x * m22
    g10 = d1y * m00 + d2y * m10 + d3y * m20
    g11 = d1y * m01 + d2y * m11 + d3y * m21
    g12 = d1y * m02 + d2y * m12 + d3y * m22
    g20 = d1z * m00 + d2z * m10 + d3z * m20
    g21 = d1z * m01 + d2z * m11 + d3z * m21
    g22 = d1z * m02 + d2z * m12 + d3z * m22
    if corot:
        if corot == 2:
            r00, r01, r02, r10, r11, r12, r20, r21, r22 = _qr_rotation(
                1.0 + g00, g01, g02, g10, 1.0 + g11, g12, g20, g21, 1.0 + g22)
        else:
            r00, r01, r02, r10, r11, r12, r20, r21, r22 = _polar_rotation(
                1.0 + g00, g01, g02, g10, 1.0 + g11, g12, g20, g21, 1.0 + g22)
        # RᵀF − I written as Rᵀ G + (Rᵀ − I): G's small entries are not added to 1 and taken off again
        s00 = r00 * g00 + r10 * g10 + r20 * g20 + (r00 - 1.0)
        s01 = r00 * g01 + r10 * g11 + r20 * g21 + r10
        s02 = r00 * g02 + r10 * g12 + r20 * g22 + r20
        s10 = r01 * g00 + r11 * g10 + r21 * g20 + r01
        s11 = r01 * g01 + r11 * g11 + r21 * g21 + (r11 - 1.0)
        s12 = r01 * g02 + r11 * g12 + r21 * g22 + r21
        s20 = r02 * g00 + r12 * g10 + r22 * g20 + r02
        s21 = r02 * g01 + r12 * g11 + r22 * g21 + r12
        s22 = r02 * g02 + r12 * g12 + r22 * g22 + (r22 - 1.0)
    else:
        r00, r01, r02, r10, r11, r12, r20, r21, r22 = 1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0
        s00, s01, s02, s10, s11, s12, s20, s21, s22 = g00, g01, g02, g10, g11, g12, g20, g21, g22
    e01, e02, e12 = 0.5 * (s01 + s10), 0.5 * (s02 + s20), 0.5 * (s12 + s21)
    return (r00, r01, r02, r10, r11, r12, r20, r21, r22), (s00, s11, s22, e01, e02, e12)


@njit(cache=True, nogil=True, fastmath=FAST, error_model="numpy")
def fem_forces(x, f, X, tets, par, mu, lam, corot):
    """Adds the elastic nodal forces f_a = −V R σ(ε) g_a (N) of every tet to ``f`` (N,3).

    x, X (N,3) current and rest positions (m); tets (M,4) int32; par (M, P_SIZE); μ, λ (Pa);
    ``corot`` selects the element rotation: 0/False linear (R = I), 1/True co-rotational with
    R = polar(F), 2 co-rotational with R from Gram–Schmidt of F's first two columns (SOFA's
    "large": as rigid-invariant, 1.6× cheaper, not exactly the gradient of ψ).
    """
    for e in range(tets.shape[0]):
        r, s = _tet_strain(x, X, tets, par, e, corot)
        r00, r01, r02, r10, r11, r12, r20, r21, r22 = r
        e00, e11, e22, e01, e02, e12 = s
        tr = lam * (e00 + e11 + e22)
        t00, t11, t22 = tr + 2.0 * mu * e00, tr + 2.0 * mu * e11, tr + 2.0 * mu * e22
        t01, t02, t12 = 2.0 * mu * e01, 2.0 * mu * e02, 2.0 * mu * e12
        # P = −V R σ
        v = -par[e, P_VOL]
        p00 = v * (r00 * t00 + r01 * t01 + r02 * t02)
        p01 = v * (r00 * t01 + r01 * t11 + r02 * t12)
        p02 = v * (r00 * t02 + r01 * t12 + r02 * t22)
        p10 = v * (r10 * t00 + r11 * t01 + r12 * t02)
        p11 = v * (r10 * t01 + r11 * t11 + r12 * t12)
        p12 = v * (r10 * t02 + r11 * t12 + r12 * t22)
        p20 = v * (r20 * t00 + r21 * t01 + r22 * t02)
        p21 = v * (r20 * t01 + r21 * t11 + r22 * t12)
        p22 = v * (r20 * t02 + r21 * t12 + r22 * t22)
        sx, sy, sz = 0.0, 0.0, 0.0
        for k in range(3):
            gx, gy, gz = par[e, 3 * k], par[e, 3 * k + 1], par[e, 3 * k + 2]
            fx = p00 * gx + p01 * gy + p02 * gz
            fy = p10 * gx + p11 * gy + p12 * gz
            fz = p20 * gx + p21 * gy + p22 * gz
            i = tets[e, k + 1]
            f[i, 0] += fx
            f[i, 1] += fy
            f[i, 2] += fz
            sx += fx
            sy += fy
            sz += fz
        i = tets[e, 0]
        f[i, 0] -= sx
        f[i, 1] -= sy
        f[i, 2] -= sz


@njit(cache=True, nogil=True, fastmath=FAST, error_model="numpy")
def fem_energy(x, X, tets, par, mu, lam, corot):
    """Elastic energy Σ V (μ ε:ε + ½ λ tr²ε) (J) with the strain of :func:`fem_forces`."""
    total = 0.0
    for e in range(tets.shape[0]):
        _, s = _tet_strain(x, X, tets, par, e, corot)
        e00, e11, e22, e01, e02, e12 = s
        tr = e00 + e11 + e22
        ee = e00 * e00 + e11 * e11 + e22 * e22 + 2.0 * (e01 * e01 + e02 * e02 + e12 * e12)
        total += par[e, P_VOL] * (mu * ee + 0.5 * lam * tr * tr)
    return total


@dataclass(frozen=True)
class FemModel:
    """Per-tet constants of the elements of the module docstring, built once at rest."""

    tets: NDArray[np.int32]      # (M,4), positively oriented
    par: NDArray[np.float64]     # (M, P_SIZE): D_m⁻¹ (9, 1/m), V (m³)
    mass: NDArray[np.float64]    # (N,) lumped ρ V / 4 per corner, kg
    corotational: bool
    lam: float                   # Pa
    mu: float                    # Pa

    @staticmethod
    def build(X: NDArray, tets: NDArray, lam: float, mu: float, density: float, corotational: bool) -> "FemModel":
        """Model of rest positions X (N,3) m, tets (M,4), Lamé λ, μ (Pa), density ρ (kg/m³).

        Raises :class:`SceneError` naming the field for a bad value or a degenerate / inverted tet.
        """
        X = np.asarray(X, dtype=np.float64)
        t = np.asarray(tets)
        if X.ndim != 2 or X.shape[1] != 3 or not np.all(np.isfinite(X)):
            raise SceneError("fem.vertices", f"array of shape {X.shape}", "finite (N,3) rest positions in m")
        if t.ndim != 2 or t.shape[1] != 4 or len(t) == 0 or not np.issubdtype(t.dtype, np.integer):
            raise SceneError("fem.tets", f"array of shape {t.shape}, dtype {t.dtype}", "(M≥1,4) integer vertex indices")
        if t.min() < 0 or t.max() >= len(X):
            raise SceneError("fem.tets", f"index range {int(t.min())}..{int(t.max())}", f"indices 0..{len(X) - 1}")
        if not (mu > 0 and math.isfinite(mu)):
            raise SceneError("fem.mu", mu, "> 0 Pa")
        if not (lam > -2.0 / 3.0 * mu and math.isfinite(lam)):
            raise SceneError("fem.lam", lam, f"> −2μ/3 = {-2.0 / 3.0 * mu:g} Pa (positive bulk modulus)")
        if not (density > 0 and math.isfinite(density)):
            raise SceneError("fem.density", density, "> 0 kg/m³")
        t = t.astype(np.int32)
        Dm = np.stack([X[t[:, k]] - X[t[:, 0]] for k in (1, 2, 3)], axis=2)       # columns = rest edges
        vol = np.linalg.det(Dm) / 6.0
        size = np.max(np.linalg.norm(Dm, axis=1), axis=1)                          # longest edge from corner 0
        bad = np.flatnonzero(~(vol > 1e-9 * size ** 3))
        if len(bad):
            k = int(bad[0])
            raise SceneError("fem.tets", f"tet {k} {t[k].tolist()} with rest volume {vol[k]:.3g} m³",
                             "positively oriented, non-degenerate tets (V > 1e-9 · edge³)")
        par = np.empty((len(t), P_SIZE))
        par[:, P_DMINV:P_DMINV + 9] = np.linalg.inv(Dm).reshape(-1, 9)
        par[:, P_VOL] = vol
        mass = np.zeros(len(X))
        np.add.at(mass, t.reshape(-1), np.repeat(density * vol / 4.0, 4))
        return FemModel(t, par, mass, bool(corotational), float(lam), float(mu))

    def gradients(self) -> NDArray[np.float64]:
        """Shape-function gradients g (M,4,3), 1/m."""
        g = self.par[:, P_DMINV:P_DMINV + 9].reshape(-1, 3, 3)
        return np.concatenate([-g.sum(axis=1, keepdims=True), g], axis=1)

    def forces(self, x: NDArray, X: NDArray) -> NDArray[np.float64]:
        """Elastic forces (N,3) in N at positions x for rest X (calls :func:`fem_forces`)."""
        f = np.zeros_like(np.asarray(x, dtype=np.float64))
        fem_forces(np.ascontiguousarray(x, dtype=np.float64), f, np.ascontiguousarray(X, dtype=np.float64),
                   self.tets, self.par, self.mu, self.lam, self.corotational)
        return f

    def energy(self, x: NDArray, X: NDArray) -> float:
        """Elastic energy (J) (calls :func:`fem_energy`)."""
        return float(fem_energy(np.ascontiguousarray(x, dtype=np.float64), np.ascontiguousarray(X, dtype=np.float64),
                                self.tets, self.par, self.mu, self.lam, self.corotational))

    def stiffness_matrix(self) -> sp.csr_matrix:
        """K = ∂f/∂x at rest (3N×3N CSR, N/m): negative semi-definite, exactly symmetric, f = K u."""
        g = self.gradients()                                                     # (M,4,3)
        V = self.par[:, P_VOL][:, None, None, None, None]
        gg = np.einsum("mak,mbk->mab", g, g)
        Ke = -V * (self.lam * np.einsum("mai,mbj->maibj", g, g) + self.mu * np.einsum("maj,mbi->maibj", g, g)
                   + self.mu * np.einsum("mab,ij->maibj", gg, np.eye(3)))
        dof = (3 * self.tets[:, :, None] + np.arange(3)[None, None, :]).reshape(-1, 12)   # (M,12)
        rows = np.repeat(dof, 12, axis=1).reshape(-1)
        cols = np.tile(dof, (1, 12)).reshape(-1)
        n = 3 * len(self.mass)
        K = sp.csr_matrix((Ke.reshape(-1, 144).reshape(-1), (rows, cols)), shape=(n, n))
        return ((K + K.T) * 0.5).tocsr()


def build_model(body, m):
    """The FEM :class:`~.model.ElasticModel` (``linear_fem`` or ``corotational_fem``).

    The body's closed surface is filled with tetrahedra (:mod:`.tetmesh`: layered shells for an
    icosphere, ``model.layers`` of them; Delaunay of surface + interior lattice for a mesh file);
    its surface vertices stay first and in order, interior nodes follow."""
    from . import kernels as kn
    from .model import ElasticModel, lazy
    from .tetmesh import icosphere_tets, mesh_tets

    if not body.closed:
        raise SceneError("model.type", m.type, "navier_fd or mass_spring for an open body (FEM fills a closed surface with tetrahedra)")
    if body.shape == "icosphere":
        mesh = icosphere_tets(body.level, body.radius, body.center, layers=m.layers)
    else:
        if m.layers is not None:
            raise SceneError("model.layers", m.layers, "no value for a mesh-file body (only an icosphere is layered)")
        mesh = mesh_tets(body.vertices, body.faces, name="body.path")
    X = np.ascontiguousarray(mesh.vertices, dtype=np.float64)
    if not np.array_equal(X[:len(body.vertices)], body.vertices):
        raise SceneError("body", "tetrahedral mesh", "surface vertices first and unchanged (mesher defect)")
    corot = m.type == "corotational_fem"
    rot = 0 if not corot else (2 if m.rotation == "qr" else 1)
    fm = FemModel.build(X, mesh.tets, m.lam, m.mu, m.density, corot)
    stiffness = lazy(fm.stiffness_matrix)              # built on first use (a reduced model loaded from its cache never needs it)
    code = kn.MODEL_COROT_FEM if corot else kn.MODEL_LINEAR_FEM
    return ElasticModel(m.type, code, X, fm.mass, fm.tets, fm.par, mu=fm.mu, lam=fm.lam,
                        stiffness=stiffness,
                        energy=lambda x: fem_energy(np.ascontiguousarray(x), X, fm.tets, fm.par, fm.mu, fm.lam, rot),
                        extra={"fem": fm, "tets": mesh.tets, "n_tets": len(mesh.tets), "rotation": rot})
