"""`virtual_device`: a simulated haptic device held by a modelled hand — the operator in the loop.

    ros2 run deform_sim_ros virtual_device --ros-args --params-file config/virtual_device.yaml

A device handle (mass, viscous and Coulomb friction, the ``max_force_n`` motor limit) held by a
hand modelled as a spring-damper that tracks a scripted target (the motions of operator_demo:
``press``, ``stroke``, ``hold``, ``push_flag``; deform_sim_ros.ros.trajectories), integrated at
``rate_hz`` (deform_sim_ros.core.haptic_device, equations (1)–(3)). Every tick it publishes the
handle's position on ``operator/pose`` (PoseStamped, frame ``frame_id``, stamped with the node's
clock) and moves under the latest ``operator/force_feedback`` (WrenchStamped, in ``frame_id``
or with an empty frame id; other frames are ignored, warned once per frame id). Feedback older
than ``feedback_timeout_s`` — or none yet — counts as zero. With ``passivity`` the feedback
goes through the ``controller`` (ros/passivity.py: ``tdpa_er`` by default, ``tdpa``) before the
motors; its observer runs either way. Topic names are relative (a
namespace moves them). After ``duration_s`` (0 = forever) the node exits 0, as on SIGINT.

It moves only once the loop is closed (deform_sim_ros.ros.loop_gate): operator/pose matched,
operator/force_feedback matched and a first feedback received (probe_node sends none before
sim_node's first wrench), logging one line while it waits; after ``start_timeout_s`` without it
the node stops with exit code 3 naming what was missing. Every published coordinate is a
normal float: finite (a non-finite state stops the loop) and never subnormal (flushed to 0).
"""
from __future__ import annotations

import math
import os
import threading
import time

import numpy as np
import rclpy
from geometry_msgs.msg import PoseStamped, WrenchStamped
from rclpy.node import Node

from ..core import SceneError
from ..core.haptic_device import DeviceParams, HandDevice
from ..ros import cdr, qos
from ..ros import params as P
from ..ros.executor import EXECUTORS, main_exit
from ..ros.loop_gate import LoopGate
from ..ros.passivity import CONTROLLERS, make_controller
from ..ros.rate import RateLoop
from ..ros.quiet_log import QuietLog
from .operator_demo import SPEC as _DEMO_SPEC
from .operator_demo import _motion_from

RO = "the device model and its loop are built at start-up"
TINY = np.finfo(np.float64).tiny      # smallest normal float (2.2e-308): below it, a coordinate is 0
_MOTION_PARAMS = ("scene", "motion", "depth", "clearance", "period", "stroke_angle", "flag_point", "settle_s",
                  "aim_at_particle", "device_scale", "device_offset", "start_timeout_s")

SPEC = [r for r in _DEMO_SPEC if r.name in _MOTION_PARAMS] + [
    P.Param("rate_hz", 1000.0, "device loop rate: integration step and rate of operator/pose", "Hz",
            low=100.0, high=5000.0, read_only=RO),
    P.Param("duration_s", 0.0, "run time before exiting (0: forever)", "s", low=0.0, high=1.0e6, read_only=RO),
    P.Param("mass_kg", 0.045, "apparent mass of the handle m", "kg", low=0.0, high=10.0, low_open=True, read_only=RO),
    P.Param("viscous_n_s_per_m", 0.05, "viscous friction b of the device", "N·s/m", low=0.0, high=100.0, read_only=RO),
    P.Param("coulomb_n", 0.04, "Coulomb friction F_c of the device", "N", low=0.0, high=10.0, read_only=RO),
    P.Param("max_force_n", 3.3, "motor limit: largest feedback magnitude rendered (Geomagic Touch peak 3.3 N)", "N",
            low=0.0, high=100.0, low_open=True, read_only=RO),
    P.Param("hand_stiffness_n_per_m", 200.0, "stiffness k_h of the hand's grip", "N/m", low=0.0, high=1.0e5,
            low_open=True, read_only=RO),
    P.Param("hand_damping_n_s_per_m", 4.0, "damping b_h of the hand's grip", "N·s/m", low=0.0, high=1.0e3, read_only=RO),
    P.Param("feedback_timeout_s", 0.1, "feedback older than this (or none yet) counts as zero", "s",
            low=0.0, high=10.0, low_open=True, read_only=RO),
    P.Param("passivity", True, "passivity controller on the feedback (deform_sim_ros.ros.passivity): damps "
            "what a delayed loop would otherwise inject; which one: controller (on by default: the shipped "
            "configuration, docs/teleop.md; false: the observer only)", read_only=RO),
    P.Param("controller", "tdpa_er", "with passivity on: tdpa (Hannaford & Ryu 2002) or tdpa_er (energy split by "
            "direction, reference-energy following: continuous damping, no chatter); off: observer only",
            choices=CONTROLLERS[1:], read_only=RO),
    P.Param("passivity_alpha_max", 0.0, "largest damping the controller renders (0: mass_kg · rate_hz, the "
            "stable limit of the device step)", "N·s/m", low=0.0, high=1.0e5, read_only=RO),
    P.Param("frame_id", "device", "frame_id of operator/pose, and expected on operator/force_feedback", read_only=RO),
    P.Param("trace_file", "", "write the loop's trace here (.npz, at exit: t, target, x, v, feedback received, "
            "force applied, passivity energy and damping, per tick; empty: off)", read_only=RO),
    P.Param("trace_max_s", 120.0, "longest trace kept (the first trace_max_s seconds)", "s", low=1.0, high=3600.0,
            read_only=RO),
    P.Param("executor", "events", "rclpy executor", choices=EXECUTORS, read_only=RO),
]


