"""`sim_node`: the deformable body simulated at haptic rate, with mesh and wrench feedback.

    ros2 run deform_sim_ros sim_node --ros-args --params-file config/sim_node.yaml -p scene:=flag

Topic and service names are relative (``probe/pose`` is ``/probe/pose`` with no namespace and
``/robot1/probe/pose`` under ``-r __ns:=/robot1``); ``/diagnostics`` and ``/clock`` are global.

Subscribes ``probe/pose`` (PoseStamped, ``world_frame``): the latest probe centre is stored and
applied at the next physics step. Publishes

- ``probe/wrench`` (WrenchStamped, ``world_frame``) after every physics tick: the force the body
  exerts on the probe during the step, N; torque 0 (a spherical tool). Stamped with the simulated
  time of that step, t_s = t0 + (s + k_s)·dt (s = 1, 2, ... counts steps since the node started
  stepping, t0 = ROS time then, k_s = 0 until the first re-anchor): step s advances the body from
  t_{s−1} to t_s.
- ``probe/local_model`` (std_msgs/Float64MultiArray, one dimension labelled with its fields) after
  every tick with the wrench: the stamp, contact flag, applied centre, force, contact normal and
  signed depth, and the proxy's speed limit (deform_sim_ros.ros.local_model.LOCAL_MODEL_FIELDS),
  from which probe_node renders the force at every operator pose without waiting for the physics.
- ``deformable/time_anchor`` (std_msgs/Float64MultiArray ``step,sec,nanosec,skipped_steps``,
  reliable, transient local) at the first tick and at every re-anchor: step s has stamp
  (sec, nanosec). Honest time: when a tick's last step would be stamped more than
  ``max_stamp_lag_ms`` behind ROS time (the physics cannot keep up, or the process was frozen), whole steps of stamp
  time are skipped (k_s grows) so that stamps are ROS time again, the loop drops its backlog, and
  one warning is logged per event; /diagnostics is WARN with ``real_time_factor`` and ``lag_ms``
  (p99 of ROS time − stamp when the wrench is stamped, just before it is published). The body's own time stays continuous; re-simulation
  follows the anchors.
- ``deformable/probe_applied`` (PoseStamped, ``world_frame``) whenever the applied centre
  changes, stamped with t_s of the first step s that used it: the same stamp as that step's
  wrench. Re-simulating a bag applies each recorded centre just before the step with its stamp
  and reproduces the wrench sequence bit for bit (docs/architecture.md, "Determinism").
- ``deformable/mesh`` (visualization_msgs/Marker TRIANGLE_LIST, ``world_frame``, namespace
  ``deformable``) at ``mesh_rate_hz``, coloured by displacement, serialized from numpy
  (deform_sim_ros.ros.mesh_marker) and published as bytes. The physics thread only takes a
  frame (``Simulation.frame()``: a copy of x, or of a reduced model's z, µs); the mesh thread
  builds the positions from it without the interpreter lock (a reduced model's reconstruction
  x = X + Φz + G_res f), and encodes and publishes them itself (``mesh_publisher: thread``) or
  hands them to a child process that does (``process``, node ``<name>_mesh``,
  deform_sim_ros.ros.mesh_process: a publish holds the lock for milliseconds on a large mesh).
  ``auto`` (the default) picks the process from 20 000 triangles.
- ``deformable/scene`` (std_msgs/String, reliable, transient local, depth 1) once at start: the
  scene file's YAML text, its SHA-256, the integrator settings and the node settings re-simulation
  needs (deform_sim_ros/bag/session.py); a recorder started at any time receives it.
- ``deformable/keyframe`` (std_msgs/Float64MultiArray, reliable, volatile) at the first tick, after
  a reset, and every ``keyframe_period_s``: the whole simulation state after that tick (positions,
  velocities, the proxy's state, the step count: core/keyframe.py) with step s and its stamp, so
  that a recording started at any time re-simulates bit for bit from its first keyframe; it also
  carries the time anchors (below) since the previous keyframe (a late or lossy recorder may not
  have every deformable/time_anchor message). The
  physics thread only copies the state (at the first tick from the period on where the core's
  snapshot is due, within 16 steps: the keyframe then needs no second, "last good" state); a
  thread of its own encodes and publishes it.
- ``/diagnostics`` at ``diagnostics_rate_hz``: achieved physics rate, step time p50/p99, tick
  period p50/p99/max, energy, stability margin, divergences (level ERROR), mesh rate.
- ``/clock`` (rosgraph_msgs/Clock, the simulated time t_s) every tick when ``publish_clock``.

Services ``~/reset`` and ``deformable/reset`` (std_srvs/Trigger): the body returns to rest
(time 0, probe re-applied at the next step); the step count s goes on.

Timing: the physics runs in a :class:`~deform_sim_ros.ros.rate.RateLoop` thread at
``physics_rate_hz``, one tick = round(1/(rate·dt)) steps of the scene's dt (an integer ≥ 1, else
the node refuses to start, naming physics_rate_hz); the mesh and diagnostics run in threads of
their own; the executor only serves the subscription and the services. The step kernels are
compiled (or loaded from numba's cache) before the node logs "ready".

Shutdown: SIGINT or SIGTERM stops the three loops (asked together, then joined), destroys the
node and exits 0 (deform_sim_ros.ros.shutdown).

Parameters are live (``ros2 param set``): max_wrench_n, mesh_rate_hz (0 stops the mesh),
diagnostics_rate_hz, spin_window_us, max_stamp_lag_ms and mesh_color_full_scale_m apply at once, validated with the
start-up rules (a refused value keeps the old one); the others are read-only, each with its
reason in its description.

Safety: a step that diverges (the core raises SimulationDiverged after restoring its last verified
state, or rest after repeated ones, with the proxy letting go of its press over its re-acquisition
time: core/guard.py) is logged once as a warning, counted (``diverged_steps``, ``recoveries``) and
reported as WARN in /diagnostics for a few seconds; the wrench published is the restored state's,
which then ramps to zero, and the node keeps running. No wrench with a NaN/Inf component leaves
the node (replaced by zero, counted) and |force| is clamped to ``max_wrench_n``.
"""
from __future__ import annotations

