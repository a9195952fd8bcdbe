"""Re-simulate a recorded session and compare the wrench it produces with the recorded one.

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
DEFAULT_SCENE = "sphere"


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

    @property
    def ok(self) -> bool:
        return self.max_diff <= self.tolerance

    def report(self) -> str:
        verdict = "reproduced" if self.ok else (
            f"DIFFERS (first beyond tolerance at step {self.first_mismatch_step})")
        how = ("probe centres from /probe/pose by sample and hold (APPROXIMATE: the bag has no "
               f"{APPLIED_TOPIC})") if self.approximate else f"probe centres from {APPLIED_TOPIC}"
        text = (f"resim {self.bag}: scene {self.scene} ({self.method}, dt {self.dt:g} s), "
                f"{self.steps} steps, {self.compared} wrenches compared; {how}\n"
                f"max |dF| = {self.max_diff:.3e} N, RMS = {self.rms_diff:.3e} N "
                f"(tolerance {self.tolerance:g} N): {verdict}")
        lines = [text] + [f"INCOMPLETE bag: {r}; only what it holds was re-simulated"
                          for r in self.incomplete]
        return "\n".join(lines + [f"note: {n}" for n in self.notes])


def _series(reader, topic, count):
    out = []
    for m in reader.messages(topics=[topic]):
        stamp, values = stamped_doubles(m.data, count, topic)
        out.append((stamp, values))
    return out


def _anchors(reader):
    """[(step s, stamp ns)] from sim_node's /deformable/time_anchor, sorted by stamp."""
    from ..ros.cdr import decode_float64_array

    out = []
    for m in reader.messages(topics=[ANCHOR_TOPIC]):
        try:
            _labels, v = decode_float64_array(m.data)
        except ValueError as exc:
            raise ResimError(f"{ANCHOR_TOPIC}: {exc}") from None
        if len(v) < 3:
            raise ResimError(f"{ANCHOR_TOPIC}: {len(v)} values; allowed: step,sec,nanosec,skipped_steps")
        out.append((int(v[0]), int(v[1]) * 1_000_000_000 + int(v[2])))
    return sorted(set(out), key=lambda a: a[1])


def resimulate(bag, scene=None, tolerance=1e-9) -> ResimResult:
    """Re-simulate `bag` (see module doc); `scene` defaults to the bag's custom_data 'scene'."""
    if not (tolerance >= 0 and math.isfinite(tolerance)):
        raise ResimError(f"tolerance: {tolerance!r}, must be a finite number >= 0 N")
    reader = BagReader(bag)
    incomplete = reader.incomplete()
    md = reader.metadata
    topics = {t.name for t in md.topics}
    if WRENCH_TOPIC not in topics:
        raise ResimError(f"{bag}: no {WRENCH_TOPIC} in the bag (has {', '.join(sorted(topics))})")
    scene_name = scene or md.custom_data.get("scene") or DEFAULT_SCENE
    try:
        from ..core import Simulation, load_scene
    except ImportError as exc:
        raise ResimError(f"the physics core is not importable: {exc}") from None
    try:
        sim = Simulation(load_scene(scene_name))
    except Exception as exc:  # SceneError names the key; anything else: say which scene
        raise ResimError(f"scene {scene_name!r}: {exc}") from None
    dt_ns = sim.dt * 1e9

    wrenches = _series(reader, WRENCH_TOPIC, 6)
    if not wrenches:
        raise ResimError(f"{bag}: {WRENCH_TOPIC} has no messages")
    anchors = _anchors(reader) if ANCHOR_TOPIC in topics else []
    anchor_stamps = [a[1] for a in anchors]

    def node_step(stamp):
        """sim_node's step count s of a stamp, as a float: t_s = t_a + (s − s_a)·dt after the
        last anchor (s_a, t_a) at or before it (honest time: re-anchors skip stamp time, not
        steps); without anchors s_a = 1 at the first wrench."""
        if not anchors:
            return 1.0 + (stamp - wrenches[0][0]) / dt_ns
        s_a, t_a = anchors[max(bisect.bisect_right(anchor_stamps, stamp + dt_ns / 2) - 1, 0)]
        return s_a + (stamp - t_a) / dt_ns

    s_first = round(node_step(wrenches[0][0]))

    def step_of(stamp):
        """Re-simulation step k of a stamp on the grid: the first wrench is step 1."""
        return int(round(node_step(stamp))) - s_first + 1

    approximate = APPLIED_TOPIC not in topics
    applied = {}
    if not approximate:
        for stamp, v in _series(reader, APPLIED_TOPIC, 3):
            applied[step_of(stamp)] = v  # the last one wins if two fall on one step
    else:
        if POSE_TOPIC not in topics:
            raise ResimError(f"{bag}: neither {APPLIED_TOPIC} nor {POSE_TOPIC}: no probe to apply")
        poses = sorted(_series(reader, POSE_TOPIC, 3))
        for stamp, v in poses:
            k = max(1, math.ceil(node_step(stamp) - s_first + 1 - 1e-9))
            applied[k] = v  # first step whose time is at or after the stamp

    notes = []
    first_force = float(np.linalg.norm(wrenches[0][1][:3]))
    if first_force != 0.0:
        notes.append(f"the first recorded wrench is {first_force:.3g} N, not 0: the recording "
                     "seems to start mid-session, while re-simulation starts from rest")
    recorded = {}
    for stamp, v in wrenches:
        recorded[step_of(stamp)] = v[:3]
    last = max(recorded)
    if min(recorded) < 1:
        raise ResimError(f"{bag}: wrench stamps are not on the step grid t0 + k*dt")
    diffs = np.zeros(len(recorded))
    order = sorted(recorded)
    missing = last - len(order)
    if missing:
        notes.append(f"{missing} of {last} steps have no recorded wrench (not compared)")
    index = {k: i for i, k in enumerate(order)}
    pending = sorted(k for k in applied if k <= last)
    pi = 0
    first_bad = None
    try:
        for k in range(1, last + 1):
            while pi < len(pending) and pending[pi] <= k:
                sim.set_probe(applied[pending[pi]])
                pi += 1
            sim.step(1)
            i = index.get(k)
            if i is not None:
                d = float(np.linalg.norm(sim.probe_force - np.asarray(recorded[k])))
                diffs[i] = d
                if first_bad is None and d > tolerance:
                    first_bad = k
    except Exception as exc:  # SimulationDiverged and friends
        raise ResimError(f"scene {scene_name!r}: simulation failed at step {k}: {exc}") from None
    return ResimResult(bag=str(bag), scene=str(scene_name), method=str(sim.scene.integrator.method),
                       dt=sim.dt, steps=last, compared=len(diffs), max_diff=float(diffs.max()),
                       rms_diff=float(np.sqrt(np.mean(diffs ** 2))), tolerance=float(tolerance),
                       approximate=approximate, first_mismatch_step=first_bad, notes=notes,
                       incomplete=incomplete, diffs=diffs)
