"""`operator_demo`: a scripted operator, so that a session runs with no haptic device.

    ros2 run deform_sim_ros operator_demo --ros-args -p motion:=stroke -p duration_s:=10.0

Publishes ``operator/pose`` (PoseStamped, frame ``frame_id``, stamped with the node's clock; a
relative name: ``/robot1/operator/pose`` under ``-r __ns:=/robot1``) at
``rate_hz`` (1 kHz by default, from an absolute-schedule thread: no sample lost) following one of
the motions of :mod:`deform_sim_ros.ros.trajectories`: ``press`` into the sphere and release,
``stroke`` across it, ``push_flag``, or ``hold`` above the body. The body geometry (sphere centre
and radius, probe radius) is read from ``scene``; ``motion: auto`` picks ``press`` for a
solid body and ``push_flag`` for a grid (the flag). Positions are produced in the world and
expressed in the device frame through the inverse of probe_node's mapping (``device_scale``,
``device_offset``; give the values probe_node uses). After ``duration_s`` (0 = forever) the node
exits with code 0; SIGINT ends it earlier, also with 0. ``duration_s`` is live (``ros2 param
set``); the other parameters define the script and are read-only.

The script starts only once the loop is closed (deform_sim_ros.ros.loop_gate): operator/pose
matched, operator/force_feedback matched and a first feedback received (probe_node sends none
before sim_node's first wrench), logging one line while it waits; after ``start_timeout_s``
without it the node stops with exit code 3 and says what was missing (0: start at once).
"""
from __future__ import annotations

import time

import numpy as np
import rclpy
from geometry_msgs.msg import PoseStamped, WrenchStamped
from rclpy.node import Node

from ..ros import cdr, qos
from ..ros import params as P
from ..ros.executor import EXECUTORS, main_exit
from ..ros.loop_gate import START_TIMEOUT, LoopGate
from ..ros.rate import RateLoop
from ..ros.trajectories import MOTIONS, Motion

SCRIPT_FIXED = "the script is computed at start-up (a change mid-script would jump the probe)"
SPEC = [
    P.Param("scene", "sphere", "scene (shipped name or path) whose geometry the motion targets",
            read_only=SCRIPT_FIXED),
    P.Param("motion", "auto", "scripted motion", choices=("auto",) + MOTIONS, read_only=SCRIPT_FIXED),
    P.Param("rate_hz", 1000.0, "publishing rate of operator/pose", "Hz", low=1.0, high=5000.0,
            read_only=SCRIPT_FIXED),
    P.Param("duration_s", 0.0, "run time before exiting (0: forever)", "s", low=0.0, high=1.0e6),
    P.Param("depth", 0.01, "press depth below the rest surface (flag: push distance behind the cloth)", "m",
            low=0.0, high=0.1, read_only=SCRIPT_FIXED),
    P.Param("clearance", 0.02, "gap to the surface at the start of each cycle", "m", low=0.0, high=0.5,
            read_only=SCRIPT_FIXED),
    P.Param("period", 2.0, "duration of one press / stroke / push cycle", "s", low=0.05, high=600.0,
            read_only=SCRIPT_FIXED),
    P.Param("stroke_angle", 0.5, "half-arc of a stroke over the sphere", "rad", low=0.0, high=1.5,
            read_only=SCRIPT_FIXED),
    P.Param("flag_point", [0.10, 0.0, 0.75], "world point of the hanging flag that push_flag aims at", "m",
            length=3, low=-100.0, high=100.0, read_only=SCRIPT_FIXED),
    P.Param("settle_s", 1.0, "push_flag: wait before the first push (the flag falls and hangs)", "s",
            low=0.0, high=600.0, read_only=SCRIPT_FIXED),
    P.Param("aim_at_particle", True, "push_flag: aim at the cloth particle that lies nearest to flag_point "
            "once the flag has settled (simulated here, without probe, for settle_s + period/2)",
            read_only=SCRIPT_FIXED),
    P.Param("device_scale", 1.0, "probe_node's scale (to invert its mapping)", "", low=0.0, high=100.0,
            low_open=True, read_only=SCRIPT_FIXED),
    P.Param("device_offset", [0.0, 0.0, 0.0], "probe_node's offset (to invert its mapping)", "m", length=3,
            low=-100.0, high=100.0, read_only=SCRIPT_FIXED),
    P.Param("frame_id", "device", "frame_id of operator/pose", read_only=SCRIPT_FIXED),
    START_TIMEOUT,
    P.Param("executor", "events", "rclpy executor", choices=EXECUTORS,
            read_only="the executor is chosen at start-up"),
]