import math
import queue
import sys
import threading
import time

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import PoseStamped, WrenchStamped
from rclpy.node import Node
from rosgraph_msgs.msg import Clock
from std_msgs.msg import Float64MultiArray, String
from std_srvs.srv import Trigger
from visualization_msgs.msg import Marker

from ..ros import cdr, qos
from ..ros import params as P
from ..ros.executor import EXECUTORS, main_exit
from ..ros.mesh_marker import MeshMarkerEncoder
from ..ros.mesh_process import MeshProcess
from ..ros.rate import RateLoop
from ..ros.stats import Ring
from ..ros.local_model import LOCAL_MODEL_FIELDS
from ..ros.quiet_log import QuietLog

MESH_PROCESS_MIN_TRIANGLES = 20000   # mesh_publisher 'auto': a child process from this many triangles

SPEC = [
    P.Param("scene", "sphere", "scene to simulate: a shipped name (config/<name>.yaml) or a path",
            read_only="the body is built at start-up; restart sim_node for another scene"),
    P.Param("physics_rate_hz", 1000.0, "physics tick rate; 1/(n·dt) for an integer n with the scene's dt", "Hz",
            low=1.0, high=20000.0,
            read_only="steps per tick and the stamps t0 + s·dt are fixed at start-up"),
    P.Param("mesh_rate_hz", 30.0, "rate of /deformable/mesh (0: off)", "Hz", low=0.0, high=240.0),
    P.Param("diagnostics_rate_hz", 1.0, "rate of /diagnostics", "Hz", low=0.01, high=50.0),
    P.Param("max_memory_mb", 0.0, "refuse a scene whose body is estimated above this (core/footprint.py); "
            "0: half of this machine's memory", "MB", low=0.0, high=1.0e9,
            read_only="the body is built at start-up; restart sim_node for another limit"),
    P.Param("max_wrench_n", 50.0, "clamp of |force| on /probe/wrench", "N", low=0.0, high=1.0e6, low_open=True),
    P.Param("probe_radius_m", 0.0, "probe sphere radius (0: the scene's contact.probe_radius)", "m",
            low=0.0, high=1.0, read_only="a session is re-simulated with one probe radius (bag resim)"),
    P.Param("world_frame", "world", "frame_id of the published messages (and expected on probe/pose)",
            read_only="the frame of a running session's messages does not change"),
    P.Param("mesh_color_full_scale_m", 0.01, "displacement shown as full red (0: no per-vertex colours)", "m",
            low=0.0, high=10.0),
    P.Param("publish_clock", False, "publish the simulated time on /clock every tick",
            read_only="nodes on use_sim_time follow /clock from the start"),
    P.Param("spin_window_us", 200.0, "physics loop: yield-wait this long before each deadline instead of "
            "sleeping (trades CPU for period jitter)", "µs", low=0.0, high=1000.0),
    P.Param("realtime_priority", 0, "physics thread: SCHED_FIFO priority (0: normal scheduling; needs "
            "CAP_SYS_NICE, refused → warning)", "", low=0, high=99,
            read_only="the physics thread's scheduling is set when it starts"),
    P.Param("executor", "events", "rclpy executor", choices=EXECUTORS,
            read_only="the executor is chosen at start-up"),
    P.Param("max_stamp_lag_ms", 4.0, "honest time: when the next step is due more than this behind ROS "
            "time, the stamps re-anchor to ROS time (the simulated time skipped is reported) instead of "
            "drifting behind", "ms", low=0.5, high=1000.0),
    P.Param("mesh_publisher", "auto", "where /deformable/mesh is encoded and published: 'thread' (a thread "
            "of sim_node), 'process' (a child process, node <name>_mesh: a publish holds the interpreter "
            "lock, 5-12 ms for the level-6 sphere's 81 920 triangles), 'auto' (process from "
            f"{MESH_PROCESS_MIN_TRIANGLES} triangles)", choices=("auto", "thread", "process"),
            read_only="the mesh publisher is set up at start-up"),
    P.Param("column_prefetch", True, "reduced models: compute the residual columns around the probe in a "
            "thread of their own, ahead of its touch, so that the physics thread rarely solves one",
            read_only="the prefetch thread is set up at start-up"),
    P.Param("keyframe_period_s", 1.0, "period of deformable/keyframe (the whole simulation state, from which a "
            "recording started at any time re-simulates exactly)", "s", low=0.01, high=3600.0,
            read_only="announced on deformable/scene at start-up"),
    P.Param("publish_local_model", True, "publish probe/local_model (the contact's local model, for "
            "probe_node to render the force at the device's rate) after every tick",
            read_only="subscribers are matched at start-up"),
]

TIME_ANCHOR_FIELDS = ("step", "sec", "nanosec", "skipped_steps")
REANCHOR_EVENT_GAP_S = 0.5     # re-anchors closer than this belong to one event (logged once)

