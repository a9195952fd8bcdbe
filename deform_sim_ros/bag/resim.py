"""Re-simulate a recorded session and compare the wrench it produces with the recorded one.

What the bag carries (sim_node, bag/session.py): the scene on ``deformable/scene`` (its YAML text
and hash; transient local, so a recorder started at any time has it) and state keyframes on
``deformable/keyframe``. resim takes the scene from the bag (``--scene`` overrides it and says
so if it differs; a bag without one falls back to metadata.yaml's custom_data ``scene`` with a
note, and with neither resim refuses, exit 2) and starts from the bag's first usable keyframe
(below), so a recording started at any time re-simulates exactly. The topics are found under the
bag's namespace (``--namespace``, or the one prefix under which the bag has ``probe/wrench``).
At every later keyframe the re-simulated state is compared with the recorded one (positions and
velocities, bit for bit); one after a reset of sim_node is loaded instead.

The first usable keyframe: the first one after which the bag holds every input. probe_applied
and time_anchor are transient local (depth 1000): a recorder that joins late receives their last
1000 messages, so the bag holds all of them from the stamp of its oldest one on (or all of them
when it received fewer than 1000 at once); a keyframe older than that is skipped.
Bags without keyframes (recorded before they existed) are re-simulated from rest, as before.

The determinism contract (docs/architecture.md): sim_node stamps `/probe/wrench` with the
simulated time of the step that produced it, t_k = t0 + k*dt, and publishes on
`/deformable/probe_applied` (PoseStamped, world) every probe centre it applies, stamped with the
t_k of the first step that used it. So: t0 = first wrench stamp - dt; each applied pose goes in
before step k = round((stamp - t0)/dt); after every step the simulation's probe_force is the
wrench of that step. With the same scene and integrator the sequence is reproduced exactly.
When sim_node re-anchored its stamps to ROS time (it fell behind: honest time, nodes/sim_node.py),
the grid jumps; its `/deformable/time_anchor` messages (step s has stamp t) give the step of every
stamp after them, and are followed when the bag has them.

Without `/deformable/probe_applied` the probe centre is taken from `/probe/pose` by sample and
hold on the stamps (latest pose stamped at or before t_k); that is approximate and said so.
Differences are |F_sim - F_recorded| per compared step, in N (force only; the body exerts no
torque on a spherical probe about its centre).

A bag that holds less than was recorded (a truncated file, a file rebuilt by `repair`, no or a
stale metadata.yaml: `BagReader.incomplete`) is re-simulated as far as it goes, and the report
says so on `INCOMPLETE bag:` lines; the verdict is about the steps the bag holds.
"""
import bisect
import math
from dataclasses import dataclass, field

import numpy as np

from .cdr import stamped_doubles
from .errors import BagError
from .reader import BagReader

WRENCH_TOPIC = "/probe/wrench"
APPLIED_TOPIC = "/deformable/probe_applied"
POSE_TOPIC = "/probe/pose"
ANCHOR_TOPIC = "/deformable/time_anchor"
SCENE_TOPIC = "/deformable/scene"
KEYFRAME_TOPIC = "/deformable/keyframe"
LOCAL_TOPIC = "/probe/local_model"
HISTORY_DEPTH = 1000           # sim_node's transient-local depth of probe_applied and time_anchor
CUT_MARGIN_MIN_S = 0.1         # a cut bag: wrenches this close to the cut are not compared (at least)


class ResimError(BagError):
    """The bag lacks what re-simulation needs, or the scene cannot be loaded or stepped."""


