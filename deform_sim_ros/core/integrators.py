"""Time integrators: forward Euler, semi-implicit (symplectic) Euler, RK4, implicit Euler.

With a = F(x, v)/m and step h (s):

- ``forward_euler``:     x ← x + h v;   v ← v + h a(x, v)
- ``symplectic_euler``:  v ← v + h a(x, v);   x ← x + h v      (paper eqs. 9–11: the position
  update uses the new velocity)
- ``rk4``:               classical 4-stage Runge–Kutta on (x, v)
- ``implicit_euler``:    backward Euler linearised once per step (Baraff & Witkin 1998, eq. 16):
  (M − h ∂f/∂v − h² ∂f/∂x) Δv = h (f₀ + h ∂f/∂x v₀),  v ← v₀ + Δv,  x ← x₀ + h v.
  The elastic Jacobian (springs or Navier stiffness), the viscous terms and the probe contact's
  normal stiffness (block-diagonal, −k_c A u_i² p pᵀ) are implicit; drag and gravity are
  explicit. Navier's system without contact is constant and factorised once (SuperLU); with
  contact it is solved by GMRES preconditioned with that factorisation (the contact blocks are
  a low-rank change). Mass-spring's changes every step and is solved by conjugate gradients
  warm-started from the previous Δv with a Jacobi preconditioner.

The explicit three run inside one compiled kernel (:func:`.kernels.step_explicit`); pinned
particles have inverse mass 0. Colliders (pole, floor) act after every substep.
"""
from __future__ import annotations

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

EXPLICIT = {"forward_euler": 0, "symplectic_euler": 1, "rk4": 2}


class ImplicitEuler:
    """Backward Euler for one :class:`~.simulation.Simulation` (holds its factorisation)."""

    def __init__(self, sim, h: float):
        self.sim, self.h = sim, h
        free = sim._inv_mass > 0
        self.dof = np.flatnonzero(np.repeat(free, 3))
        self.m = np.repeat(sim._mass, 3)[self.dof]
        self._lu = None
        self._prev = np.zeros(len(self.dof))
        self.contact_jac = np.zeros((len(sim._mass), 3, 3))
        c = sim.scene.model.damping
        self._c = c
        if sim._navier is not None and sim._springs is None:
            K = sim._K_navier.tocsr()[self.dof][:, self.dof]
            A = sp.diags(self.m * (1.0 + h * c)) - (h * h) * K
            self._lu = spla.splu(A.tocsc())
            self._K = K

    def _jacobians(self, x):
        sim = self.sim
        if self._lu is not None:
            return self._K, None
        K, D = sim._springs.jacobians(x, len(x))
        if sim._navier is not None:
            K = K + sim._K_navier
        return K.tocsr()[self.dof][:, self.dof], D.tocsr()[self.dof][:, self.dof]

    def _contact_matrix(self):
        n = self.contact_jac.shape[0]
        rows = np.repeat(np.arange(3 * n).reshape(n, 3), 3, axis=1).reshape(-1)
        cols = np.tile(np.arange(3 * n).reshape(n, 1, 3), (1, 3, 1)).reshape(-1)
        C = sp.csr_matrix((self.contact_jac.reshape(-1), (rows, cols)), shape=(3 * n, 3 * n))
        return C[self.dof][:, self.dof]

    def step(self, x, v, f, contact: bool = False):
        """One step in place; ``f`` (N,3) must hold the forces at (x, v), ``contact_jac`` their
        contact Jacobian blocks when ``contact``."""
        h, dof = self.h, self.dof
        K, D = self._jacobians(x)
        if contact:
            K = K + self._contact_matrix()
        v0 = v.reshape(-1)[dof]
        b = h * (f.reshape(-1)[dof] + h * (K @ v0))
        if self._lu is not None and not contact:
            dv = self._lu.solve(b)
        elif self._lu is not None:
            A = sp.diags(self.m * (1.0 + h * self._c)) - (h * h) * K
            pre = spla.LinearOperator(A.shape, matvec=self._lu.solve)
            dv, info = spla.gmres(A, b, x0=self._prev, rtol=1e-10, atol=0.0, restart=30, maxiter=20, M=pre)
            if info != 0:
                dv = spla.spsolve(A.tocsc(), b)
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
