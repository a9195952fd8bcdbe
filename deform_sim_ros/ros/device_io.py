"""The topics of real haptic-device drivers, for probe_node: what they publish in, what they take out.

``device_profile`` chooses one row of :data:`PROFILES`; ``device_namespace`` the namespace the
driver's topics live in ("" : the profile's default, relative to probe_node's own namespace, so
``-r __ns:=/site1`` moves them too; a leading ``/`` makes it absolute). Every name can still be
remapped (``-r robot/feedback/position:=/fd1/feedback/position``).

| profile | device pose in | also in | force command out |
|---|---|---|---|
| ``generic`` (default) | ``operator/pose`` PoseStamped | — | — (``operator/force_feedback`` only) |
| ``geomagic_touch`` | ``pose`` PoseStamped | — | ``force_command`` WrenchStamped |
| ``force_dimension`` | ``robot/feedback/position`` Point | ``robot/feedback/velocity`` Vector3 | ``robot/command/force`` Vector3 |

- ``geomagic_touch``: the Geomagic (3D Systems) Touch / Phantom Omni ROS drivers of the
  ``geomagic_touch`` family (based on the original ``phantom_omni`` package): they publish the
  stylus pose on ``pose`` (geometry_msgs/PoseStamped) and take the force to display on
  ``force_command`` (geometry_msgs/WrenchStamped), both relative to the driver's namespace.
- ``force_dimension``: the Force Dimension ROS 2 node (``force_dimension`` package, namespace
  ``robot`` by default): end-effector position on ``feedback/position`` (geometry_msgs/Point, m,
  from ``dhdGetPosition``), velocity on ``feedback/velocity`` (geometry_msgs/Vector3, m/s, from
  ``dhdGetLinearVelocity``), and the force to apply on ``command/force`` (geometry_msgs/Vector3, N,
  to ``dhdSetForce``).

Whatever the profile, ``operator/force_feedback`` (WrenchStamped, ``device_frame``) is published
as well: the recorder, the benches and a generic driver keep their topic.

An unstamped input (Point) has no time of its own: the adapter stamps it with its receive time
(the node's clock: ROS time, or /clock under use_sim_time), frame "" (the device frame), identity
orientation, and hands probe_node the same PoseStamped a stamped driver would send. Nothing in
the pose path judges the header stamp (deform_sim_ros.ros.pose_guard works on receive times
throughout, and the stale watchdog on the receive time of the last pose), so a receive-time stamp
can never be found stale or in the future; it only labels the feedback and probe/pose that
follow from that sample. The velocity stream is reported in /diagnostics (``device_speed_mps``,
the device's own estimate) and, like the position, counted.

Types travel as raw CDR (``raw=True`` subscriptions, deform_sim_ros.ros.cdr), as on the rest of
the 1 kHz path. QoS: subscriptions best-effort (they match the drivers' reliable publishers,
including the Force Dimension node's system-default QoS), publishers reliable (they match
reliable and best-effort subscribers).
"""
from __future__ import annotations

import math
import re
from dataclasses import dataclass

from . import cdr
from . import params as P

POSE_STAMPED = "geometry_msgs/PoseStamped"
POINT = "geometry_msgs/Point"
VECTOR3 = "geometry_msgs/Vector3"
WRENCH_STAMPED = "geometry_msgs/WrenchStamped"


@dataclass(frozen=True)
class DeviceProfile:
    """The topics of one driver, relative to its namespace (types as ROS names them)."""

    name: str
    namespace: str                 # the driver's default namespace ("" : probe_node's own)
    pose_topic: str
    pose_type: str                 # POSE_STAMPED or POINT
    command_topic: str = ""        # "" : none besides operator/force_feedback
    command_type: str = ""         # WRENCH_STAMPED or VECTOR3
    velocity_topic: str = ""       # "" : none
    driver: str = ""               # what it is, for docs and the ready line


PROFILES = {
    "generic": DeviceProfile("generic", "", "operator/pose", POSE_STAMPED,
                             driver="any driver or relay on operator/pose and operator/force_feedback"),
    "geomagic_touch": DeviceProfile("geomagic_touch", "", "pose", POSE_STAMPED, "force_command", WRENCH_STAMPED,
                                    driver="Geomagic Touch / Phantom Omni ROS driver (geomagic_touch)"),
    "force_dimension": DeviceProfile("force_dimension", "robot", "feedback/position", POINT, "command/force",
                                     VECTOR3, "feedback/velocity",
                                     driver="Force Dimension ROS 2 node (force_dimension)"),
}

_NS = re.compile(r"^/?([A-Za-z_][A-Za-z0-9_]*)(/[A-Za-z_][A-Za-z0-9_]*)*$")


def _namespace_problem(ns: str) -> str | None:
    if ns in ("", "/") or _NS.match(ns):
        return None
    return ("a ROS namespace: '' (the profile's default), '/', or names of letters, digits and '_' "
            "(not starting with a digit) joined by '/', e.g. robot or /fd1")


PARAMS = [
    P.Param("device_profile", "generic", "the driver whose topics probe_node speaks (ros/device_io.py): "
            "generic (operator/pose, operator/force_feedback), geomagic_touch (pose, force_command), "
            "force_dimension (robot/feedback/position, robot/feedback/velocity, robot/command/force)",
            choices=tuple(PROFILES), read_only="the device subscriptions and publishers are created at start-up"),
    P.Param("device_namespace", "", "namespace of the driver's topics ('': the profile's default — robot for "
            "force_dimension, probe_node's own for the others; a leading '/' makes it absolute)",
            check=_namespace_problem, read_only="the device subscriptions and publishers are created at start-up"),
]