@dataclass
class ResimResult:
    """Outcome of `resimulate`: forces in N, per compared step."""
    bag: str
    scene: str
    method: str
    dt: float
    steps: int
    compared: int
    max_diff: float
    rms_diff: float
    tolerance: float
    approximate: bool
    first_mismatch_step: int = None
    notes: list = field(default_factory=list)
    incomplete: list = field(default_factory=list)  # BagReader.incomplete() of the bag
    diffs: np.ndarray = field(default=None, repr=False)
    namespace: str = ""
    scene_source: str = ""
    start: str = "rest"
    first_step: int = 1            # sim_node steps compared: first_step..last_step
    last_step: int = 0
    missing: int = 0               # wrenches expected in that range and not in the bag
    keyframes_checked: int = 0
    keyframe_mismatch: str = ""
    not_compared_tail: int = 0     # a cut bag: wrenches before the cut left out
    dds_lost: dict = field(default_factory=dict)
    local_inputs: bool = False     # the bag has probe/local_model (the centre of every tick)

    @property
    def ok(self) -> bool:
        return self.max_diff <= self.tolerance and not self.keyframe_mismatch

    def report(self) -> str:
        if self.ok:
            verdict = "SAME (reproduced)"
        elif self.max_diff > self.tolerance:
            verdict = f"DIFFERS (first beyond tolerance at step {self.first_mismatch_step})"
        else:
            verdict = "DIFFERS (the state left a recorded keyframe)"
        how = ("probe centres from /probe/pose by sample and hold (APPROXIMATE: the bag has no "
               f"{APPLIED_TOPIC})") if self.approximate else ("probe centres from deformable/probe_applied"
                                      + (" and probe/local_model" if self.local_inputs else ""))
        ns = self.namespace or "/"
        lines = [f"resim {self.bag}: scene {self.scene} ({self.scene_source}; {self.method}, dt {self.dt:g} s), "
                 f"namespace {ns}, from {self.start}",
                 f"compared sim_node steps {self.first_step}..{self.last_step}: {self.compared} wrenches compared, "
                 f"{self.missing} missing (no recorded wrench); {how}"]
        if self.keyframes_checked or self.keyframe_mismatch:
            lines.append(f"state checked against {self.keyframes_checked} later keyframes: "
                         + (self.keyframe_mismatch or "identical"))
        if self.dds_lost:
            lines.append("messages the recorder saw lost before it took them (publication sequence gaps): " +
                         ", ".join(f"{t}: {n}" for t, n in sorted(self.dds_lost.items())))
        else:
            lines.append("messages lost before the recorder took them: not stated by this bag (no dds_lost "
                         "counts in its metadata: another recorder, or not closed)")
        lines.append(f"max |dF| = {self.max_diff:.3e} N, RMS = {self.rms_diff:.3e} N "
                     f"(tolerance {self.tolerance:g} N): {verdict}")
        lines += [f"INCOMPLETE bag: {r}; only what it holds was re-simulated" for r in self.incomplete]
        return "\n".join(lines + [f"note: {n}" for n in self.notes])


def _namespace(topics, namespace):
    """The bag's namespace prefix ('' for none): `namespace` as given, else the one prefix under
    which the bag has probe/wrench."""
    if namespace is not None:
        ns = "/" + namespace.strip("/") if namespace.strip("/") else ""
        if ns + WRENCH_TOPIC not in topics:
            raise ResimError(f"no {ns + WRENCH_TOPIC} in the bag (namespace {namespace!r}; has "
                             f"{', '.join(sorted(topics))})")
        return ns
    found = sorted(t[:-len(WRENCH_TOPIC)] for t in topics if t.endswith(WRENCH_TOPIC))
    if not found:
        raise ResimError(f"no {WRENCH_TOPIC} (under any namespace) in the bag (has {', '.join(sorted(topics))})")
    if len(found) > 1:
        raise ResimError(f"the bag has probe/wrench under several namespaces ({', '.join(n or '/' for n in found)}); "
                         "choose one with --namespace")
    return found[0]


def _series(reader, topic, count):
    """[(stamp ns, values)] of a stamped topic, in file order (for tests and tools)."""
    return [stamped_doubles(m.data, count, topic) for m in reader.messages(topics=[topic])]


def _load_scene_from_doc(doc):
    from pathlib import Path

    from ..core.scene import scene_from_dict, yaml_load
    path = doc.get("scene_path") or ""
    base = Path(path).parent if path else None
    return scene_from_dict(yaml_load(doc["scene_yaml"]), source=path or None, base=base)


