"""`probe_node`: the operator's device pose drives the probe; the contact force goes back.

    ros2 run deform_sim_ros probe_node --ros-args --params-file config/probe.yaml

Subscribes ``operator/pose`` (PoseStamped, device frame) and ``probe/wrench`` (WrenchStamped,
world frame, from sim_node). Publishes ``probe/pose`` (PoseStamped, ``world_frame``),
``operator/force_feedback`` (WrenchStamped, ``device_frame``) — relative names, so a namespace
(``-r __ns:=/robot1``) moves them; the driver topics resolve the same way —, optionally the same force as
``geometry_msgs/Wrench`` and ``geometry_msgs/Vector3`` on the driver topics named by
``wrench_command_topic`` / ``vector3_command_topic`` (empty: off), and ``/diagnostics``.
Service ``~/clutch`` (std_srvs/SetBool): data=true disengages (probe holds, device moves
freely), data=false re-engages without a jump (deform_sim_ros.ros.teleop).

Pose path: each accepted operator pose is mapped (scale, rotation, offset, workspace box) and
published at once, keeping the operator's header stamp. Rejected (deform_sim_ros.ros.pose_guard):
NaN/Inf components, a non-unit quaternion, a frame_id other than ``device_frame`` (or empty),
and jumps faster than ``max_speed_mps`` by receive time (a jump that lasts ``reacquire_hold_s``
is re-acquired). Logged at most once per cause per second (QuietLog, with the count since the last line),
counted in /diagnostics, never passed on.

Re-acquisition (deform_sim_ros.ros.reacquire): the first pose, the first after a gap longer than
``stale_timeout_s`` (a restarted or newly connected device), a sustained jump and the first pose
after a live mapping change (scale, offset, rotation, workspace) are never followed in a step:
the probe starts where it is — its last published centre, or for a restarted probe_node the
simulation's probe (the centre of the last probe/local_model) — and closes its offset from the
device along the critically damped path of the simulation's proxy (time constant
``reacquire_time_s``, offset speed ≤ ``reacquire_speed_mps``), the device's own motion passed
through at once. Only a first pose with nothing known of the simulation's probe is taken as is
(the simulation's proxy then presses in along the same path).

The loop closes in order: before a first probe/wrench or probe/local_model arrives nothing is
published on operator/force_feedback (a device that never got a command renders none), so an
operator's first feedback says that the simulation is there (virtual_device and operator_demo
wait for it before they move).

Real drivers (deform_sim_ros.ros.device_io, docs/devices.md): ``device_profile`` geomagic_touch
takes the driver's ``pose`` (PoseStamped) instead of ``operator/pose`` and also sends the feedback
on its ``force_command`` (WrenchStamped); force_dimension takes ``robot/feedback/position``
(Point, stamped with its receive time) and ``robot/feedback/velocity`` (Vector3) and sends
``robot/command/force`` (Vector3); ``device_namespace`` moves them.

Parameters are live (``ros2 param set``): the mapping (scale, offset, rotation, workspace), the
force shaping (force_scale, max_force_n, max_force_rate_n_per_s), the guard (max_speed_mps),
stale_timeout_s and the two rates apply from the next pose / wrench / tick, validated with the
start-up rules, the workspace and rotation rules included (a refused value keeps the old one). A
lower max_force_n holds from the very next feedback. Frames, driver topics and the executor are
read-only.

Force path, at transport speed (``local_model``, the default): sim_node publishes with every tick
``probe/local_model`` (deform_sim_ros.ros.local_model: the contact's tangent plane, depth and
force for the centre it applied); at every accepted operator pose the model is evaluated at the
probe centre just mapped, F(x), and f_d = sat(k·Rᵀ·F(x)) rate-limited (deform_sim_ros.ros.feedback)
is published at once, stamped with the operator pose's stamp: the force for the pose the device
has now, one hop after it, at the device's rate whatever the physics rate; at x = x₀ it is the
simulation's force. With ``local_model`` false, or while no local model arrives (a sim_node with
``publish_local_model`` false), f_d is published on every /probe/wrench instead, stamped with the
wrench's stamp (the simulated time of the step). The model (``local_model_type``) is by
default ``mediated``, the shipped configuration (docs/teleop.md): the operator side's own contact
model (MediatedContactModel: model-mediated teleoperation, for a probe_node beside the device
with the network towards sim_node; late updates drift it, never step it), which takes the body's
rest surface from sim_node's transient-local ``deformable/scene`` (``mediated_prior_geometry``)
so that the first touch is rendered before any local model has come back — while the simulation
answers with wrenches; ``tracking`` extrapolates the simulation's force about its last pose
(LocalContactModel, probe_node beside sim_node). A watchdog at
``watchdog_rate_hz`` publishes zero force while the input is stale: no operator pose for
``stale_timeout_s`` (the probe then holds where it is), no wrench for ``stale_timeout_s``, or
the clutch is disengaged. Torque is always zero (3-DOF devices).
"""
from __future__ import annotations

import math
import os
import queue
import sys
import threading
import time

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import PoseStamped, Vector3, Wrench, WrenchStamped
from rclpy.node import Node
from std_msgs.msg import Float64MultiArray, String
from std_srvs.srv import SetBool

