"""What the operator's hand feels, measured on the device's own trace (ROS-free, numpy only).

A haptic loop is judged by the force at the handle, sample by sample, not by whether the handle
stays put: a loop can be "stable" in the velocity sense and still buzz, chatter or let the tool
fall through the surface before the force arrives. From one trace sampled at the device's rate
(times t (s), the force rendered at the handle f (N, (n, 3)), the tool's depth below the body's
rest surface δ (m, > 0 inside), the hand's target depth δ_t (m) and the observer's energy E (J)):

- ``ripple_rel``: over the *steady part of each hold* — stretches of ≥ ``HOLD_MIN_S`` where the
  target depth is constant (|dδ_t/dt| < ``HOLD_RATE``) and inside the body, their first
  ``HOLD_SETTLE_S`` dropped (the hand and the body settle) — the RMS residual of |f| about a
  quadratic fit, fitted on consecutive windows of ``FIT_WINDOW_S``, divided by the mean |f|
  there; the largest over the holds. (A quadratic per 0.3 s follows creep and a slow stroke;
  it does not follow a buzz above a few Hz.)
- ``max_step_n``: max |f(n) − f(n−1)| (vector norm, N) over the samples in contact (|f| > 0 or
  δ > 0 at either sample). A desktop device's force resolution is ~0.01 N; 0.1 N per 1 ms
  sample is felt as a tick.
- ``transparency_rel``: RMS(|f| − F_qs) / mean |f| over the samples in contact, F_qs the
  body's quasi-static force at the tool's depth and place (:func:`quasi_static_curve`, computed
  from the core, pressed at a few polar angles of a sphere and interpolated:
  :func:`reference_force` — sphere_fem is 19 % softer at 0.5 rad from its top than at the top,
  so one curve would charge a stroke with the body's own anisotropy): what the hand feels
  against what the body would push back with at rest there.
- ``pop_through_s``: the time (s) spent deeper than ``POP_DEPTH`` (2 mm) with
  |f| < ``POP_FRACTION`` (10 %) of F_qs(δ): the tool inside the body without its force.
- ``energy_min_j``: min E (J), the most energy the port has given back beyond what it took.

:func:`stable` combines them: a loop is stable when its run is valid (its start was not lost),
the energy it injected stays below ``ENERGY_TOL_J``, the hold's ripple below ``RIPPLE_MAX`` and
the force steps below ``STEP_MAX_N`` (the issue's goals — 3 %, 0.1 N — are stricter: they are
the quality targets, these the line between a loop that works and one that shakes).
"""
from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np
import numpy.typing as npt

HOLD_RATE = 1e-4        # m/s: a target depth changing slower than this is held
HOLD_MIN_S = 0.3        # s: shortest hold that counts
HOLD_SETTLE_S = 0.2     # s: dropped at the start of each hold
HOLD_DEPTH = 1e-3       # m: a hold counts inside the body, target this deep
FIT_WINDOW_S = 0.3      # s: window of each quadratic fit
POP_DEPTH = 2e-3        # m
POP_FRACTION = 0.1
ENERGY_TOL_J = 5e-3     # J: ≈ the energy of the bench press (body 0.4·F·δ = 1.8 mJ at 1.29 N, 3.5 mm; hand spring F²/2k_h = 4.2 mJ)
RIPPLE_MAX = 0.10
STEP_MAX_N = 0.5


@dataclass
class Feel:
    ripple_rel: float          # RMS residual / mean force over the steady holds (max over holds)
    max_step_n: float          # N
    transparency_rel: float    # RMS(|f| − F_qs(δ)) / mean |f|
    pop_through_s: float       # s
    energy_min_j: float        # J
    hold_s: float              # s of steady hold measured (0: none, ripple_rel is NaN)
    contact_s: float           # s in contact
    mean_force_n: float        # mean |f| in contact, N

    def as_dict(self) -> dict:
        return {k: (None if isinstance(v, float) and not math.isfinite(v) else v) for k, v in asdict(self).items()}


def _segments(mask: np.ndarray) -> list[tuple[int, int]]:
    """[start, stop) index ranges where ``mask`` is true."""
    m = np.concatenate(([False], mask.astype(bool), [False]))
    d = np.flatnonzero(np.diff(m.astype(np.int8)))
    return list(zip(d[0::2], d[1::2]))


def hold_segments(t: npt.ArrayLike, target_depth: npt.ArrayLike) -> list[tuple[int, int]]:
    """Index ranges [i, j) of the steady parts of the holds (module docstring)."""
    t = np.asarray(t, float)
    dt_ = np.asarray(target_depth, float)
    if len(t) < 3:
        return []
    rate = np.abs(np.gradient(dt_, t))
    out = []
    for i, j in _segments((rate < HOLD_RATE) & (dt_ > HOLD_DEPTH)):
        if t[j - 1] - t[i] < HOLD_MIN_S:
            continue
        i2 = int(np.searchsorted(t, t[i] + HOLD_SETTLE_S))
        if j - i2 >= 10:
            out.append((i2, j))
    return out


