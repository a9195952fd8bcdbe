"""Compiled implicit (backward) Euler: the whole step in numba, no scipy or Python per step.

Backward Euler linearised once per step (Baraff & Witkin 1998, eq. 16), on the free DOF
(pinned particles have inverse mass 0 and drop out), step h (s):

    A Δv = b,   A = M(1 + h c) − h ∂f_e/∂v − h² ∂f_e/∂x,   b = h (f₀ + h ∂f_e/∂x v₀)      (N·s)
    v ← v₀ + Δv (m/s),   x ← x₀ + h v (m)

f₀ (N) is every force at (x₀, v₀); f_e the elastic model's force; c (1/s) the mass-proportional
damping, M (kg) the lumped mass. Drag and gravity enter f₀ only (explicit).

**Mass-spring** (:mod:`.mass_spring`, eqs. 4–5). Spring s between particles i, j, direction x̂,
length L, rest length l, stiffness k (N/m), viscous coefficient β (N·s/m):
∂f_i/∂x_i = −k[(1 − r) x̂x̂ᵀ + r I], r = (1 − l/L)₊ (the compressive geometric part clamped at zero,
Choi & Ko 2002, so A stays symmetric positive definite), ∂f_i/∂v_i = −β x̂x̂ᵀ; the (i, j) blocks are
their negatives. So A = M(1 + hc) + Σ_s (e_i − e_j)(e_i − e_j)ᵀ ⊗ S_s with

    S_s = a_s x̂x̂ᵀ + b_s I,   a_s = h β + h² k (1 − r),   b_s = h² k r                     (kg)

and each spring stores four numbers (g = √a_s x̂, b_s; S_s = g gᵀ + b_s I), computed in the same
pass as its force
(:func:`spring_system`). The product A p is matrix-free (:func:`spring_matvec`, fused into
:func:`pcg_springs`); the preconditioner is the mass diagonal m_i(1 + hc): block Jacobi (each
particle's 3×3 diagonal block of A) was measured and gave no fewer iterations (flag 69 vs 71,
100×100 cloth 10 vs 10 at rtol 1e-8) while its assembly cost 0.4 ms per step on the cloth.

**Linear models** (Navier FD, linear FEM): K = ∂f_e/∂x is constant, and the model's own force
kernel applied to a vector p (with zero rest positions) is K p. The paper's Navier stencil is not
symmetric, but diag(s)·K is for a per-vertex s > 0 (:func:`.reduced.symmetrizer`; FEM: s = 1), so
the kernel solves the symmetric positive definite diag(s) A Δv = diag(s) b. Block-Jacobi
preconditioner: the inverse 3×3 diagonal blocks of diag(s) A, computed once.

**Solver**: preconditioned conjugate gradients (Hestenes & Stiefel 1952; Saad, *Iterative
Methods for Sparse Linear Systems*, alg. 9.1) warm-started from the previous step's Δv, stopped
when the residual ‖b − A Δv‖₂ ≤ ``rtol`` ‖b‖₂ (the criterion of scipy's ``cg``) or after ``maxit``
iterations (counted in ``stats``).

**Bending** (:mod:`.bending`, mass-spring bodies): its stiffness K_b = −Σ_e w wᵀ ⊗ I₃ is
constant, so it adds h² K_b v₀ to b (in the pass that adds its force to f₀) and h² Σ_e w wᵀ to A
(one more stencil pass in each product, the weights scaled by h once) — the latter only where it
matters: with a = (h ω_b)² (ω_b bending's own stiffest mode), leaving it out of A lets a bending
mode's amplitude fall by √(1 − a) per step, stable for a < 4/3, where backward Euler's own
factor is 1/√(1 + a): the same first-order damping a/(2h). :class:`.integrators.ImplicitEuler`
puts it in A when a > ``BENDING_LAG_MAX`` = 0.1 (the 100×100 cloth at B = 1e-5 N·m, h = 1 ms:
a = 0.0067; the flag: 0.0008), so a soft cloth pays one stencil pass per step, not one per CG
iteration.
**Buckling springs** (``compression: buckling``) on their plateau have no axial stiffness:
a_s = h β, b_s = 0 there. The aero load (:mod:`.aero`) is explicit, in f₀, like drag.

After the update the colliders act (:func:`.kernels.apply_colliders`) and the probe's proxy
constraint is projected (:func:`.kernels.contact_pass`), exactly as after an explicit substep:
the contact changes x and v, never A, so nothing is rebuilt for it.
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit

from .bending import bending_add, bending_force_and_rhs
from .kernels import (FAST, F_DAMP, F_MODEL, MODEL_SPRINGS, P_C, P_DMAX, P_FOUT, P_STEP, P_TIME, S_OK, aero_pass,
                      apply_colliders, check_state, contact_pass, pole_edges, elastic_forces, point_forces, total_forces)

# stats[] entries
ST_SOLVES, ST_ITERS, ST_MAXITERS, ST_UNCONVERGED = range(4)
ST_SIZE = 4


@njit(cache=True, nogil=True, fastmath=FAST)
def spring_system(x, v, f, sp_idx, sp_par, h, sysm, kv):
    """One pass over the springs: f += their forces (eqs. 4–5, as :func:`.kernels.spring_forces`),
    ``sysm[s] = (√a_s x̂, b_s)`` and ``kv`` += h² ∂f/∂x v (N·s). A spring shorter than 1e-12 m has no direction: no force,
    S_s = 0."""
    h2 = h * h
    buck = sp_par.shape[1] > 3
    for s in range(sp_idx.shape[0]):
        i, j = sp_idx[s, 0], sp_idx[s, 1]
        dx = x[i, 0] - x[j, 0]
        dy = x[i, 1] - x[j, 1]
        dz = x[i, 2] - x[j, 2]
        length = math.sqrt(dx * dx + dy * dy + dz * dz)
        if length < 1e-12:
            for k in range(4):
                sysm[s, k] = 0.0
            continue
        l, ks, beta = sp_par[s, 0], sp_par[s, 1], sp_par[s, 2]
        dvx = v[i, 0] - v[j, 0]
        dvy = v[i, 1] - v[j, 1]
        dvz = v[i, 2] - v[j, 2]
        inv = 1.0 / length
        el = ks * (length - l)
        axial = 1.0
        if buck and el < -sp_par[s, 3]:
            el = -sp_par[s, 3]                               # on the buckling plateau
            axial = 0.0
        mag = -(el + beta * (dvx * dx + dvy * dy + dvz * dz) * inv) * inv
        f[i, 0] += mag * dx
        f[i, 1] += mag * dy
        f[i, 2] += mag * dz
        f[j, 0] -= mag * dx
        f[j, 1] -= mag * dy
        f[j, 2] -= mag * dz
        hx, hy, hz = dx * inv, dy * inv, dz * inv
        r = 1.0 - l * inv
        if r < 0.0:
            r = 0.0
        ke = h2 * ks * (1.0 - r) * axial
        a = h * beta + ke
        b = h2 * ks * r
        sa = math.sqrt(a)                                # a ≥ 0: S_s = g gᵀ + b I, g = √a x̂
        sysm[s, 0] = sa * hx
        sysm[s, 1] = sa * hy
        sysm[s, 2] = sa * hz
        sysm[s, 3] = b
        pu = ke * (hx * dvx + hy * dvy + hz * dvz)      # h² K_s (v_i − v_j) = −(pu x̂ + b u)
        wx = -(pu * hx + b * dvx)
        wy = -(pu * hy + b * dvy)
        wz = -(pu * hz + b * dvz)
        kv[i, 0] += wx
        kv[i, 1] += wy
        kv[i, 2] += wz
        kv[j, 0] -= wx
        kv[j, 1] -= wy
        kv[j, 2] -= wz


@njit(cache=True, nogil=True, fastmath=FAST, inline="always")
def springs_add(p, y, sp_idx, sysm):
    """y += Σ_s (e_i − e_j) S_s (p_i − p_j), S_s = g gᵀ + b I from ``sysm[s]`` = (g, b): the
    springs' part of A p (inlined into its two callers, one of them CG's inner loop)."""
    for s in range(sp_idx.shape[0]):
        i, j = sp_idx[s, 0], sp_idx[s, 1]
        ux = p[i, 0] - p[j, 0]
        uy = p[i, 1] - p[j, 1]
        uz = p[i, 2] - p[j, 2]
        gx, gy, gz, b = sysm[s, 0], sysm[s, 1], sysm[s, 2], sysm[s, 3]
        q = gx * ux + gy * uy + gz * uz
        wx = q * gx + b * ux
        wy = q * gy + b * uy
        wz = q * gz + b * uz
        y[i, 0] += wx
        y[i, 1] += wy
        y[i, 2] += wz
        y[j, 0] -= wx
        y[j, 1] -= wy
        y[j, 2] -= wz


@njit(cache=True, nogil=True, fastmath=FAST)
def spring_matvec(p, y, sp_idx, sysm, md, inv_mass):
    """y ← A p for the mass-spring system of :func:`spring_system` (pinned rows 0)."""
    n = p.shape[0]
    for i in range(n):
        y[i, 0] = md[i] * p[i, 0]
        y[i, 1] = md[i] * p[i, 1]
        y[i, 2] = md[i] * p[i, 2]
    springs_add(p, y, sp_idx, sysm)
    for i in range(n):
        if inv_mass[i] == 0.0:
            y[i, 0] = 0.0
            y[i, 1] = 0.0
            y[i, 2] = 0.0


@njit(cache=True, nogil=True)
def stiffness_apply(p, y, zero, m_idx, m_par, prm, flg):
    """y += K p for a linear model: its own force kernel (:func:`.kernels.elastic_forces`) at
    positions p over rest positions ``zero`` — the force is linear in d = x − X, so that is K p,
    and p − 0 is p exactly."""
    elastic_forces(p, y, zero, m_idx, m_par, prm, flg)


@njit(cache=True, nogil=True, fastmath=FAST)
def linear_matvec(p, y, zero, m_idx, m_par, prm, flg, md, h2, sv, inv_mass):
    """y ← diag(s) (M(1 + hc) − h² K) p for a linear model (pinned rows 0)."""
    y[:, :] = 0.0
    stiffness_apply(p, y, zero, m_idx, m_par, prm, flg)
    for i in range(p.shape[0]):
        if inv_mass[i] == 0.0:
            y[i, 0] = 0.0
            y[i, 1] = 0.0
            y[i, 2] = 0.0
        else:
            s = sv[i]
            y[i, 0] = s * (md[i] * p[i, 0] - h2 * y[i, 0])
            y[i, 1] = s * (md[i] * p[i, 1] - h2 * y[i, 1])
            y[i, 2] = s * (md[i] * p[i, 2] - h2 * y[i, 2])


@njit(cache=True, nogil=True)
def _apply(springs, p, y, zero, m_idx, m_par, prm, flg, sysm, md, h2, sv, inv_mass):
    if springs:
        spring_matvec(p, y, m_idx, sysm, md, inv_mass)
    else:
        linear_matvec(p, y, zero, m_idx, m_par, prm, flg, md, h2, sv, inv_mass)


@njit(cache=True, nogil=True, fastmath=FAST)
def _precondition(pre, r, z):
    """z ← blockdiag(pre) r; returns r·z."""
    rz = 0.0
    for i in range(r.shape[0]):
        r0, r1, r2 = r[i, 0], r[i, 1], r[i, 2]
        z0 = pre[i, 0] * r0 + pre[i, 1] * r1 + pre[i, 2] * r2
        z1 = pre[i, 1] * r0 + pre[i, 3] * r1 + pre[i, 4] * r2
        z2 = pre[i, 2] * r0 + pre[i, 4] * r1 + pre[i, 5] * r2
        z[i, 0] = z0
        z[i, 1] = z1
        z[i, 2] = z2
        rz += r0 * z0 + r1 * z1 + r2 * z2
    return rz


@njit(cache=True, nogil=True)
def pcg(springs, dv, b, ws, zero, m_idx, m_par, prm, flg, sysm, pre, md, h2, sv, inv_mass, rtol, maxit):
    """Block-Jacobi preconditioned CG on A Δv = b from the warm start in ``dv`` (Saad alg. 9.1).
    ``ws`` (4,N,3) work space (r, z, p, q). Returns (iterations, converged)."""
    r, z, p, q = ws[0], ws[1], ws[2], ws[3]
    n = b.shape[0]
    bb = 0.0
    for i in range(n):
        for k in range(3):
            bb += b[i, k] * b[i, k]
    if bb == 0.0:
        dv[:, :] = 0.0
        return 0, True
    tol2 = rtol * rtol * bb
    _apply(springs, dv, q, zero, m_idx, m_par, prm, flg, sysm, md, h2, sv, inv_mass)
    rr = 0.0
    for i in range(n):
        for k in range(3):
            rk = b[i, k] - q[i, k]
            r[i, k] = rk
            rr += rk * rk
    if rr <= tol2:
        return 0, True
    rz = _precondition(pre, r, z)
    p[:, :] = z
    for it in range(1, maxit + 1):
        _apply(springs, p, q, zero, m_idx, m_par, prm, flg, sysm, md, h2, sv, inv_mass)
        pq = 0.0
        for i in range(n):
            pq += p[i, 0] * q[i, 0] + p[i, 1] * q[i, 1] + p[i, 2] * q[i, 2]
        if not (pq > 0.0):                      # not SPD along p, or NaN: give up (check_state sees it)
            return it, False
        alpha = rz / pq
        rr = 0.0
        for i in range(n):
            for k in range(3):
                dv[i, k] += alpha * p[i, k]
                rk = r[i, k] - alpha * q[i, k]
                r[i, k] = rk
                rr += rk * rk
        if rr <= tol2:
            return it, True
        rz_new = _precondition(pre, r, z)
        beta = rz_new / rz
        rz = rz_new
        for i in range(n):
            for k in range(3):
                p[i, k] = z[i, k] + beta * p[i, k]
    return maxit, False


@njit(cache=True, nogil=True, fastmath=FAST)
def pcg_springs(dv, b, ws, sp_idx, sysm, b_idx, b_wh, md, inv_mass, md3, w3, mask3, rtol, maxit):
    """CG on the mass-spring system preconditioned by the mass diagonal m(1 + hc) (``w3`` its
    inverse per DOF, 0 on pinned DOF, ``mask3`` 1 on free DOF), from the warm start in ``dv``.
    The vector updates are fused into flat passes around the matrix-free product: per iteration
    one pass over the springs and three over the DOF. ``ws`` (≥3,N,3) work space (r, p, q).
    Pinned DOF: w3 = 0 keeps p (and so Δv) at 0 there; their residual is masked out. Bending
    (``b_idx``, ``b_wh`` = h·w: zero rows without it) adds h² Σ w wᵀ p in the same product.
    Returns (iterations, converged)."""
    n3 = 3 * b.shape[0]
    bf = b.reshape(n3)
    xf = dv.reshape(n3)
    r = ws[0].reshape(n3)
    p = ws[1].reshape(n3)
    qf = ws[2].reshape(n3)
    q = ws[2]
    pp = ws[1]
    bb = 0.0
    for k in range(n3):
        bb += bf[k] * bf[k]
    if bb == 0.0:
        xf[:] = 0.0
        return 0, True
    tol2 = rtol * rtol * bb
    spring_matvec(dv, q, sp_idx, sysm, md, inv_mass)
    bending_add(dv, q, b_idx, b_wh, -1.0)
    rr = 0.0
    rz = 0.0
    for k in range(n3):
        rk = (bf[k] - qf[k]) * mask3[k]
        r[k] = rk
        rr += rk * rk
        rz += rk * rk * w3[k]
        p[k] = 0.0
    if rr <= tol2:
        return 0, True
    beta = 0.0
    for it in range(1, maxit + 1):
        for k in range(n3):                         # p = M⁻¹r + βp; q = M p (mass part of A p)
            pk = r[k] * w3[k] + beta * p[k]
            p[k] = pk
            qf[k] = md3[k] * pk
        springs_add(pp, q, sp_idx, sysm)            # q += the springs' part of A p
        bending_add(pp, q, b_idx, b_wh, -1.0)       # q += h² Σ w wᵀ p (bending; nothing without it)
        pq = 0.0
        for k in range(n3):                         # p is 0 on pinned DOF
            pq += p[k] * qf[k]
        if not (pq > 0.0):                          # not SPD along p, or NaN: give up (check_state sees it)
            return it, False
        alpha = rz / pq
        rr = 0.0
        rz_new = 0.0
        for k in range(n3):
            xf[k] += alpha * p[k]
            rk = (r[k] - alpha * qf[k]) * mask3[k]
            r[k] = rk
            rr += rk * rk
            rz_new += rk * rk * w3[k]
        if rr <= tol2:
            return it, True
        beta = rz_new / rz
        rz = rz_new
    return maxit, False


@njit(cache=True, nogil=True)
def step_implicit(n_steps, n_sub, h, xv, cst, X, mm, m_idx, m_par, b_idx, b_w, aero, faces, ct_v, ct_q, flist, prm,
                  flg, scratch, iw, sysm, pre, md, sv, zero, rtol, maxit, extrap, stats, b_idx_a, b_wh_a):
    """Advance ``n_steps`` steps of ``n_sub`` implicit-Euler substeps of size ``h`` (s) in place.

    Arguments as :func:`.kernels.step_explicit`, plus: ``iw`` (7,N,3) work space: row 0 holds Δv
    (the warm start, kept between calls), row 1 the right-hand side b, rows 2–5 CG's vectors,
    row 6 the previous step's Δv; with ``extrap`` the warm start is the linear extrapolation
    2Δv₋₁ − Δv₋₂ (measured: 10–25 % fewer iterations than Δv₋₁ on the flag, cloth and sphere);
    ``sysm`` (S,4) the springs' system entries (mass-spring; else unused); ``pre`` (N,6) the
    constant block-Jacobi inverse of a linear model (unused for springs);
    ``md`` (N,) m(1 + hc) (kg); ``sv`` (N,) the symmetrizer s (linear models; 1 for springs);
    ``zero`` (N,3) zeros (rest positions for K p); ``stats`` (ST_SIZE,) int64 counters;
    ``b_idx_a``, ``b_wh_a`` the bending stencils in A (weights times h; none when bending is lagged,
    see the module).
    Returns (status, steps completed)."""
    x = xv[0]
    v = xv[1]
    mass = mm[0]
    inv_mass = mm[1]
    f = scratch[6]
    x0 = scratch[0]
    v0 = scratch[1]
    dv = iw[0]
    b = iw[1]
    dprev = iw[6]
    ws = iw[2:6]
    n = x.shape[0]
    springs = flg[F_MODEL] == MODEL_SPRINGS
    c = prm[P_C] if flg[F_DAMP] != 0 else 0.0
    h2 = h * h
    probe_out = prm[P_FOUT:P_FOUT + 3]
    md3 = np.empty(3 * n)
    w3 = np.empty(3 * n)
    mask3 = np.empty(3 * n)
    for i in range(n):
        md[i] = mass[i] * (1.0 + h * c)
        for k in range(3):
            md3[3 * i + k] = md[i]
            w3[3 * i + k] = 1.0 / md[i] if inv_mass[i] != 0.0 else 0.0
            mask3[3 * i + k] = 1.0 if inv_mass[i] != 0.0 else 0.0
    for s in range(n_steps):
        ax, ay, az = 0.0, 0.0, 0.0
        for sub in range(n_sub):
            prm[P_TIME] = (prm[P_STEP] + s) * (n_sub * h) + sub * h
            x0[:, :] = x
            v0[:, :] = v
            b[:, :] = 0.0
            if springs:
                point_forces(x, v, f, mass, prm, flg)
                aero_pass(x, v, f, aero, faces, prm, flg)
                spring_system(x, v, f, m_idx, m_par, h, sysm, b)          # b = h² K v₀ so far
                bending_force_and_rhs(x, v, f, b, b_idx, b_w, h2)         # f += K_b x, b += h² K_b v₀
                for i in range(n):
                    if inv_mass[i] == 0.0:
                        b[i, 0] = 0.0
                        b[i, 1] = 0.0
                        b[i, 2] = 0.0
                    else:
                        b[i, 0] += h * f[i, 0]
                        b[i, 1] += h * f[i, 1]
                        b[i, 2] += h * f[i, 2]
            else:
                total_forces(x, v, f, X, mass, m_idx, m_par, b_idx, b_w, aero, faces, prm, flg)
                stiffness_apply(v, b, zero, m_idx, m_par, prm, flg)      # b = K v₀
                for i in range(n):
                    if inv_mass[i] == 0.0:
                        b[i, 0] = 0.0
                        b[i, 1] = 0.0
                        b[i, 2] = 0.0
                    else:
                        si = sv[i] * h
                        b[i, 0] = si * (f[i, 0] + h * b[i, 0])
                        b[i, 1] = si * (f[i, 1] + h * b[i, 1])
                        b[i, 2] = si * (f[i, 2] + h * b[i, 2])
            if extrap:
                for i in range(n):
                    for k in range(3):
                        d1 = dv[i, k]
                        dv[i, k] = 2.0 * d1 - dprev[i, k]
                        dprev[i, k] = d1
            if springs:
                its, ok = pcg_springs(dv, b, ws, m_idx, sysm, b_idx_a, b_wh_a, md, inv_mass, md3, w3, mask3, rtol, maxit)
            else:
                its, ok = pcg(springs, dv, b, ws, zero, m_idx, m_par, prm, flg, sysm, pre, md, h2, sv, inv_mass,
                              rtol, maxit)
            stats[0] += 1
            stats[1] += its
            if its > stats[2]:
                stats[2] = its
            if not ok:
                stats[3] += 1
            for i in range(n):
                if inv_mass[i] != 0.0:
                    for k in range(3):
                        vk = v0[i, k] + dv[i, k]
                        v[i, k] = vk
                        x[i, k] = x0[i, k] + h * vk
            apply_colliders(x, v, x0, v0, h, inv_mass, prm, flg)
            pole_edges(x, v, m_idx, inv_mass, prm, flg)
            px, py, pz = contact_pass(x, v, X, inv_mass, faces, ct_v, ct_q, flist, cst, prm, flg, h)
            ax += px
            ay += py
            az += pz
        st = check_state(x, X, prm[P_DMAX], prm)
        if st != S_OK:
            return st, s
        probe_out[0] = ax / n_sub
        probe_out[1] = ay / n_sub
        probe_out[2] = az / n_sub
    return S_OK, n_steps