def resimulate(bag, scene=None, tolerance=1e-9, namespace=None) -> ResimResult:
    """Re-simulate `bag` (see module doc)."""
    from .session import (EVENT_PERIODIC, decode_keyframe, decode_string, parse_scene_document,
                          sha256_text)
    if not (tolerance >= 0 and math.isfinite(tolerance)):
        raise ResimError(f"tolerance: {tolerance!r}, must be a finite number >= 0 N")
    reader = BagReader(bag)
    incomplete = reader.incomplete()
    md = reader.metadata
    topics = {t.name for t in md.topics}
    ns = _namespace(topics, namespace)
    T = {k: ns + v for k, v in (("wrench", WRENCH_TOPIC), ("applied", APPLIED_TOPIC), ("pose", POSE_TOPIC),
                                ("anchor", ANCHOR_TOPIC), ("scene", SCENE_TOPIC), ("keyframe", KEYFRAME_TOPIC),
                                ("local", LOCAL_TOPIC))}
    by_topic = {v: k for k, v in T.items()}
    raw = {k: [] for k in T}
    last_log = None
    for m in reader.messages():
        last_log = m.log_time_ns if last_log is None else max(last_log, m.log_time_ns)
        k = by_topic.get(m.topic)
        if k is not None:
            raw[k].append((m.log_time_ns, m.data))
    notes = []

    # ---- the scene
    doc = None
    if raw["scene"]:
        doc = parse_scene_document(decode_string(raw["scene"][-1][1], T["scene"]), T["scene"])
    try:
        from ..core import Simulation, load_scene
        from ..core import keyframe as kfm
    except ImportError as exc:
        raise ResimError(f"the physics core is not importable: {exc}") from None
    try:
        if scene:
            sc = load_scene(scene)
            source = f"--scene {scene}"
            if doc is not None and sc.source:
                from pathlib import Path
                given = sha256_text(Path(sc.source).read_text(encoding="utf-8"))
                if given != doc["scene_sha256"]:
                    notes.append(f"--scene {scene} is not the scene in the bag ({doc.get('scene')}, sha256 "
                                 f"{doc['scene_sha256'][:12]}…): re-simulated with --scene as asked")
        elif doc is not None:
            sc = _load_scene_from_doc(doc)
            source = f"from the bag's {T['scene']}, sha256 {doc['scene_sha256'][:12]}…"
        elif md.custom_data.get("scene"):
            sc = load_scene(md.custom_data["scene"])
            source = "from metadata.yaml custom_data"
            notes.append(f"the bag has no {T['scene']}; the scene name came from metadata.yaml custom_data")
        else:
            raise ResimError(f"{bag}: no {T['scene']} in the bag and no --scene: the scene is unknown "
                             "(record deformable/scene, or give --scene NAME)")
        sim = Simulation(sc)
    except ResimError:
        raise
    except Exception as exc:  # SceneError names the key; anything else: say which scene
        raise ResimError(f"scene {scene or (doc or {}).get('scene') or md.custom_data.get('scene')!r}: {exc}") from None
    scene_name = sc.name
    dt_ns = sim.dt * 1e9
    node = (doc or {}).get("node") or {}
    radius = float(node.get("probe_radius_m") or 0.0) or None
    n_sub = int(node.get("steps_per_tick") or 1)

    # ---- series
    def series(key, count):
        out = []
        for log_t, data in raw[key]:
            stamp, values = stamped_doubles(data, count, T[key])
            out.append((stamp, values, log_t))
        return out

    wrenches = series("wrench", 6)
    if not wrenches:
        raise ResimError(f"{bag}: {T['wrench']} has no messages")
    keyframes = []
    for log_t, data in raw["keyframe"]:
        nd, kf = decode_keyframe(data, T["keyframe"])
        keyframes.append((nd, kf, log_t))
    keyframes.sort(key=lambda e: e[0]["step"])
    if keyframes:
        n_sub = keyframes[0][0]["steps_per_tick"]
    anchors = set()
    skips = {}                      # step -> steps of stamp time skipped by the re-anchor there
    from ..ros.cdr import decode_float64_array
    for _log, data in raw["anchor"]:
        try:
            _labels, v = decode_float64_array(data)
        except ValueError as exc:
            raise ResimError(f"{T['anchor']}: {exc}") from None
        if len(v) < 3:
            raise ResimError(f"{T['anchor']}: {len(v)} values; allowed: step,sec,nanosec,skipped_steps")
        anchors.add((int(v[0]), int(v[1]) * 1_000_000_000 + int(v[2])))
        if len(v) >= 4:
            skips[int(v[0])] = int(v[3])
    for nd, kf, _log in keyframes:
        anchors.add((nd["step"], nd["sec"] * 1_000_000_000 + nd["nanosec"]))
        q = np.asarray(kf.pop("anchors", ()), dtype=np.float64).reshape(-1, 4)   # sim_node's, since the last keyframe
        for st, sec, nsec, m in q.astype(np.int64):
            anchors.add((int(st), int(sec) * 1_000_000_000 + int(nsec)))
            skips[int(st)] = int(m)
    # between two keyframes, the re-anchors in the bag must add up to the skip the keyframes
    # state (node field skipped_steps); where they do not, some were lost and the stamps of
    # that interval cannot be put on steps: it is not compared (resumed at its end)
    unmapped = []
    ks = sorted({(nd["step"], nd["skipped_steps"]) for nd, _kf, _log in keyframes})
    for (s1, k1), (s2, k2) in zip(ks, ks[1:]):
        if sum(m for st, m in skips.items() if s1 < st <= s2) != k2 - k1:
            unmapped.append((s1, s2))
    anchors = sorted(anchors, key=lambda a: a[1])
    anchor_stamps = [a[1] for a in anchors]

    def node_step(stamp):
        """sim_node's step count s of a stamp, as a float: t_s = t_a + (s − s_a)·dt after the
        last anchor (s_a, t_a) at or before it (honest time: re-anchors skip stamp time, not
        steps); without anchors s_a = n_sub at the first wrench."""
        if not anchors:
            return n_sub + (stamp - wrenches[0][0]) / dt_ns
        s_a, t_a = anchors[max(bisect.bisect_right(anchor_stamps, stamp + dt_ns / 2) - 1, 0)]
        return s_a + (stamp - t_a) / dt_ns

    approximate = T["applied"] not in topics
    applied = {}
    if T["applied"] in topics:
        app = series("applied", 3)
        for stamp, v, _log in app:
            applied[int(round(node_step(stamp)))] = v  # the last one wins if two fall on one step
    elif raw["pose"]:
        for stamp, v, _log in sorted(series("pose", 3)):
            s = math.ceil(node_step(stamp) - 1e-9)
            applied[s] = v  # first step whose time is at or after the stamp
        app = []
    else:
        raise ResimError(f"{bag}: neither {T['applied']} nor {T['pose']}: no probe to apply")

    # probe/local_model (after every tick while a probe is applied): the centre that tick used
    local = {}
    for _log, data in raw["local"]:
        try:
            _labels, v = decode_float64_array(data)
        except ValueError as exc:
            raise ResimError(f"{T['local']}: {exc}") from None
        if len(v) >= 6:
            local[int(round(node_step(int(v[0]) * 1_000_000_000 + int(v[1]))))] = v[3:6]

    # ---- where to start
    def oldest_complete(msgs):
        """Stamp from which the bag holds every message of a transient-local topic (None: all)."""
        if not msgs:
            return None
        t_first = min(m[-1] for m in msgs)
        burst = [m for m in msgs if m[-1] - t_first < 0.2e9 and m[0] < t_first - 0.05e9]
        return min(m[0] for m in msgs) if len(burst) >= HISTORY_DEPTH - 1 else None

    start_kf = None
    if keyframes:
        need = [t for t in (oldest_complete(app),) if t is not None]
        for nd, kf, log_t in keyframes:
            t_k = nd["sec"] * 1_000_000_000 + nd["nanosec"]
            if all(t_k >= t for t in need):
                start_kf = (nd, kf)
                break
        if start_kf is None:
            nd, kf, _ = keyframes[-1]
            raise ResimError(f"{bag}: no keyframe after which the bag holds every input "
                             f"({len(keyframes)} keyframes, the last at step {nd['step']})")
    recorded = {}
    rec_log = {}
    for stamp, v, log_t in wrenches:
        s = int(round(node_step(stamp)))
        recorded[s] = v[:3]
        rec_log[s] = log_t
    if ks:          # after the last keyframe no skip total checks the anchors: steps must still increase
        prev = None
        for stamp, _v, _log in sorted(wrenches):
            k = int(round(node_step(stamp)))
            if prev is not None and k <= prev and prev > ks[-1][0]:
                unmapped.append((ks[-1][0], 1 << 62))
                break
            prev = k
    if start_kf is not None:
        nd, kf = start_kf
        s0 = nd["step"]
        try:
            kfm.restore(sim, kf)
        except kfm.KeyframeError as exc:
            raise ResimError(f"{T['keyframe']} at step {s0} does not fit scene {scene_name!r}: {exc}") from None
        start = (f"the keyframe at step {s0} (t = {nd['sec']}.{nd['nanosec']:09d} s)")
    else:
        s0 = min(recorded) - n_sub
        start = "rest (the bag has no keyframes)"
        first_force = float(np.linalg.norm(wrenches[0][1][:3]))
        if first_force != 0.0:
            notes.append(f"the first recorded wrench is {first_force:.3g} N, not 0: the recording "
                         "seems to start mid-session, while re-simulation from rest needs its start")
    later = {nd["step"]: (nd, kf) for nd, kf, _ in keyframes if start_kf is not None and nd["step"] > s0}

    # ---- how far. A tick's input is certain when the bag has its probe/local_model (sim_node
    # publishes it after every tick with a probe), or no probe is applied; without that topic,
    # when the tick's wrench is there. At an uncertain tick (a hole: DDS loss, a corrupt chunk
    # left out by repair, the cut) comparison stops and resumes at the next keyframe.
    last = max(recorded)
    tail = 0
    if incomplete and not local and last_log is not None:
        lags = []
        for stamp, _v, log_t in app:
            k = int(round(node_step(stamp)))
            if k in rec_log:
                lags.append(log_t - rec_log[k])
        margin = max(CUT_MARGIN_MIN_S * 1e9, 2.0 * max(lags, default=0))
        keep = [k for k in recorded if rec_log[k] <= last_log - margin and k > s0]
        if not keep:
            raise ResimError(f"{bag}: the bag is cut and has no {T['local']}: no wrench after the start lies "
                             f"{margin / 1e9:.3f} s before the cut (twice the largest input delay seen), none is certain")
        new_last = max(keep)
        tail = sum(1 for k in recorded if k > new_last)
        last = new_last
        notes.append(f"the bag is cut and has no {T['local']}: the {tail} wrenches of its last {margin / 1e9:.3f} s "
                     "of log time before the cut were not compared (their probe inputs may have been received after it)")
    pending = sorted(k for k in applied if s0 < k <= last)
    kf_steps = sorted(later)
    pi = 0
    first_bad = None
    checked, kf_bad = 0, ""
    holes = []                      # (first uncertain step, step resumed at or None)
    diffs, compared_steps = [], []
    s = s0
    if start_kf is not None and s0 in recorded:      # the keyframe's own step: its force is the state's
        d = float(np.linalg.norm(sim.probe_force - np.asarray(recorded[s0])))
        diffs.append(d)
        compared_steps.append(s0)
        if d > tolerance:
            first_bad = s0

    def certain(k):
        if any(a < k <= b for a, b in unmapped):
            return False
        if local:
            return k in local or sim.probe_center is None
        return k in recorded

    try:
        while s < last:
            k = s + n_sub
            while pi < len(pending) and pending[pi] <= s + 1:
                sim.set_probe(applied[pending[pi]], radius)
                pi += 1
            c = local.get(k)
            if c is not None:
                sim.set_probe(c, radius)            # the centre this tick used (no-op when applied said it)
            if not certain(k):
                j = bisect.bisect_right(kf_steps, k - 1)
                if j == len(kf_steps):
                    holes.append((k, None))
                    last = s
                    break
                s = kf_steps[j]
                holes.append((k, s))
                kfm.restore(sim, later[s][1])       # resume from the keyframe after the hole
                while pi < len(pending) and pending[pi] <= s:
                    pi += 1
                continue
            sim.step(n_sub)
            s = k
            if s in recorded:
                d = float(np.linalg.norm(sim.probe_force - np.asarray(recorded[s])))
                diffs.append(d)
                compared_steps.append(s)
                if first_bad is None and d > tolerance:
                    first_bad = s
            if s in later:
                nd, kf = later[s]
                if nd["event"] != EVENT_PERIODIC:
                    kfm.restore(sim, kf)        # sim_node was reset here: follow it
                elif not kf_bad:
                    checked += 1
                    kf_bad = _compare_state(sim, kf, s)
    except kfm.KeyframeError as exc:
        raise ResimError(f"{T['keyframe']} at step {s}: {exc}") from None
    except Exception as exc:  # SimulationDiverged and friends
        raise ResimError(f"scene {scene_name!r}: simulation failed at step {s}: {exc}") from None
    if not diffs:
        raise ResimError(f"{bag}: no recorded wrench after the start ({start}) with certain inputs to compare")
    diffs = np.asarray(diffs)
    compared_range = (compared_steps[0], compared_steps[-1])
    skipped = 0
    for h0, h1 in holes:
        end = h1 if h1 is not None else max(recorded)
        n = sum(1 for k in recorded if h0 <= k <= end)
        skipped += n
        if any(a < h0 <= b for a, b in unmapped):
            what = "re-anchors of sim_node's stamps (deformable/time_anchor) are missing from the bag there"
        else:
            what = "its probe input (probe/local_model) is not in the bag" if local else "its wrench is not in the bag"
        notes.append(f"steps {h0}..{end}: not compared ({n} wrenches): step {h0}'s input is uncertain ({what}); "
                     + (f"resumed from the keyframe at step {h1}" if h1 is not None else "no keyframe after it: "
                        "comparison ends there (the bag is cut or stops)"))
    if holes and holes[-1][1] is None:
        tail = sum(1 for k in recorded if k >= holes[-1][0])
    expected = len(range(compared_range[0], last + 1, n_sub)) - sum(
        len(range(h0, h1 + 1, n_sub)) for h0, h1 in holes if h1 is not None)
    missing = max(expected - len(diffs), 0)
    if missing:
        notes.append(f"{missing} of {expected} ticks in the compared range have no recorded wrench (not compared)")
    return ResimResult(bag=str(bag), scene=str(scene_name), method=str(sim.scene.integrator.method),
                       dt=sim.dt, steps=compared_range[1] - compared_range[0] + 1, compared=len(diffs), max_diff=float(diffs.max()),
                       rms_diff=float(np.sqrt(np.mean(diffs ** 2))), tolerance=float(tolerance),
                       approximate=approximate, first_mismatch_step=first_bad, notes=notes,
                       incomplete=incomplete, diffs=diffs, namespace=ns, scene_source=source, start=start,
                       first_step=compared_range[0], last_step=compared_range[1], missing=missing,
                       keyframes_checked=checked, keyframe_mismatch=kf_bad, not_compared_tail=tail,
                       dds_lost=_dds_lost(md, set(T.values())), local_inputs=bool(local))


def _compare_state(sim, kf, s) -> str:
    """'' when the simulation's state equals keyframe ``kf`` bit for bit, else what differs."""
    st = sim._state
    pairs = [("modal", st.modal)] if st.modal is not None else [("x", st.x), ("v", st.v)]
    for name, arr in pairs:
        rec = np.asarray(kf.get(name, ()), dtype=np.float64)
        if rec.size != arr.size or not np.array_equal(rec, arr.ravel()):
            d = float(np.max(np.abs(rec - arr.ravel()))) if rec.size == arr.size else math.inf
            return f"{name} differs from the keyframe at step {s} (max {d:.3e})"
    return ""


def _dds_lost(md, topics) -> dict:
    """The recorder's count of messages lost before it took them ('dds_lost.<topic>' in
    custom_data: publication sequence gaps), for the topics re-simulation reads."""
    out = {}
    for k, v in (md.custom_data or {}).items():
        if k.startswith("dds_lost.") and k[len("dds_lost."):] in topics:
            out[k[len("dds_lost."):]] = int(v) if str(v).isdigit() else v
    return out
