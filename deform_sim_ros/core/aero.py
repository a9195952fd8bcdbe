"""Wind on a surface: the aerodynamic load of each face, from the wind relative to the face, with
seeded gusts (``forces: [{aero: {...}}]``).

Per face f (vertices i, j, k; area A, unit normal n̂ at the current positions), with the wind
w(t) = W + u(t) (mean W plus gust u, m/s) and the face's velocity v_f = (v_i + v_j + v_k)/3,
the relative wind r = w − v_f splits into its normal part r_n = (r·n̂) n̂ and its part along the
face r_t = r − r_n:

    pressure   F_n = ½ ρ C_n A (r·n̂)|r·n̂| n̂               (N; quasi-steady flat plate)
    friction   F_t = ½ ρ C_t A |r_t| r_t                    (N; skin friction along the face)

each shared equally by the face's three vertices (ρ the air density kg/m³; C_n ≈ 1.2 for a flat
plate across the flow, Hoerner, *Fluid-Dynamic Drag*, 1965, ch. 3; C_t the friction coefficient
of both sides together). The load is orientation-aware, unlike the paper's per-particle drag
(eq. 8, ``drag``): a sheet edge-on to the wind feels friction only, a sheet across it the full
pressure, and the force follows the sheet's motion through r.

Gusts: each component u_k is a stationary Gaussian process with standard deviation
σ_k = I_k |W| (I_k the turbulence intensity) and the Ornstein–Uhlenbeck autocorrelation
σ_k² exp(−|τ|/T) (T the time scale, s): its spectrum 2σ²T/(1 + (ωT)²). It is synthesised once,
seeded (numpy's PCG64 with ``seed``), by filtering white noise in the frequency domain over a
periodic table of :data:`GUST_PERIOD_S` sampled every min(T/8, 10 ms), and read by linear
interpolation at the simulation time. The gust is therefore a pure function of (seed, time): a
rewound, restored or re-simulated run sees the same wind, and the state carries nothing for it.
The gust is uniform over the body (its scale, |W|·T ≈ metres, exceeds a flag's size).
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit

GUST_PERIOD_S = 300.0    # s: the gust table repeats after this


def gust_table(intensity, time_scale: float, mean_speed: float, seed: int, period: float = GUST_PERIOD_S):
    """(N+1, 3) gust velocities u (m/s) on a periodic grid (the last row repeats the first) and the
    grid step Δ (s). Each column has exactly the standard deviation σ_k = I_k·|W|; zero columns
    where I_k = 0."""
    dt = min(time_scale / 8.0, 0.01)
    n = int(math.ceil(period / dt))
    rng = np.random.default_rng(seed)
    omega = 2.0 * math.pi * np.fft.rfftfreq(n, dt)
    shape = np.sqrt(2.0 * time_scale / (1.0 + (omega * time_scale) ** 2))
    out = np.zeros((n + 1, 3))
    for k in range(3):
        sigma = float(intensity[k]) * float(mean_speed)
        if sigma <= 0.0:
            continue
        u = np.fft.irfft(np.fft.rfft(rng.standard_normal(n)) * shape, n)
        u -= u.mean()
        out[:n, k] = u * (sigma / u.std())
    out[n] = out[0]
    return np.ascontiguousarray(out), dt


def gust_at(table, dt, t):
    """u(t) (3,) m/s by linear interpolation in the periodic table (numpy; the kernel inlines it)."""
    n = table.shape[0] - 1
    s = (t / dt) % n
    i = int(s)
    a = s - i
    return (1.0 - a) * table[i] + a * table[i + 1]


@njit(cache=True, nogil=True, fastmath={"nsz", "arcp", "contract", "afn", "reassoc"})
def aero_forces(x, v, f, faces, table, t, gdt, wx0, wy0, wz0, qn, qt):
    """f += the per-face pressure and friction (N) of the relative wind (see the module).
    ``table`` (N+1,3), ``gdt`` its step (s), ``t`` the time (s); (wx0, wy0, wz0) the mean wind
    (m/s); qn = ½ρC_n, qt = ½ρC_t (kg/m³)."""
    ng = table.shape[0] - 1
    s = t / gdt
    s = s - math.floor(s / ng) * ng
    i0 = int(s)
    if i0 >= ng:
        i0 = ng - 1
    a = s - i0
    wx = wx0 + (1.0 - a) * table[i0, 0] + a * table[i0 + 1, 0]
    wy = wy0 + (1.0 - a) * table[i0, 1] + a * table[i0 + 1, 1]
    wz = wz0 + (1.0 - a) * table[i0, 2] + a * table[i0 + 1, 2]
    third = 1.0 / 3.0
    for k in range(faces.shape[0]):
        i, j, l = faces[k, 0], faces[k, 1], faces[k, 2]
        ax, ay, az = x[j, 0] - x[i, 0], x[j, 1] - x[i, 1], x[j, 2] - x[i, 2]
        bx, by, bz = x[l, 0] - x[i, 0], x[l, 1] - x[i, 1], x[l, 2] - x[i, 2]
        nx, ny, nz = ay * bz - az * by, az * bx - ax * bz, ax * by - ay * bx     # |n| = 2A
        n2 = nx * nx + ny * ny + nz * nz
        if n2 < 1e-30:
            continue
        nn = math.sqrt(n2)
        area = 0.5 * nn
        ux, uy, uz = nx / nn, ny / nn, nz / nn
        rx = wx - (v[i, 0] + v[j, 0] + v[l, 0]) * third
        ry = wy - (v[i, 1] + v[j, 1] + v[l, 1]) * third
        rz = wz - (v[i, 2] + v[j, 2] + v[l, 2]) * third
        rn = rx * ux + ry * uy + rz * uz
        tx, ty, tz = rx - rn * ux, ry - rn * uy, rz - rn * uz
        rt = math.sqrt(tx * tx + ty * ty + tz * tz)
        pn = qn * area * rn * abs(rn) * third
        pt = qt * area * rt * third
        fx = pn * ux + pt * tx
        fy = pn * uy + pt * ty
        fz = pn * uz + pt * tz
        f[i, 0] += fx
        f[i, 1] += fy
        f[i, 2] += fz
        f[j, 0] += fx
        f[j, 1] += fy
        f[j, 2] += fz
        f[l, 0] += fx
        f[l, 1] += fy
        f[l, 2] += fz


def damping_rate(aero, vertex_area, mass, free) -> float:
    """A conservative linearised damping rate (1/s) of the aero load for the stability bound: per
    face ∂F/∂v of ½ρC A |r| r is at most ρ C A |r| (the quadratic's 2·½), shared over its three
    vertices and felt by each through its velocity's third, so a vertex's rate is at most
    ρ max(C_n, C_t) |r| A_i / m_i with A_i its vertex area; |r| is taken as the strongest expected
    wind, |W| (1 + 3 max I_k)."""
    if not np.any(free):
        return 0.0
    W = float(np.linalg.norm(aero.wind))
    speed = W + 3.0 * W * float(max(aero.gust_intensity))
    c = aero.density * max(aero.normal_coefficient, aero.friction_coefficient)
    return float(np.max(c * speed * np.asarray(vertex_area)[free] / np.asarray(mass)[free]))
