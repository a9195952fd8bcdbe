"""Keyframes: everything a :class:`~.simulation.Simulation` needs to continue bit for bit.

A keyframe is a mapping of names to flat float64 arrays (ROS-free; the bag layer packs it into a
``std_msgs/Float64MultiArray``, deform_sim_ros/bag/session.py). :func:`take` copies the state of
a running simulation; :func:`restore` puts it into another simulation built from the same scene,
after which both step to identical positions, velocities and probe forces (``==`` on floats,
test/test_keyframes.py).

The state that decides the future is more than x and v (the model/data split of MuJoCo, with
the data written out in full):

- ``x``, ``v`` (N·3, m and m/s) — or, for a reduced model, ``modal`` (2·R: z, ż) and its last
  patch load (``patch_idx``, ``patch_f``, ``patch_e``), from which x and v are derived;
- ``probe`` (3, N: last probe force), ``contact`` (the proxy's state, core/contact.py C_*),
  ``flist`` (the proxy's cached candidate faces, valid while contact[C_LIST_N] ≥ 0);
- ``prm`` and ``flg``: the kernel's parameter and flag vectors, which hold the applied probe
  centre, its radius and whether it is present (set_probe), and the broad-phase bound P_DISP;
- ``meta``: step count, substeps (the adaptive bound changes them), the counters of the
  snapshot, energy-guard and adaptive-bound schedules, the energy guard's reference and the
  adaptive bound's estimates;
- ``pi_z``, ``pi_y``: the warm start of the adaptive bound's power iteration (mass-spring
  bodies with an explicit method); ``iw0``, ``iw6``: implicit Euler's warm start;
- ``good_*``: the last good state that a divergence restores — only when the next step would
  not replace it anyway (a keyframe taken when :func:`due` is true needs none: sim_node takes
  them then, so they carry half the bytes).
"""
from __future__ import annotations

import math

import numpy as np

VERSION = 2
META_FIELDS = ("version", "steps", "substeps", "since_snapshot", "guard_set", "since_adapt",
               "guard_e_a", "guard_w_a", "guard_t_a", "omega_tangent", "omega_elastic",
               "omega_max", "dt_bound", "has_good")


class KeyframeError(ValueError):
    """A keyframe that does not fit the simulation it is restored into (names what and why)."""


def due(sim) -> bool:
    """True when the next ``step()`` replaces the last good state by the current one (a snapshot
    is due): a keyframe taken now need not carry the good state."""
    from .simulation import SNAPSHOT_EVERY
    return sim._since_snapshot >= SNAPSHOT_EVERY


def _state_arrays(st, prefix: str, out: dict) -> None:
    if st.modal is not None:
        out[prefix + "modal"] = st.modal.ravel().copy()
        if st.patch is not None:
            idx, fvec, e_res = st.patch
            out[prefix + "patch_idx"] = np.asarray(idx, dtype=np.float64).copy()
            out[prefix + "patch_f"] = np.asarray(fvec, dtype=np.float64).ravel().copy()
            out[prefix + "patch_e"] = np.array([float(e_res)])
    else:
        out[prefix + "x"] = st.x.ravel().copy()
        out[prefix + "v"] = st.v.ravel().copy()
    out[prefix + "probe"] = np.asarray(st.probe, dtype=np.float64).copy()
    out[prefix + "contact"] = st.contact.copy()
    out[prefix + "steps"] = np.array([float(st.steps)])


def take(sim) -> dict:
    """A keyframe of ``sim`` now (copies; cheap enough for the physics thread: a few memcpy)."""
    g = sim._guard          # the divergence guard's anchor (core/guard.py): its verdicts depend on it
    has_good = not due(sim)
    meta = [VERSION, sim._state.steps, sim.substeps, sim._since_snapshot, g is not None,
            sim._since_adapt, g.e_a if g else 0.0, g.w_a if g else 0.0, g.t_a if g else 0.0,
            math.nan if sim.omega_tangent is None else sim.omega_tangent, sim.omega_elastic,
            sim.omega_max, sim.dt_bound, has_good]
    kf = {"meta": np.array(meta, dtype=np.float64)}
    _state_arrays(sim._state, "", kf)
    kf["prm"] = sim._prm.copy()
    kf["flg"] = sim._flg.astype(np.float64)
    kf["flist"] = sim._flist.astype(np.float64)
    if sim.adaptive_bound:
        kf["pi_z"] = sim._pi_z.ravel().copy()
        kf["pi_y"] = sim._pi_y.ravel().copy()
    if sim._implicit is not None:
        kf["iw0"] = sim._implicit._iw[0].ravel().copy()
        kf["iw6"] = sim._implicit._iw[6].ravel().copy()
    if has_good:
        _state_arrays(sim._good, "good_", kf)
    return kf