from ..ros import cdr, device_io, qos, shutdown
from ..ros import params as P
from ..ros.executor import EXECUTORS, main_exit
from ..ros.feedback import ForceShaper
from ..ros.local_model import LOCAL_MODEL_FIELDS, LocalContactModel, MediatedContactModel, surface_prior
from ..ros.pose_guard import PoseGuard
from ..ros.deadman import Deadman, close_in_background
from ..ros.transport import avoid_shared_memory_stalls
from ..ros.quiet_log import QuietLog
from ..ros.reacquire import Reacquisition, device_step
from ..ros.rate import RateLoop
from ..ros.teleop import TeleopMap, quat_from_rpy

GIL_SWITCH_INTERVAL_S = 5e-4  # as sim_node: a thread waiting for the GIL gets it within ~0.5 ms (default 5 ms)

# Bounds a device can trust (issue 16, goal 5). The output is sat(force_scale · Rᵀ f) with
# |sat(f)| ≤ max_force_n, so no force_scale can put more than max_force_n on the device, and
# max_force_n itself stops at MAX_FORCE_CEILING_N. No positive value may silently zero the output:
# each floor is the least value that still renders a force a hand can feel.
MAX_FORCE_CEILING_N = 20.0       # hard ceiling of max_force_n: a large desktop device's peak (Force
                                 # Dimension omega.x: 12 N, sigma.7: 20 N); above that it is a robot arm
MIN_FORCE_N = 0.01               # below 10 mN no desktop device renders a force (a Touch's own Coulomb
                                 # friction is ~0.04 N): a smaller max_force_n would silently zero it
MIN_FORCE_SCALE = 0.01           # a scale below 1 % renders a 5 N contact as < 50 mN: no feedback
MIN_FORCE_RATE_N_PER_S = 1.0     # slower, and a 3.3 N contact takes longer than 3 s to be felt
MIN_STALE_TIMEOUT_S = 0.01       # shorter than ten 1 kHz periods: ordinary jitter would zero the feedback
MAX_STALE_TIMEOUT_S = 0.5        # longer, and a silent operator is pushed by a force half a second old
SOFT_START_TAUS = 10.0           # the soft start lasts ≥ 10 reacquire_time_s: the critically damped rest
                                 # (1 + 10)·e^{−10} = 5·10⁻⁴ of the offset (simulation's proxy, same τ)
SOFT_START_QUIET_S = 0.1         # ... and until the feedback has been on target for 0.1 s (a simulation that
                                 # lags under load holds its force, then steps: on target is not enough)
SOFT_START_FRESH_S = 0.02        # ... counting only while the simulation answers (its last message ≤ 20 ms old)
MIN_TICK_S = 1e-3                # one 1 kHz device tick
SOFT_START_MAX_EXTRA_S = 2.0     # it ends ≤ 2 s later even off target (a contact whose own force steps)

