"""Time integrators: forward Euler, semi-implicit (symplectic) Euler, RK4, implicit Euler.

With a = F(x, v)/m and step h (s):

- ``forward_euler``:     x ← x + h v;   v ← v + h a(x, v)
- ``symplectic_euler``:  v ← v + h a(x, v);   x ← x + h v      (paper eqs. 9–11: the position
  update uses the new velocity)
- ``rk4``:               classical 4-stage Runge–Kutta on (x, v)
- ``implicit_euler``:    backward Euler linearised once per step (Baraff & Witkin 1998, eq. 16):
  (M − h ∂f/∂v − h² ∂f/∂x) Δv = h (f₀ + h ∂f/∂x v₀)   (N·s; M kg, ∂f/∂x N/m, ∂f/∂v N·s/m),
  v ← v₀ + Δv (m/s),  x ← x₀ + h v (m).
  The elastic Jacobian (springs, with the compressive geometric part clamped so the system is
  SPD, Choi & Ko 2002; or the linear models' constant stiffness) and the viscous terms (c M,
  the springs' β) are implicit; drag and gravity are explicit (in f₀).

The explicit three run inside one compiled kernel (:func:`.kernels.step_explicit`); implicit Euler
inside another (:func:`.implicit_step.step_implicit`, :class:`ImplicitEuler`): per step the springs'
system entries are computed in their force pass and Δv comes from conjugate gradients (Hestenes &
Stiefel 1952) warm-started from the extrapolated previous Δv, stopped at ‖b − AΔv‖ ≤ RTOL‖b‖, on a
matrix-free product — springs: A p from four numbers per spring; linear models: their stiffness
kernel on diag(s)·A, symmetric for the per-vertex s of :func:`.reduced.symmetrizer` (the paper's
Navier stencil is not symmetric). Chosen by measurement on the level-4 sphere at h = 1 ms: a
SuperLU solve with a nested-dissection order (nnz(L+U) = 1.5e6) costs 2.8 ms, 5–6 warm-started CG
iterations about 0.5 ms. RTOL = 1e-6 keeps the compiled step within 1e-5 of the displacement of the
first, scipy implementation (:class:`ImplicitEulerReference`, test/test_core_implicit.py). Pinned
particles have inverse mass 0 and drop out. The probe is a constraint projected after every
substep (:mod:`.contact`), as with the explicit methods: it changes x and v, never the system, so
contact rebuilds nothing. Colliders (pole, floor) act after every substep.
"""
from __future__ import annotations

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from .implicit_step import ST_ITERS, ST_SIZE, ST_SOLVES, ST_UNCONVERGED, step_implicit

EXPLICIT = {"forward_euler": 0, "symplectic_euler": 1, "rk4": 2}
RTOL = 1e-6      # CG: ‖b − AΔv‖ ≤ RTOL ‖b‖ (see test_core_implicit.py for what it matches)
MAXIT = 2000     # CG iterations at most per solve
BENDING_LAG_MAX = 0.1   # (h ω_b)² up to which bending stays out of A (core/implicit_step.py)


