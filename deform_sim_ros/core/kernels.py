"""Compiled (numba) kernels for the hot path: force accumulation, explicit integration, colliders.

Flat arrays in, flat arrays out (Ten Minute Physics style); every component is switched by a flag
so that a scene pays only for what it lists. Equations are documented in the modules named after
them (:mod:`.mass_spring`, :mod:`.navier`, :mod:`.contact`, :mod:`.constraints`,
:mod:`.integrators`); this file holds their compiled loops. Compilation is cached on disk
(``cache=True``) so start-up after the first run is short. numba keys a cached function on its
own file only: after editing a kernel another module's kernel calls (:mod:`.contact`,
:mod:`.fem`), delete the ``*.nbi``/``*.nbc`` files under ``deform_sim_ros/core/__pycache__`` or
the caller keeps the old code.

Layout of the parameter vector ``prm`` (float64) and flag vector ``flg`` (int64) is given by the
``P_*`` and ``F_*`` constants below.
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit

from .aero import aero_forces
from .bending import bending_add
from .fem import fem_forces
from .contact import C_ACTIVE, C_HAS_PROXY, C_IN_R, C_LAST, C_LIST_N, C_TPREV, C_WORK, closed_contact, open_contact  # noqa: F401

# --- prm indices -----------------------------------------------------------------------------
P_G = 0            # gravity vector g (3), m/s²
P_WIND = 3         # wind velocity w (3), m/s
P_CA = 6           # quadratic drag coefficient C_a, kg/m  (paper eq. 8)
P_C = 7            # mass-proportional viscous damping c, 1/s
P_PROBE = 8        # probe centre (3), m
P_PR = 11          # probe radius, m
P_KT = 12          # tool stiffness k_t, N/m (0: rigid tool)
P_POLE_EPS = 13    # pole tolerance ε (m)
P_POLE_E = 14      # pole restitution e (of impacts faster than P_POLE_VTH)
P_POLE_MUS = 15    # pole static Coulomb coefficient μ_s
P_POLE_X = 16      # pole axis position x, y (2), m
P_FLOOR_Z = 18     # floor height, m
P_FLOOR_E = 19     # floor restitution e
P_FLOOR_MUS = 20   # floor static Coulomb coefficient μ_s
P_MU = 21          # Lamé μ, Pa
P_LM = 22          # λ + μ, Pa
P_DMAX = 23        # divergence bound on |x − X|, m
P_LREST = 24       # longest rest edge of a face, m
P_DISP = 25        # largest |x − X| after the last step, m (kept by the step kernel)
P_FOUT = 26        # output: force on the probe averaged over the last step (3), N
P_POLE_MUK = 29    # pole kinetic Coulomb coefficient μ_k ≤ μ_s
P_POLE_VTH = 30    # pole: restitution only for impacts approaching faster than this, m/s
P_FLOOR_MUK = 31   # floor kinetic Coulomb coefficient μ_k ≤ μ_s
P_FLOOR_VTH = 32   # floor: restitution threshold, m/s
P_VMAX = 33        # proxy speed limit v_max, m/s
P_WACQ = 34        # proxy re-acquisition rate ω, 1/s
P_DEPTH_MAX = 35   # proxy depth limit δ_max, m
P_AMIN = 36        # least contact patch radius a_min, m
P_BBOX = 37        # rest bounding box (lo 3, hi 3), m
P_TIME = 43        # time at the start of the current substep, s (aero gusts read it):
                   # (P_STEP + s)·n_sub·h + k·h in step s, substep k — the same however a run is chunked
P_AERO_QN = 44     # aero: ½ ρ C_n, kg/m³ (core/aero.py)
P_AERO_QT = 45     # aero: ½ ρ C_t, kg/m³
P_AERO_W = 46      # aero: mean wind W (3), m/s
P_GUST_DT = 49     # aero: gust table step, s
P_STEP = 50        # steps taken before this kernel call (an integer): the clock of P_TIME
P_POLE_PAPER = 51  # pole response of paper eqs. 12–14 when 1: v ← k v_n + β v_t (k, β below)
P_POLE_K = 52      # paper eq. 14: k (< 0 reflects the normal part)
P_POLE_BETA = 53   # paper eq. 14: β (scales the tangential part)
P_SIZE = 54

# --- flg indices -----------------------------------------------------------------------------
F_MODEL, F_ROTATION, F_GRAVITY, F_DRAG, F_PROBE, F_POLE, F_FLOOR, F_CLOSED, F_DAMP, F_AERO, F_SLOW, F_POLE_EDGES = range(12)
F_SIZE = 12
# flg[F_SLOW] = 1: the cloth's slow forces (bending, aero: :func:`surface_forces`) are evaluated once
# per step and held over its substeps (multirate; set by the simulation only where dt·ω_slow is small)

# --- elastic model codes (flg[F_MODEL]); each model's module names its kernel ------------------
# flg[F_ROTATION]: an FEM element's rotation, 0 none (linear), 1 polar, 2 QR (core/fem.py)
MODEL_NONE, MODEL_SPRINGS, MODEL_NAVIER, MODEL_LINEAR_FEM, MODEL_COROT_FEM = range(5)

# --- integrator codes ------------------------------------------------------------------------
M_FORWARD, M_SYMPLECTIC, M_RK4 = 0, 1, 2

# --- status codes ----------------------------------------------------------------------------
S_OK, S_NONFINITE, S_UNBOUNDED = 0, 1, 2


# Reassociation and FMA contraction for the stencil sums; no finite-math assumptions, so NaN and
# Inf still propagate to :func:`check_state`.
FAST = {"nsz", "arcp", "contract", "afn", "reassoc"}


@njit(cache=True, nogil=True, fastmath=FAST)
def navier_energy(x, X, nv_e, nv_p, mu, lm):
    """Elastic energy −½ Σ_i d_i·f_i (J) of the stencil of :func:`navier_forces`, in one pass."""
    e = 0.0
    for k in range(nv_e.shape[0]):
        i, j = nv_e[k, 0], nv_e[k, 1]
        d0x, d0y, d0z = x[i, 0] - X[i, 0], x[i, 1] - X[i, 1], x[i, 2] - X[i, 2]
        d1x, d1y, d1z = x[j, 0] - X[j, 0], x[j, 1] - X[j, 1], x[j, 2] - X[j, 2]
        ddx, ddy, ddz = d1x - d0x, d1y - d0y, d1z - d0z
        ux, uy, uz = nv_p[k, 0], nv_p[k, 1], nv_p[k, 2]
        proj = lm * (ddx * ux + ddy * uy + ddz * uz)
        gx, gy, gz = mu * ddx + proj * ux, mu * ddy + proj * uy, mu * ddz + proj * uz
        e -= 0.5 * (nv_p[k, 3] * (d0x * gx + d0y * gy + d0z * gz) - nv_p[k, 4] * (d1x * gx + d1y * gy + d1z * gz))
    return e


@njit(cache=True, nogil=True)
def kinetic_gravity_energy(x, v, X, mass, g):
    """(½ Σ m |v|² (J), −Σ m g·(x − X) (J, gravity's potential relative to rest)) in one pass."""
    ke = 0.0
    ug = 0.0
    for i in range(x.shape[0]):
        m = mass[i]
        ke += m * (v[i, 0] * v[i, 0] + v[i, 1] * v[i, 1] + v[i, 2] * v[i, 2])
        ug -= m * ((x[i, 0] - X[i, 0]) * g[0] + (x[i, 1] - X[i, 1]) * g[1] + (x[i, 2] - X[i, 2]) * g[2])
    return 0.5 * ke, ug


@njit(cache=True, nogil=True, fastmath=FAST)
def spring_energy(x, sp_idx, sp_par):
    """Σ ½ k (|x1 − x2| − l)² (J); a buckling spring (``sp_par`` with a 4th column, the buckling
    load P) past its plateau stores P²/(2k) + P(l − L − P/k) (:mod:`.mass_spring`)."""
    e = 0.0
    buck = sp_par.shape[1] > 3
    for s in range(sp_idx.shape[0]):
        i, j = sp_idx[s, 0], sp_idx[s, 1]
        L = math.sqrt((x[i, 0] - x[j, 0]) ** 2 + (x[i, 1] - x[j, 1]) ** 2 + (x[i, 2] - x[j, 2]) ** 2)
        k = sp_par[s, 1]
        dl = L - sp_par[s, 0]
        if buck and -k * dl > sp_par[s, 3] and k > 0.0:
            P = sp_par[s, 3]
            e += P * P / (2.0 * k) + P * (-dl - P / k)
        else:
            e += 0.5 * k * dl * dl
    return e


@njit(cache=True, nogil=True, fastmath=FAST)
def spring_forces(x, v, f, sp_idx, sp_par):
    """Paper eqs. 4–5 for every spring: F1 = −[k(|x|−l) + β(v_r·x)/|x|]·x/|x|, F2 = −F1.

    With a 4th column in ``sp_par`` (``compression: buckling``), the elastic part under
    compression is capped at the spring's buckling load P: k(|x| − l) ≥ −P (Choi & Ko 2002)."""
    buck = sp_par.shape[1] > 3
    for s in range(sp_idx.shape[0]):
        i, j = sp_idx[s, 0], sp_idx[s, 1]
        dx = x[i, 0] - x[j, 0]
        dy = x[i, 1] - x[j, 1]
        dz = x[i, 2] - x[j, 2]
        length = math.sqrt(dx * dx + dy * dy + dz * dz)
        if length < 1e-12:
            continue  # coincident particles: direction undefined, no force (never NaN)
        dvx = v[i, 0] - v[j, 0]
        dvy = v[i, 1] - v[j, 1]
        dvz = v[i, 2] - v[j, 2]
        el = sp_par[s, 1] * (length - sp_par[s, 0])
        if buck and el < -sp_par[s, 3]:
            el = -sp_par[s, 3]
        mag = -(el + sp_par[s, 2] * (dvx * dx + dvy * dy + dvz * dz) / length) / length
        f[i, 0] += mag * dx
        f[i, 1] += mag * dy
        f[i, 2] += mag * dz
        f[j, 0] -= mag * dx
        f[j, 1] -= mag * dy
        f[j, 2] -= mag * dz


@njit(cache=True, nogil=True, fastmath=FAST)
def navier_forces(x, f, X, nv_e, nv_p, mu, lm):
    """Paper eqs. 1–3 with the restoring sign, as forces f_i = V_i·(μ Δd + (λ+μ) ∇(∇·d))_i.

    One pass over the undirected edges (i, j): with δ = d_j − d_i, d = x − X (computed as
    (x_j − X_j) − (x_i − X_i) so that the rest state is an exact equilibrium),
    g = μ δ + (λ+μ)(δ·u_ij) u_ij is shared by both ends (u_ji = −u_ij leaves the projection
    term's sign unchanged), so f_i += w_ij g and f_j −= w_ji g, with
    w_ij = V_i · 2 / (Σ_k l_ik · l_ij) (m²). ``nv_e`` (E,2) holds (i, j); ``nv_p`` (E,5) holds
    u_ij (3), w_ij, w_ji. f += (N).
    """
    for e in range(nv_e.shape[0]):
        i, j = nv_e[e, 0], nv_e[e, 1]
        ddx = (x[j, 0] - X[j, 0]) - (x[i, 0] - X[i, 0])
        ddy = (x[j, 1] - X[j, 1]) - (x[i, 1] - X[i, 1])
        ddz = (x[j, 2] - X[j, 2]) - (x[i, 2] - X[i, 2])
        ux, uy, uz = nv_p[e, 0], nv_p[e, 1], nv_p[e, 2]
        proj = lm * (ddx * ux + ddy * uy + ddz * uz)
        gx = mu * ddx + proj * ux
        gy = mu * ddy + proj * uy
        gz = mu * ddz + proj * uz
        wi, wj = nv_p[e, 3], nv_p[e, 4]
        f[i, 0] += wi * gx
        f[i, 1] += wi * gy
        f[i, 2] += wi * gz
        f[j, 0] -= wj * gx
        f[j, 1] -= wj * gy
        f[j, 2] -= wj * gz


@njit(cache=True, nogil=True)
def elastic_forces(x, f, X, m_idx, m_par, prm, flg):
    """f += the elastic model's internal forces at x (N): the model named by ``flg[F_MODEL]``
    with its arrays (m_idx int32, m_par float64) from its module (:mod:`.mass_spring`,
    :mod:`.navier`, :mod:`.fem`). Spring damping needs v and is added in :func:`total_forces`."""
    code = flg[F_MODEL]
    if code == MODEL_NAVIER:
        navier_forces(x, f, X, m_idx, m_par, prm[P_MU], prm[P_LM])
    elif code == MODEL_LINEAR_FEM or code == MODEL_COROT_FEM:
        fem_forces(x, f, X, m_idx, m_par, prm[P_MU], prm[P_LM] - prm[P_MU], flg[F_ROTATION])


@njit(cache=True, nogil=True, inline="always")
def point_force(m, vx, vy, vz, use_g, gx, gy, gz, use_damp, c, use_drag, ca, wx, wy, wz):
    """One particle's per-particle force (N) at velocity v (m/s), mass m (kg): gravity m g
    (paper eq. 7), viscous −c m v, quadratic drag −C_a |v − w| (v − w) (eq. 8), summed in that
    order from 0 (the one arithmetic of :func:`point_forces` and of the fused update in
    :func:`step_explicit`)."""
    fx = 0.0
    fy = 0.0
    fz = 0.0
    if use_g:                                   # paper eq. 7: F_g = m g
        fx += m * gx
        fy += m * gy
        fz += m * gz
    if use_damp:                                # viscous −c m v (attenuation, Fig. 3)
        fx -= c * m * vx
        fy -= c * m * vy
        fz -= c * m * vz
    if use_drag:                                # paper eq. 8 on v − w: −C_a |v−w| (v−w)
        rx, ry, rz = vx - wx, vy - wy, vz - wz
        s = math.sqrt(rx * rx + ry * ry + rz * rz)
        fx -= ca * s * rx
        fy -= ca * s * ry
        fz -= ca * s * rz
    return fx, fy, fz


@njit(cache=True, nogil=True)
def point_forces(x, v, f, mass, prm, flg):
    """f ← the per-particle force components at state (x, v), N: gravity m g (paper eq. 7),
    viscous −c m v, quadratic drag −C_a |v − w| (v − w) (eq. 8) (:func:`point_force`).
    Overwrites f."""
    use_g = flg[F_GRAVITY] != 0
    use_drag = flg[F_DRAG] != 0
    use_damp = flg[F_DAMP] != 0
    gx, gy, gz = prm[P_G], prm[P_G + 1], prm[P_G + 2]
    c = prm[P_C]
    ca = prm[P_CA]
    wx, wy, wz = prm[P_WIND], prm[P_WIND + 1], prm[P_WIND + 2]
    for i in range(x.shape[0]):
        f[i, 0], f[i, 1], f[i, 2] = point_force(mass[i], v[i, 0], v[i, 1], v[i, 2], use_g, gx, gy, gz,
                                                use_damp, c, use_drag, ca, wx, wy, wz)


@njit(cache=True, nogil=True)
def surface_forces(x, v, f, b_idx, b_w, aero, faces, prm, flg):
    """f += the cloth components a scene may add: bending (:mod:`.bending`; ``b_idx`` (P,2),
    ``b_w`` (P,1) the pairs of L, zero rows when the scene has none) and the aero load (:mod:`.aero`, when
    ``flg[F_AERO]``; ``aero`` its gust table) at time ``prm[P_TIME]``."""
    bending_add(x, f, b_idx, b_w, 1.0)
    aero_pass(x, v, f, aero, faces, prm, flg)


@njit(cache=True, nogil=True)
def aero_pass(x, v, f, aero, faces, prm, flg):
    """f += the aero load (:mod:`.aero`) at time ``prm[P_TIME]`` when the scene has one."""
    if flg[F_AERO] != 0:
        aero_forces(x, v, f, faces, aero, prm[P_TIME], prm[P_GUST_DT], prm[P_AERO_W], prm[P_AERO_W + 1],
                    prm[P_AERO_W + 2], prm[P_AERO_QN], prm[P_AERO_QT])


@njit(cache=True, nogil=True)
def total_forces(x, v, f, X, mass, m_idx, m_par, b_idx, b_w, aero, faces, prm, flg):
    """f ← Σ of the scene's force components at state (x, v) (paper eq. 6). N.

    The probe is not a force here: it is a constraint applied after each substep
    (:func:`contact_pass`)."""
    point_forces(x, v, f, mass, prm, flg)
    add_forces(x, v, f, X, m_idx, m_par, b_idx, b_w, aero, faces, prm, flg)


@njit(cache=True, nogil=True)
def add_forces(x, v, f, X, m_idx, m_par, b_idx, b_w, aero, faces, prm, flg):
    """f += the force components other than :func:`point_forces` (elastic model, spring damping,
    and the cloth's surface forces unless they are held over the step, ``F_SLOW``). N."""
    if flg[F_MODEL] == MODEL_SPRINGS:
        spring_forces(x, v, f, m_idx, m_par)
    else:
        elastic_forces(x, f, X, m_idx, m_par, prm, flg)
    if flg[F_SLOW] == 0:
        surface_forces(x, v, f, b_idx, b_w, aero, faces, prm, flg)


@njit(cache=True, nogil=True)
def contact_pass(x, v, X, inv_mass, faces, ct_v, ct_q, flist, cst, prm, flg, h):
    """The probe's proxy constraint for one substep (:mod:`.contact`); returns its force (N)."""
    if flg[F_PROBE] == 0:
        cst[C_ACTIVE] = 0.0
        cst[C_HAS_PROXY] = 0.0
        cst[C_LIST_N] = -1.0
        cst[C_LAST] = math.nan
        cst[C_IN_R] = -1.0
        return 0.0, 0.0, 0.0
    c = prm[P_PROBE:P_PROBE + 3]
    if flg[F_CLOSED] != 0:
        return closed_contact(x, v, X, inv_mass, faces, ct_v, ct_q, flist, cst, c, prm[P_PR], prm[P_KT],
                              prm[P_VMAX], prm[P_WACQ], prm[P_DEPTH_MAX], prm[P_AMIN], prm[P_LREST],
                              prm[P_BBOX:P_BBOX + 6], h)
    return open_contact(x, v, inv_mass, faces, cst, c, prm[P_PR], prm[P_KT], prm[P_VMAX], prm[P_LREST], h)


@njit(cache=True, nogil=True)
def contact_response(x, v, x0, v0, h, i, nx, ny, nz, e, mus, muk, vth):
    """Velocity-level contact of particle i with a surface of outward normal n (see
    :mod:`.constraints`): restitution on impact only, Coulomb friction from the normal impulse.

    With v the velocity after the substep, v₀ the one before it (m/s), v_n = n·v:
      target normal velocity  v_n' = max(v_n, −e·(n·v₀))  if n·v₀ < −v_th (an impact),
                              v_n' = max(v_n, 0)           otherwise (resting: stop, no bounce);
      normal impulse per mass  j_n/m = v_n' − v_n ≥ 0  (= F_n h/m for a particle resting
                               under a steady normal load F_n: independent of h per unit time);
      tangential v_t = v − v_n n: stick (v_t' = 0) if |v_t| ≤ μ_s j_n/m, else slide,
                               v_t' = v_t (1 − μ_k j_n/(m|v_t|)) (Coulomb, kinetic impulse μ_k j_n).
    The position is made consistent with the corrected velocity, x ← x₀ + h v' (x₀ the position
    at the start of the substep: symplectic Euler's update with the contact impulse included,
    whichever integrator ran), so a sticking particle does not creep; the caller projects what is
    still inside onto the surface. Returns nothing; x[i], v[i] are updated in place.
    """
    contact_response_at(x, v, i, x0[i, 0], x0[i, 1], x0[i, 2], v0[i, 0], v0[i, 1], v0[i, 2], h, nx, ny, nz,
                        e, mus, muk, vth)


@njit(cache=True, nogil=True, inline="always")
def contact_response_at(x, v, i, x0x, x0y, x0z, v0x, v0y, v0z, h, nx, ny, nz, e, mus, muk, vth):
    """:func:`contact_response` with particle i's substep-start position x₀ (m) and velocity v₀
    (m/s) given as numbers."""
    px, py, pz, vx, vy, vz = contact_response_v(v[i, 0], v[i, 1], v[i, 2], x0x, x0y, x0z, v0x, v0y, v0z, h,
                                                nx, ny, nz, e, mus, muk, vth)
    x[i, 0] = px
    x[i, 1] = py
    x[i, 2] = pz
    v[i, 0] = vx
    v[i, 1] = vy
    v[i, 2] = vz


@njit(cache=True, nogil=True, inline="always")
def contact_response_v(vx, vy, vz, x0x, x0y, x0z, v0x, v0y, v0z, h, nx, ny, nz, e, mus, muk, vth):
    """:func:`contact_response` on numbers: the velocity v (m/s) after the substep, the substep's
    start x₀ (m), v₀ (m/s); returns the corrected (x, v) as six numbers (the fused update of
    :func:`step_explicit` keeps a particle's state in registers and stores it once)."""
    vn = vx * nx + vy * ny + vz * nz
    vn0 = v0x * nx + v0y * ny + v0z * nz
    target = -e * vn0 if vn0 < -vth else 0.0
    vn_new = vn if vn > target else target
    jn = vn_new - vn                                   # normal impulse / mass, m/s
    tx, ty, tz = vx - vn * nx, vy - vn * ny, vz - vn * nz
    vt = math.sqrt(tx * tx + ty * ty + tz * tz)
    if vt <= mus * jn:
        scale = 0.0                                    # static friction holds
    else:
        scale = 1.0 - muk * jn / vt                    # kinetic friction (> 0 as μ_k ≤ μ_s)
    nvx = vn_new * nx + scale * tx
    nvy = vn_new * ny + scale * ty
    nvz = vn_new * nz + scale * tz
    return x0x + h * nvx, x0y + h * nvy, x0z + h * nvz, nvx, nvy, nvz


@njit(cache=True, nogil=True)
def apply_colliders(x, v, x0, v0, h, inv_mass, prm, flg):
    """Pole and floor contact after a substep of size h (s); x0, v0 (N,3) are the position (m)
    and velocity (m/s) at the start of the substep. See :func:`contact_response` and
    :mod:`.constraints`; each free particle by :func:`collide_particle` (the particles are
    independent: pole then floor per particle is the same as the pole on all, then the floor)."""
    if flg[F_POLE] == 0 and flg[F_FLOOR] == 0:
        return
    cp = collider_params(prm, flg)
    for i in range(x.shape[0]):
        if inv_mass[i] != 0.0:
            collide_particle(x, v, i, x0[i, 0], x0[i, 1], x0[i, 2], v0[i, 0], v0[i, 1], v0[i, 2], h, cp)


@njit(cache=True, nogil=True, inline="always")
def collider_params(prm, flg):
    """The colliders' parameters as one tuple for :func:`collide_particle` (read once per pass)."""
    return (flg[F_POLE] != 0, prm[P_POLE_EPS], prm[P_POLE_X], prm[P_POLE_X + 1], prm[P_POLE_E], prm[P_POLE_MUS],
            prm[P_POLE_MUK], prm[P_POLE_VTH], prm[P_POLE_PAPER] != 0.0, prm[P_POLE_K], prm[P_POLE_BETA],
            flg[F_FLOOR] != 0, prm[P_FLOOR_Z], prm[P_FLOOR_E], prm[P_FLOOR_MUS], prm[P_FLOOR_MUK], prm[P_FLOOR_VTH])


@njit(cache=True, nogil=True, inline="always")
def collide_particle(x, v, i, x0x, x0y, x0z, v0x, v0y, v0z, h, cp):
    """Pole, then floor, for the free particle i after a substep of size h (s)
    (:func:`collide_v` on its row of x and v)."""
    px, py, pz, vx, vy, vz = collide_v(x[i, 0], x[i, 1], x[i, 2], v[i, 0], v[i, 1], v[i, 2],
                                       x0x, x0y, x0z, v0x, v0y, v0z, h, cp)
    x[i, 0] = px
    x[i, 1] = py
    x[i, 2] = pz
    v[i, 0] = vx
    v[i, 1] = vy
    v[i, 2] = vz


@njit(cache=True, nogil=True, inline="always")
def collide_v(px, py, pz, vx, vy, vz, x0x, x0y, x0z, v0x, v0y, v0z, h, cp):
    """Pole, then floor, for a free particle at (px, py, pz) (m) with velocity (vx, vy, vz) (m/s)
    after a substep of size h (s); (x0x, x0y, x0z) and (v0x, v0y, v0z) its position and velocity at
    the substep's start; ``cp`` from :func:`collider_params`. Returns the corrected position and
    velocity (six numbers: the caller stores them once).

    Pole: the vertical axis through ``prm[P_POLE_X:+2]``; a particle at horizontal distance
    d < ε is in contact, n = its horizontal offset / d (paper eqs. 12–14 replaced by impact
    restitution and Coulomb friction, :func:`contact_response`); what is still inside after the
    response is projected onto d = ε. Floor: z < z₀ is in contact, n = +z, projected onto z = z₀.
    """
    (pole, eps, ax, ay, e, mus, muk, vth, paper, kk, bb, floor_, z0, fe, fmus, fmuk, fvth) = cp
    if pole:
        ox = px - ax
        oy = py - ay
        dist = math.sqrt(ox * ox + oy * oy)
        if not dist >= eps:                        # (NaN included, as a non-finite state is caught later)
            if dist > 1e-12:
                nx, ny = ox / dist, oy / dist
            else:
                nx, ny = 1.0, 0.0
            if paper:
                # paper eqs. 12–14 as printed: v_n = n(n·v), v_t = v − v_n, v ← k v_n + β v_t
                # (while approaching; paper-notes: then projected back to the surface)
                vn = vx * nx + vy * ny
                if vn < 0.0:
                    tx, ty, tz = vx - vn * nx, vy - vn * ny, vz
                    vx = kk * vn * nx + bb * tx
                    vy = kk * vn * ny + bb * ty
                    vz = bb * tz
            else:
                px, py, pz, vx, vy, vz = contact_response_v(vx, vy, vz, x0x, x0y, x0z, v0x, v0y, v0z, h,
                                                            nx, ny, 0.0, e, mus, muk, vth)
            ox = px - ax                               # what is still inside: onto the surface
            oy = py - ay
            dist = math.sqrt(ox * ox + oy * oy)
            if dist < eps:
                if dist > 1e-12:
                    nx, ny = ox / dist, oy / dist
                px = ax + eps * nx
                py = ay + eps * ny
    if floor_ and not pz >= z0:
        px, py, pz, vx, vy, vz = contact_response_v(vx, vy, vz, x0x, x0y, x0z, v0x, v0y, v0z, h,
                                                    0.0, 0.0, 1.0, fe, fmus, fmuk, fvth)
        if pz < z0:
            pz = z0
    return px, py, pz, vx, vy, vz


@njit(cache=True, nogil=True)
def pole_edges(x, v, sp_idx, inv_mass, prm, flg):
    """Springs against the pole (``pole: {edges: true}``), after :func:`apply_colliders`: a spring
    (a, b) whose closest point p = a + t(b − a) to the axis lies inside the pole radius ε by δ is
    pushed out along the horizontal normal n at p, the ends moved by (1 − t) λ n and t λ n with
    λ = δ / ((1 − t)² + t²) (so p moves by δ: the projection of an edge–point constraint, as in
    position-based cloth), pinned ends staying put; the ends' inward normal velocity is removed.
    With a coarse cloth (5 cm springs on a 2 cm pole) particles alone let the cloth pass through."""
    if flg[F_POLE_EDGES] == 0 or flg[F_POLE] == 0 or flg[F_MODEL] != MODEL_SPRINGS:
        return
    eps = prm[P_POLE_EPS]
    ax, ay = prm[P_POLE_X], prm[P_POLE_X + 1]
    for s in range(sp_idx.shape[0]):
        a, b = sp_idx[s, 0], sp_idx[s, 1]
        pax, pay = x[a, 0] - ax, x[a, 1] - ay
        dx, dy = x[b, 0] - x[a, 0], x[b, 1] - x[a, 1]
        l2 = dx * dx + dy * dy
        if l2 <= 1e-24:
            continue
        t = -(pax * dx + pay * dy) / l2
        if t <= 0.0 or t >= 1.0:
            continue                                  # an end is closest: the particle collider's case
        px, py = pax + t * dx, pay + t * dy
        r = math.sqrt(px * px + py * py)
        if r >= eps:
            continue
        if r > 1e-12:
            nx, ny = px / r, py / r
        else:
            nn = math.sqrt(l2)
            nx, ny = -dy / nn, dx / nn
        wa = (1.0 - t) if inv_mass[a] != 0.0 else 0.0
        wb = t if inv_mass[b] != 0.0 else 0.0
        den = wa * wa + wb * wb
        if den == 0.0:
            continue
        lam = (eps - r) / den
        x[a, 0] += wa * lam * nx
        x[a, 1] += wa * lam * ny
        x[b, 0] += wb * lam * nx
        x[b, 1] += wb * lam * ny
        for i in (a, b):
            vn = v[i, 0] * nx + v[i, 1] * ny
            if vn < 0.0 and inv_mass[i] != 0.0:
                v[i, 0] -= vn * nx
                v[i, 1] -= vn * ny


@njit(cache=True, nogil=True)
def check_state(x, X, dmax, prm):
    """S_OK, S_NONFINITE if any coordinate is NaN/Inf, S_UNBOUNDED if |x − X| > dmax.

    Also stores max|x − X| in ``prm[P_DISP]`` (for the contact broad phase).
    """
    d2max = dmax * dmax
    big = 0.0
    for i in range(x.shape[0]):
        dx = x[i, 0] - X[i, 0]
        dy = x[i, 1] - X[i, 1]
        dz = x[i, 2] - X[i, 2]
        d2 = dx * dx + dy * dy + dz * dz
        if not (d2 == d2) or d2 == math.inf:
            return S_NONFINITE
        if d2 > d2max:
            return S_UNBOUNDED
        big = max(big, d2)
    prm[P_DISP] = math.sqrt(big)
    return S_OK


@njit(cache=True, nogil=True)
def step_explicit(method, n_steps, n_sub, h, xv, cst, X, mm, m_idx, m_par, b_idx, b_w, aero, faces, ct_v, ct_q, flist,
                  prm, flg, scratch):
    """Advance ``n_steps`` steps of ``n_sub`` substeps of size ``h`` (s) in place.

    ``xv`` is (2,N,3): positions (m) and velocities (m/s); ``cst`` the contact state
    (:mod:`.contact`); ``mm`` is (2,N): masses (kg) and inverse masses (0 for pinned); m_idx,
    m_par the elastic model's arrays; b_idx, b_w, aero the bending stencils and the gust table
    (:func:`surface_forces`); ct_v, ct_q, flist the contact's vertex, quadrature and
    candidate-face arrays. ``prm[P_FOUT:P_FOUT+3]`` receives the probe force averaged over the
    last step's substeps (N). ``scratch`` is (8,N,3) work space: RK4 stages in rows 0–5 (rows 0
    and 1, x₀ and v₀, hold the state at the substep start for forward Euler and RK4: the colliders
    read them; symplectic Euler applies each particle's colliders inside its update, x₀ and v₀ in
    registers), forces in row 6, and with ``flg[F_SLOW]`` the slow forces (bending, aero) of the
    step's start in row 7, added to every substep's forces (multirate: the springs that need the
    substeps are stepped with them, the slow forces at dt; Tuckerman, Berne & Martyna 1992). Few, packed arguments keep the call overhead low (numba unboxes each
    array argument on every call). Each substep: forces, the integrator's update, colliders,
    then the probe's constraint. Returns (status, steps completed).
    """
    x = xv[0]
    v = xv[1]
    mass = mm[0]
    inv_mass = mm[1]
    f = scratch[6]
    probe_out = prm[P_FOUT:P_FOUT + 3]
    n = x.shape[0]
    slow = flg[F_SLOW] != 0
    fs = scratch[7]
    colliders = flg[F_POLE] != 0 or flg[F_FLOOR] != 0
    cp = collider_params(prm, flg)
    # nothing moves x after the symplectic update and nothing reads the displacement (no collider,
    # probe off): the state check of :func:`check_state` is done once per call, inside the last
    # substep's update loop of its last step (one pass less per step). A divergence is then found
    # at the end of the call instead of the step it began, and the body is restored exactly as
    # before: Simulation.step ends a call at every snapshot (≤ SNAPSHOT_EVERY steps), a snapshot is
    # kept only after its call's check passed, and a non-finite state stays non-finite (NaN and Inf
    # propagate through the forces and the update: fastmath keeps no finite-math assumption) while
    # a body ten sizes away does not come back within a call; P_DISP holds the call's last state,
    # which is all the probe's broad phase reads. A 1 kHz node calls one step at a time: every step
    # is checked there.
    fused = method == M_SYMPLECTIC and not colliders and flg[F_PROBE] == 0
    d2max = prm[P_DMAX] * prm[P_DMAX]
    probe = flg[F_PROBE] != 0
    springs = flg[F_MODEL] == MODEL_SPRINGS
    navier = flg[F_MODEL] == MODEL_NAVIER
    # prm[P_TIME] is read by the aero load only: set every substep where it is evaluated every
    # substep, else once per step (the slow forces set it at the step's start) to the value the
    # last substep would leave (the same numbers: a keyframe's prm does not change)
    substep_clock = flg[F_AERO] != 0 and not slow
    if not probe and n_steps > 0:                # the proxy's state without a probe, once per call
        contact_pass(x, v, X, inv_mass, faces, ct_v, ct_q, flist, cst, prm, flg, h)
    x0c = scratch[0]
    v0c = scratch[1]
    for s in range(n_steps):
        ax, ay, az = 0.0, 0.0, 0.0
        st = S_OK
        big = 0.0
        if slow:
            prm[P_TIME] = (prm[P_STEP] + s) * (n_sub * h)
            fs[:, :] = 0.0
            surface_forces(x, v, fs, b_idx, b_w, aero, faces, prm, flg)
        for sub in range(n_sub):
            if substep_clock:
                prm[P_TIME] = (prm[P_STEP] + s) * (n_sub * h) + sub * h
            if colliders and method == M_FORWARD:    # state at the substep start, for the colliders
                for i in range(n):                   # (symplectic keeps it in registers, RK4 in rows 0–1)
                    for k in range(3):
                        x0c[i, k] = x[i, k]
                        v0c[i, k] = v[i, k]
            if method == M_SYMPLECTIC:               # paper eqs. 9–11: v += a h; x += v_new h
                # total_forces' components called from here (the same calls in the same order):
                # each call level passes every array again, measured 4 % of the flag's step
                point_forces(x, v, f, mass, prm, flg)
                if springs:
                    spring_forces(x, v, f, m_idx, m_par)
                elif navier:                         # called directly: through elastic_forces' dispatch
                    navier_forces(x, f, X, m_idx, m_par, prm[P_MU], prm[P_LM])  # the sphere's step was 4 % slower
                else:
                    elastic_forces(x, f, X, m_idx, m_par, prm, flg)
                if not slow:
                    surface_forces(x, v, f, b_idx, b_w, aero, faces, prm, flg)
                if colliders:
                    # one pass: v ← v + h m⁻¹ (f + f_slow); x ← x + h v; then each free particle's
                    # colliders (:func:`collide_particle`), its substep start held in registers
                    for i in range(n):
                        him = h * inv_mass[i]
                        x0x, x0y, x0z = x[i, 0], x[i, 1], x[i, 2]
                        v0x, v0y, v0z = v[i, 0], v[i, 1], v[i, 2]
                        if slow:
                            vx = v0x + him * (f[i, 0] + fs[i, 0])
                            vy = v0y + him * (f[i, 1] + fs[i, 1])
                            vz = v0z + him * (f[i, 2] + fs[i, 2])
                        else:
                            vx = v0x + him * f[i, 0]
                            vy = v0y + him * f[i, 1]
                            vz = v0z + him * f[i, 2]
                        px = x0x + h * vx
                        py = x0y + h * vy
                        pz = x0z + h * vz
                        if inv_mass[i] != 0.0:
                            px, py, pz, vx, vy, vz = collide_v(px, py, pz, vx, vy, vz, x0x, x0y, x0z,
                                                               v0x, v0y, v0z, h, cp)
                        v[i, 0] = vx
                        v[i, 1] = vy
                        v[i, 2] = vz
                        x[i, 0] = px
                        x[i, 1] = py
                        x[i, 2] = pz
                elif fused and sub == n_sub - 1 and s == n_steps - 1:
                    # the update with the state check of the call's last step (see above)
                    for i in range(n):
                        him = h * inv_mass[i]
                        d2 = 0.0
                        for k in range(3):
                            fk = f[i, k] + fs[i, k] if slow else f[i, k]
                            vk = v[i, k] + him * fk
                            v[i, k] = vk
                            xk = x[i, k] + h * vk
                            x[i, k] = xk
                            dk = xk - X[i, k]
                            d2 += dk * dk
                        if st == S_OK:                 # as check_state: the first bad vertex decides
                            if not (d2 == d2) or d2 == math.inf:
                                st = S_NONFINITE
                            elif d2 > d2max:
                                st = S_UNBOUNDED
                            elif d2 > big:
                                big = d2
                else:
                    for i in range(n):
                        him = h * inv_mass[i]
                        for k in range(3):
                            fk = f[i, k] + fs[i, k] if slow else f[i, k]
                            vk = v[i, k] + him * fk
                            v[i, k] = vk
                            x[i, k] += h * vk
            elif method == M_FORWARD:                # x += v_old h; v += a h
                total_forces(x, v, f, X, mass, m_idx, m_par, b_idx, b_w, aero, faces, prm, flg)
                if slow:
                    f += fs
                for i in range(n):
                    im = inv_mass[i]
                    for k in range(3):
                        x[i, k] += h * v[i, k]
                        v[i, k] += h * f[i, k] * im
            else:                                    # classical RK4 on (x, v)
                x0 = scratch[0]
                v0 = scratch[1]
                xs = scratch[2]
                vs = scratch[3]
                kx = scratch[4]
                kv = scratch[5]
                x0[:, :] = x
                v0[:, :] = v
                kx[:, :] = 0.0
                kv[:, :] = 0.0
                xs[:, :] = x
                vs[:, :] = v
                for stage in range(4):
                    total_forces(xs, vs, f, X, mass, m_idx, m_par, b_idx, b_w, aero, faces, prm, flg)
                    if slow:
                        f += fs
                    wgt = 1.0 if (stage == 0 or stage == 3) else 2.0
                    frac = 0.5 if stage < 2 else 1.0
                    for i in range(n):
                        im = inv_mass[i]
                        for k in range(3):
                            a = f[i, k] * im
                            kx[i, k] += wgt * vs[i, k]
                            kv[i, k] += wgt * a
                            if stage < 3:
                                nvk = v0[i, k] + frac * h * a
                                xs[i, k] = x0[i, k] + frac * h * vs[i, k]
                                vs[i, k] = nvk
                for i in range(n):
                    for k in range(3):
                        x[i, k] = x0[i, k] + h / 6.0 * kx[i, k]
                        v[i, k] = v0[i, k] + h / 6.0 * kv[i, k]
            if colliders:
                if method != M_SYMPLECTIC:           # (symplectic: in its update loop)
                    apply_colliders(x, v, x0c, v0c, h, inv_mass, prm, flg)
                pole_edges(x, v, m_idx, inv_mass, prm, flg)
            if probe:
                px, py, pz = contact_pass(x, v, X, inv_mass, faces, ct_v, ct_q, flist, cst, prm, flg, h)
                ax += px
                ay += py
                az += pz
        if not substep_clock:                        # the clock as the last substep leaves it
            prm[P_TIME] = (prm[P_STEP] + s) * (n_sub * h) + (n_sub - 1) * h
        if fused:
            if s == n_steps - 1:
                if st != S_OK:
                    return st, s
                prm[P_DISP] = math.sqrt(big)
        else:
            st = check_state(x, X, prm[P_DMAX], prm)
            if st != S_OK:
                return st, s
        probe_out[0] = ax / n_sub
        probe_out[1] = ay / n_sub
        probe_out[2] = az / n_sub
    return S_OK, n_steps

PI_FLOOR = 1e-8   # smallest |component| of the normalised power-iteration vector


@njit(cache=True, nogil=True, fastmath=FAST)
def tangent_power_iteration(x, sp_idx, sp_par, b_idx, b_w, sqrt_inv_mass, z, y, iters):
    """Warm-started power iteration for λ_max of M^-1/2 K_t(x) M^-1/2 on the free dofs (1/s²).

    K_t is the current tangent stiffness of the springs (paper eqs. 4–5 differentiated at x):
    per spring with direction x̂, length L, rest length l, stiffness k (N/m),
    K_s = k [ x̂x̂ᵀ + r (I − x̂x̂ᵀ) ],  r = max(0, 1 − l/L)  (the geometric stiffness of a
    stretched spring; the compressive part is clamped at zero, Choi & Ko 2002, which can only
    lower eigenvalues, so dropping it keeps the estimate an upper-side one for the elastic part).
    The product is matrix-free: u = s_i z_i − s_j z_j, w = K_s u, y_i += s_i w, y_j −= s_j w,
    with s = √(1/m) (0 for pinned particles, so their dofs drop out). The symmetric form makes
    the Rayleigh quotient zᵀy/zᵀz a lower bound of λ_max that converges quadratically in the
    eigenvector error. Bending (``b_idx``, ``b_w``: the pairs of L = Σ_e w wᵀ, :mod:`.bending`;
    none: zero rows) adds its constant −K_b = L ⊗ I₃: y_i += s_i Σ_j L_ij s_j z_j.
    ``z`` (N,3) holds the previous eigenvector estimate on entry and the new
    one on exit; ``y`` (N,3) is work space. Returns the Rayleigh quotient of the last iterate.
    """
    n = x.shape[0]
    lam = 0.0
    for it in range(iters):
        zz = 0.0
        for i in range(n):
            s = sqrt_inv_mass[i]
            for k in range(3):
                if s == 0.0:
                    z[i, k] = 0.0
                zz += z[i, k] * z[i, k]
                y[i, k] = 0.0
        if zz == 0.0:
            for i in range(n):
                if sqrt_inv_mass[i] != 0.0:
                    z[i, 0] = 1.0 + 0.1 * (i % 7)
                    z[i, 1] = 0.5 - 0.05 * (i % 5)
                    z[i, 2] = 0.3 + 0.07 * (i % 3)
                    zz += z[i, 0] ** 2 + z[i, 1] ** 2 + z[i, 2] ** 2
            if zz == 0.0:
                return 0.0
        for s_ in range(sp_idx.shape[0]):
            i, j = sp_idx[s_, 0], sp_idx[s_, 1]
            si, sj = sqrt_inv_mass[i], sqrt_inv_mass[j]
            dx = x[i, 0] - x[j, 0]
            dy = x[i, 1] - x[j, 1]
            dz = x[i, 2] - x[j, 2]
            L = math.sqrt(dx * dx + dy * dy + dz * dz)
            ks = sp_par[s_, 1]
            ux = si * z[i, 0] - sj * z[j, 0]
            uy = si * z[i, 1] - sj * z[j, 1]
            uz = si * z[i, 2] - sj * z[j, 2]
            if L < 1e-12:               # coincident ends: direction undefined, bound by k I
                wx, wy, wz = ks * ux, ks * uy, ks * uz
            else:
                hx, hy, hz = dx / L, dy / L, dz / L
                r = 1.0 - sp_par[s_, 0] / L
                if r < 0.0:
                    r = 0.0
                p = (1.0 - r) * (hx * ux + hy * uy + hz * uz)
                wx = ks * (p * hx + r * ux)
                wy = ks * (p * hy + r * uy)
                wz = ks * (p * hz + r * uz)
            y[i, 0] += si * wx
            y[i, 1] += si * wy
            y[i, 2] += si * wz
            y[j, 0] -= sj * wx
            y[j, 1] -= sj * wy
            y[j, 2] -= sj * wz
        k = 0                                    # bending: y_i += s_i Σ_j L_ij s_j z_j
        nb = b_idx.shape[0]
        while k < nb:
            i = b_idx[k, 0]
            qx = 0.0
            qy = 0.0
            qz = 0.0
            while k < nb and b_idx[k, 0] == i:
                j = b_idx[k, 1]
                c = b_w[k, 0] * sqrt_inv_mass[j]
                qx += c * z[j, 0]
                qy += c * z[j, 1]
                qz += c * z[j, 2]
                k += 1
            si = sqrt_inv_mass[i]
            y[i, 0] += si * qx
            y[i, 1] += si * qy
            y[i, 2] += si * qz
        zy = 0.0
        yy = 0.0
        for i in range(n):
            for k in range(3):
                zy += z[i, k] * y[i, k]
                yy += y[i, k] * y[i, k]
        lam = zy / zz
        if yy == 0.0:
            return 0.0
        inv = 1.0 / math.sqrt(yy)
        for i in range(n):
            for k in range(3):
                zk = y[i, k] * inv
                # keep every component ≥ PI_FLOOR: no denormals (a planar cloth's out-of-plane
                # part decays geometrically), and a mode that becomes the stiffest later is
                # never absent from the warm start
                if -PI_FLOOR < zk < PI_FLOOR:
                    zk = -PI_FLOOR if zk < 0.0 else PI_FLOOR
                z[i, k] = zk
    return lam
