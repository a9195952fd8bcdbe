"""Make a sample session bag by running the physics core directly (no ROS graph needed).

    python -m deform_sim_ros.bag.sample bags/sample_sphere_press [--seconds 2] [--mesh-hz 5]

It writes what a demo session records, with the timing rules of docs/architecture.md: a
scripted operator presses the probe into the sphere's top and lets go (approach, press 10 mm
with a smooth ramp, hold, release); every step k (t_k = t0 + k*dt) the simulation applies the
latest received probe pose, publishes `/deformable/probe_applied` when the centre changed
(stamped t_k), `/probe/wrench` (stamped t_k, force on the probe, world frame) and
`/operator/force_feedback` (device frame, saturated at 5 N); `/operator/pose` and `/probe/pose`
come at 1 kHz, half a step ahead; `/deformable/mesh` (Marker TRIANGLE_LIST) at --mesh-hz and
`/diagnostics` at 1 Hz; `/probe/local_model` after every step (as sim_node: the centre that step
used, its force and contact plane); `/deformable/scene` (the scene's YAML text and hash) at the start and a
`/deformable/keyframe` (the whole state) after step 1 and every ``keyframe_period_s`` (at the
first step from then on where the core's snapshot is due, as sim_node does: bag/session.py).
``namespace`` puts every topic but /diagnostics under it. Log times are the stamps plus fixed small latencies, from a fixed epoch,
so the file is the same on every run with the same core. Serialization uses rclpy's type
support (rclpy is needed here, not for reading or re-simulating).
"""
import argparse
import sys

import numpy as np

from . import qos
from .writer import BagWriter

START_NS = 1_797_120_000_000_000_000  # fixed epoch of the synthetic session, ns
DEVICE_OFFSET = np.array([0.0, 0.0, 0.3])  # world = device + offset, m
FEEDBACK_LIMIT_N = 5.0
TYPES = {
    "/operator/pose": "geometry_msgs/msg/PoseStamped",
    "/probe/pose": "geometry_msgs/msg/PoseStamped",
    "/deformable/probe_applied": "geometry_msgs/msg/PoseStamped",
    "/probe/wrench": "geometry_msgs/msg/WrenchStamped",
    "/operator/force_feedback": "geometry_msgs/msg/WrenchStamped",
    "/deformable/mesh": "visualization_msgs/msg/Marker",
    "/diagnostics": "diagnostic_msgs/msg/DiagnosticArray",
    "/deformable/scene": "std_msgs/msg/String",
    "/deformable/keyframe": "std_msgs/msg/Float64MultiArray",
    "/probe/local_model": "std_msgs/msg/Float64MultiArray",
}


def press_profile(t, z_free, depth=0.010, seconds=2.0):
    """Probe centre height (m) at time t (s): approach, press `depth` below contact, hold, release."""
    a, b, c = 0.1 * seconds, 0.5 * seconds, 0.7 * seconds
    z_touch = z_free - 0.005

    def smooth(u):
        u = min(max(u, 0.0), 1.0)
        return u * u * (3 - 2 * u)

    if t < a:
        return z_free - 0.005 * smooth(t / a)
    if t < b:
        return z_touch - depth * smooth((t - a) / (b - a))
    if t < c:
        return z_touch - depth
    return z_touch - depth + (depth + 0.005) * smooth((t - c) / (seconds - c))