class ImplicitEuler:
    """Backward Euler for one :class:`~.simulation.Simulation`, compiled
    (:func:`.implicit_step.step_implicit`): holds the work arrays, the warm start and, for a
    linear model, the symmetrizer and the constant block-Jacobi preconditioner.

    ``rtol``: CG stops at ‖b − AΔv‖ ≤ rtol‖b‖ (:data:`RTOL`); ``maxit`` iterations at most
    (:data:`MAXIT`; a solve stopped there is counted in :attr:`unconverged`)."""

    def __init__(self, sim, h: float, rtol: float | None = None, maxit: int | None = None):
        from . import kernels as kn
        from .errors import SceneError
        self.sim, self.h = sim, h
        self.rtol = RTOL if rtol is None else float(rtol)
        self.maxit = MAXIT if maxit is None else int(maxit)
        self.extrapolate = True
        model = sim.scene.model
        if model.type == "corotational_fem":
            raise SceneError("integrator.method", "implicit_euler",
                             "an explicit method for corotational_fem (its implicit Jacobian is not built yet)")
        n = len(sim._X)
        self._iw = np.zeros((7, n, 3))
        self._pre = np.zeros((n, 6))
        self._md = np.zeros(n)
        self._zero = np.zeros((n, 3))
        self.stats = np.zeros(ST_SIZE, dtype=np.int64)
        # bending in A (h² Σ w wᵀ) only where (h ω_b)² > BENDING_LAG_MAX (implicit_step.py)
        self.bending_in_matrix = False
        self._b_idx_a, self._b_wh_a = np.zeros((0, 2), dtype=np.int32), np.zeros((0, 1))
        bend = sim._model.extra.get("bending")
        if bend is not None and np.any(~sim.pinned):
            from .stability import omega_max
            self.bending_a = (h * omega_max(bend.stiffness(n), sim._mass, ~sim.pinned)) ** 2
            if self.bending_a > BENDING_LAG_MAX:
                self.bending_in_matrix = True
                self._b_idx_a, self._b_wh_a = bend.pairs, np.ascontiguousarray(h * h * bend.vals)
        if sim._model.code == kn.MODEL_SPRINGS:
            self._sysm = np.zeros((len(sim._model.idx), 4))
            self._sv = np.ones(n)
        else:
            self._sysm = np.zeros((0, 4))
            self._sv, self._pre = _linear_preconditioner(sim, h)

    @property
    def unconverged(self) -> int:
        """Solves that reached ``maxit`` before ``rtol`` since construction."""
        return int(self.stats[ST_UNCONVERGED])

    @property
    def mean_iterations(self) -> float:
        s = int(self.stats[ST_SOLVES])
        return float(self.stats[ST_ITERS]) / s if s else 0.0

    def reset(self):
        """Forget the warm start (after a reset or a restored state)."""
        self._iw[0] = 0.0
        self._iw[6] = 0.0

    def advance(self, n):
        """``n`` steps of the simulation in one compiled call. Returns (status, steps done)."""
        sim = self.sim
        return step_implicit(n, *sim._kernel_tail, self._iw, self._sysm, self._pre, self._md,
                             self._sv, self._zero, self.rtol, self.maxit, self.extrapolate, self.stats,
                             self._b_idx_a, self._b_wh_a)


def _linear_preconditioner(sim, h):
    """For a linear model: the per-vertex symmetrizer s (diag(s)·K symmetric, FEM: s = 1) and the
    inverse 3×3 diagonal blocks of diag(s)(M(1 + hc) − h²K) (zero on pinned vertices)."""
    from .errors import SceneError
    from .reduced import symmetrizer
    K = sim.linear_stiffness().tocsr()
    n = K.shape[0] // 3
    s3 = symmetrizer(-K)
    if s3 is None:
        raise SceneError("integrator.method", "implicit_euler",
                         f"an explicit method for {sim.scene.model.type}: its stiffness has no diagonal "
                         "symmetrizer, and the compiled implicit step solves by conjugate gradients")
    sv = np.ascontiguousarray(s3[::3])
    c = sim.scene.model.damping
    md = sim._mass * (1.0 + h * c)
    Kb = sp.bsr_matrix(K, blocksize=(3, 3))
    blocks = np.zeros((n, 3, 3))
    for i in range(n):
        for p in range(Kb.indptr[i], Kb.indptr[i + 1]):
            if Kb.indices[p] == i:
                blocks[i] += Kb.data[p]
    A = sv[:, None, None] * (md[:, None, None] * np.eye(3)[None] - h * h * blocks)
    free = sim._inv_mass > 0
    inv = np.zeros_like(A)
    inv[free] = np.linalg.inv(A[free])
    pre = np.ascontiguousarray(np.stack([inv[:, 0, 0], inv[:, 0, 1], inv[:, 0, 2],
                                         inv[:, 1, 1], inv[:, 1, 2], inv[:, 2, 2]], axis=1))
    return sv, pre