def _load_state(st, kf: dict, prefix: str, shape, what: str) -> None:
    def get(name, n=None):
        if prefix + name not in kf:
            raise KeyframeError(f"keyframe: no {prefix + name!r} section; allowed: a keyframe of {what}")
        a = np.asarray(kf[prefix + name], dtype=np.float64)
        if n is not None and a.size != n:
            raise KeyframeError(f"keyframe {prefix + name}: {a.size} values; allowed: {n} ({what})")
        return a

    if st.modal is not None:
        st.modal[...] = get("modal", st.modal.size).reshape(st.modal.shape)
        if prefix + "patch_idx" in kf:
            idx = get("patch_idx").astype(np.int64)
            st.patch = (idx.astype(np.int32) if idx.size else idx, get("patch_f", 3 * idx.size).reshape(-1, 3),
                        float(get("patch_e", 1)[0]))
        else:
            st.patch = None
    else:
        n = int(np.prod(shape))
        st.x[...] = get("x", n).reshape(shape)
        st.v[...] = get("v", n).reshape(shape)
    st.probe[...] = get("probe", 3)
    st.contact[...] = get("contact", st.contact.size)
    st.steps = int(get("steps", 1)[0])


def restore(sim, kf: dict) -> None:
    """Put keyframe ``kf`` (from :func:`take` on a simulation of the same scene) into ``sim``.

    KeyframeError when a section is missing or its size does not fit this simulation (another
    scene, level or model)."""
    what = f"scene {sim.scene.name!r} ({len(sim._X)} vertices)"
    meta = np.asarray(kf.get("meta", ()), dtype=np.float64)
    if meta.size != len(META_FIELDS) or int(meta[0]) != VERSION:
        raise KeyframeError(f"keyframe meta: {meta.size} values (version {meta[0] if meta.size else '?'}); "
                            f"allowed: {len(META_FIELDS)} values {','.join(META_FIELDS)} of version {VERSION}")
    m = dict(zip(META_FIELDS, meta.tolist()))
    for name, arr in (("prm", sim._prm), ("flg", sim._flg), ("flist", sim._flist)):
        a = np.asarray(kf.get(name, ()), dtype=np.float64)
        if a.size != arr.size:
            raise KeyframeError(f"keyframe {name}: {a.size} values; allowed: {arr.size} ({what})")
    if ("pi_z" in kf) != bool(sim.adaptive_bound) or ("iw0" in kf) != (sim._implicit is not None):
        raise KeyframeError(f"keyframe: integrator state {sorted(k for k in kf if k in ('pi_z', 'iw0'))} does not "
                            f"fit {what} with {sim.method}")
    _load_state(sim._state, kf, "", sim._X.shape, what)
    sim._prm[...] = np.asarray(kf["prm"], dtype=np.float64)
    sim._flg[...] = np.asarray(kf["flg"]).astype(np.int64)
    sim._flist[...] = np.asarray(kf["flist"]).astype(np.int32)
    n_sub = int(m["substeps"])
    if n_sub != sim.substeps:
        sim.substeps = n_sub
        sim.h = sim.dt / n_sub
        sim._kernel_tail = (sim.substeps, sim.h) + sim._kernel_tail[2:]
        sim._set_adapt_every()
    sim._since_snapshot = int(m["since_snapshot"])
    sim._since_adapt = int(m["since_adapt"])
    if m["guard_set"] and sim._guard is not None:
        sim._guard.e_a, sim._guard.w_a, sim._guard.t_a = m["guard_e_a"], m["guard_w_a"], m["guard_t_a"]
    sim.omega_tangent = None if math.isnan(m["omega_tangent"]) else m["omega_tangent"]
    sim.omega_elastic, sim.omega_max, sim.dt_bound = m["omega_elastic"], m["omega_max"], m["dt_bound"]
    if sim.adaptive_bound:
        n = sim._pi_z.size
        for name, arr in (("pi_z", sim._pi_z), ("pi_y", sim._pi_y)):
            a = np.asarray(kf[name], dtype=np.float64)
            if a.size != n:
                raise KeyframeError(f"keyframe {name}: {a.size} values; allowed: {n} ({what})")
            arr[...] = a.reshape(arr.shape)
    if sim._implicit is not None:
        iw = sim._implicit._iw
        for row, name in ((0, "iw0"), (6, "iw6")):
            a = np.asarray(kf[name], dtype=np.float64)
            if a.size != iw[row].size:
                raise KeyframeError(f"keyframe {name}: {a.size} values; allowed: {iw[row].size} ({what})")
            iw[row] = a.reshape(iw[row].shape)
    if m["has_good"]:
        _load_state(sim._good, kf, "good_", sim._X.shape, what)
    else:
        sim._good = sim._state.copy()       # the next step() snapshots the current state anyway
    if hasattr(sim, "_x_step"):
        sim._x_step = -1                    # reduced: x, v are derived again on demand