#: Columns of the trace (``trace_file``): time (s since start), the hand's target (m), the device's
#: position (m) and velocity (m/s), the feedback received (N, device frame, zero when stale), the
#: force applied to the device after the passivity controller (N), the observer's energy (J) and
#: the controller's damping α (N·s/m).
TRACE_COLUMNS = ("t", "target_x", "target_y", "target_z", "x", "y", "z", "vx", "vy", "vz",
                 "fb_x", "fb_y", "fb_z", "f_x", "f_y", "f_z", "energy_j", "alpha_n_s_per_m")


class VirtualDevice(Node):
    def __init__(self):
        super().__init__("virtual_device")
        p = self.p = P.declare(self, SPEC)
        self.log = QuietLog(self.get_logger())      # ≤ 1 line per cause per second
        self.executor_kind = p.executor
        try:
            self.motion = _motion_from(p)
        except SceneError as e:
            raise P.ParameterError("scene", p.scene, f"a scene that loads ({e})") from None
        self.h = 1.0 / p.rate_hz
        x0 = self.motion.device(0.0)
        self.device = HandDevice(DeviceParams(p.mass_kg, p.viscous_n_s_per_m, p.coulomb_n, p.max_force_n,
                                              p.hand_stiffness_n_per_m, p.hand_damping_n_s_per_m), x=x0)
        self.passivity = make_controller(p.controller if p.passivity else "none", self.h, mass_kg=p.mass_kg,
                                         alpha_max=p.passivity_alpha_max)
        self._lock = threading.Lock()
        self._fb = (0.0, 0.0, 0.0)
        self._fb_rx: float | None = None
        self._frames_warned: set[str] = set()
        self.n = {"feedback": 0, "wrong_frame": 0, "nonfinite": 0, "stale_ticks": 0}
        self._enc = cdr.pose_stamped_encoder(p.frame_id)
        self.pub = self.create_publisher(PoseStamped, "operator/pose", qos.HAPTIC_PUB)
        self.create_subscription(WrenchStamped, "operator/force_feedback", self._on_feedback, qos.HAPTIC_SUB,
                                 raw=True)
        self._gate = LoopGate(self, self.pub, "operator/force_feedback", p.start_timeout_s, self._go,
                              lambda: self._fb_rx is not None)
        self._n_total = int(round(p.duration_s * p.rate_hz)) if p.duration_s > 0 else None
        self._loop = RateLoop(p.rate_hz, self._tick, "virtual_device", on_error=self._loop_error)
        self._t0 = None
        if p.trace_file and not os.path.isdir(os.path.dirname(os.path.abspath(p.trace_file))):
            raise P.ParameterError("trace_file", p.trace_file, "a file in an existing directory (or empty: off)")
        self._trace = np.full((int(p.trace_max_s * p.rate_hz), len(TRACE_COLUMNS)), np.nan) if p.trace_file else None
        self._n_trace = 0
        self._trace_written = False

    def start(self):
        self._gate.start()              # the device moves once the loop is closed (ros/loop_gate.py)

    def _go(self):
        self._t0 = time.perf_counter()
        self._loop.start()
        d = self.device.params
        self.get_logger().info(
            f"ready: motion {self.motion.kind} at {self.p.rate_hz:g} Hz, hand k_h {d.hand_stiffness_n_per_m} N/m "
            f"b_h {d.hand_damping_n_s_per_m} N·s/m, device m {d.mass_kg} kg b {d.viscous_n_s_per_m} N·s/m "
            f"F_c {d.coulomb_n} N, limit {d.max_force_n} N, duration {self.p.duration_s or 'forever'} s, "
            f"passivity {self.p.controller if self.p.passivity else 'off (observer only)'}, loop closed after "
            f"{self._gate.waited_s:.2f} s")

    def close(self):
        self._loop.stop()
        self._write_trace()
        pc = self.passivity
        self.get_logger().info(f"passivity: energy_min_j={pc.energy_min:.6g} energy_j={pc.energy:.6g} "
                               f"dissipated_j={pc.dissipated:.6g} active_ticks={pc.active_samples}")

    def _write_trace(self):
        if self._trace is None or self._trace_written:
            return
        self._trace_written = True
        path = self.p.trace_file
        try:
            n = self._n_trace
            np.savez(path, columns=np.array(TRACE_COLUMNS), trace=self._trace[:n], passivity=self.p.passivity,
                     controller=self.p.controller if self.p.passivity else "none")
            self.get_logger().info(f"trace: {n} ticks written to {path}")
        except OSError as e:
            self.get_logger().error(f"trace_file {path!r}: {e}")

    def _loop_error(self, e):
        if self.context.ok():
            self.get_logger().error(f"device loop stopped: {type(e).__name__}: {e}")

    def _on_feedback(self, buf: bytes):
        now = time.monotonic()
        try:
            _sec, _nsec, fid, v = cdr.decode_stamped_vector(buf, 6)
        except ValueError as e:
            self.log.error("bad_feedback", f"operator/force_feedback: {e}")
            return
        if fid not in ("", self.p.frame_id):
            self.n["wrong_frame"] += 1
            if fid not in self._frames_warned:
                self._frames_warned.add(fid)
                self.get_logger().warning(f"operator/force_feedback in frame {fid!r} ignored (expected "
                                          f"{self.p.frame_id!r}); further ones are counted, not logged")
            return
        f = v[0:3]
        if not all(math.isfinite(c) for c in f):
            self.n["nonfinite"] += 1
            f = (0.0, 0.0, 0.0)
        with self._lock:
            self._fb, self._fb_rx = f, now
            self.n["feedback"] += 1

    def _tick(self, k: int):
        if self._n_total is not None and k >= self._n_total:
            pc = self.passivity
            self.get_logger().info(f"passivity: energy_min_j={pc.energy_min:.6g} energy_j={pc.energy:.6g} "
                                   f"dissipated_j={pc.dissipated:.6g} active_ticks={pc.active_samples}")
            self.get_logger().info(f"done: {k} poses in {time.perf_counter() - self._t0:.2f} s, "
                                   f"feedback received {self.n['feedback']}, stale ticks {self.n['stale_ticks']}, "
                                   f"wrong frame {self.n['wrong_frame']}")
            self._loop.stop(timeout=0)
            self._write_trace()
            rclpy.try_shutdown()
            return
        t = (k + 1) * self.h
        xt = self.motion.device(t)
        vt = (xt - self.motion.device(t - self.h)) / self.h
        now = time.monotonic()
        with self._lock:
            fresh = self._fb_rx is not None and now - self._fb_rx <= self.p.feedback_timeout_s
            f = self._fb if fresh else (0.0, 0.0, 0.0)
        if not fresh:
            self.n["stale_ticks"] += 1
        fb = f
        v0 = self.device.v.copy()
        f = self.passivity.step(f, v0)               # observer always; controller when enabled
        x = self.device.step(self.h, xt, f, vt)
        if self._trace is not None and self._n_trace < len(self._trace):
            self._trace[self._n_trace] = (t, *xt, *x, *self.device.v, *fb, *f, self.passivity.energy,
                                          self.passivity.alpha)
            self._n_trace += 1
        if not np.all(np.isfinite(x)):           # cannot happen with finite inputs (core docstring)
            raise FloatingPointError(f"device state not finite: {x}")
        x[np.abs(x) < TINY] = 0.0                # a subnormal (4.4e-323 seen) never leaves: flushed in the state
        self.device.v[np.abs(self.device.v) < TINY] = 0.0
        stamp = cdr.split_stamp(self.get_clock().now().nanoseconds)
        self.pub.publish(self._enc.encode(stamp, (float(x[0]), float(x[1]), float(x[2]), 0.0, 0.0, 0.0, 1.0)))


def main():
    main_exit(VirtualDevice)


if __name__ == "__main__":
    main()
