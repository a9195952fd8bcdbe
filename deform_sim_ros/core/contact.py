"""Probe contact: a spherical tool rendered through a proxy (god-object), with no penalty constant.

The paper names manipulator–body collision and the interaction force as future work. A penalty
force k_c·depth makes the force depend on k_c and on the mesh, and a tool driven inside the body
(teleport, restart in contact) is met by an unbounded push. We render the tool the way haptics
does (Zilles & Salisbury 1995; Ruspini et al. 1997): the device goes where it likes, a *proxy*
stays on the body's surface, and the body is deformed by the proxy, never by the device.
The force is the reaction of a *constraint* (a Lagrange multiplier, Position Based Dynamics
style: Müller et al. 2007; XPBD compliance, Macklin et al. 2016), so no stiffness sets it.

**Proxy kinematics (closed bodies: sphere, FEM bodies, closed mesh files).** The proxy's foot s
is a point of the *rest* surface (small-displacement contact, as the linear models are) found
the god-object way: when contact starts, the closest rest-surface point to the device centre c;
while in contact, the closest point, among the faces near the previous foot, to the device's
projection on the tangent plane at the foot (the foot follows the device's motion along the
surface; the closest point to c itself is on the far side once c is past a sphere's centre, and
the foot slid there: docs/contact.md), moved at most v_max·h per substep. A device whose centre
is off the tool's reach of the foot and outside the rest body (out of the far side, teleported
away) releases the proxy; the next substep meets the body afresh where the device is. n is the rest normal at s, interpolated from vertex normals (continuous
while sliding). The device's depth is δ_dev = r − (c − X_s)·n (m, r the tool radius). The
proxy's depth δ follows min(δ_dev, δ_max) with bounded speed v_max (m/s) and acceleration
a_max (m/s²), so a teleport or a node restarted in contact is pressed in over tens of
milliseconds instead of one step (no force spike), while withdrawal is immediate.
δ_max is the tool's radius ("pressed to the probe's full radius"); deeper devices feel δ_max.

**The constraint (closed bodies).** The proxy presses the surface with a Hertz-shaped pressure
p(ρ) ∝ √(1 − ρ²/a²) over the patch of radius a = max(a_H, a_min) around s, a_H = √(R_eff δ)
the Hertz contact radius (R_eff = (1/r + κ_s)⁻¹, κ_s the rest surface's curvature at s),
a_min = ``PATCH_EDGES`` mean rest edge lengths (the patch always spans several elements,
so the force does not feel the triangles). The pressure is sampled by a fixed quadrature on
every face of the patch and lumped to the vertices with the barycentric weights G_i
(Σ G_i = 1). Its total F is the multiplier of the unilateral constraint

    C(x) = Σ_i G_i (X_i − x_i)·n − T ≥ 0,   T = 0.8 δ · a_H / a                     (m)

i.e. the pressure-weighted mean indentation equals that of Hertz's contact: under Hertz's
pressure a half-space's surface takes the tool's shape, whose pressure-weighted mean
indentation is δ − ⟨ρ²⟩/(2R_eff) = 0.8 δ; when the mesh cannot resolve a_H (a = a_min > a_H),
the weighted-mean compliance of a half-space under a patch of radius a scales as 1/a, hence the
factor a_H/a (no material constant enters). Each substep, after the free update,
Δλ = −C/(Σ_i G_i² / m_i + α̃) when C < 0, x_i ← x_i − n G_i Δλ/m_i, v_i ← v_i − n G_i Δλ/(m_i h)
(α̃ = 1/(k_t h²) for a tool of stiffness k_t N/m, 0 for a rigid tool), and the body pushes
the tool with F = n Δλ/h² (N). Pinned vertices are the mount: the patch's weights are on the
free vertices only, renormalised, and T is scaled by their share φ of the patch (kept on all of
them, the free ones had to indent T/φ). A touch starts the constraint at the body's own surface
(T + o, o = min(C, 0) relaxing to 0 at rate ω), so a patch springing back is not slammed. At rest the multiplier is the elastic force holding the patch
in, whatever the masses, the step or any constant.

**Open bodies (cloth).** The proxy is a sphere of radius r whose centre p follows the device at
bounded speed v_max (it jumps only when nothing of the body is near the path); every face whose
closest point q to p lies inside the sphere is projected out along (q − p)/|q − p| (two-sided,
the side the proxy came from), with the same barycentric mass weighting and the same reaction
F = −Σ dir·Δλ/h².

The compiled kernels are :func:`closed_contact` and :func:`open_contact`, run by
:func:`.kernels.contact_pass` after every substep of every integrator.
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit

# --- contact state vector (float64, part of the simulation State) ------------------------------
C_ACTIVE = 0      # 1 while the proxy presses the body
C_FACE = 1        # closed: face of the foot
C_BARY = 2        # closed: barycentric coordinates of the foot (3)
C_FOOT = 5        # closed: rest position of the foot (3), m;  open: proxy centre (3), m
C_DEPTH = 8       # closed: proxy depth δ, m
C_DVEL = 9        # closed: dδ/dt, m/s
C_TARGET = 10     # closed: last depth target, m (its rate feeds the speed limiter)
C_HAS_PROXY = 11  # open: the proxy centre is initialised
C_NORMAL = 12     # closed: contact normal n (3)
C_MODE = 15       # closed: 0 tracking the device, 1 re-acquiring it after a jump
C_LAST = 16       # closed: the device's last centre while out of contact (3), m (NaN: none)
C_LIST_C = 19     # closed: centre of the cached candidate-face list (3), m
C_LIST_R = 22     # closed: radius it covers, m
C_LIST_N = 23     # closed: faces in it (−1: none cached)
C_IN_C = 24       # closed: device centre at the last inside/outside test (3), m
C_IN_R = 27       # closed: radius around it within which that answer holds, m (−1: none)
C_INSIDE = 28     # closed: 1 if that centre was inside the rest body
C_WORK = 29       # work done by the tool on the body since rest, J (the guard's energy budget)
C_TPREV = 30      # closed: last substep's constraint target T, m (its rise is the tool's work)
C_FADE = 31       # recovery after a divergence: fraction of the press left (1 → 0), 0 = none
C_FADE_D = 32     # closed: the proxy depth when the fade began, m
C_OFF = 33        # closed: offset of the constraint from T (≤ 0, m): the body's own surface at the touch
C_FRESH = 34      # closed: 1 until the first substep that presses after a release
C_REFF = 35       # open: the proxy's radius now (m): grows back to r at v_max after a start inside
C_SIZE = 36

PATCH_EDGES = 1.5      # a_min in mean rest edge lengths (measured choice: README, "Probe contact")
HERTZ_MEAN = 0.8       # pressure-weighted mean indentation / δ under Hertz's pressure


def quadrature(order: int = 4) -> np.ndarray:
    """(order², 4) barycentric points and weights (sum 1): centroids of a uniform subdivision."""
    pts = []
    for i in range(order):
        for j in range(order - i):
            pts.append(((i + 1 / 3) / order, (j + 1 / 3) / order))
            if i + j < order - 1:
                pts.append(((i + 2 / 3) / order, (j + 2 / 3) / order))
    q = np.array([[1.0 - a - b, a, b, 1.0 / order ** 2] for a, b in pts])
    return q


def vertex_normals_curvature(X: np.ndarray, faces: np.ndarray, edges: np.ndarray) -> np.ndarray:
    """(N,6): area-weighted unit vertex normals (3), mean curvature κ (1/m), a zero column
    (the kernel's scratch for the patch weights, kept zero between calls) and a column of ones
    (1 for a free vertex: the caller zeroes it for pinned ones; the patch presses free ones only).

    κ_i = mean over neighbours j of (n_i − n_j)·(X_i − X_j)/|X_i − X_j|² (1/R on a sphere of
    radius R, positive where convex)."""
    n = len(X)
    a, b, c = X[faces[:, 0]], X[faces[:, 1]], X[faces[:, 2]]
    fn = np.cross(b - a, c - a)
    vn = np.zeros((n, 3))
    for k in range(3):
        np.add.at(vn, faces[:, k], fn)
    norm = np.linalg.norm(vn, axis=1)
    vn = np.divide(vn, norm[:, None], out=np.zeros_like(vn), where=norm[:, None] > 0)
    kap = np.zeros(n)
    cnt = np.zeros(n)
    if len(edges):
        i, j = edges[:, 0], edges[:, 1]
        e = X[i] - X[j]
        val = np.einsum("ij,ij->i", vn[i] - vn[j], e) / np.maximum(np.einsum("ij,ij->i", e, e), 1e-300)
        np.add.at(kap, i, val)
        np.add.at(kap, j, val)
        np.add.at(cnt, i, 1)
        np.add.at(cnt, j, 1)
    kap = np.divide(kap, cnt, out=np.zeros(n), where=cnt > 0)
    out = np.zeros((n, 6))
    out[:, 0:3] = vn
    out[:, 3] = kap
    out[:, 5] = 1.0
    return out


@njit(cache=True, nogil=True)
def closest_on_triangle(p0, p1, p2, px, py, pz):
    """Closest point on triangle (a, b, c) to point p (Ericson, RTCD §5.1.5).

    Arguments are a, b, c as 3-arrays and p as scalars. Returns barycentric (u, v, w) of the
    closest point q = u·a + v·b + w·c.
    """
    abx, aby, abz = p1[0] - p0[0], p1[1] - p0[1], p1[2] - p0[2]
    acx, acy, acz = p2[0] - p0[0], p2[1] - p0[1], p2[2] - p0[2]
    apx, apy, apz = px - p0[0], py - p0[1], pz - p0[2]
    d1 = abx * apx + aby * apy + abz * apz
    d2 = acx * apx + acy * apy + acz * apz
    if d1 <= 0.0 and d2 <= 0.0:
        return 1.0, 0.0, 0.0
    bpx, bpy, bpz = px - p1[0], py - p1[1], pz - p1[2]
    d3 = abx * bpx + aby * bpy + abz * bpz
    d4 = acx * bpx + acy * bpy + acz * bpz
    if d3 >= 0.0 and d4 <= d3:
        return 0.0, 1.0, 0.0
    vc = d1 * d4 - d3 * d2
    if vc <= 0.0 and d1 >= 0.0 and d3 <= 0.0:
        t = d1 / (d1 - d3)
        return 1.0 - t, t, 0.0
    cpx, cpy, cpz = px - p2[0], py - p2[1], pz - p2[2]
    d5 = abx * cpx + aby * cpy + abz * cpz
    d6 = acx * cpx + acy * cpy + acz * cpz
    if d6 >= 0.0 and d5 <= d6:
        return 0.0, 0.0, 1.0
    vb = d5 * d2 - d1 * d6
    if vb <= 0.0 and d2 >= 0.0 and d6 <= 0.0:
        t = d2 / (d2 - d6)
        return 1.0 - t, 0.0, t
    va = d3 * d6 - d5 * d4
    if va <= 0.0 and (d4 - d3) >= 0.0 and (d5 - d6) >= 0.0:
        t = (d4 - d3) / ((d4 - d3) + (d5 - d6))
        return 0.0, 1.0 - t, t
    denom = 1.0 / (va + vb + vc)
    vv = vb * denom
    ww = vc * denom
    return 1.0 - vv - ww, vv, ww


@njit(cache=True, nogil=True)
def _mark_near(X, near, px, py, pz, reach):
    """near[i] ← |X_i − p| ≤ reach; returns whether any is."""
    r2 = reach * reach
    anyn = False
    for i in range(X.shape[0]):
        d2 = (X[i, 0] - px) ** 2 + (X[i, 1] - py) ** 2 + (X[i, 2] - pz) ** 2
        near[i] = d2 <= r2
        anyn |= near[i]
    return anyn


@njit(cache=True, nogil=True)
def _face_list(X, faces, flist, cst, px, py, pz, need, margin):
    """Faces with a vertex within ``need`` of p (m), from a cache rebuilt (radius need + margin)
    only when p has moved out of it: the contact costs O(patch), not O(body), per substep."""
    n_cached = int(cst[C_LIST_N])
    if n_cached >= 0:
        dc = math.sqrt((px - cst[C_LIST_C]) ** 2 + (py - cst[C_LIST_C + 1]) ** 2 + (pz - cst[C_LIST_C + 2]) ** 2)
        if dc + need <= cst[C_LIST_R]:
            return n_cached
    rad = need + margin
    near = np.empty(X.shape[0], dtype=np.bool_)
    _mark_near(X, near, px, py, pz, rad)
    nf = 0
    for t in range(faces.shape[0]):
        if near[faces[t, 0]] or near[faces[t, 1]] or near[faces[t, 2]]:
            flist[nf] = t
            nf += 1
    cst[C_LIST_C] = px
    cst[C_LIST_C + 1] = py
    cst[C_LIST_C + 2] = pz
    cst[C_LIST_R] = rad
    cst[C_LIST_N] = nf
    return nf


@njit(cache=True, nogil=True)
def _closest_on_list(X, faces, flist, nf, px, py, pz, ox, oy, oz, lim):
    """Closest point to p of the listed faces that have a vertex within ``lim`` of o:
    (face, u, v, w, distance²); face −1 if none."""
    best, bt, bu, bv, bw = math.inf, -1, 0.0, 0.0, 0.0
    lim2 = lim * lim
    for k in range(nf):
        t = flist[k]
        ia, ib, ic = faces[t, 0], faces[t, 1], faces[t, 2]
        if ((X[ia, 0] - ox) ** 2 + (X[ia, 1] - oy) ** 2 + (X[ia, 2] - oz) ** 2 > lim2
                and (X[ib, 0] - ox) ** 2 + (X[ib, 1] - oy) ** 2 + (X[ib, 2] - oz) ** 2 > lim2
                and (X[ic, 0] - ox) ** 2 + (X[ic, 1] - oy) ** 2 + (X[ic, 2] - oz) ** 2 > lim2):
            continue
        u, v, w = closest_on_triangle(X[ia], X[ib], X[ic], px, py, pz)
        dx = u * X[ia, 0] + v * X[ib, 0] + w * X[ic, 0] - px
        dy = u * X[ia, 1] + v * X[ib, 1] + w * X[ic, 1] - py
        dz = u * X[ia, 2] + v * X[ib, 2] + w * X[ic, 2] - pz
        d2 = dx * dx + dy * dy + dz * dz
        if d2 < best:
            best, bt, bu, bv, bw = d2, t, u, v, w
    return bt, bu, bv, bw, best


@njit(cache=True, nogil=True)
def _inside_rest_body(X, faces, cst, px, py, pz, l_max):
    """Whether p lies inside the closed rest surface (parity of the crossings of the ray from p
    along +x; its origin nudged off the axes by 1e-9 of the body so that it meets no edge or
    vertex exactly). The answer is cached in ``cst`` with the radius d_v − l_max around p (d_v
    the distance to the nearest surface vertex: no surface point is closer), within which it
    cannot change: O(F) once, then O(1) while the device stays in that ball."""
    if cst[C_IN_R] >= 0.0:
        dc2 = (px - cst[C_IN_C]) ** 2 + (py - cst[C_IN_C + 1]) ** 2 + (pz - cst[C_IN_C + 2]) ** 2
        if dc2 < cst[C_IN_R] * cst[C_IN_R]:
            return cst[C_INSIDE] != 0.0
    qy = py + 1.234567e-9 * (1.0 + abs(py))
    qz = pz + 2.718281e-9 * (1.0 + abs(pz))
    crossings = 0
    dv2 = math.inf
    for t in range(faces.shape[0]):
        ia, ib, ic = faces[t, 0], faces[t, 1], faces[t, 2]
        for j in (ia, ib, ic):
            d2 = (X[j, 0] - px) ** 2 + (X[j, 1] - py) ** 2 + (X[j, 2] - pz) ** 2
            if d2 < dv2:
                dv2 = d2
        ya, yb, yc = X[ia, 1] - qy, X[ib, 1] - qy, X[ic, 1] - qy
        if (ya > 0.0 and yb > 0.0 and yc > 0.0) or (ya < 0.0 and yb < 0.0 and yc < 0.0):
            continue
        za, zb, zc = X[ia, 2] - qz, X[ib, 2] - qz, X[ic, 2] - qz
        if (za > 0.0 and zb > 0.0 and zc > 0.0) or (za < 0.0 and zb < 0.0 and zc < 0.0):
            continue
        # 2-D barycentrics of (qy, qz) in the face's (y, z) projection
        w0 = yb * zc - yc * zb
        w1 = yc * za - ya * zc
        w2 = ya * zb - yb * za
        if not ((w0 >= 0.0 and w1 >= 0.0 and w2 >= 0.0) or (w0 <= 0.0 and w1 <= 0.0 and w2 <= 0.0)):
            continue
        den = w0 + w1 + w2
        if den == 0.0:
            continue
        xh = (w0 * X[ia, 0] + w1 * X[ib, 0] + w2 * X[ic, 0]) / den
        if xh > px:
            crossings += 1
    inside = (crossings & 1) == 1
    cst[C_IN_C], cst[C_IN_C + 1], cst[C_IN_C + 2] = px, py, pz
    cst[C_IN_R] = math.sqrt(dv2) - l_max
    cst[C_INSIDE] = 1.0 if inside else 0.0
    return inside


@njit(cache=True, nogil=True)
def _set_foot(X, faces, ct_v, cst, t, u, v, w):
    ia, ib, ic = faces[t, 0], faces[t, 1], faces[t, 2]
    cst[C_FACE] = t
    cst[C_BARY] = u
    cst[C_BARY + 1] = v
    cst[C_BARY + 2] = w
    for k in range(3):
        cst[C_FOOT + k] = u * X[ia, k] + v * X[ib, k] + w * X[ic, k]
    nx = u * ct_v[ia, 0] + v * ct_v[ib, 0] + w * ct_v[ic, 0]
    ny = u * ct_v[ia, 1] + v * ct_v[ib, 1] + w * ct_v[ic, 1]
    nz = u * ct_v[ia, 2] + v * ct_v[ib, 2] + w * ct_v[ic, 2]
    nn = math.sqrt(nx * nx + ny * ny + nz * nz)
    if nn <= 0.0:
        nx, ny, nz, nn = 0.0, 0.0, 1.0, 1.0
    cst[C_NORMAL] = nx / nn
    cst[C_NORMAL + 1] = ny / nn
    cst[C_NORMAL + 2] = nz / nn


@njit(cache=True, nogil=True)
def closed_patch(X, faces, ct_v, ct_q, flist, cst, c, r, vmax, wacq, dmax, a_min, l_max, bbox, h):
    """The proxy's geometry for one substep on a closed body (see the module docstring): the
    foot, normal and depth (kept in ``cst``) and the Hertz patch, without touching the body.

    ``c`` (3,) is the device's tool centre (m), r its radius (m), vmax (m/s), wacq (1/s), dmax
    (m) the proxy limits, a_min (m) the least patch radius, l_max the longest rest edge (m), bbox
    (6,) the rest bounding box, flist (F,) int32 the cached candidate faces. Returns
    ``(nt, target, wsum, touched)``: the patch's nt vertices ``touched[:nt]`` with their
    unnormalised weights in ``ct_v[:, 4]`` (G_i = ct_v[i, 4]/wsum; the caller zeroes them), and
    the constraint's target T (m); nt = 0 when the proxy does not press.
    """
    empty = np.zeros(0, dtype=np.int32)
    cx, cy, cz = c[0], c[1], c[2]
    step = vmax * h
    a_bound = max(math.sqrt(2.0 * r * dmax), a_min)
    margin = l_max + 4.0 * step
    # ---- foot: where the proxy meets the rest surface (god-object: never jumps through)
    if cst[C_ACTIVE] == 0.0:
        g = r + l_max                   # within an edge of touching, the foot is tracked: a device-side
        # local model knows the tangent plane before the touch (Simulation.contact_info)
        if not (bbox[0] - g < cx < bbox[3] + g and bbox[1] - g < cy < bbox[4] + g and bbox[2] - g < cz < bbox[5] + g):
            cst[C_LAST], cst[C_LAST + 1], cst[C_LAST + 2] = cx, cy, cz
            return 0, 0.0, 1.0, empty
        nf = _face_list(X, faces, flist, cst, cx, cy, cz, r + l_max, margin)
        if nf > 0:
            t, u, w1, w2, d2 = _closest_on_list(X, faces, flist, nf, cx, cy, cz, cx, cy, cz, math.inf)
        else:
            # no face within reach inside the box: the device is deep inside (teleported, or a
            # node restarted in contact); the proxy meets the surface where the device came from
            qx, qy, qz = cx, cy, cz
            if cst[C_LAST] == cst[C_LAST]:
                qx, qy, qz = cst[C_LAST], cst[C_LAST + 1], cst[C_LAST + 2]
            for k in range(faces.shape[0]):              # every face, once (the cache is redone)
                flist[k] = k
            t, u, w1, w2, d2 = _closest_on_list(X, faces, flist, faces.shape[0], qx, qy, qz, qx, qy, qz, math.inf)
            cst[C_LIST_N] = -1.0
        if t < 0:
            return 0, 0.0, 1.0, empty
        _set_foot(X, faces, ct_v, cst, t, u, w1, w2)
        ddev = r - ((cx - cst[C_FOOT]) * cst[C_NORMAL] + (cy - cst[C_FOOT + 1]) * cst[C_NORMAL + 1]
                    + (cz - cst[C_FOOT + 2]) * cst[C_NORMAL + 2])
        if ddev <= 0.0:
            cst[C_LAST], cst[C_LAST + 1], cst[C_LAST + 2] = cx, cy, cz
            return 0, 0.0, 1.0, empty
        cst[C_ACTIVE] = 1.0
        cst[C_DEPTH] = 0.0
        cst[C_DVEL] = 0.0
        cst[C_TARGET] = 0.0
        cst[C_MODE] = 0.0
        cst[C_TPREV] = 0.0
    else:
        fx0, fy0, fz0 = cst[C_FOOT], cst[C_FOOT + 1], cst[C_FOOT + 2]
        n0x, n0y, n0z = cst[C_NORMAL], cst[C_NORMAL + 1], cst[C_NORMAL + 2]
        # a device whose centre is off the tool's reach of the foot may have left the body (out of
        # the far side, teleported away): once its centre is outside the rest body the proxy lets
        # go, and the next substep meets the body afresh where the device now is (if it touches)
        if (cx - fx0) ** 2 + (cy - fy0) ** 2 + (cz - fz0) ** 2 > (r + l_max) ** 2:
            if not _inside_rest_body(X, faces, cst, cx, cy, cz, l_max):
                cst[C_ACTIVE] = 0.0
                cst[C_DEPTH] = 0.0
                cst[C_DVEL] = 0.0
                cst[C_MODE] = 0.0
                cst[C_TPREV] = 0.0
                cst[C_LAST], cst[C_LAST + 1], cst[C_LAST + 2] = cx, cy, cz
                return 0, 0.0, 1.0, empty
        # the foot follows the device's motion *along* the surface: the closest surface point to
        # the device's projection on the tangent plane at the foot, not to the device itself.
        # (The closest point to a device pushed past a sphere's centre is on the far side: the
        # foot used to slide there, onto the anchored cap, and the body broke.)
        hn = (cx - fx0) * n0x + (cy - fy0) * n0y + (cz - fz0) * n0z
        ptx, pty, ptz = cx - hn * n0x, cy - hn * n0y, cz - hn * n0z
        nf = _face_list(X, faces, flist, cst, fx0, fy0, fz0, max(2.0 * l_max + step, a_bound + l_max), margin)
        lim = 2.0 * l_max + step
        t, u, w1, w2, d2 = _closest_on_list(X, faces, flist, nf, ptx, pty, ptz, fx0, fy0, fz0, lim)
        if t >= 0:
            ia, ib, ic = faces[t, 0], faces[t, 1], faces[t, 2]
            tx = u * X[ia, 0] + w1 * X[ib, 0] + w2 * X[ic, 0]
            ty = u * X[ia, 1] + w1 * X[ib, 1] + w2 * X[ic, 1]
            tz = u * X[ia, 2] + w1 * X[ib, 2] + w2 * X[ic, 2]
            dist = math.sqrt((tx - fx0) ** 2 + (ty - fy0) ** 2 + (tz - fz0) ** 2)
            if dist > step:                   # the proxy slides at bounded speed
                sc = step / dist
                t, u, w1, w2, d2 = _closest_on_list(X, faces, flist, nf, fx0 + sc * (tx - fx0),
                                                    fy0 + sc * (ty - fy0), fz0 + sc * (tz - fz0), fx0, fy0, fz0, lim)
            _set_foot(X, faces, ct_v, cst, t, u, w1, w2)
    nx, ny, nz = cst[C_NORMAL], cst[C_NORMAL + 1], cst[C_NORMAL + 2]
    sx, sy, sz = cst[C_FOOT], cst[C_FOOT + 1], cst[C_FOOT + 2]
    ft = int(cst[C_FACE])
    ia, ib, ic = faces[ft, 0], faces[ft, 1], faces[ft, 2]
    bu, bv, bw = cst[C_BARY], cst[C_BARY + 1], cst[C_BARY + 2]
    kap = bu * ct_v[ia, 3] + bv * ct_v[ib, 3] + bw * ct_v[ic, 3]
    # the smooth surface lies (κ/2) Σ_k b_k |X_k − X_s|² outside the flat face at the foot (exact
    # for a paraboloid): the depth is taken from it, so a face centre and a vertex are alike
    sag = 0.0
    for jj, bb in ((ia, bu), (ib, bv), (ic, bw)):
        sag += bb * ((X[jj, 0] - sx) ** 2 + (X[jj, 1] - sy) ** 2 + (X[jj, 2] - sz) ** 2)
    sag *= 0.5 * kap
    ddev = r - ((cx - sx) * nx + (cy - sy) * ny + (cz - sz) * nz) + sag
    # ---- proxy depth: equal to the device's (≤ δ_max) while it moves in slower than v_max;
    # a jump is re-acquired along a critically damped approach (rate ω), withdrawal is immediate
    tgt = min(max(ddev, 0.0), dmax)
    if cst[C_FADE] > 0.0:                     # a recovery lets go of the press over 1/ω
        cst[C_FADE] = max(cst[C_FADE] - h * wacq, 0.0)
        tgt = min(tgt, cst[C_FADE_D] * cst[C_FADE])
        if cst[C_FADE] == 0.0:
            cst[C_ACTIVE] = 0.0
            cst[C_DEPTH] = 0.0
            cst[C_DVEL] = 0.0
            cst[C_TPREV] = 0.0
            return 0, 0.0, 1.0, empty
    de = cst[C_DEPTH]
    if tgt <= de:
        de = tgt
        cst[C_DVEL] = 0.0
        cst[C_MODE] = 0.0
    elif cst[C_MODE] == 0.0 and tgt - de <= vmax * h:
        cst[C_DVEL] = (tgt - de) / h
        de = tgt
    else:
        cst[C_MODE] = 1.0
        dv = cst[C_DVEL] + h * (wacq * wacq * (tgt - de) - 2.0 * wacq * cst[C_DVEL])
        de = min(de + h * dv, tgt)
        cst[C_DVEL] = dv
        if tgt - de <= 1e-3 * dmax or tgt - de <= h * abs(dv):
            cst[C_MODE] = 0.0                 # caught up: track again (the rest is < 1 µm-ish)
    cst[C_TARGET] = tgt
    cst[C_DEPTH] = de
    if de <= 0.0:
        if ddev <= 0.0:
            cst[C_ACTIVE] = 0.0
        cst[C_TPREV] = 0.0
        return 0, 0.0, 1.0, empty
    # ---- the patch: Hertz-shaped pressure over radius a, lumped to vertices (G, scratch col 4)
    kap = max(kap, -0.5 / r)
    reff = 1.0 / (1.0 / r + kap)
    a_h = math.sqrt(reff * de)
    a = max(a_h, a_min)
    target = HERTZ_MEAN * de * a_h / a
    nf = _face_list(X, faces, flist, cst, sx, sy, sz, max(2.0 * l_max + step, a_bound + l_max), margin)
    touched = np.empty(3 * nf, dtype=np.int32)
    nt = 0
    wsum = 0.0
    wfree = 0.0
    inv_a2 = 1.0 / (a * a)
    for kf in range(nf):
        t = flist[kf]
        ja, jb, jc = faces[t, 0], faces[t, 1], faces[t, 2]
        # only faces with a vertex within a + l_max of the foot can hold a sample inside the patch
        reach2 = (a + l_max) ** 2
        if ((X[ja, 0] - sx) ** 2 + (X[ja, 1] - sy) ** 2 + (X[ja, 2] - sz) ** 2 > reach2
                and (X[jb, 0] - sx) ** 2 + (X[jb, 1] - sy) ** 2 + (X[jb, 2] - sz) ** 2 > reach2
                and (X[jc, 0] - sx) ** 2 + (X[jc, 1] - sy) ** 2 + (X[jc, 2] - sz) ** 2 > reach2):
            continue
        e1x, e1y, e1z = X[jb, 0] - X[ja, 0], X[jb, 1] - X[ja, 1], X[jb, 2] - X[ja, 2]
        e2x, e2y, e2z = X[jc, 0] - X[ja, 0], X[jc, 1] - X[ja, 1], X[jc, 2] - X[ja, 2]
        fnx = e1y * e2z - e1z * e2y
        fny = e1z * e2x - e1x * e2z
        fnz = e1x * e2y - e1y * e2x
        if fnx * nx + fny * ny + fnz * nz <= 0.0:
            continue                                   # a face turned away: the other side
        area = 0.5 * math.sqrt(fnx * fnx + fny * fny + fnz * fnz)
        for q in range(ct_q.shape[0]):
            b0, b1, b2 = ct_q[q, 0], ct_q[q, 1], ct_q[q, 2]
            rx = b0 * X[ja, 0] + b1 * X[jb, 0] + b2 * X[jc, 0] - sx
            ry = b0 * X[ja, 1] + b1 * X[jb, 1] + b2 * X[jc, 1] - sy
            rz = b0 * X[ja, 2] + b1 * X[jb, 2] + b2 * X[jc, 2] - sz
            hn = rx * nx + ry * ny + rz * nz
            s2 = (rx * rx + ry * ry + rz * rz - hn * hn) * inv_a2
            if s2 >= 1.0 or abs(hn) > a:
                continue
            wq = area * ct_q[q, 3] * math.sqrt(1.0 - s2)
            wsum += wq
            for jj, bb in ((ja, b0), (jb, b1), (jc, b2)):
                if ct_v[jj, 5] == 0.0:
                    continue                           # pinned: the mount carries its share
                if ct_v[jj, 4] == 0.0:
                    touched[nt] = jj
                    nt += 1
                ct_v[jj, 4] += wq * bb
                wfree += wq * bb
    if wfree <= 0.0 or wsum <= 0.0:
        for k in range(nt):
            ct_v[touched[k], 4] = 0.0
        cst[C_TPREV] = 0.0
        return 0, 0.0, 1.0, empty
    # Pins: the anchored part of the patch is the mount, which does not indent. The constraint
    # is put on the free vertices alone, with their weights renormalised (G_i = w_i / Σ_free w)
    # and the target scaled by the free fraction φ = Σ_free w / Σ w. Kept on all the vertices
    # (the old form, Σ_all G_i u_i = T), the free ones had to indent by T/φ: 0.4 m at φ = 0.01,
    # which inverted the tetrahedra at the cap's rim and blew the body up.
    target *= wfree / wsum
    return nt, target, wfree, touched


@njit(cache=True, nogil=True)
def closed_contact(x, v, X, inv_mass, faces, ct_v, ct_q, flist, cst, c, r, kt, vmax, wacq, dmax,
                   a_min, l_max, bbox, h):
    """One substep of the proxy contact on a closed body (see the module docstring).

    x, v (N,3) are updated in place; kt is the tool stiffness (N/m, 0 = rigid); the other
    arguments are :func:`closed_patch`'s. Returns the force (3-tuple, N) the body exerts on the
    tool in this substep.
    """
    nt, target, wsum, touched = closed_patch(X, faces, ct_v, ct_q, flist, cst, c, r, vmax, wacq, dmax,
                                             a_min, l_max, bbox, h)
    if nt == 0:
        cst[C_FRESH] = 1.0
        cst[C_OFF] = 0.0
        return 0.0, 0.0, 0.0
    nx, ny, nz = cst[C_NORMAL], cst[C_NORMAL + 1], cst[C_NORMAL + 2]
    # ---- constraint projection
    un = 0.0
    wm = 0.0
    for k in range(nt):
        i = touched[k]
        g = ct_v[i, 4] / wsum
        un += g * ((X[i, 0] - x[i, 0]) * nx + (X[i, 1] - x[i, 1]) * ny + (X[i, 2] - x[i, 2]) * nz)
        wm += g * g * inv_mass[i]
    # A touch meets the body where it is: a patch still bulging out (springing back from an
    # earlier press) is not slammed back to T in one substep (an impact m·Δu/h², 19 N measured)
    # but pushed from its own surface toward T with the re-acquisition's time constant 1/ω.
    if cst[C_FRESH] != 0.0:
        cst[C_FRESH] = 0.0
        cst[C_OFF] = min(un - target, 0.0)
    else:
        cst[C_OFF] *= max(1.0 - h * wacq, 0.0)
        if cst[C_OFF] > -1e-3 * dmax:
            cst[C_OFF] = 0.0
    target += cst[C_OFF]
    fx, fy, fz = 0.0, 0.0, 0.0
    viol = un - target
    if viol < 0.0 and wm > 0.0:
        alpha = 1.0 / (kt * h * h) if kt > 0.0 else 0.0
        dl = -viol / (wm + alpha)
        for k in range(nt):
            i = touched[k]
            s = (ct_v[i, 4] / wsum) * inv_mass[i] * dl
            x[i, 0] -= s * nx
            x[i, 1] -= s * ny
            x[i, 2] -= s * nz
            v[i, 0] -= s * nx / h
            v[i, 1] -= s * ny / h
            v[i, 2] -= s * nz / h
        fmag = dl / (h * h)
        fx, fy, fz = fmag * nx, fmag * ny, fmag * nz
        # the tool's work on the body: its force times the rise of the constrained indentation
        # (the patch is held at T, so it moves with T); a fall is the body pushing back (≤ 0,
        # left out: the budget is an upper bound on what came in)
        if target > cst[C_TPREV]:
            cst[C_WORK] += fmag * (target - cst[C_TPREV])
    cst[C_TPREV] = target
    for k in range(nt):
        ct_v[touched[k], 4] = 0.0
    return fx, fy, fz


@njit(cache=True, nogil=True)
def _segment_near(x, p, c, reach):
    """Whether any particle lies within ``reach`` of the segment p→c."""
    dx, dy, dz = c[0] - p[0], c[1] - p[1], c[2] - p[2]
    L2 = dx * dx + dy * dy + dz * dz
    r2 = reach * reach
    for i in range(x.shape[0]):
        wx, wy, wz = x[i, 0] - p[0], x[i, 1] - p[1], x[i, 2] - p[2]
        t = (wx * dx + wy * dy + wz * dz) / L2 if L2 > 0.0 else 0.0
        t = min(max(t, 0.0), 1.0)
        ex, ey, ez = wx - t * dx, wy - t * dy, wz - t * dz
        if ex * ex + ey * ey + ez * ez <= r2:
            return True
    return False


@njit(cache=True, nogil=True)
def open_contact(x, v, inv_mass, faces, cst, c, r, kt, vmax, l_max, h):
    """One substep of the proxy contact on an open body (cloth): see the module docstring.
    Returns the force (3-tuple, N) the body exerts on the tool in this substep."""
    n = x.shape[0]
    p = cst[C_FOOT:C_FOOT + 3]
    reach = r + 2.0 * l_max
    p0x, p0y, p0z = p[0], p[1], p[2]
    fresh = cst[C_HAS_PROXY] == 0.0
    if fresh:
        p[0], p[1], p[2] = c[0], c[1], c[2]
        cst[C_HAS_PROXY] = 1.0
    else:
        dx, dy, dz = c[0] - p[0], c[1] - p[1], c[2] - p[2]
        d = math.sqrt(dx * dx + dy * dy + dz * dz)
        step = vmax * h
        if d > step and _segment_near(x, p, c, reach):
            p[0] += dx * step / d
            p[1] += dy * step / d
            p[2] += dz * step / d
        else:
            p[0], p[1], p[2] = c[0], c[1], c[2]
    near = np.empty(n, dtype=np.bool_)
    r_prev = cst[C_REFF]
    if not _mark_near(x, near, p[0], p[1], p[2], reach):
        cst[C_ACTIVE] = 0.0
        cst[C_REFF] = r
        return 0.0, 0.0, 0.0
    # a proxy that starts in the cloth (a tool placed or teleported onto it) does not slam it out
    # in one substep (r/h = 20 m/s): its radius starts at the gap to the nearest face and grows
    # back to r at v_max, as a closed body's proxy presses in
    if fresh:
        r_prev = r
        for t in range(faces.shape[0]):
            ia, ib, ic = faces[t, 0], faces[t, 1], faces[t, 2]
            if near[ia] or near[ib] or near[ic]:
                u, w1, w2 = closest_on_triangle(x[ia], x[ib], x[ic], p[0], p[1], p[2])
                dq = math.sqrt((u * x[ia, 0] + w1 * x[ib, 0] + w2 * x[ic, 0] - p[0]) ** 2
                               + (u * x[ia, 1] + w1 * x[ib, 1] + w2 * x[ic, 1] - p[1]) ** 2
                               + (u * x[ia, 2] + w1 * x[ib, 2] + w2 * x[ic, 2] - p[2]) ** 2)
                r_prev = min(r_prev, dq)
        cst[C_REFF] = r_prev
    else:
        cst[C_REFF] = min(r, max(r_prev, 0.0) + vmax * h)
    r_full = r
    r = cst[C_REFF]
    alpha = 1.0 / (kt * h * h) if kt > 0.0 else 0.0
    fx, fy, fz = 0.0, 0.0, 0.0
    active = False
    for t in range(faces.shape[0]):
        ia, ib, ic = faces[t, 0], faces[t, 1], faces[t, 2]
        if not (near[ia] or near[ib] or near[ic]):
            continue
        u, w1, w2 = closest_on_triangle(x[ia], x[ib], x[ic], p[0], p[1], p[2])
        qx = u * x[ia, 0] + w1 * x[ib, 0] + w2 * x[ic, 0]
        qy = u * x[ia, 1] + w1 * x[ib, 1] + w2 * x[ic, 1]
        qz = u * x[ia, 2] + w1 * x[ib, 2] + w2 * x[ic, 2]
        dx, dy, dz = qx - p[0], qy - p[1], qz - p[2]
        dist = math.sqrt(dx * dx + dy * dy + dz * dz)
        if dist >= r:
            continue
        if dist > 1e-9 * r:
            ux, uy, uz = dx / dist, dy / dist, dz / dist
        else:                                        # on the sheet: push along its normal
            e1x, e1y, e1z = x[ib, 0] - x[ia, 0], x[ib, 1] - x[ia, 1], x[ib, 2] - x[ia, 2]
            e2x, e2y, e2z = x[ic, 0] - x[ia, 0], x[ic, 1] - x[ia, 1], x[ic, 2] - x[ia, 2]
            ux = e1y * e2z - e1z * e2y
            uy = e1z * e2x - e1x * e2z
            uz = e1x * e2y - e1y * e2x
            nn = math.sqrt(ux * ux + uy * uy + uz * uz)
            if nn <= 0.0:
                continue
            ux, uy, uz = ux / nn, uy / nn, uz / nn
        # pins: the face's pinned corners are the mount; the correction goes to the free ones
        # with their weights renormalised and the depth scaled by their share φ (as for closed
        # bodies: on all three, a free corner of weight w had to move (r − dist)/w)
        phi = 0.0
        for vi, wi in ((ia, u), (ib, w1), (ic, w2)):
            if inv_mass[vi] > 0.0:
                phi += wi
        if phi <= 0.0:
            continue
        wm = 0.0
        for vi, wi in ((ia, u), (ib, w1), (ic, w2)):
            wm += (wi / phi) ** 2 * inv_mass[vi]
        dl = phi * (r - dist) / (wm + alpha)
        for vi, wi in ((ia, u), (ib, w1), (ic, w2)):
            s = (wi / phi) * inv_mass[vi] * dl
            x[vi, 0] += s * ux
            x[vi, 1] += s * uy
            x[vi, 2] += s * uz
            v[vi, 0] += s * ux / h
            v[vi, 1] += s * uy / h
            v[vi, 2] += s * uz / h
        fmag = dl / (h * h)
        fx -= fmag * ux
        fy -= fmag * uy
        fz -= fmag * uz
        active = True
    # the tool's work on the cloth: −F·Δp, the force on the body times the proxy's motion
    if active and not fresh:
        wk = -(fx * (p[0] - p0x) + fy * (p[1] - p0y) + fz * (p[2] - p0z))
        wk += math.sqrt(fx * fx + fy * fy + fz * fz) * max(r - r_prev, 0.0)   # the radius growing
        if wk > 0.0:
            cst[C_WORK] += wk
    if r_full < 0.0:
        return 0.0, 0.0, 0.0
    cst[C_ACTIVE] = 1.0 if active else 0.0
    return fx, fy, fz