def ripple(t: npt.ArrayLike, fmag: npt.ArrayLike, segments) -> tuple[float, float]:
    """(max over segments of RMS residual about windowed quadratic fits / mean, total seconds)."""
    t = np.asarray(t, float)
    fmag = np.asarray(fmag, float)
    worst, total = float("nan"), 0.0
    for i, j in segments:
        res = []
        k = i
        while k < j:
            k2 = int(np.searchsorted(t, t[k] + FIT_WINDOW_S))
            k2 = j if j - k2 < 10 else min(k2, j)      # a short tail joins the last window
            tt, ff = t[k:k2] - t[k], fmag[k:k2]
            if len(tt) >= 4:
                c = np.polyfit(tt, ff, 2)
                res.append(ff - np.polyval(c, tt))
            k = k2
        if not res:
            continue
        r = np.concatenate(res)
        mean = float(np.mean(fmag[i:j]))
        total += float(t[j - 1] - t[i])
        val = float(np.sqrt(np.mean(r * r)) / mean) if mean > 0 else float("inf")
        worst = val if not math.isfinite(worst) else max(worst, val)
    return worst, total


def measure(t: npt.ArrayLike, force: npt.ArrayLike, depth: npt.ArrayLike, target_depth: npt.ArrayLike,
            reference: npt.ArrayLike, energy: npt.ArrayLike | None = None, f_max: float = math.inf) -> Feel:
    """The feel of one trace (module docstring). ``force`` (n, 3) N as rendered at the handle
    (saturated at ``f_max`` here, as the motors do); ``depth``, ``target_depth`` (n,) m;
    ``reference`` (n,) N the quasi-static force F_qs at each sample's tool position
    (:func:`reference_force`)."""
    t = np.asarray(t, float)
    f = np.asarray(force, float).reshape(len(t), 3)
    depth = np.asarray(depth, float)
    target_depth = np.asarray(target_depth, float)
    if not (len(depth) == len(target_depth) == len(t)):
        raise ValueError(f"trace: t, force, depth, target_depth need one row per sample; got "
                         f"{len(t)}, {len(f)}, {len(depth)}, {len(target_depth)}")
    fm = np.linalg.norm(f, axis=1)
    if math.isfinite(f_max):
        s = np.minimum(1.0, f_max / np.maximum(fm, 1e-300))
        f = f * s[:, None]
        fm = fm * s
    dt_ = np.diff(t, prepend=t[0] - (t[1] - t[0] if len(t) > 1 else 1e-3))
    qs = np.asarray(reference, float)
    if math.isfinite(f_max):
        qs = np.minimum(qs, f_max)              # the motors cannot render more: neither can the reference
    contact = (fm > 0.0) | (depth > 0.0)
    both = contact[1:] | contact[:-1]
    steps = np.linalg.norm(np.diff(f, axis=0), axis=1)
    max_step = float(np.max(steps[both])) if np.any(both) else 0.0
    mean_f = float(np.mean(fm[contact])) if np.any(contact) else 0.0
    if np.any(contact) and mean_f > 0:
        transparency = float(np.sqrt(np.mean((fm[contact] - qs[contact]) ** 2)) / mean_f)
    else:
        transparency = float("nan")
    pop = (depth > POP_DEPTH) & (fm < POP_FRACTION * qs)
    rip, hold_s = ripple(t, fm, hold_segments(t, target_depth))
    e_min = float(np.min(energy)) if energy is not None and len(energy) else float("nan")
    return Feel(ripple_rel=rip, max_step_n=max_step, transparency_rel=transparency,
                pop_through_s=float(np.sum(dt_[pop])), energy_min_j=min(e_min, 0.0) if math.isfinite(e_min) else e_min,
                hold_s=hold_s, contact_s=float(np.sum(dt_[contact])), mean_force_n=mean_f)


def stable(feel: Feel, valid: bool = True) -> bool:
    """Valid start, bounded energy injection, no chatter in the hold, no kicks (module docstring).
    An invalid run is never stable."""
    if not valid:
        return False
    e_ok = not math.isfinite(feel.energy_min_j) or feel.energy_min_j >= -ENERGY_TOL_J
    r_ok = not math.isfinite(feel.ripple_rel) or feel.ripple_rel <= RIPPLE_MAX
    return bool(e_ok and r_ok and feel.max_step_n <= STEP_MAX_N)