def make_sample_session(out, scene="sphere", seconds=2.0, mesh_hz=5.0, overwrite=False,
                        keyframe_period_s=1.0, namespace=""):
    """Write the session bag to `out`; returns its metadata."""
    from ..core import keyframe as kfm
    from ..ros.cdr import Float64ArrayEncoder
    from ..ros.local_model import LOCAL_MODEL_FIELDS
    local_enc = Float64ArrayEncoder(",".join(LOCAL_MODEL_FIELDS), len(LOCAL_MODEL_FIELDS))
    from ..core.scene import resolve_scene_path
    from . import session
    from builtin_interfaces.msg import Time
    from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
    from geometry_msgs.msg import Point, PoseStamped, WrenchStamped
    from rclpy.serialization import serialize_message as ser
    from visualization_msgs.msg import Marker

    from ..core import Simulation, load_scene

    sim = Simulation(load_scene(scene))
    dt, dt_ns = sim.dt, int(round(sim.dt * 1e9))
    steps = int(round(seconds / dt))
    radius = float(sim.scene.contact.probe_radius)
    z_free = float(sim.positions[:, 2].max()) + radius + 0.005
    mesh_every = max(1, int(round(1.0 / (mesh_hz * dt))))
    diag_every = int(round(1.0 / dt))
    t0 = START_NS

    def stamp(ns):
        return Time(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)

    def pose(ns, frame, p):
        m = PoseStamped()
        m.header.stamp, m.header.frame_id = stamp(ns), frame
        m.pose.position.x, m.pose.position.y, m.pose.position.z = (float(v) for v in p)
        m.pose.orientation.w = 1.0
        return ser(m)

    def wrench(ns, frame, f):
        m = WrenchStamped()
        m.header.stamp, m.header.frame_id = stamp(ns), frame
        m.wrench.force.x, m.wrench.force.y, m.wrench.force.z = (float(v) for v in f)
        return ser(m)

    def mesh(ns):
        m = Marker()
        m.header.stamp, m.header.frame_id = stamp(ns), "world"
        m.ns, m.id, m.type, m.action = "deformable", 0, Marker.TRIANGLE_LIST, Marker.ADD
        m.pose.orientation.w = 1.0
        m.scale.x = m.scale.y = m.scale.z = 1.0
        m.color.r, m.color.g, m.color.b, m.color.a = 0.3, 0.6, 0.9, 1.0
        tri = np.asarray(sim.positions)[np.asarray(sim.faces)].reshape(-1, 3)
        m.points = [Point(x=float(x), y=float(y), z=float(z)) for x, y, z in tri]
        return ser(m)

    def diagnostics(ns, k):
        d = DiagnosticArray()
        d.header.stamp = stamp(ns)
        d.status = [DiagnosticStatus(level=DiagnosticStatus.OK, name="sim_node: simulation",
                                     message="ok", hardware_id="deform_sim_ros", values=[
                                         KeyValue(key="steps", value=str(k)),
                                         KeyValue(key="energy_J", value=f"{sim.energy():.6e}"),
                                         KeyValue(key="stability_margin",
                                                  value=f"{sim.stability_margin():.4f}")])]
        return ser(d)

    w = BagWriter(out, overwrite=overwrite, custom_data={
        "scene": str(scene), "integrator": str(sim.scene.integrator.method), "dt": repr(dt),
        "source": "synthetic session: deform_sim_ros.bag.sample (core Simulation, no ROS graph)"})
    ns = "/" + namespace.strip("/") if namespace.strip("/") else ""

    def T(topic):
        return topic if topic == "/diagnostics" else ns + topic

    latched = qos.profile(history="unknown", depth=0, durability="transient_local")
    try:
        for topic, type_name in TYPES.items():
            w.add_topic(T(topic), type_name, [latched if topic == "/deformable/scene" else
                                              qos.profile(history="unknown", depth=0)])
        path = resolve_scene_path(scene)
        it = sim.scene.integrator
        doc = session.scene_document(str(scene), path.name, path.read_text(encoding="utf-8"), {
            "method": it.method, "dt": it.dt, "substeps": it.substeps, "on_unstable": it.on_unstable,
            "max_substeps": it.max_substeps, "energy_guard": it.energy_guard, "substeps_at_start": sim.substeps},
            {"name": ns + "/sim_node", "physics_rate_hz": 1.0 / dt, "steps_per_tick": 1, "probe_radius_m": 0.0,
             "world_frame": "world", "keyframe_period_s": keyframe_period_s, "t0_ns": t0})
        w.write(T("/deformable/scene"), session.encode_string(doc), t0)
        kf_next, kf_every = 1, max(1, int(round(keyframe_period_s / dt)))
        applied = None
        for k in range(1, steps + 1):
            tk = t0 + k * dt_ns
            sent = tk - dt_ns // 2  # operator sample half a step before the step
            centre = np.array([0.0, 0.0, press_profile(k * dt - 0.5 * dt, z_free, seconds=seconds)])
            w.write(T("/operator/pose"), pose(sent, "device", centre - DEVICE_OFFSET), sent + 100_000)
            w.write(T("/probe/pose"), pose(sent, "world", centre), sent + 200_000)
            if applied is None or not np.array_equal(applied, centre):
                applied = centre
                w.write(T("/deformable/probe_applied"), pose(tk, "world", centre), tk + 50_000)
            sim.set_probe(centre)
            sim.step(1)
            force = sim.probe_force
            w.write(T("/probe/wrench"), wrench(tk, "world", force), tk + 100_000)
            active, nrm, depth, _f = sim.contact_info()
            w.write(T("/probe/local_model"), local_enc.encode((
                float(tk // 1_000_000_000), float(tk % 1_000_000_000), 1.0 if active else 0.0,
                *(float(v) for v in centre), *(float(v) for v in force), *(float(v) for v in nrm), float(depth),
                float(sim.scene.contact.max_speed))), tk + 120_000)
            if k == 1 or (k >= kf_next and kfm.due(sim)):
                kf_next = k + kf_every
                node = (k, tk // 1_000_000_000, tk % 1_000_000_000, 0, 1,
                        session.EVENT_START if k == 1 else session.EVENT_PERIODIC)
                anchors = [(1, tk // 1_000_000_000, tk % 1_000_000_000, 0)] if k == 1 else []
                w.write(T("/deformable/keyframe"), session.encode_keyframe(node, kfm.take(sim), {"anchors": anchors}),
                        tk + 150_000)
            fb = -force
            norm = float(np.linalg.norm(fb))
            if norm > FEEDBACK_LIMIT_N:
                fb = fb * (FEEDBACK_LIMIT_N / norm)
            w.write(T("/operator/force_feedback"), wrench(tk, "device", fb), tk + 300_000)
            if k % mesh_every == 0 or k == 1:
                w.write(T("/deformable/mesh"), mesh(tk), tk + 500_000)
            if k % diag_every == 0:
                w.write("/diagnostics", diagnostics(tk, k), tk + 600_000)
    finally:
        md = w.close()
    return md


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m deform_sim_ros.bag.sample",
                                 description=__doc__.split("\n\n")[0])
    ap.add_argument("out", help="bag directory to write")
    ap.add_argument("--scene", default="sphere")
    ap.add_argument("--seconds", type=float, default=2.0, help="session length, s")
    ap.add_argument("--mesh-hz", type=float, default=5.0, help="mesh messages per second")
    ap.add_argument("--keyframe-period", type=float, default=1.0, help="s between keyframes")
    ap.add_argument("--namespace", default="", help="namespace of the topics (default none)")
    ap.add_argument("--overwrite", action="store_true")
    a = ap.parse_args(argv)
    md = make_sample_session(a.out, scene=a.scene, seconds=a.seconds, mesh_hz=a.mesh_hz,
                             overwrite=a.overwrite, keyframe_period_s=a.keyframe_period,
                             namespace=a.namespace)
    print(f"{a.out}: {md.message_count} messages, {md.duration_ns / 1e9:.3f} s, "
          f"{md.bag_size / 2**20:.2f} MiB")
    return 0


if __name__ == "__main__":
    sys.exit(main())
