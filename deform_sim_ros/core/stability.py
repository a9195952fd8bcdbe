"""Stability bounds of the explicit integrators on the linearised body.

For one mode x'' = −ω² x − c x' (ω in rad/s, c the mode's viscous rate in 1/s) and step h:

- symplectic (semi-implicit) Euler, v ← v + h a(x, v), x ← x + h v: the step matrix has
  trace 2 − c h − ω²h² and determinant 1 − c h; the Jury conditions give stability for
  ω²h² + 2 c h < 4, i.e.  h < (−c + √(c² + 4ω²)) / ω²   (= 2/ω without damping);
- forward Euler: |1 + z h| < 1 for z = −c/2 ± i√(ω² − c²/4) gives h < c/ω² (underdamped):
  without damping no step is stable and the energy grows every step;
- RK4: |R(z h)| ≤ 1 with R(ξ) = 1 + ξ + ξ²/2 + ξ³/6 + ξ⁴/24, solved numerically (2√2/ω at c=0);
- implicit (backward) Euler: unconditionally stable.

ω_max is the stiffest mode of M⁻¹K on the free (unpinned) degrees of freedom, computed with
ARPACK (scipy.sparse.linalg.eigs); for a mass-spring body with spring damping β the stiffest
mode's rate is c + (β/k) ω_max² (the damping matrix has the stiffness matrix's pattern).

This ω_max is the rest value. A mass-spring body's tangent stiffness changes as it deforms, so
:class:`~.simulation.Simulation` re-estimates it while stepping
(:func:`.kernels.tangent_power_iteration`, :meth:`~.simulation.Simulation._configure_adaptive`)
and applies :func:`dt_max` to the current value.
"""
from __future__ import annotations

import hashlib
import math
import os
import time
from pathlib import Path

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla


ARPACK_MAX_DOF = 12000   # above this, ARPACK's k=1 solve can take minutes (level-5 sphere: > 10 min)


def omega_max(K: sp.spmatrix, mass: np.ndarray, free: np.ndarray, arpack_max_dof: int = ARPACK_MAX_DOF) -> float:
    """√|λ_max| of M⁻¹K restricted to the free particles (rad/s). ``free`` is (N,) bool.

    Up to ``arpack_max_dof`` free degrees of freedom: ARPACK (exact to 1e-8). Above: power
    iteration, which approaches λ_max from below, raised by 5 % and capped by the Gershgorin
    bound max_i Σ_j |A_ij| ≥ λ_max, so large bodies get a slightly conservative bound quickly.

    The result is kept by content (:func:`_cached`): the same K, masses and free set give the same
    number without solving again, in this process and, through a file beside numba's cache, in the
    next one (ARPACK on the level-4 Navier sphere: 0.58 s of its 0.9 s construction; sim_node builds
    its scene twice at every start).
    """
    if not np.any(free):
        return 0.0
    return _cached(K, mass, free, arpack_max_dof)


_MEMO: dict[str, float] = {}
_CACHE_VERSION = "omega_max-1"      # bump when the computation below changes


def _cache_dir() -> Path:
    """Where numba keeps its cache (NUMBA_CACHE_DIR, else this package's __pycache__): the set-up
    (``deform-sim warm``) fills both."""
    d = os.environ.get("NUMBA_CACHE_DIR")
    return Path(d) / "deform_sim_ros" if d else Path(__file__).resolve().parent / "__pycache__"


def _cached(K, mass, free, arpack_max_dof) -> float:
    K = K.tocsr()
    h = hashlib.sha1(_CACHE_VERSION.encode())
    for a in (K.indptr, K.indices, K.data, np.asarray(mass, float), np.asarray(free, bool)):
        a = np.ascontiguousarray(a)
        h.update(str((a.dtype.str, a.shape)).encode())
        h.update(a.tobytes())
    h.update(str((K.shape, int(arpack_max_dof))).encode())
    key = h.hexdigest()
    if key in _MEMO:
        return _MEMO[key]
    d = _cache_dir()
    f = d / f"omega_max.{key}.txt"
    try:
        w = float(f.read_text())
        if math.isfinite(w) and w >= 0:
            _MEMO[key] = w
            return w
    except (OSError, ValueError):
        pass
    t = time.perf_counter()
    w = _omega_max(K, mass, free, arpack_max_dof)
    if len(_MEMO) > 64:
        _MEMO.clear()
    _MEMO[key] = w
    if time.perf_counter() - t > 0.05:                       # only solves worth a file
        try:                                  # written whole, then renamed: a reader never sees half
            d.mkdir(parents=True, exist_ok=True)
            tmp = f.with_name(f"{f.name}.{os.getpid()}.tmp")
            tmp.write_text(repr(w))
            os.replace(tmp, f)
        except OSError:
            pass
    return w