def reference_force(depth: npt.ArrayLike, angle: npt.ArrayLike, curves) -> np.ndarray:
    """F_qs at each sample: the quasi-static curves ``curves`` = [(angle (rad), depths (m),
    forces (N)), ...] (sorted by angle: :func:`quasi_static_curve` pressed at that polar angle)
    interpolated linearly in |angle| between them and in depth along each (0 above the surface)."""
    depth = np.maximum(np.asarray(depth, float), 0.0)
    a = np.abs(np.asarray(angle, float))
    angles = np.array([c[0] for c in curves], float)
    vals = np.stack([np.interp(depth, np.asarray(d, float), np.asarray(f, float), left=0.0) for _, d, f in curves])
    if len(curves) == 1:
        return vals[0]
    a = np.clip(a, angles[0], angles[-1])
    j = np.clip(np.searchsorted(angles, a) - 1, 0, len(angles) - 2)
    w = (a - angles[j]) / (angles[j + 1] - angles[j])
    cols = np.arange(len(depth))
    return (1 - w) * vals[j, cols] + w * vals[j + 1, cols]


def sphere_angle(x: npt.ArrayLike, center) -> np.ndarray:
    """Polar angle (rad) of ``x`` (n, 3) from +z about ``center``: where on the sphere the tool is."""
    d = np.asarray(x, float).reshape(-1, 3) - np.asarray(center, float)
    return np.arctan2(np.linalg.norm(d[:, :2], axis=1), d[:, 2])


def sphere_depth(x: npt.ArrayLike, center, radius: float, probe_radius: float) -> np.ndarray:
    """Depth (m, > 0 inside) of a spherical tool of radius ``probe_radius`` centred at ``x``
    (n, 3) below the rest surface of a sphere (``center``, ``radius``): r + R − |x − c|."""
    x = np.asarray(x, float).reshape(-1, 3)
    return radius + probe_radius - np.linalg.norm(x - np.asarray(center, float), axis=1)


def quasi_static_curve(scene, depths: npt.ArrayLike, direction=(0.0, 0.0, -1.0), approach_s: float = 0.15,
                       settle_s: float = 0.35, average_s: float = 0.1):
    """F_qs(δ): the force (N, magnitude) the body of ``scene`` (a Scene or a scene name / dict)
    exerts on its probe held at each depth δ (m, increasing) below the rest surface, pressed
    along ``direction`` from outside at the point of the bounding sphere that faces it: the tool
    is moved to each depth in ``approach_s`` (cosine-eased), held ``settle_s``, and the force
    averaged over the last ``average_s``. One simulation, depths in order (no unloading), from
    the core only. Returns (depths, forces)."""
    from ..core.simulation import Simulation

    sim = Simulation(scene)
    x0 = sim.rest_positions
    d = np.asarray(direction, float)
    d = d / np.linalg.norm(d)
    c = 0.5 * (x0.min(axis=0) + x0.max(axis=0))
    r_tool = float(sim.scene.contact.probe_radius)
    surf = float(np.max((x0 - c) @ (-d)))                 # rest surface's extent facing the tool
    h = sim.dt
    depths = np.asarray(depths, float)
    out = []
    prev = -0.002

    def centre(delta):
        return c - d * (surf + r_tool - delta)
    for delta in depths:
        n = max(int(round(approach_s / h)), 1)
        for k in range(n):
            s = 0.5 - 0.5 * math.cos(math.pi * (k + 1) / n)
            sim.set_probe(centre(prev + s * (delta - prev)))
            sim.step()
        acc = []
        for k in range(int(round(settle_s / h))):
            sim.step()
            if k * h >= settle_s - average_s:
                acc.append(float(np.linalg.norm(sim.probe_force)))
        out.append(float(np.mean(acc)) if acc else 0.0)
        prev = delta
    return depths, np.array(out)


QS_DEPTHS = tuple(np.arange(0.0, 10.5e-3, 1e-3))     # m: 0–10 mm (the tool's radius: the proxy's δ_max)
QS_ANGLES = (0.0, 0.25, 0.5)                          # rad from the top: the press and the stroke's arc


def sphere_curves(scene, angles=QS_ANGLES, depths=QS_DEPTHS) -> list:
    """[(angle, depths, forces)] for :func:`reference_force`: :func:`quasi_static_curve` pressed
    towards the centre at each polar angle (rad from +z, in the x–z plane)."""
    out = []
    for a in angles:
        d, f = quasi_static_curve(scene, depths, direction=(-math.sin(a), 0.0, -math.cos(a)))
        out.append((float(a), d, f))
    return out


def trace_feel(trace: np.ndarray, columns, center, radius: float, probe_radius: float, curves,
               f_max: float = math.inf) -> Feel:
    """:func:`measure` of a virtual_device trace (``TRACE_COLUMNS``) against a sphere's curves."""
    cols = list(columns)
    ix = [cols.index(c) for c in ("x", "y", "z")]
    it = [cols.index(c) for c in ("target_x", "target_y", "target_z")]
    iff = [cols.index(c) for c in ("f_x", "f_y", "f_z")]
    x = trace[:, ix]
    depth = sphere_depth(x, center, radius, probe_radius)
    ref = reference_force(depth, sphere_angle(x, center), curves)
    return measure(trace[:, cols.index("t")], trace[:, iff], depth,
                   sphere_depth(trace[:, it], center, radius, probe_radius), ref,
                   trace[:, cols.index("energy_j")], f_max=f_max)