class ImplicitEulerReference:
    """The first, Python implementation of backward Euler (scipy per step: sparse Jacobians
    assembled from numpy, SuperLU or scipy CG), kept as the reference the compiled
    :class:`ImplicitEuler` is tested against. Same equations; ~25–500× slower."""

    def __init__(self, sim, h: float):
        self.sim, self.h = sim, h
        free = sim._inv_mass > 0
        self.dof = np.flatnonzero(np.repeat(free, 3))
        self.m = np.repeat(sim._mass, 3)[self.dof]
        self._lu = None
        self._prev = np.zeros(len(self.dof))
        c = sim.scene.model.damping
        self._c = c
        if sim._springs is None:
            if sim.scene.model.type == "corotational_fem":
                from .errors import SceneError
                raise SceneError("integrator.method", "implicit_euler",
                                 "an explicit method for corotational_fem (its implicit Jacobian is not built yet)")
            K = sim.linear_stiffness().tocsr()[self.dof][:, self.dof]
            A = sp.diags(self.m * (1.0 + h * c)) - (h * h) * K
            self._lu = spla.splu(A.tocsc())
            self._K = K

    def _jacobians(self, x):
        sim = self.sim
        if self._lu is not None:
            return self._K, None
        K, D = sim._springs.jacobians(x, len(x))
        return K.tocsr()[self.dof][:, self.dof], D.tocsr()[self.dof][:, self.dof]

    def _bending(self):
        """(K_b on the free DOF or None, whether it is in A): the compiled step's rule,
        (h ω_b)² > BENDING_LAG_MAX (core/implicit_step.py)."""
        sim = self.sim
        bend = sim._model.extra.get("bending")
        if bend is None:
            return None, False
        if not hasattr(self, "_Kb"):
            from .stability import omega_max
            n = len(sim._X)
            self._Kb = bend.stiffness(n).tocsr()[self.dof][:, self.dof]
            self._Kb_in_A = (self.h * omega_max(bend.stiffness(n), sim._mass, ~sim.pinned)) ** 2 > BENDING_LAG_MAX
        return self._Kb, self._Kb_in_A

    def step(self, x, v, f):
        """One step in place; ``f`` (N,3) must hold the forces at (x, v). The probe is a
        constraint applied after the step (core/contact.py), not part of this system."""
        h, dof = self.h, self.dof
        K, D = self._jacobians(x)
        v0 = v.reshape(-1)[dof]
        b = h * (f.reshape(-1)[dof] + h * (K @ v0))
        Kb, in_a = self._bending() if self._lu is None else (None, False)
        if Kb is not None:
            b += h * h * (Kb @ v0)
            if in_a:
                K = K + Kb
        if self._lu is not None:
            dv = self._lu.solve(b)
        else:
            A = sp.diags(self.m * (1.0 + h * self._c)) - h * D - (h * h) * K
            diag = A.diagonal()
            pre = spla.LinearOperator(A.shape, matvec=lambda r: r / diag)
            dv, info = spla.cg(A, b, x0=self._prev, rtol=1e-10, atol=0.0, maxiter=500, M=pre)
            if info != 0:
                dv = spla.spsolve(A.tocsc(), b)
        self._prev = dv
        vf = v.reshape(-1)
        xf = x.reshape(-1)
        vf[dof] = v0 + dv
        xf[dof] += h * vf[dof]

    def reset(self):
        self._prev[:] = 0.0

    def advance(self, n):
        """``n`` steps of the simulation, as the compiled path does them. Returns (status, done)."""
        from . import kernels as kn
        sim = self.sim
        st = sim._state
        u = sim._model
        for s in range(n):
            acc = np.zeros(3)
            for sub in range(sim.substeps):
                sim._prm[kn.P_TIME] = (st.steps + s) * (sim.substeps * sim.h) + sub * sim.h
                kn.total_forces(st.x, st.v, sim._f, sim._X, sim._mass, u.idx, u.par, sim._b_idx, sim._b_w, sim._aero_table,
                                sim._faces, sim._prm, sim._flg)
                x0, v0 = st.x.copy(), st.v.copy()
                self.step(st.x, st.v, sim._f)
                kn.apply_colliders(st.x, st.v, x0, v0, sim.h, sim._inv_mass, sim._prm, sim._flg)
                kn.pole_edges(st.x, st.v, u.idx, sim._inv_mass, sim._prm, sim._flg)
                acc += kn.contact_pass(st.x, st.v, sim._X, sim._inv_mass, sim._faces, sim._ct_v, sim._ct_q,
                                       sim._flist, st.contact, sim._prm, sim._flg, sim.h)
            status = kn.check_state(st.x, sim._X, sim._prm[kn.P_DMAX], sim._prm)
            if status != kn.S_OK:
                return status, s
            st.probe[:] = acc / sim.substeps
        return kn.S_OK, n