SPEC = [
    P.Param("scale", 1.0, "world metres per device metre", "", low=0.0, high=100.0, low_open=True),
    P.Param("offset", [0.0, 0.0, 0.0], "world position of the device origin", "m", length=3, low=-100, high=100),
    P.Param("rotation_rpy", [0.0, 0.0, 0.0], "device→world rotation as fixed-axis roll, pitch, yaw",
            "rad", length=3, low=-2 * math.pi, high=2 * math.pi),
    P.Param("rotation_xyzw", [0.0, 0.0, 0.0, 1.0], "device→world rotation as a quaternion (x, y, z, w); "
            "used instead of rotation_rpy when not the identity", "", length=4, low=-1.0, high=1.0,
            check=lambda q: None if sum(c * c for c in q) > 1e-6 else "a non-zero quaternion"),
    P.Param("workspace_min", [-1.0, -1.0, -1.0], "lower corner of the world workspace box", "m", length=3,
            low=-100, high=100),
    P.Param("workspace_max", [1.0, 1.0, 1.5], "upper corner of the world workspace box", "m", length=3,
            low=-100, high=100),
    P.Param("force_scale", 1.0, "device newtons per world newton (the output is saturated at max_force_n "
            "after scaling: no scale exceeds it)", "", low=MIN_FORCE_SCALE, high=100.0),
    P.Param("max_force_n", 3.3, "saturation of |force feedback|: the device's limit (Geomagic Touch peak: "
            f"3.3 N; hard ceiling {MAX_FORCE_CEILING_N:g} N, floor {MIN_FORCE_N:g} N)", "N",
            low=MIN_FORCE_N, high=MAX_FORCE_CEILING_N),
    P.Param("max_force_rate_n_per_s", 500.0, "limit of |d(force feedback)/dt|", "N/s",
            low=MIN_FORCE_RATE_N_PER_S, high=1.0e6),
    P.Param("stale_timeout_s", 0.1, "no operator pose (or wrench) for this long: zero feedback, probe holds",
            "s", low=MIN_STALE_TIMEOUT_S, high=MAX_STALE_TIMEOUT_S),
    P.Param("max_speed_mps", 2.0, "device poses implying a faster motion (by receive time) are rejected", "m/s",
            low=0.0, high=100.0, low_open=True),
    P.Param("reacquire_hold_s", 0.1, "a device offset from the probe lasting this long is re-acquired", "s",
            low=0.0, high=10.0),
    P.Param("reacquire_speed_mps", 0.1, "largest speed at which a re-acquiring probe closes its offset from "
            "the device (world)", "m/s", low=0.001, high=2.0),
    P.Param("reacquire_time_s", 0.05, "time constant 1/ω of the critically damped re-acquisition (first pose, "
            "after a gap, a jump or a mapping change; as the scene's contact.reacquire_time)", "s",
            low=0.005, high=2.0),
    P.Param("reacquire_force_rate_n_per_s", 100.0, "soft start: limit of |d(force feedback)/dt| per device tick "
            "while re-acquiring (and for 10 reacquire_time_s after a first pose, while the simulation's proxy "
            "presses in), until the feedback is on target", "N/s", low=MIN_FORCE_RATE_N_PER_S, high=1.0e6),
    P.Param("world_frame", "world", "frame_id of probe/pose",
            read_only="the frames of a running session's messages do not change"),
    P.Param("device_frame", "device", "frame_id of operator/force_feedback",
            read_only="the frames of a running session's messages do not change"),
    P.Param("wrench_command_topic", "", "also publish the feedback as geometry_msgs/Wrench here (empty: off)",
            read_only="the driver publishers are created at start-up"),
    P.Param("vector3_command_topic", "",
            "also publish the feedback force as geometry_msgs/Vector3 here (empty: off)",
            read_only="the driver publishers are created at start-up"),
    *device_io.PARAMS,
    P.Param("local_model", True, "render the force at every operator pose from sim_node's probe/local_model "
            "(force at transport speed; false, or no local model received: feedback on every probe/wrench)"),
    P.Param("local_model_exponent", 1.0, "power law F ∝ δ^p of the local model (ros/local_model.py)", "",
            low=0.5, high=3.0),
    P.Param("local_model_max_stiffness", 1.0e4, "bound of the local model's dF/dδ", "N/m",
            low=0.0, high=1.0e7, low_open=True),
    P.Param("local_model_type", "mediated", "mediated (the shipped layout, docs/teleop.md): the operator "
            "side's own contact model, updated passively from late results (probe_node beside the device, the "
            "network towards sim_node: model-mediated teleoperation, ros/local_model.py MediatedContactModel); "
            "tracking: the simulation's force extrapolated about its last pose (LocalContactModel)",
            choices=("tracking", "mediated"), read_only="the local model is built at start-up"),
    P.Param("mediated_prior_stiffness", 6000.0, "mediated model: stiffness K of F = K·δ^1.5 before the first "
            "contact update (sphere_fem: 6.1e3)", "N/m^1.5", low=0.0, high=1.0e9, low_open=True,
            read_only="the local model is built at start-up"),
    P.Param("mediated_prior_geometry", True, "mediated model: take the body's rest surface from sim_node's "
            "deformable/scene (transient local) before the first contact, so that the first touch is felt at "
            "once over a delayed link (ros/local_model.py surface_prior)",
            read_only="the subscription is made at start-up"),
    P.Param("watchdog_rate_hz", 200.0, "rate of the staleness check", "Hz", low=1.0, high=2000.0),
    P.Param("deadman", False, "a process of its own beside probe_node sends zero force on the device's topics "
            "when probe_node itself has not run for stale_timeout_s (stopped, or held by a frozen neighbour; "
            "ros/deadman.py); off by default (its start competes with the session's first second for the "
            "CPU of a small machine); turn it on for a real device",
            read_only="the deadman process is started with the node"),
    P.Param("diagnostics_rate_hz", 1.0, "rate of /diagnostics", "Hz", low=0.01, high=100.0),
    P.Param("executor", "events", "rclpy executor", choices=EXECUTORS,
            read_only="the executor is chosen at start-up"),
]
MAPPING = ("scale", "offset", "rotation_rpy", "rotation_xyzw", "workspace_min", "workspace_max")
SHAPING = ("force_scale", "max_force_n", "max_force_rate_n_per_s")


def check_mapping(p) -> None:
    """The rules that join rows (at start-up and for every live change): ParameterError."""
    if any(lo > hi for lo, hi in zip(p.workspace_min, p.workspace_max)):
        raise P.ParameterError("workspace_max", p.workspace_max,
                               f"every component ≥ workspace_min {p.workspace_min}")
    if p.rotation_xyzw != [0.0, 0.0, 0.0, 1.0] and any(p.rotation_rpy):
        raise P.ParameterError("rotation_xyzw", p.rotation_xyzw,
                               "the identity [0, 0, 0, 1] when rotation_rpy is set (give one of the two)")


def rotation_of(p) -> np.ndarray:
    """Device → world quaternion (x, y, z, w) from rotation_xyzw, else rotation_rpy."""
    if p.rotation_xyzw == [0.0, 0.0, 0.0, 1.0]:
        return quat_from_rpy(*p.rotation_rpy)
    return np.array(p.rotation_xyzw)