def _omega_max(K, mass, free, arpack_max_dof) -> float:
    A = free_operator(K, mass, free)
    n = A.shape[0]
    if n <= 60:
        lam = np.linalg.eigvals(A.toarray())
        return float(math.sqrt(np.max(np.abs(lam))))
    if n > arpack_max_dof:
        gersh = float(np.max(abs(A).sum(axis=1)))
        return math.sqrt(min(gersh, 1.05 * power_iteration(A, iters=1000) ** 2))
    try:
        lam = spla.eigs(A, k=1, which="LM", return_eigenvectors=False, tol=1e-8, maxiter=20000)
        return float(math.sqrt(np.max(np.abs(lam))))
    except spla.ArpackNoConvergence as exc:  # pragma: no cover - fall back to power iteration
        if len(exc.eigenvalues):
            return float(math.sqrt(np.max(np.abs(exc.eigenvalues))))
        return power_iteration(A)


def free_operator(K: sp.spmatrix, mass: np.ndarray, free: np.ndarray) -> sp.csr_matrix:
    """M⁻¹K restricted to the free (unpinned) particles' degrees of freedom (CSR)."""
    free = np.asarray(free, bool)
    dof = np.repeat(free, 3)
    Kf = K.tocsr()[dof][:, dof]
    return (sp.diags(np.repeat(1.0 / np.asarray(mass)[free], 3)) @ Kf).tocsr()


def power_iteration(A, iters: int = 2000, rtol: float = 1e-7, seed: int = 0) -> float:
    """√λ_max of A by power iteration (independent of ARPACK; a lower estimate until converged)."""
    if A.shape[0] == 0:
        return 0.0
    x = np.random.default_rng(seed).standard_normal(A.shape[0])
    x /= np.linalg.norm(x)
    lam = prev = 0.0
    for k in range(iters):
        y = A @ x
        lam = float(np.linalg.norm(y))
        if lam == 0:
            return 0.0
        x = y / lam
        if k > 50 and abs(lam - prev) <= rtol * lam:
            break
        prev = lam
    return math.sqrt(lam)


def dt_max(method: str, omega: float, c: float = 0.0) -> float:
    """Largest stable step (s) of ``method`` for a mode ω (rad/s) with damping rate c (1/s)."""
    if omega <= 0.0 or method == "implicit_euler":
        return math.inf
    if method == "symplectic_euler":
        return (-c + math.sqrt(c * c + 4.0 * omega * omega)) / (omega * omega)
    if method == "forward_euler":
        if c < 2.0 * omega:                      # underdamped: |1 + z h| < 1 ⇔ h < c/ω²
            return c / (omega * omega)
        return 2.0 / (c / 2.0 + math.sqrt(c * c / 4.0 - omega * omega))   # real z: h < 2/|z|max
    if method == "rk4":
        return _rk4_bound(omega, c)
    raise ValueError(f"unknown method {method!r}")


def _rk4_amp(h, omega, c):
    disc = c * c / 4.0 - omega * omega
    if disc < 0:
        z = complex(-c / 2.0, math.sqrt(-disc))
        zs = [z]
    else:
        zs = [-c / 2.0 + math.sqrt(disc), -c / 2.0 - math.sqrt(disc)]
    amp = 0.0
    for z in zs:
        xi = z * h
        amp = max(amp, abs(1 + xi + xi ** 2 / 2 + xi ** 3 / 6 + xi ** 4 / 24))
    return amp


def _rk4_bound(omega, c):
    lo, hi = 0.0, 10.0 / omega
    while _rk4_amp(hi, omega, c) <= 1.0:
        hi *= 2
    # the stable set is an interval from 0 for these modes; bisect its end
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        if _rk4_amp(mid, omega, c) <= 1.0 + 1e-15:
            lo = mid
        else:
            hi = mid
    return lo