DIVERGED_ERROR_HOLD_S = 5.0   # /diagnostics stays ERROR this long after a divergence
GIL_SWITCH_INTERVAL_S = 5e-4  # a waiting physics thread gets the GIL within ~0.5 ms (default 5 ms)


def steps_per_tick(rate_hz: float, dt: float) -> int:
    """Integer steps of ``dt`` per tick at ``rate_hz``; ParameterError if 1/rate is not n·dt."""
    ratio = 1.0 / (rate_hz * dt)
    n = round(ratio)
    if n < 1 or abs(ratio - n) > 1e-6 * ratio:
        raise P.ParameterError("physics_rate_hz", rate_hz,
                               f"1/(n·dt) for an integer n ≥ 1 with the scene's dt = {dt:g} s "
                               f"(e.g. {1.0 / dt:g} Hz, one step per tick)")
    return n


def _load(scene_name: str, max_memory_mb: float = 0.0):
    """The scene's Simulation; ParameterError naming ``scene`` if it does not load.

    The core is imported here, when the node loads its scene, not at module import: with numba
    it costs ~0.5 s (docs/nodes.md, "Import cost"), which a refused parameter need not pay."""
    from ..core import SceneError, Simulation, load_scene

    try:
        sim = Simulation(load_scene(scene_name), max_memory_mb=max_memory_mb or None)
    except SceneError as e:
        raise P.ParameterError("scene", scene_name, f"a valid scene ({e})") from None
    except FileNotFoundError as e:
        raise P.ParameterError("scene", scene_name, f"a shipped scene name or an existing file ({e})") from None
    return sim