class ProbeNode(Node):
    def __init__(self):
        super().__init__("probe_node")
        p = self.p = P.declare(self, SPEC)
        check_mapping(p)
        self.executor_kind = p.executor
        self.log = QuietLog(self.get_logger())      # ≤ 1 line per cause per second; counts in /diagnostics
        self.map = TeleopMap(p.scale, p.offset, rotation_of(p), p.workspace_min, p.workspace_max)
        self.guard = PoseGuard(p.max_speed_mps, p.device_frame, reacquire_hold_s=p.reacquire_hold_s,
                               gap_s=p.stale_timeout_s)
        self.reacq = Reacquisition(p.reacquire_time_s, p.reacquire_speed_mps)
        self._p_out: tuple[float, float, float] | None = None     # the last published probe centre, world
        self._reacquire_from: tuple[float, float, float] | None = None   # set by a mapping change
        self._soft = False              # soft start of the force (reacquire_force_rate_n_per_s) on
        self._soft_until = 0.0
        self._soft_quiet: float | None = None   # since when the soft-started feedback is on target
        self._pose_ts = self._pose_t = 0.0      # stamp and receive time of the previous pose
        self._stamp_base: int | None = None
        self.shaper = ForceShaper(p.force_scale, p.max_force_n, p.max_force_rate_n_per_s)
        self._lock = threading.Lock()
        self._last_pose_rx: float | None = None
        self._last_wrench_rx: float | None = None
        self._last_model_rx: float | None = None
        if p.local_model_type == "mediated":
            self.model = MediatedContactModel(prior_stiffness=p.mediated_prior_stiffness)
        else:
            self.model = LocalContactModel(k_max=p.local_model_max_stiffness, exponent=p.local_model_exponent,
                                           stale_s=p.stale_timeout_s)
        self._last_feedback_tx = 0.0
        self._stale = True
        self.n = {"poses": 0, "published": 0, "clamped": 0, "wrenches": 0, "feedback": 0,
                  "stale_events": 0, "bad_wrench": 0, "models": 0, "bad_model": 0, "rendered": 0,
                  "reacquired": 0}
        self._peak_feedback = 0.0
        self._pose_enc = cdr.pose_stamped_encoder(p.world_frame)
        lm = cdr.Float64ArrayEncoder(",".join(LOCAL_MODEL_FIELDS), len(LOCAL_MODEL_FIELDS))
        self._lm_prefix = lm._prefix            # how sim_node encodes it: its bytes before the data
        self._lm_n = len(self._lm_prefix)
        self._lm_struct = lm._struct
        self._lm_len = self._lm_n + lm._struct.size
        self._fb_enc = cdr.wrench_stamped_encoder(p.device_frame)

        # relative names: `-r __ns:=/robot1` moves them; /diagnostics stays global
        self.pub_pose = self.create_publisher(PoseStamped, "probe/pose", qos.HAPTIC_PUB)
        self.pub_fb = self.create_publisher(WrenchStamped, "operator/force_feedback", qos.HAPTIC_PUB)
        self.pub_wrench_cmd = (self.create_publisher(Wrench, p.wrench_command_topic, qos.HAPTIC_PUB)
                               if p.wrench_command_topic else None)
        self.pub_vec_cmd = (self.create_publisher(Vector3, p.vector3_command_topic, qos.HAPTIC_PUB)
                            if p.vector3_command_topic else None)
        self.pub_diag = self.create_publisher(DiagnosticArray, "/diagnostics", qos.DIAGNOSTICS)
        # the device's pose (and velocity) in, its force command out: the profile's topics
        self.device = device_io.DeviceIO(self, p.device_profile, p.device_namespace, self._on_operator_pose,
                                         self.log, qos.HAPTIC_SUB, qos.HAPTIC_PUB)
        self._deadman = None            # started with the node (start()): ros/deadman.py
        self._closing = False
        self._deadman_targets = [(self.pub_fb.topic_name, "wrench_stamped")]   # resolved: remaps, namespace
        if self.device.topics.command:
            self._deadman_targets.append((self.device.resolved(self.device.topics.command),
                                          "wrench_stamped" if self.device.profile.command_type == device_io.WRENCH_STAMPED
                                          else "vector3"))
        if self.pub_wrench_cmd is not None:
            self._deadman_targets.append((self.pub_wrench_cmd.topic_name, "wrench"))
        if self.pub_vec_cmd is not None:
            self._deadman_targets.append((self.pub_vec_cmd.topic_name, "vector3"))
        self.create_subscription(WrenchStamped, "probe/wrench", self._on_wrench, qos.HAPTIC_SUB, raw=True)
        self.create_subscription(Float64MultiArray, "probe/local_model", self._on_local_model,
                                 qos.HAPTIC_SUB, raw=True)
        self.prior_source = "none"
        self._scene_sub = self._scene_timer = None
        self._scene_q = None
        if isinstance(self.model, MediatedContactModel) and p.mediated_prior_geometry:
            self._scene_q = queue.SimpleQueue()
            threading.Thread(target=self._scene_worker, name="probe_scene", daemon=True).start()
            self._scene_sub = self.create_subscription(String, "deformable/scene", self._on_scene, qos.SCENE)
        self.create_service(SetBool, "~/clutch", self._on_clutch)
        self._watchdog = RateLoop(p.watchdog_rate_hz, self._watchdog_tick, "probe_watchdog",
                                  on_error=self._loop_error)
        self._diag = RateLoop(p.diagnostics_rate_hz, lambda k: self._diagnostics_tick(),
                              "probe_diagnostics", on_error=self._loop_error)
        P.live(self, SPEC, self._apply, check=check_mapping)

    def _apply(self, p, changed):
        """A live parameter set (frames, driver topics, executor are read-only): mapping, force
        shaping, guard at the next pose / wrench; stale_timeout_s is read at every check."""
        with self._lock:
            if changed.keys() & set(MAPPING):
                self.map.set_mapping(p.scale, p.offset, rotation_of(p), p.workspace_min, p.workspace_max)
                self._reacquire_from = self._p_out   # the next pose re-acquires from where the probe is
            if changed.keys() & set(SHAPING):
                self.shaper.set_limits(p.force_scale, p.max_force_n, p.max_force_rate_n_per_s)
            if (changed.keys() & {"local_model_exponent", "local_model_max_stiffness", "stale_timeout_s"}
                    and isinstance(self.model, LocalContactModel)):
                self.model.exponent = p.local_model_exponent
                self.model.k_max = p.local_model_max_stiffness
                self.model.stale_s = p.stale_timeout_s
            if "max_speed_mps" in changed:
                self.guard.max_speed = p.max_speed_mps
            if changed.keys() & {"reacquire_speed_mps", "reacquire_time_s"}:
                self.reacq.set_limits(p.reacquire_time_s, p.reacquire_speed_mps)
            if "reacquire_hold_s" in changed:
                self.guard.reacquire_hold = p.reacquire_hold_s
            if "stale_timeout_s" in changed:
                self.guard.gap = p.stale_timeout_s
        if "watchdog_rate_hz" in changed:
            self._watchdog.set_rate(p.watchdog_rate_hz)
        if self._deadman is not None and changed.keys() & {"stale_timeout_s", "watchdog_rate_hz"}:
            self._deadman.set_timeout(*self._deadman_limits(p))
        if "diagnostics_rate_hz" in changed:
            self._diag.set_rate(p.diagnostics_rate_hz)

    def start(self):
        sys.setswitchinterval(GIL_SWITCH_INTERVAL_S)   # the watchdog waits ≤ ~0.5 ms for the GIL
        if self.p.deadman:
            self._deadman = Deadman(self._deadman_targets, self.p.device_frame, f"{self.get_name()}_deadman",
                                    self.get_namespace(), *self._deadman_limits(self.p))
        self._watchdog.start()
        self._diag.start()
        self.get_logger().info(
            f"ready: scale {self.p.scale}, offset {self.p.offset} m, max force {self.p.max_force_n} N, "
            f"stale after {self.p.stale_timeout_s} s, max speed {self.p.max_speed_mps} m/s; "
            f"{self.device.describe()}")

    def close(self):
        self._closing = True                # no deadman restart from here on
        if self._deadman is not None and self._deadman.ready():
            self._deadman.ask_to_stop()     # its exit overlaps ours (a starting one is killed in close)
        for loop in (self._watchdog, self._diag):   # both asked first: their last ticks overlap
            loop.request_stop()
        for loop in (self._watchdog, self._diag):
            loop.join(2.0)
        with self._lock:                    # a node that stops leaves no force on the device
            if self.n["feedback"] > 0 and self.context.ok():
                try:
                    self._send_feedback(cdr.split_stamp(self.get_clock().now().nanoseconds),
                                        self.shaper.zero(time.monotonic()), time.monotonic())
                except Exception:  # noqa: BLE001 - the context going down under us: the deadman's zeros
                    pass
        if self._deadman is not None:
            close_in_background(self._deadman).join(1.5)

    @staticmethod
    def _deadman_limits(p) -> tuple[float, float]:
        """(timeout, margin) of the deadman's rule (ros/deadman.py, (1)): stale_timeout_s, and
        three watchdog periods without a sign of life."""
        return p.stale_timeout_s, 3.0 / p.watchdog_rate_hz

    def _beat(self, now: float) -> None:
        """A sign of life for the deadman (caller holds the lock), once the loop is closed."""
        if self._deadman is not None and self.n["feedback"] > 0:
            fresh = (min(self._last_pose_rx or 0.0, self._last_wrench_rx or 0.0) if self.map.engaged else 0.0)
            self._deadman.beat(now, fresh)

    def _loop_error(self, e):
        if self.context.ok():               # not the context going down under a loop at SIGINT
            self.get_logger().error(f"loop stopped: {type(e).__name__}: {e}")

    # ------------------------------------------------------------- pose path
    def _on_operator_pose(self, buf: bytes):
        now = time.monotonic()
        try:
            sec, nsec, fid, v = cdr.decode_stamped_vector(buf, 7)
        except ValueError as e:
            self.log.error("bad_pose", f"{self.device.topics.pose}: {e}")
            return
        self.n["poses"] += 1
        with self._lock:
            pos, reason = self.guard.filter(v[0:3], v[3:7], now, fid)
        if pos is None:
            self.log.warning(                   # ≤ 1 line per cause per second; /diagnostics counts all
                f"rejected_{reason}",
                f"{self.device.topics.pose} rejected ({reason}): frame {fid!r}, position {v[0:3]}, "
                f"orientation {v[3:7]} (expected frame {self.p.device_frame!r} or '', finite values, a unit "
                f"quaternion, at most {self.p.max_speed_mps} m/s)")
            return
        with self._lock:
            self._last_pose_rx = now
            world = self.map.update_xyz(pos, v[3:7])
            if world is None:                   # clutch disengaged: the probe holds
                return
            self.n["clamped"] += self.map.clamped
            pd, qw = world
            start = self._reacquire_from
            self._reacquire_from = None
            if start is None and reason is not None:        # first, gap, sustained jump: never a step
                start = self._p_out if self._p_out is not None else self._sim_probe()
            ts_ns = sec * 1_000_000_000 + nsec  # the device's clock: smooth per device tick
            if self._stamp_base is None:
                self._stamp_base = ts_ns
            ts = (ts_ns - self._stamp_base) * 1e-9  # s since the first stamp: exact to the ns
            h = device_step(ts, now, self._pose_ts, self._pose_t)
            self._pose_ts, self._pose_t = ts, now
            if reason is not None or start is not None:     # the force comes in softly too
                self._soft, self._soft_until = True, now + SOFT_START_TAUS * self.p.reacquire_time_s
                self._soft_quiet = None
            if start is not None:
                self.reacq.start(start, pd, now, ts)
            pw = self._p_out = self.reacq.follow(pd, now, ts)
            self.n["reacquired"] += self.reacq.active
            if self._rendering(now):            # force at transport speed: for this very pose, first
                if self._stale_now(now):
                    f = self._zero_stale(now)
                else:
                    fw = self.model.render_xyz(now, pw)
                    f = self._shape(fw, now, h)
                    self.n["rendered"] += 1
                self._send_feedback((sec, nsec), f, now)
        self.pub_pose.publish(self._pose_enc.encode((sec, nsec), (*pw, *qw)))
        self.n["published"] += 1

    def _shape(self, fw, now: float, dt: float | None = None):
        """sat(k·Rᵀ·f_w), rate-limited; during a soft start at reacquire_force_rate_n_per_s, which
        ends once the re-acquisition is over, its minimum time has passed and the output is on
        target (so that the normal rate limit never takes over from a lagging output)."""
        if self._deadman is not None and self._deadman.fired():
            self._zero_stale(now)       # the deadman zeroed the device: the force comes back from zero, softly
        soft = self._soft
        if soft and dt is None:
            dt = MIN_TICK_S             # a feedback on probe/wrench counts as one device tick while soft
        f = self.shaper.shape(self.map.force_to_device_xyz(fw), now, dt,
                              self.p.reacquire_force_rate_n_per_s if soft else None)
        if soft:
            last = self._last_model_rx if self._last_model_rx is not None else self._last_wrench_rx
            if self.shaper.lag > 0.0 or last is None or now - last > SOFT_START_FRESH_S:
                self._soft_quiet = None     # off target, or the simulation is not answering: not quiet
            elif self._soft_quiet is None:
                self._soft_quiet = now
            if now >= self._soft_until and not self.reacq.active and (
                    (self._soft_quiet is not None and now - self._soft_quiet >= SOFT_START_QUIET_S)
                    or now >= self._soft_until + SOFT_START_MAX_EXTRA_S):
                self._soft = False      # on target for a while, or a contact whose own force keeps stepping
        return f

    def _zero_stale(self, now: float):
        """Zero at once (stale input, clutch disengaged); the force that comes back after it
        comes back softly, as after a re-acquisition (a simulation that stalled resumes with its
        force where it was: from zero that was a 0.5 N step per tick at the normal rate limit)."""
        self._soft, self._soft_until, self._soft_quiet = True, now + SOFT_START_TAUS * self.p.reacquire_time_s, None
        return self.shaper.zero(now)

    def _sim_probe(self):
        """Where the simulation's probe is (the centre of its last local model), if known: a
        restarted probe_node re-acquires from there; None before any local model."""
        if self.n["models"] == 0:
            return None
        x0 = self.model.x0
        return (float(x0[0]), float(x0[1]), float(x0[2]))

    def _drop_scene_subscription(self):
        self.destroy_timer(self._scene_timer)
        if self._scene_sub is not None:
            self.destroy_subscription(self._scene_sub)
            self._scene_sub = None

    def _rendering(self, now: float) -> bool:
        """Feedback comes from the local model: asked for, and a local model is arriving — or,
        before the first one, a mediated model with the body's rest surface while the simulation
        answers with wrenches (sim_node publishes probe/local_model once a probe is applied, a
        round trip after the device's first pose)."""
        if not self.p.local_model:
            return False
        if self._last_model_rx is not None:
            return now - self._last_model_rx <= self.p.stale_timeout_s
        return (self._last_wrench_rx is not None and now - self._last_wrench_rx <= self.p.stale_timeout_s
                and getattr(self.model, "prior", None) is not None)

    def _on_scene(self, msg):
        """deformable/scene: the scene the simulation runs; its rest surface becomes the mediated
        model's geometry before contact (MediatedContactModel.set_prior), if it is a sphere and no
        surface update has come first. One line says what was taken, or why not. The first message
        is the only one used (a prior is taken only before the first surface update), so the
        subscription is then dropped: no reader of sim_node stays matched that the session does not
        need. (test_nodes_probe's freeze test, on this shared machine at load average 4-7: with the
        reader kept it failed in 5 of 10 runs; dropped, 4 of 19; with the tracking model, which has
        no such reader, 3 of 13 - the same failure modes, issue 20's stall among them: the drop is
        not shown to matter.)

        The message is handed to the ``probe_scene`` thread (:meth:`_scene_worker`): reading a
        scene imports the core (numba, scipy: 0.8 s of CPU alone, over 1 s beside busy neighbours)
        and builds its mesh, which in this callback held the executor, so every pose, wrench and
        a stop waited behind it (py-spy: a SIGINT waited 1.0 s in this import)."""
        if self._scene_timer is None:           # drop the reader from the executor, not inside its callback
            self._scene_timer = self.create_timer(0.0, self._drop_scene_subscription)
            self._scene_q.put(msg.data)

    def _scene_worker(self):
        """The ``probe_scene`` thread: imports what reading a scene needs as the node starts (off the
        executor), then takes the first deformable/scene message and sets the prior from it."""
        try:
            from ..bag import session  # noqa: F401 - imported here, before the message, off the 1 kHz path
            from ..core import scene as _scene  # noqa: F401
        except Exception as e:  # noqa: BLE001 - no prior then: the updates still teach the model
            self.get_logger().warning(f"deformable/scene: cannot be read here ({type(e).__name__}: {e}); "
                                      "the mediated model learns the surface from the updates")
            return
        self._take_scene(self._scene_q.get())

    def _take_scene(self, data: str):
        from ..bag.session import parse_scene_document
        from ..core.scene import scene_from_dict, yaml_load
        log = self.get_logger()
        try:
            doc = parse_scene_document(data)
            path = doc.get("scene_path") or ""
            from pathlib import Path
            scene = scene_from_dict(yaml_load(doc["scene_yaml"]), source=path or None,
                                    base=Path(path).parent if path else None)
            node = doc.get("node") or {}
            frame = node.get("world_frame", self.p.world_frame)
            if frame != self.p.world_frame:
                log.warning(f"deformable/scene: the simulation's frame {frame!r} is not world_frame "
                            f"{self.p.world_frame!r}: no prior geometry for the mediated model")
                return
            prior = surface_prior(scene, probe_radius=float(node.get("probe_radius_m") or 0.0) or None)
        except Exception as e:  # noqa: BLE001 - a scene this node cannot read: the updates still teach the model
            log.warning(f"deformable/scene: not used for the mediated model's prior ({type(e).__name__}: {e})")
            return
        if prior is None:
            log.info(f"deformable/scene {doc.get('scene')!r}: its rest surface is not a sphere; the mediated model "
                     f"learns the surface from the updates")
            return
        with self._lock:
            taken = self.model.set_prior(*prior)
        if taken:
            self.prior_source = f"{doc.get('scene')}: sphere c={list(prior[0])} rho={prior[1]:.6g}"
            log.info(f"mediated model: rest surface of {doc.get('scene')!r} before contact — tool centres on the "
                     f"sphere c = {list(prior[0])} m, radius {prior[1]:.6g} m")
        else:
            log.info("deformable/scene arrived after the first surface update: the mediated model keeps the "
                     "updates' geometry")

    def _on_local_model(self, buf: bytes):
        now = time.monotonic()
        try:
            if buf.startswith(self._lm_prefix) and len(buf) == self._lm_len:   # sim_node's own layout
                v = self._lm_struct.unpack_from(buf, self._lm_n)
            else:
                _labels, v = cdr.decode_float64_array(buf)
            if len(v) != len(LOCAL_MODEL_FIELDS):
                raise ValueError(f"{len(v)} values; allowed: {len(LOCAL_MODEL_FIELDS)} "
                                 f"({','.join(LOCAL_MODEL_FIELDS)})")
        except ValueError as e:
            self.n["bad_model"] += 1
            self.log.error("bad_local_model", f"probe/local_model: {e}")
            return
        self.n["models"] += 1
        with self._lock:
            # ages are measured by receive time, as the stale checks (the sender's clock may differ)
            self.model.update(now, v[2] > 0.5, v[9:12], v[12], v[6:9], v[3:6], v_max=v[13])
            self._last_model_rx = now

    # ------------------------------------------------------------- force path
    def _stale_now(self, now: float) -> bool:
        t_out = self.p.stale_timeout_s
        return (self._last_pose_rx is None or now - self._last_pose_rx > t_out
                or self._last_wrench_rx is None or now - self._last_wrench_rx > t_out
                or not self.map.engaged)

    def _on_wrench(self, buf: bytes):
        now = time.monotonic()
        try:
            sec, nsec, _fid, v = cdr.decode_stamped_vector(buf, 6)
        except ValueError as e:
            self.log.error("bad_wrench", f"probe/wrench: {e}")
            return
        self.n["wrenches"] += 1
        with self._lock:
            self._last_wrench_rx = now
            if self._last_model_rx is None and isinstance(self.model, MediatedContactModel):
                self.model.alive(now)               # the simulation is there: a prior renders (_rendering)
            isf = math.isfinite
            if not (isf(v[0]) and isf(v[1]) and isf(v[2])):
                self.n["bad_wrench"] += 1
                if self._rendering(now):            # the model renders a held zero until the next one
                    self.model.update(now, False, (0.0, 0.0, 0.0), 0.0, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
                f = self._zero_stale(now)
            elif self._rendering(now):
                return                          # the local model renders it at the next pose
            elif self._stale_now(now):
                f = self._zero_stale(now)
            else:
                f = self._shape(v[0:3], now)
            self._send_feedback((sec, nsec), f, now)

    def _send_feedback(self, stamp, f, now):
        buf = self._fb_enc.encode(stamp, (f[0], f[1], f[2], 0.0, 0.0, 0.0))
        self.pub_fb.publish(buf)
        self.device.send(buf, f)                # the driver's command topic, if the profile has one
        self._last_feedback_tx = now
        self._beat(now)
        self.n["feedback"] += 1
        mag = math.sqrt(f[0] * f[0] + f[1] * f[1] + f[2] * f[2])
        self._peak_feedback = max(self._peak_feedback, mag)
        if self.pub_wrench_cmd is not None or self.pub_vec_cmd is not None:
            vec = Vector3(x=float(f[0]), y=float(f[1]), z=float(f[2]))
            if self.pub_wrench_cmd is not None:
                self.pub_wrench_cmd.publish(Wrench(force=vec))
            if self.pub_vec_cmd is not None:
                self.pub_vec_cmd.publish(vec)

    def _watchdog_tick(self, _k: int):
        now = time.monotonic()
        with self._lock:
            stale = self._stale_now(now)
            if stale and not self._stale:
                self.n["stale_events"] += 1
                self.log.warning("stale", f"{self._stale_reason(now)}: force feedback zero, probe holds")
            self._stale = stale
            # while stale, keep the device commanded to zero even if no wrench arrives — once the
            # simulation has been heard from: before that the loop is not closed and nothing is sent,
            # so that an operator's first feedback means the simulation is there (issue 16)
            if (stale and now - self._last_feedback_tx >= 1.0 / self.p.watchdog_rate_hz
                    and (self._last_wrench_rx is not None or self._last_model_rx is not None)):
                f = self._zero_stale(now)
                t_ns = self.get_clock().now().nanoseconds
                self._send_feedback(cdr.split_stamp(t_ns), f, now)
            if self._deadman is not None and self._deadman.fired():
                self._zero_stale(now)       # the deadman zeroed the device: the force comes back softly
            self._beat(now)                 # a sign of life: this tick got the node's lock

    def _stale_reason(self, now: float) -> str:
        """Which input is missing, by name: what a user checks first (``ros2 topic hz``)."""
        t_out = self.p.stale_timeout_s
        why = []
        for what, topic, t in (("pose", self.device.topics.pose, self._last_pose_rx),
                               ("wrench", "probe/wrench", self._last_wrench_rx)):
            if t is None:
                why.append(f"no {what} received yet on {self.device.resolved(topic)}")
            elif now - t > t_out:
                why.append(f"no {what} on {self.device.resolved(topic)} for {now - t:.2f} s "
                           f"(stale_timeout_s {t_out:g})")
        if not self.map.engaged:
            why.append("clutch disengaged")
        return "input stale: " + "; ".join(why) if why else "input stale"

    # ------------------------------------------------------------- clutch
    def _on_clutch(self, request, response):
        with self._lock:
            self.map.set_engaged(not request.data)
            if request.data:
                self._zero_stale(time.monotonic())    # and the force comes back softly on re-engaging
        response.success = True
        response.message = "clutch disengaged: probe holds" if request.data else "clutch engaged"
        self.get_logger().info(response.message)
        return response

    # ------------------------------------------------------------- diagnostics
    def _diagnostics_tick(self):
        if (self._deadman is not None and not self._deadman.alive() and self.context.ok()
                and not shutdown.requested() and not self._closing):   # a SIGTERM to the group ends it too
            self.log.error("deadman_down", "the deadman process is gone (killed?): restarted")
            self._deadman.start()
        try:
            self._publish_diagnostics()
        except Exception as e:  # noqa: BLE001 - a report is lost, the node goes on
            if self.context.ok():
                self.log.error("diagnostics", f"/diagnostics: {type(e).__name__}: {e}")

    def _publish_diagnostics(self):
        rej = dict(self.guard.rejected)
        st = DiagnosticStatus(name="probe_node: teleoperation", hardware_id="probe")
        bad = sum(rej.values())
        if self._stale:
            st.level, st.message = DiagnosticStatus.WARN, "input stale or clutch disengaged: feedback zero"
        elif bad:
            st.level, st.message = DiagnosticStatus.WARN, f"{bad} operator poses rejected"
        else:
            st.level, st.message = DiagnosticStatus.OK, "following the operator"
        values = {
            "poses_received": self.n["poses"], "poses_published": self.n["published"],
            "rejected_nonfinite": rej["nonfinite"], "rejected_jump": rej["jump"],
            "rejected_quaternion": rej["quaternion"], "rejected_frame": rej["frame"],
            "reacquired_poses": self.n["reacquired"], "reacquisitions": self.reacq.started, "reacquiring": self.reacq.active or self.guard.reacquiring,
            "clamped_to_workspace": self.n["clamped"], "wrenches_received": self.n["wrenches"],
            "feedback_published": self.n["feedback"], "feedback_saturated": self.shaper.saturated,
            "feedback_rate_limited": self.shaper.rate_limited, "nonfinite_wrenches": self.n["bad_wrench"],
            "stale": self._stale, "stale_events": self.n["stale_events"],
            "clutch_engaged": self.map.engaged, "peak_feedback_n": round(self._peak_feedback, 4),
            "last_speed_mps": round(self.guard.last_speed, 4),
            "feedback_source": "local_model" if self._rendering(time.monotonic()) else "wrench",
            "local_models_received": self.n["models"], "bad_local_models": self.n["bad_model"],
            "rendered_feedback": self.n["rendered"], "local_model_type": self.p.local_model_type,
            "mediated_prior": self.prior_source,
            "deadman": "off" if self._deadman is None else self._deadman.state(),
            "deadman_readers": 0 if self._deadman is None else self._deadman.readers(),
            "deadman_episodes": 0 if self._deadman is None else self._deadman.episodes,
            "deadman_restarts": 0 if self._deadman is None else self._deadman.restarts,
            **self.device.diagnostics(), **self.log.diagnostics(),
        }
        st.values = [KeyValue(key=k, value=str(v)) for k, v in values.items()]
        arr = DiagnosticArray(status=[st])
        arr.header.stamp = self.get_clock().now().to_msg()
        self.pub_diag.publish(arr)


def main():
    avoid_shared_memory_stalls()            # UDPv4 only: no stopped peer can hold a publish (ros/transport.py)
    main_exit(ProbeNode)


if __name__ == "__main__":
    main()