def topic_name(namespace: str, relative: str) -> str:
    """``relative`` under ``namespace`` ('' → relative as is; '/x' → absolute '/x/relative')."""
    if namespace in ("", "/"):
        return ("/" + relative) if namespace == "/" else relative
    return f"{namespace.rstrip('/')}/{relative}"


@dataclass(frozen=True)
class DeviceTopics:
    """The resolved (pre-namespace) names of one profile in one namespace."""

    profile: DeviceProfile
    pose: str
    velocity: str
    command: str


def resolve(profile: str, namespace: str = "") -> DeviceTopics:
    """Topics of ``profile`` under ``namespace`` ('' : the profile's default); ValueError naming
    the field, the value and what is allowed."""
    if profile not in PROFILES:
        raise ValueError(f"device_profile: got {profile!r}; allowed: {', '.join(PROFILES)}")
    problem = _namespace_problem(namespace)
    if problem:
        raise ValueError(f"device_namespace: got {namespace!r}; allowed: {problem}")
    prof = PROFILES[profile]
    ns = namespace or prof.namespace
    return DeviceTopics(prof, topic_name(ns, prof.pose_topic),
                        topic_name(ns, prof.velocity_topic) if prof.velocity_topic else "",
                        topic_name(ns, prof.command_topic) if prof.command_topic else "")


class DeviceIO:
    """The device side of probe_node for one profile: its pose (and velocity) subscriptions and
    its force-command publisher.

    ``on_pose(buf)`` is probe_node's handler of a serialized PoseStamped: stamped inputs go to it
    as they arrive; a Point becomes one (see the module docstring). :meth:`send` publishes the
    feedback on the driver's command topic (the WrenchStamped bytes of operator/force_feedback, or
    the force as Vector3). ``log``: a :class:`deform_sim_ros.ros.quiet_log.QuietLog`.
    """

    def __init__(self, node, profile: str, namespace: str, on_pose, log, sub_qos, pub_qos):
        from geometry_msgs.msg import Point, PoseStamped, Vector3, WrenchStamped

        self.topics = t = resolve(profile, namespace)
        self.profile = t.profile
        self._node, self._on_pose, self._log = node, on_pose, log
        self.n = {"device_poses": 0, "device_velocities": 0, "device_commands": 0, "bad_device_messages": 0}
        self.speed = math.nan
        if self.profile.pose_type == POSE_STAMPED:
            node.create_subscription(PoseStamped, t.pose, on_pose, sub_qos, raw=True)
        else:
            self._pose_enc = cdr.pose_stamped_encoder("")
            node.create_subscription(Point, t.pose, self._on_point, sub_qos, raw=True)
        if t.velocity:
            node.create_subscription(Vector3, t.velocity, self._on_velocity, sub_qos, raw=True)
        self._cmd = None
        if t.command:
            kind = WrenchStamped if self.profile.command_type == WRENCH_STAMPED else Vector3
            self._cmd = node.create_publisher(kind, t.command, pub_qos)
        self._wrench_cmd = self.profile.command_type == WRENCH_STAMPED

    def describe(self) -> str:
        """One line for the node's ready message: profile, resolved topics and types."""
        t, p = self.topics, self.profile
        parts = [f"device {p.name}: {self.resolved(t.pose)} ({p.pose_type}) in"]
        if t.velocity:
            parts.append(f"{self.resolved(t.velocity)} ({VECTOR3}) in")
        if t.command:
            parts.append(f"{self.resolved(t.command)} ({p.command_type}) out")
        return ", ".join(parts)

    def resolved(self, name: str) -> str:
        try:
            return self._node.resolve_topic_name(name)
        except Exception:  # noqa: BLE001 - an rclpy without resolve_topic_name: the plain name
            return name

    def _on_point(self, buf: bytes) -> None:
        try:
            x, y, z = cdr.decode_xyz(buf, "Point")
        except ValueError as e:
            self.n["bad_device_messages"] += 1
            self._log.error("bad_device_position", f"{self.topics.pose}: {e}")
            return
        self.n["device_poses"] += 1
        stamp = cdr.split_stamp(self._node.get_clock().now().nanoseconds)      # its receive time
        self._on_pose(self._pose_enc.encode(stamp, (x, y, z, 0.0, 0.0, 0.0, 1.0)))

    def _on_velocity(self, buf: bytes) -> None:
        try:
            vx, vy, vz = cdr.decode_xyz(buf, "Vector3")
        except ValueError as e:
            self.n["bad_device_messages"] += 1
            self._log.error("bad_device_velocity", f"{self.topics.velocity}: {e}")
            return
        self.n["device_velocities"] += 1
        self.speed = math.sqrt(vx * vx + vy * vy + vz * vz)

    def send(self, wrench_stamped: bytes, f) -> None:
        """Publish the feedback on the driver's command topic (nothing for ``generic``):
        ``wrench_stamped`` is the serialized operator/force_feedback, ``f`` its force (N)."""
        if self._cmd is None:
            return
        self._cmd.publish(wrench_stamped if self._wrench_cmd else cdr.encode_xyz(f[0], f[1], f[2]))
        self.n["device_commands"] += 1

    def diagnostics(self) -> dict:
        """/diagnostics key/values: the profile, its topics and the counts."""
        out = {"device_profile": self.profile.name, "device_pose_topic": self.resolved(self.topics.pose)}
        if self.topics.command:
            out["device_command_topic"] = self.resolved(self.topics.command)
        out.update(self.n)
        if self.topics.velocity:
            out["device_speed_mps"] = round(self.speed, 4) if math.isfinite(self.speed) else "none yet"
        return out