class SimNode(Node):
    def __init__(self):
        super().__init__("sim_node")
        p = self.p = P.declare(self, SPEC)
        self.log = QuietLog(self.get_logger())      # ≤ 1 line per cause per second; counts in /diagnostics
        self.executor_kind = p.executor
        self.get_logger().info(f"starting: loading scene {p.scene!r} and its kernels (numba's cache; "
                               f"compiled on a first start without 'deform-sim warm')")
        self.sim = _load(p.scene, p.max_memory_mb)
        from ..core import SimulationDiverged  # loaded by _load
        self._diverged_error = SimulationDiverged
        if p.probe_radius_m > 0 and not self.sim.has_contact:
            raise P.ParameterError("probe_radius_m", p.probe_radius_m,
                                   f"0 for scene {p.scene!r}, which has no contact section")
        self.n_sub = steps_per_tick(p.physics_rate_hz, self.sim.dt)
        self.dt_ns = self.sim.dt * 1e9
        self._probe_radius = p.probe_radius_m if p.probe_radius_m > 0 else None
        # Energy is evaluated on a second instance, off the loop. It is built like the first (a deep
        # copy's arrays differ in flags, so numba would compile another specialisation) and is
        # stepped once here: the step kernels are compiled (or loaded from numba's cache) before
        # "ready", not in the physics thread's first tick, where a cold cache held it for 5-12 s.
        self._shadow = _load(p.scene)
        self._shadow.step(self.n_sub)
        self._shadow.energy()

        self._lock = threading.Lock()
        self._latest = None                             # latest probe centre (x, y, z), m
        self._applied = None                            # centre applied to the body
        self._reset_req = threading.Event()
        self._reset_done = threading.Event()
        self._frame_req = threading.Event()             # mesh thread asks for a positions copy
        self._frame_ready = threading.Event()
        self._frame = np.empty_like(self.sim.positions)  # the mesh thread's positions buffer
        self._frame_snap = None                          # sim.frame() taken in the physics thread
        self._frame_stamp = (0, 0)
        self._state_req = threading.Event()             # diagnostics thread asks for a state copy
        self._state_ready = threading.Event()
        self._state = None
        self._closing = False
        self.t0_ns = 0
        self.step_index = 0
        self.n_diverged = 0
        self.n_nonfinite = 0
        self.n_clamped = 0
        self.n_bad_pose = 0
        self.n_applied = 0
        self.last_divergence = ""
        self._t_diverged = -math.inf
        self.last_force = (0.0, 0.0, 0.0)
        self.peak_force = 0.0
        self.margin = self.sim.stability_margin()
        self.step_time = Ring(4096)
        self.mesh_encode = Ring(256)
        self.mesh_publish = Ring(256)
        self.mesh_reconstruct = Ring(256)
        self.n_mesh = 0
        self._diag_prev = None
        self._rt_warned = False
        self.stamp_skip = 0                             # steps of stamp time skipped by re-anchors
        self.n_reanchors = 0
        self.n_reanchor_events = 0
        self._t_last_reanchor = -math.inf
        self._event_skipped = 0
        self.stamp_lag = Ring(4096)                     # ROS time − stamp as each wrench is stamped, s

        self._wrench_enc = cdr.wrench_stamped_encoder(p.world_frame)
        self._applied_enc = cdr.pose_stamped_encoder(p.world_frame)
        # relative names: `-r __ns:=/robot1` moves them; /diagnostics and /clock stay global
        self.pub_wrench = self.create_publisher(WrenchStamped, "probe/wrench", qos.HAPTIC_PUB)
        self.pub_applied = self.create_publisher(PoseStamped, "deformable/probe_applied", qos.APPLIED)
        n_tri = len(self.sim.faces)
        self.mesh_mode = p.mesh_publisher if p.mesh_publisher != "auto" else (
            "process" if n_tri >= MESH_PROCESS_MIN_TRIANGLES else "thread")
        self._mesh_proc = None
        if self.mesh_mode == "process":
            self._mesh_topic = self.resolve_topic_name("deformable/mesh")
            self._mesh_proc = self._start_mesh_process(p.mesh_color_full_scale_m)
            self._mesh_restarts = 0
            self.pub_mesh = None
        else:
            self.pub_mesh = self.create_publisher(Marker, "deformable/mesh", qos.MESH)
        self.pub_diag = self.create_publisher(DiagnosticArray, "/diagnostics", qos.DIAGNOSTICS)
        self.pub_clock = self.create_publisher(Clock, "/clock", qos.CLOCK) if p.publish_clock else None
        self.pub_anchor = self.create_publisher(Float64MultiArray, "deformable/time_anchor", qos.APPLIED)
        self._anchor_enc = cdr.Float64ArrayEncoder(",".join(TIME_ANCHOR_FIELDS), len(TIME_ANCHOR_FIELDS))
        self.pub_scene = self.create_publisher(String, "deformable/scene", qos.SCENE)
        self.pub_keyframe = self.create_publisher(Float64MultiArray, "deformable/keyframe", qos.KEYFRAME)
        self._kf_queue = queue.Queue(maxsize=4)         # (node fields, core keyframe) for the keyframe thread
        self._kf_thread = None
        self._kf_next_ns = 0                            # stamp from which the next keyframe is due, ns
        self._kf_period_ns = round(p.keyframe_period_s * 1e9)
        self._kf_event = 1                              # 1: first tick, 2: after a reset, 0: periodic
        self.n_keyframes = 0
        self._kf_anchors = []                           # (step, sec, nanosec, skipped) since the last keyframe
        self.pub_local = None
        if p.publish_local_model and self.sim.has_contact:
            self.pub_local = self.create_publisher(Float64MultiArray, "probe/local_model", qos.HAPTIC_PUB)
            self._local_enc = cdr.Float64ArrayEncoder(",".join(LOCAL_MODEL_FIELDS), len(LOCAL_MODEL_FIELDS))
            self._vmax = float(self.sim.scene.contact.max_speed)
        self.create_subscription(PoseStamped, "probe/pose", self._on_probe_pose, qos.HAPTIC_SUB, raw=True)
        self.create_service(Trigger, "~/reset", self._on_reset)
        self.create_service(Trigger, "deformable/reset", self._on_reset)
        self._mesh_encoder = MeshMarkerEncoder(self.sim.faces, self.sim.rest_positions, p.world_frame,
                                               full_scale_m=p.mesh_color_full_scale_m)
        self._physics = RateLoop(p.physics_rate_hz, self._physics_tick, "physics",
                                 spin_window_s=p.spin_window_us * 1e-6, on_error=self._loop_error,
                                 realtime_priority=p.realtime_priority)
        self._mesh = (RateLoop(p.mesh_rate_hz, self._mesh_tick, "mesh", on_error=self._loop_error)
                      if p.mesh_rate_hz > 0 else None)
        self._diag = RateLoop(p.diagnostics_rate_hz, lambda k: self._diagnostics_tick(), "diagnostics",
                              on_error=self._loop_error)
        self._prefetcher = None                         # started in start()
        self._prefetch_on = bool(p.column_prefetch and hasattr(self.sim, "prefetch_columns") and self.sim.has_contact)
        if self._prefetch_on:               # the LU now, not in the prefetch thread beside the physics
            t_lu = self.sim.prepare_columns()
            self.get_logger().info(f"residual columns: sparse LU ready ({t_lu:.1f} s), prefetch on")
        P.live(self, SPEC, self._apply)

    def _apply(self, p, changed):
        """A live parameter set (the others are read-only): loop rates, spin window, mesh colours;
        max_wrench_n is read at every tick."""
        if "mesh_rate_hz" in changed:
            self._set_mesh_rate(p.mesh_rate_hz)
        if "diagnostics_rate_hz" in changed:
            self._diag.set_rate(p.diagnostics_rate_hz)
        if "spin_window_us" in changed:
            self._physics.spin_window_s = p.spin_window_us * 1e-6
        if "mesh_color_full_scale_m" in changed:
            self._mesh_encoder.full_scale_m = p.mesh_color_full_scale_m

    def _set_mesh_rate(self, rate_hz: float):
        if rate_hz <= 0:                        # off
            if self._mesh is not None:
                self._mesh.stop()
                self._mesh = None
        elif self._mesh is not None and self._mesh.running:
            self._mesh.set_rate(rate_hz)
        else:
            self._mesh = RateLoop(rate_hz, self._mesh_tick, "mesh", on_error=self._loop_error).start()

    def start(self):
        if self._mesh_proc is not None and not self._mesh_proc.wait_ready():
            raise RuntimeError(f"mesh_publisher 'process': the mesh process did not start "
                               f"({self._mesh_proc.error or 'no answer'}); use mesh_publisher:=thread")
        sys.setswitchinterval(GIL_SWITCH_INTERVAL_S)
        self.t0_ns = self.get_clock().now().nanoseconds
        self._physics.start()
        if self._mesh is not None:
            self._mesh.start()
        self._diag.start()
        self._publish_scene()
        self._kf_thread = threading.Thread(target=self._keyframe_loop, name="keyframe", daemon=True)
        self._kf_thread.start()
        if self._prefetch_on:
            from ..core.reduced import ColumnPrefetcher
            self._prefetcher = ColumnPrefetcher(self.sim)
        self.get_logger().info(
            f"ready: scene {self.p.scene!r} ({len(self.sim.positions)} vertices, {len(self.sim.faces)} "
            f"triangles), dt {self.sim.dt:g} s × {self.n_sub} per tick at {self.p.physics_rate_hz:g} Hz, "
            f"mesh {self.p.mesh_rate_hz:g} Hz ({self.mesh_mode}), t0 {self.t0_ns} ns")

    def close(self):
        """Stop the three loops within ~one tick: all are asked first, the mesh and diagnostics
        waits for the physics thread are released, then each is joined."""
        self._closing = True
        loops = [lp for lp in (self._physics, self._mesh, self._diag) if lp is not None]
        for loop in loops:
            loop.request_stop()
        self._frame_ready.set()
        self._state_ready.set()
        for loop in loops:
            loop.join(2.0)
        if self._kf_thread is not None:
            try:
                self._kf_queue.put_nowait(None)
            except queue.Full:
                pass
            self._kf_thread.join(2.0)
        if self._mesh_proc is not None:
            self._mesh_proc.close()
        if self._prefetcher is not None:
            self._prefetcher.stop(2.0)

    def _publish_scene(self):
        """deformable/scene: the scene's YAML text and hash, integrator and node settings."""
        from ..bag.session import scene_document
        from ..core.scene import resolve_scene_path
        try:
            path = resolve_scene_path(self.p.scene)
            text = path.read_text(encoding="utf-8")
        except Exception as e:  # noqa: BLE001 - the scene loaded, so this does not happen
            self.get_logger().error(f"deformable/scene: cannot read the scene file: {e}")
            return
        it = self.sim.scene.integrator
        integrator = {"method": it.method, "dt": it.dt, "substeps": it.substeps, "on_unstable": it.on_unstable,
                      "max_substeps": it.max_substeps, "energy_guard": it.energy_guard,
                      "substeps_at_start": self.sim.substeps}
        node = {"name": self.get_fully_qualified_name(), "physics_rate_hz": self.p.physics_rate_hz,
                "steps_per_tick": self.n_sub, "probe_radius_m": self.p.probe_radius_m,
                "world_frame": self.p.world_frame, "keyframe_period_s": self.p.keyframe_period_s,
                "t0_ns": self.t0_ns}
        from ..core.scene import CONFIG_DIR
        shipped = path.resolve().parent == CONFIG_DIR.resolve() or path.parent.name == "config"
        where = f"config/{path.name}" if shipped else str(path)     # no machine path for a shipped scene
        msg = String(data=scene_document(self.p.scene, where, text, integrator, node))
        self.pub_scene.publish(msg)

    def _keyframe_tick(self):
        """In the physics thread, after a tick's step: copy the state when a keyframe is due (the
        first tick, after a reset, then from every keyframe_period_s of stamp time — ROS time,
        honest time re-anchors included — on, at the first tick where the core's snapshot is due)."""
        from ..core import keyframe
        s = self.step_index
        t_s = self.stamp_ns(s)
        if self._kf_event == 0 and (t_s < self._kf_next_ns or not keyframe.due(self.sim)):
            return
        sec, nsec = cdr.split_stamp(t_s)
        item = ((s, sec, nsec, self.stamp_skip, self.n_sub, self._kf_event), keyframe.take(self.sim),
                {"anchors": np.array(self._kf_anchors, dtype=np.float64).ravel()})
        self._kf_anchors = []
        self._kf_event = 0
        self._kf_next_ns = t_s + self._kf_period_ns     # stamp time: ROS time, also when the physics lags
        try:
            self._kf_queue.put_nowait(item)
        except queue.Full:
            self.get_logger().warning("deformable/keyframe: the keyframe thread is behind; keyframe dropped",
                                      throttle_duration_sec=5.0)

    def _keyframe_loop(self):
        from ..bag.session import encode_keyframe
        while True:
            item = self._kf_queue.get()
            if item is None or self._closing:
                return
            try:
                self.pub_keyframe.publish(encode_keyframe(*item))
                self.n_keyframes += 1
            except Exception as e:  # noqa: BLE001 - the context going down at shutdown
                if self.context.ok():
                    self.get_logger().error(f"deformable/keyframe: {type(e).__name__}: {e}",
                                            throttle_duration_sec=5.0)

    def _loop_error(self, e):
        if self.context.ok():               # not the context going down under a loop at SIGINT
            self.get_logger().error(f"loop stopped: {type(e).__name__}: {e}")

    def stamp_ns(self, s: int) -> int:
        """t_s = t0 + (s + skipped)·dt in ns: step s's stamp, after the re-anchors so far."""
        return self.t0_ns + round((s + self.stamp_skip) * self.dt_ns)

    def stamp_of(self, s: int) -> tuple[int, int]:
        """(sec, nanosec) of :meth:`stamp_ns`."""
        return cdr.split_stamp(self.stamp_ns(s))

    def _publish_anchor(self, s: int, skipped: int):
        sec, nsec = self.stamp_of(s)
        self._kf_anchors.append((s, sec, nsec, skipped))     # the next keyframe carries them too
        self.pub_anchor.publish(self._anchor_enc.encode((float(s), float(sec), float(nsec), float(skipped))))

    def _keep_time(self, now_ns: int):
        """Honest time, before a tick's wrench goes out: if the step just computed is stamped more
        than max_stamp_lag_ms behind ROS time (the physics fell behind: a busy CPU, a freeze),
        skip whole steps of stamp time so that its stamp is ROS time again, tell the loop to drop
        its backlog, and announce the new step ↔ stamp pair on deformable/time_anchor (re-
        simulation follows it; the centre applied to this step keeps the stamp it was published
        with, which the previous anchor maps to this step). One warning per event (re-anchors
        closer than REANCHOR_EVENT_GAP_S belong to one)."""
        s = self.step_index
        lag_ns = now_ns - self.stamp_ns(s)
        if lag_ns <= self.p.max_stamp_lag_ms * 1e6:
            return
        m = int(lag_ns // self.dt_ns)
        self.stamp_skip += m
        self.n_reanchors += 1
        self._physics.reanchor()
        self._publish_anchor(s, m)
        now = time.monotonic()
        if now - self._t_last_reanchor > REANCHOR_EVENT_GAP_S:
            self.n_reanchor_events += 1
            self._event_skipped = 0
            self.get_logger().warning(
                f"physics behind ROS time by {lag_ns * 1e-6:.1f} ms (> max_stamp_lag_ms "
                f"{self.p.max_stamp_lag_ms:g}): stamps re-anchored to ROS time, {m * self.sim.dt * 1e3:.1f} ms of "
                f"simulated time skipped; further re-anchors of this event are counted in /diagnostics")
        self._event_skipped += m
        self._t_last_reanchor = now

    # ------------------------------------------------------------- inputs
    def _on_probe_pose(self, buf: bytes):
        try:
            _sec, _nsec, frame, v = cdr.decode_stamped_vector(buf, 7)
        except ValueError as e:
            self.log.error("bad_probe_pose", f"probe/pose: {e}")
            return
        c = (v[0], v[1], v[2])
        if not all(math.isfinite(x) for x in c) or frame not in ("", self.p.world_frame):
            self.n_bad_pose += 1
            self.log.warning("rejected_probe_pose", f"probe/pose ignored: centre {c} in frame {frame!r} "
                             f"(expected finite values in frame {self.p.world_frame!r} or '')")
            return
        with self._lock:
            self._latest = c
        if self._prefetcher is not None:
            self._prefetcher.update(c)

    def _on_reset(self, request, response):
        self._reset_done.clear()
        self._reset_req.set()
        response.success = self._reset_done.wait(2.0)
        response.message = "body reset to rest" if response.success else "physics loop did not answer"
        self.get_logger().info(response.message)
        return response

    # ------------------------------------------------------------- physics (1 kHz thread)
    def _physics_tick(self, _k: int):
        sim = self.sim
        if self._reset_req.is_set():
            sim.reset()
            self._kf_event = 2
            self._applied = None
            self._reset_req.clear()
            self._reset_done.set()
        with self._lock:
            c = self._latest
        if c is not None and c != self._applied:
            sim.set_probe(c, self._probe_radius)
            self._applied = c
            self.n_applied += 1
            self.pub_applied.publish(self._applied_enc.encode(self.stamp_of(self.step_index + 1),
                                                              (c[0], c[1], c[2], 0.0, 0.0, 0.0, 1.0)))
        t = time.perf_counter()
        diverged = False
        try:
            sim.step(self.n_sub)
            fx, fy, fz = sim.probe_force
        except self._diverged_error as e:
            fx, fy, fz = sim.probe_force          # the restored state's, fading out (core/guard.py)
            diverged = True
            self._diverged(e)
        self.step_time.append(time.perf_counter() - t)
        self.step_index += self.n_sub
        now_ns = self.get_clock().now().nanoseconds
        if _k == 0:
            self._publish_anchor(self.step_index, 0)
        else:
            self._keep_time(now_ns)
        stamp_ns = self.stamp_ns(self.step_index)
        self.stamp_lag.append((now_ns - stamp_ns) * 1e-9)
        stamp = cdr.split_stamp(stamp_ns)
        force = self._safe_force(fx, fy, fz)
        self.pub_wrench.publish(self._wrench_enc.encode(stamp, force))
        if self.pub_local is not None and self._applied is not None:
            self._publish_local(stamp, force, diverged)
        if self.pub_clock is not None:
            self.pub_clock.publish(cdr.encode_clock(stamp))
        self._keyframe_tick()
        if self._frame_req.is_set():
            self._frame_req.clear()
            self._frame_snap = sim.frame()     # a copy of x, or of a reduced model's z: µs
            self._frame_stamp = stamp
            self._frame_ready.set()
        if self._state_req.is_set():
            self._state_req.clear()
            self._state = sim.get_state(positions=False)      # the shadow's energy needs no x
            self.margin = sim.stability_margin()
            self._state_ready.set()

    def _publish_local(self, stamp, force, diverged: bool):
        """probe/local_model: the contact's local model after this tick (ros/local_model.py)."""
        active, n, depth, _f = self.sim.contact_info()
        if diverged:                            # its wrench is zero: a held zero, no plane
            active, n, depth = False, (0.0, 0.0, 0.0), 0.0
        c = self._applied
        self.pub_local.publish(self._local_enc.encode((
            float(stamp[0]), float(stamp[1]), 1.0 if active else 0.0, c[0], c[1], c[2],
            force[0], force[1], force[2], float(n[0]), float(n[1]), float(n[2]), depth, self._vmax)))

    def _diverged(self, e):
        self.n_diverged += 1
        self.last_divergence = str(e)
        self._t_diverged = time.monotonic()
        self.log.warning("diverged", f"step {self.step_index + self.n_sub}: {e}; recovered "
                         f"({getattr(self.sim, 'last_recovery', '')}), the press fades out; "
                         f"{self.n_diverged} so far")

    def _safe_force(self, fx, fy, fz):
        """Finite, |f| ≤ max_wrench_n; (fx, fy, fz, 0, 0, 0)."""
        if not (math.isfinite(fx) and math.isfinite(fy) and math.isfinite(fz)):
            self.n_nonfinite += 1
            fx = fy = fz = 0.0
        n = math.sqrt(fx * fx + fy * fy + fz * fz)
        limit = self.p.max_wrench_n             # once: a live parameter
        if n > limit:
            s = limit / n
            fx, fy, fz = fx * s, fy * s, fz * s
            self.n_clamped += 1
            n = limit
        self.last_force = (fx, fy, fz)
        if n > self.peak_force:
            self.peak_force = n
        return (fx, fy, fz, 0.0, 0.0, 0.0)

    # ------------------------------------------------------------- mesh (30 Hz thread)
    def _mesh_tick(self, _k: int):
        self._frame_ready.clear()
        self._frame_req.set()
        if not self._frame_ready.wait(0.5) or self._closing:
            return
        t = time.perf_counter()
        pos = self.sim.frame_positions(self._frame_snap, self._frame)    # off the physics thread, no GIL
        t1 = time.perf_counter()
        self.mesh_reconstruct.append(t1 - t)
        if self._mesh_proc is not None:
            mp_ = self._mesh_proc
            mp_.submit(pos, self._frame_stamp, self._mesh_encoder.full_scale_m)
            for enc_s, pub_s in mp_.timings:
                self.mesh_encode.append(enc_s)
                self.mesh_publish.append(pub_s)
                self.n_mesh += 1
            mp_.timings.clear()
            if not mp_.alive() and not self._closing:
                self._restart_mesh_process(mp_)
            return
        buf = self._mesh_encoder.encode(pos, self._frame_stamp)
        t2 = time.perf_counter()
        self.pub_mesh.publish(buf)
        self.mesh_encode.append(t2 - t1)
        self.mesh_publish.append(time.perf_counter() - t2)
        self.n_mesh += 1

    def _start_mesh_process(self, full_scale_m: float) -> MeshProcess:
        return MeshProcess(self.sim.faces, self.sim.rest_positions, self.p.world_frame, self._mesh_topic,
                           f"{self.get_name()}_mesh", self.get_namespace(), full_scale_m, environ=_CHILD_ENV)

    def _restart_mesh_process(self, dead: MeshProcess):
        """The mesh process died (killed, out of memory): start another, in this (mesh) thread —
        the physics goes on meanwhile; /deformable/mesh resumes without a restart of sim_node."""
        code = dead._proc.exitcode
        dead.close(0.1)
        self._mesh_restarts += 1
        self.log.error("mesh_process_exited", f"the mesh process exited (code {code}); starting another "
                       f"(restart {self._mesh_restarts})")
        new = self._start_mesh_process(self._mesh_encoder.full_scale_m)
        if not new.wait_ready():
            self.log.error("mesh_process_start", f"the new mesh process did not start ({new.error or 'no answer'})")
        new.dropped += dead.dropped
        self._mesh_proc = new

    # ------------------------------------------------------------- diagnostics (1 Hz thread)
    def _diagnostics_tick(self):
        try:
            self._publish_diagnostics()
        except Exception as e:  # noqa: BLE001 - a report is lost, the node goes on
            if self.context.ok():
                self.log.error("diagnostics", f"/diagnostics: {type(e).__name__}: {e}")

    def _publish_diagnostics(self):
        self._state_ready.clear()
        self._state_req.set()
        energy = float("nan")
        ready = self._state_ready.wait(0.5)
        if self._closing:
            return
        if ready and self._state is not None:
            self._shadow.set_state(self._state)
            energy = self._shadow.energy()
        now = time.monotonic()
        ticks, steps, n_mesh = self._physics.ticks, self.step_index, self.n_mesh
        if self._diag_prev is None:
            rate = mesh_rate = rtf = float("nan")
        else:
            t_prev, ticks_prev, mesh_prev, steps_prev = self._diag_prev
            rate = (ticks - ticks_prev) / (now - t_prev)          # ticks/s
            mesh_rate = (n_mesh - mesh_prev) / (now - t_prev)
            rtf = (steps - steps_prev) * self.sim.dt / (now - t_prev)   # simulated s per wall s
        self._diag_prev = (now, ticks, n_mesh, steps)
        lag_ms = self.stamp_lag.percentile([50, 99]) * 1e3
        behind = now - self._t_last_reanchor < max(2.0 / self.p.diagnostics_rate_hz, REANCHOR_EVENT_GAP_S)
        lp = self._physics
        per = lp.periods.percentile([50, 99]) * 1e3
        st_ms = self.step_time.percentile([50, 99]) * 1e3
        target = self.p.physics_rate_hz
        st = DiagnosticStatus(name="sim_node: physics", hardware_id=self.p.scene)
        if lp.error is not None:
            st.level, st.message = DiagnosticStatus.ERROR, f"physics loop stopped: {lp.error}"
        elif now - self._t_diverged < DIVERGED_ERROR_HOLD_S:
            st.level = DiagnosticStatus.WARN
            st.message = (f"simulation diverged and recovered ({self.n_diverged} so far): "
                          f"{getattr(self.sim, 'last_recovery', '') or self.last_divergence}")
        elif lp.error is not None:
            st.level, st.message = DiagnosticStatus.ERROR, f"physics loop stopped: {lp.error}"
        elif self.margin <= 0.0:
            st.level, st.message = DiagnosticStatus.WARN, f"stability margin {self.margin:.3f} ≤ 0"
        elif behind or (math.isfinite(rate) and rate < 0.95 * target):
            st.level = DiagnosticStatus.WARN
            st.message = (f"physics behind real time: real_time_factor {rtf:.2f}, lag p99 {lag_ms[1]:.1f} ms, "
                          f"{self.n_reanchors} re-anchors ({self.stamp_skip * self.sim.dt:.3f} s of simulated "
                          f"time skipped in all)")
        else:
            st.level, st.message = DiagnosticStatus.OK, f"physics at {rate:.0f} Hz"
        values = {
            "achieved_rate_hz": f"{rate:.1f}", "target_rate_hz": f"{target:g}",
            "steps_per_tick": self.n_sub, "dt_s": f"{self.sim.dt:g}",
            "step_time_p50_ms": f"{st_ms[0]:.4f}", "step_time_p99_ms": f"{st_ms[1]:.4f}",
            "period_p50_ms": f"{per[0]:.4f}", "period_p99_ms": f"{per[1]:.4f}",
            "period_max_ms": f"{lp.periods.max() * 1e3:.4f}",
            "lateness_p99_ms": f"{lp.lateness.percentile(99) * 1e3:.4f}",
            "skipped_ticks": lp.skipped, "ticks": ticks, "steps": steps,
            "real_time_factor": f"{rtf:.4f}", "lag_ms": f"{lag_ms[1]:.3f}", "lag_p50_ms": f"{lag_ms[0]:.3f}",
            "lag_max_ms": f"{self.stamp_lag.max() * 1e3:.3f}", "reanchors": self.n_reanchors,
            "reanchor_events": self.n_reanchor_events, "skipped_steps": self.stamp_skip,
            "sim_time_s": f"{self.sim.time:.6f}", "t0_ns": self.t0_ns,
            "energy_j": f"{energy:.6g}", "stability_margin": f"{self.margin:.6f}",
            "probe_force_n": f"{math.sqrt(sum(c * c for c in self.last_force)):.6f}",
            "peak_force_n": f"{self.peak_force:.6f}",
            "diverged_steps": self.n_diverged, "last_divergence": self.last_divergence,
            "recoveries": getattr(self.sim, "recoveries", 0),
            "nonfinite_wrenches": self.n_nonfinite, "clamped_wrenches": self.n_clamped,
            "rejected_probe_poses": self.n_bad_pose, "applied_poses": self.n_applied,
            "keyframes": self.n_keyframes,
            "mesh_rate_hz": f"{mesh_rate:.2f}", "mesh_messages": n_mesh,
            "mesh_encode_p50_ms": f"{self.mesh_encode.percentile(50) * 1e3:.3f}",
            "mesh_publish_p50_ms": f"{self.mesh_publish.percentile(50) * 1e3:.3f}",
            "mesh_reconstruct_p50_ms": f"{self.mesh_reconstruct.percentile(50) * 1e3:.3f}",
            "mesh_publisher": self.mesh_mode,
            "mesh_frames_dropped": 0 if self._mesh_proc is None else self._mesh_proc.dropped,
            "mesh_process_restarts": 0 if self._mesh_proc is None else self._mesh_restarts,
            "triangles": len(self.sim.faces), "realtime": lp.realtime,
            **self.log.diagnostics(),
        }
        sim = self.sim
        if hasattr(sim, "residual_columns"):            # a reduced model: where its residual columns came from
            values.update({"residual_columns_in_step": sim.residual_columns,
                           "residual_solve_in_step_s": f"{sim.residual_solve_s:.3f}",
                           "residual_columns_prefetched": getattr(sim, "residual_columns_prefetched", 0),
                           "residual_prefetch_s": f"{getattr(sim, 'residual_prefetch_s', 0.0):.3f}",
                           "residual_columns_loaded": sim.residual_columns_loaded,
                           "column_prefetch": "off" if self._prefetcher is None else
                           ("stopped: " + repr(self._prefetcher.error) if self._prefetcher.error else "on")})
        if lp.realtime.startswith("refused") and not self._rt_warned:
            self._rt_warned = True
            self.get_logger().warning(f"realtime_priority {self.p.realtime_priority}: {lp.realtime}; "
                                      f"running at normal priority")
        st.values = [KeyValue(key=k, value=str(v)) for k, v in values.items()]
        arr = DiagnosticArray(status=[st])
        arr.header.stamp = self.get_clock().now().to_msg()
        self.pub_diag.publish(arr)


_CHILD_ENV: dict = {}      # environment the mesh process gets back (main(): its DDS transports)


def main():
    """sim_node on Fast DDS's UDPv4 transport only, as probe_node (ros/transport.py): a process
    stopped or killed inside a publish into a shared-memory port keeps that port's mutex, and every
    other publisher into it waits — sim_node's physics thread, which holds the GIL through
    ``publish()``, for as long (seen with its own mesh process: SIGSTOPped, no wrench left sim_node
    until SIGCONT; SIGKILLed mid-publish, one publish per second, Fast DDS's port health check, for
    a minute). A loopback UDP send never waits for its receiver. The mesh process gets the caller's
    transports back (shared memory for a large Marker): a stopped one can then hold only other
    shared-memory publishers, never the physics."""
    from ..ros.transport import avoid_shared_memory_stalls
    _CHILD_ENV.update(avoid_shared_memory_stalls())
    main_exit(SimNode)


if __name__ == "__main__":
    main()