def _motion_from(p):
    """The :class:`Motion` of validated parameters ``p`` (reads the scene's geometry)."""
    from ..core import SceneError, load_scene   # not at module import: see sim_node._load

    try:
        scene = load_scene(p.scene)
        body = scene.body
        kind = p.motion
        if kind == "auto":
            kind = "push_flag" if body.shape == "grid" else "press"
        flag_point = tuple(p.flag_point)
        if kind == "push_flag" and p.aim_at_particle:
            flag_point = _settled_particle_near(scene, flag_point, p.settle_s + 0.5 * p.period)
    except SceneError as e:
        raise P.ParameterError("scene", p.scene, f"a scene that loads ({e})") from None
    center = tuple(body.center)
    radius = float(body.radius) * float(getattr(body, "scale", 1.0) or 1.0)
    probe_r = float(scene.contact.probe_radius) if scene.contact is not None else 0.01
    return Motion(kind=kind, center=center, radius=radius, probe_radius=probe_r, depth=p.depth,
                  clearance=p.clearance, period=p.period, stroke_angle=p.stroke_angle,
                  flag_point=flag_point, settle_s=p.settle_s,
                  device_scale=p.device_scale, device_offset=tuple(p.device_offset))


def _settled_particle_near(scene, point, seconds: float) -> tuple[float, float, float]:
    """Position (m, world) after ``seconds`` without probe of the particle nearest to ``point``.

    A cloth's contact is with its particles: a point between them can let the probe through, and
    wind moves the cloth out of its rest plane; aiming at a settled particle hits it."""
    from ..core import Simulation

    sim = Simulation(scene)
    sim.step(max(1, int(round(seconds / sim.dt))))
    x = np.asarray(sim.positions)
    return tuple(float(c) for c in x[int(np.argmin(np.linalg.norm(x - np.asarray(point), axis=1)))])


class OperatorDemo(Node):
    def __init__(self):
        super().__init__("operator_demo")
        p = self.p = P.declare(self, SPEC)
        self.executor_kind = p.executor
        self.motion = _motion_from(p)
        self.pub = self.create_publisher(PoseStamped, "operator/pose", qos.HAPTIC_PUB)  # relative: follows __ns
        self._fb_seen = False           # the script is open loop: feedback only tells that the loop is closed
        self.create_subscription(WrenchStamped, "operator/force_feedback", self._on_feedback, qos.HAPTIC_SUB, raw=True)
        self._gate = LoopGate(self, self.pub, "operator/force_feedback", p.start_timeout_s, self._go,
                              lambda: self._fb_seen)
        self._enc = cdr.pose_stamped_encoder(p.frame_id)
        self._n_total = int(round(p.duration_s * p.rate_hz)) if p.duration_s > 0 else None
        self._loop = RateLoop(p.rate_hz, self._tick, "operator_script", on_error=self._loop_error)
        self._t0 = None
        P.live(self, SPEC, self._apply)

    def _apply(self, p, changed):
        """duration_s is live (the script ends at the next tick if it has already run that
        long); the rest is read-only."""
        self._n_total = int(round(p.duration_s * p.rate_hz)) if p.duration_s > 0 else None

    def _on_feedback(self, _buf: bytes):
        self._fb_seen = True

    def start(self):
        self._gate.start()              # the script starts once the loop is closed (ros/loop_gate.py)

    def _go(self):
        self._t0 = time.perf_counter()
        self._loop.start()
        self.get_logger().info(
            f"ready: motion {self.motion.kind} at {self.p.rate_hz:g} Hz, depth {self.p.depth} m, "
            f"period {self.p.period} s, duration {self.p.duration_s or 'forever'} s, loop closed after "
            f"{self._gate.waited_s:.2f} s"
            + (f", flag point {tuple(round(c, 4) for c in self.motion.flag_point)} m"
               if self.motion.kind == "push_flag" else ""))

    def close(self):
        self._loop.stop()

    def _loop_error(self, e):
        if self.context.ok():               # not the context going down under a loop at SIGINT
            self.get_logger().error(f"script stopped: {type(e).__name__}: {e}")

    def _tick(self, k: int):
        if self._n_total is not None and k >= self._n_total:
            self.get_logger().info(f"script done: {k} poses in {time.perf_counter() - self._t0:.2f} s")
            self._loop.stop(timeout=0)
            rclpy.try_shutdown()          # ends spin(); main() exits 0
            return
        x, y, z = self.motion.device(k / self.p.rate_hz)
        stamp = cdr.split_stamp(self.get_clock().now().nanoseconds)
        self.pub.publish(self._enc.encode(stamp, (x, y, z, 0.0, 0.0, 0.0, 1.0)))


def main():
    main_exit(OperatorDemo)


if __name__ == "__main__":
    main()
