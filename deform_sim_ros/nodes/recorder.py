"""`recorder`: record topics of any type into a rosbag2 (MCAP) bag directory.

    ros2 run deform_sim_ros recorder --ros-args -p output:=bags/my_session \
        -p topics:="['/probe/pose', '/probe/wrench']"

Parameters (validated at start; a bad value stops the node naming it; all read-only while it runs):
  topics (string[])        topics to record; relative names resolve against the node's namespace
                           (under __ns:=/robot1, 'probe/pose' is /robot1/probe/pose); default the
                           session's topics, relative, and /diagnostics (deformable/probe_applied
                           included: what `bag resim` needs)
  all_topics (bool)        record every topic that appears (except /rosout, /parameter_events)
  output (string)          bag directory; default bags/session_<UTC yyyymmddTHHMMSSZ>
  overwrite (bool)         replace an existing bag in `output` (default false: refuse)
  discovery_period_s (double)  s between graph polls, so topics that appear late are picked up
  queue_depth (int)        subscription history depth (keep_last), messages (default 5000: 5 s at
                           1 kHz, so a recorder starved of CPU for seconds loses nothing from
                           its own queue; see docs/bags.md, "QoS")
  compression (string)     zstd | lz4 | none (MCAP chunk compression)
  chunk_size (int)         bytes per chunk; chunk_interval_s (double) s per chunk at most
  poll_period_s (double)   s between takes of the queued messages (0 < s <= 0.1)
  custom_data (string[])   'key=value' pairs stored in metadata.yaml custom_data (e.g. scene=sphere)
  reorder_window_s (double) s of log time a message is held so that later-taken, earlier-received
                           ones can go before it (0 <= s <= 10, default 3.0: longer than a reliable
                           repair after Fast DDS's 3 s heartbeat takes, seen up to 2.7 s; 0.5 let
                           148 messages out of order in 20 s on a busy machine; see BagWriter)

Messages are taken serialized (`raw=True`) and written as received: no deserialisation. Log time
(= publish time in the bag) is the receive time, ns: the DDS reception stamp (system clock), or
the node's clock under use_sim_time. Subscriptions are polled every poll_period_s (steady
time) and drained: one take per message instead of one executor round per message. Each
poll's messages (all topics) are sorted on log time before they go to the writer, whose reorder
window (reorder_window_s) orders what one poll cannot see: the file holds messages in
non-decreasing log time. The subscription QoS
follows the publishers (reliable only if all offer reliable, transient_local only if all do),
and their offered profiles are stored, as rosbag2 does. The log says ``recording TOPIC`` when it
subscribes and ``matched TOPIC`` when that subscription is matched to a publisher. SIGINT or
SIGTERM closes the bag (summary, footer, metadata.yaml) and exits 0 with a one-line summary on
stdout: the signals only set a flag (deform_sim_ros.ros.shutdown), which the spin loop reads
every 50 ms.
"""
import importlib
import sys
import time
from datetime import datetime, timezone

import rclpy
from rcl_interfaces.msg import ParameterDescriptor
from rclpy import qos as rqos
from rclpy.clock import Clock, ClockType
from rclpy.exceptions import NameValidationException, ParameterException, ParameterUninitializedException
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter

from ..bag import BagError, BagWriter
from ..bag import qos as bag_qos
from ..ros import params as P
from ..ros import shutdown
from ..ros.quiet_log import QuietLog

DEFAULT_TOPICS = ["operator/pose", "probe/pose", "probe/wrench", "operator/force_feedback",
                  "deformable/mesh", "/diagnostics", "deformable/probe_applied", "deformable/time_anchor",
                  "deformable/scene", "deformable/keyframe", "probe/local_model"]      # relative: resolved in the node's namespace
DRAIN_ROUNDS = 4  # a poll takes at most DRAIN_ROUNDS * queue_depth messages per topic
EXCLUDED_WITH_ALL = {"/rosout", "/parameter_events"}
EXIT_BAD_PARAMETER = 2


class ParameterError(ValueError):
    """A parameter value that is not allowed; the message names parameter, value, allowed."""


def message_class(type_name: str):
    """The Python message class of 'pkg/msg/Type' (imports pkg.msg)."""
    pkg, ns, name = type_name.split("/")
    return getattr(importlib.import_module(f"{pkg}.{ns}"), name)


def _never_called(_msg):  # subscriptions are drained by Recorder._poll, never spun
    raise AssertionError("recorder subscriptions are polled, not executed")


def _read_only():
    """Every recorder parameter: `ros2 param set` is refused (the bag is opened at start-up)."""
    return ParameterDescriptor(read_only=True, description="read-only: the bag and its subscriptions are "
                               "set up at start-up; restart the recorder to change it")


def default_output() -> str:
    return "bags/session_" + datetime.now(timezone.utc).strftime("%Y%m%dT%H%M%SZ")


class Recorder(Node):
    """The recorder node; `close()` finalises the bag (idempotent)."""

    def __init__(self):
        super().__init__("recorder")
        self.declare_parameter("topics", DEFAULT_TOPICS, _read_only())
        self.declare_parameter("all_topics", False, _read_only())
        self.declare_parameter("output", "", _read_only())
        self.declare_parameter("overwrite", False, _read_only())
        self.declare_parameter("discovery_period_s", 0.5, _read_only())
        self.declare_parameter("queue_depth", 5000, _read_only())
        self.declare_parameter("compression", "zstd", _read_only())
        self.declare_parameter("chunk_size", 1024 * 1024, _read_only())
        self.declare_parameter("chunk_interval_s", 0.5, _read_only())
        self.declare_parameter("poll_period_s", 0.005, _read_only())
        self.declare_parameter("custom_data", Parameter.Type.STRING_ARRAY, _read_only())
        self.declare_parameter("reorder_window_s", 3.0, _read_only())
        try:                # a typo in a -p or in this node's block of a params file stops it, named
            P.reject_unknown_overrides(self, self._parameters)
        except P.ParameterError as exc:
            raise ParameterError(str(exc)) from None
        P.guard_unknown_names(self)     # and `ros2 param set` of an unknown name says which names exist
        self._log = QuietLog(self.get_logger())
        p = {name: self.get_parameter(name).value for name in (
            "topics", "all_topics", "output", "overwrite", "discovery_period_s", "queue_depth",
            "compression", "chunk_size", "chunk_interval_s", "poll_period_s", "reorder_window_s")}
        try:
            p["custom_data"] = self.get_parameter("custom_data").value
        except ParameterUninitializedException:
            p["custom_data"] = []
        try:     # relative names are resolved against the node's namespace (and its remaps)
            self.topics = [self.resolve_topic_name(str(t)) for t in (p["topics"] or [])]
        except (NameValidationException, RuntimeError) as exc:
            raise ParameterError(f"topics: {p['topics']!r}: allowed valid topic names ({exc})") from None
        self.all_topics = bool(p["all_topics"])
        if not self.topics and not self.all_topics:
            raise ParameterError("topics: empty list and all_topics false: nothing to record")
        if not p["discovery_period_s"] > 0:
            raise ParameterError(f"discovery_period_s: {p['discovery_period_s']!r}, must be > 0 s")
        if not 0 < p["poll_period_s"] <= 0.1:
            raise ParameterError(f"poll_period_s: {p['poll_period_s']!r}, allowed 0 < s <= 0.1")
        if int(p["queue_depth"]) < 1:
            raise ParameterError(f"queue_depth: {p['queue_depth']!r}, must be >= 1")
        if p["compression"] not in ("zstd", "lz4", "none"):
            raise ParameterError(f"compression: {p['compression']!r}, allowed zstd, lz4, none")
        if int(p["chunk_size"]) < 1024:
            raise ParameterError(f"chunk_size: {p['chunk_size']!r}, must be >= 1024 bytes")
        if not p["chunk_interval_s"] > 0:
            raise ParameterError(f"chunk_interval_s: {p['chunk_interval_s']!r}, must be > 0 s")
        if not isinstance(p["reorder_window_s"], float) or not 0 <= p["reorder_window_s"] <= 10:
            raise ParameterError(f"reorder_window_s: {p['reorder_window_s']!r}, "
                                 "allowed 0 <= s <= 10 (a double)")
        custom = {}
        for item in p["custom_data"] or []:
            if "=" not in item:
                raise ParameterError(f"custom_data: {item!r}, expected 'key=value'")
            k, v = item.split("=", 1)
            custom[k.strip()] = v.strip()
        self.queue_depth = int(p["queue_depth"])
        self.output = p["output"] or default_output()
        self.writer = BagWriter(self.output, overwrite=bool(p["overwrite"]),
                                compression=p["compression"], chunk_size=int(p["chunk_size"]),
                                chunk_interval_s=float(p["chunk_interval_s"]), custom_data=custom,
                                reorder_window_s=float(p["reorder_window_s"]))
        self._reorder_window_s = float(p["reorder_window_s"])
        self._out_of_order_reported = 0
        self._subs = {}      # topic -> (subscription, message class) or None (skipped)
        self._seq = {}       # topic -> last publication sequence number taken (one publisher only)
        self.lost = {}       # topic -> messages whose sequence numbers never arrived (DDS or queue drops)
        self._multi = set()  # topics with more than one publisher: no sequence-gap count
        self._unmatched = {}  # topic -> subscription not yet matched to a publisher
        # Subscriptions live on a second node that no executor spins: a steady timer takes
        # every queued message from all of them, so a 1 kHz topic costs one take per
        # message, not one executor round per message.
        # (no global arguments: a `-r __node:=name` remap must not rename it too; the topic
        # names it subscribes to are the absolute names found in the graph)
        self._sub_node = Node(f"_{self.get_name()}_subscriptions", namespace=self.get_namespace(),
                              context=self.context, start_parameter_services=False,
                              enable_rosout=False, use_global_arguments=False)
        self._use_clock = self.get_parameter("use_sim_time").value
        self._clock = self.get_clock()
        try:
            self._discover()
            steady = Clock(clock_type=ClockType.STEADY_TIME)  # timers run under use_sim_time too
            self.create_timer(float(p["discovery_period_s"]), self._discover, clock=steady)
            due = min(float(p["chunk_interval_s"]), float(p["reorder_window_s"]) or 1.0)
            self.create_timer(max(0.01, due / 2), self.writer.flush_if_due, clock=steady)
            self.create_timer(float(p["poll_period_s"]), self._poll, clock=steady)
        except BaseException:
            self.writer.close()
            raise
        self.get_logger().info(f"recording to {self.writer.path} "
                               f"({'all topics' if self.all_topics else ', '.join(self.topics)})")

    def _check_publishers(self):
        """Sequence gaps mean loss only on a topic with one publisher (the numbers are per
        writer): a topic that has or had several is left out of the count."""
        for topic, entry in self._subs.items():
            if entry is not None and topic not in self._multi and entry[0].get_publisher_count() > 1:
                self._multi.add(topic)

    def _wanted(self, name: str) -> bool:
        if name in self._subs:
            return False
        if self.all_topics:
            return name not in EXCLUDED_WITH_ALL
        return name in self.topics

    def _discover(self):
        self._check_publishers()
        for name, types in self.get_topic_names_and_types():
            if not self._wanted(name) or not types:
                continue
            pubs = self.get_publishers_info_by_topic(name)
            if not pubs:
                continue  # only subscribers so far: the type may not be final
            type_name = types[0]
            try:
                cls = message_class(type_name)
            except (ImportError, AttributeError, ValueError) as exc:
                self._subs[name] = None
                self.get_logger().error(f"{name}: type {type_name} not importable ({exc}); not recorded")
                continue
            R, D = rqos.ReliabilityPolicy, rqos.DurabilityPolicy
            reliable = all(self._policy(e.qos_profile.reliability, R) == R.RELIABLE for e in pubs)
            latched = all(self._policy(e.qos_profile.durability, D) == D.TRANSIENT_LOCAL for e in pubs)
            qos = rqos.QoSProfile(
                history=rqos.HistoryPolicy.KEEP_LAST, depth=self.queue_depth,
                reliability=R.RELIABLE if reliable else R.BEST_EFFORT,
                durability=D.TRANSIENT_LOCAL if latched else D.VOLATILE)
            hashes = {str(getattr(e, "topic_type_hash", "") or "") for e in pubs} - {""}
            hashes = {h for h in hashes if h.startswith("RIHS01_")}
            try:
                self.writer.add_topic(name, type_name,
                                      [bag_qos.from_rclpy(e.qos_profile) for e in pubs],
                                      type_description_hash=(hashes.pop() if len(hashes) == 1 else None))
            except Exception as exc:  # missing .msg file etc.: skip this topic, keep recording
                self._subs[name] = None
                self.get_logger().error(f"{name}: cannot record {type_name}: {exc}")
                continue
            sub = self._sub_node.create_subscription(cls, name, _never_called, qos, raw=True)
            self._subs[name] = (sub, cls)
            self._unmatched[name] = sub
            self.get_logger().info(f"recording {name} [{type_name}] "
                                   f"{'reliable' if reliable else 'best_effort'}")

    def _stamp(self, info) -> int:
        if self._use_clock:
            return self._clock.now().nanoseconds
        t = info.get("received_timestamp", 0) if isinstance(info, dict) else 0
        return t if t > 0 else time.time_ns()

    def _poll(self):
        """Take everything queued on every subscription (at most DRAIN_ROUNDS *
        queue_depth per topic per call), sort it on log time and write it. Log time: the
        DDS receive time (system clock, ns), or the node clock under use_sim_time."""
        stamp, batch = self._stamp, DRAIN_ROUNDS * self.queue_depth
        if self._unmatched:
            self._report_matches()
        taken = []
        for topic, entry in list(self._subs.items()):
            if entry is None:
                continue
            sub, cls = entry
            last = self._seq.get(topic)
            with sub.handle:
                take = sub.handle.take_message
                for _ in range(batch):
                    got = take(cls, True)
                    if got is None:
                        break
                    info = got[1]
                    taken.append((stamp(info), len(taken), topic, got[0]))
                    seq = info.get("publication_sequence_number") if isinstance(info, dict) else None
                    if seq:
                        if last is not None and seq > last + 1 and topic not in self._multi:
                            self.lost[topic] = self.lost.get(topic, 0) + seq - last - 1
                        last = seq
            if last is not None:
                self._seq[topic] = last
        taken.sort()
        write = self.writer.write
        for t, _i, topic, data in taken:
            write(topic, data, t, t)
        late = self.writer.out_of_order_messages
        if late > self._out_of_order_reported:           # polled every 5 ms: ≤ 1 line a second
            if self._log.warning("out_of_order",
                                 f"{late} message(s) so far came after their place in the file (later than "
                                 f"reorder_window_s {self._reorder_window_s} s and the open chunk) and were "
                                 "written out of log-time order; a larger reorder_window_s avoids that"):
                self._out_of_order_reported = late

    def _report_matches(self):
        """Log "matched TOPIC" once a subscription is matched to a publisher: from then on that
        publisher's messages are recorded (demo_session waits for these lines before it starts
        the operator, so that its bag holds the session from rest)."""
        for name, sub in list(self._unmatched.items()):
            n = sub.get_publisher_count()
            if n > 0:
                del self._unmatched[name]
                self.get_logger().info(f"matched {name} ({n} publisher{'s' if n > 1 else ''})")

    @staticmethod
    def _policy(value, enum_cls):
        try:
            return enum_cls(int(value))
        except (ValueError, TypeError):
            return value

    def close(self):
        """Stop recording and finalise the bag; returns its metadata. Messages lost before they
        were taken (gaps in a topic's publication sequence numbers) go to custom_data as
        ``dds_lost.<topic>`` (0 for every recorded topic when none were lost), which `bag resim`
        reports."""
        if not self.writer.closed:
            try:
                self._poll()  # what arrived since the last poll
            except Exception as exc:  # context already shut down: keep what we have
                self.get_logger().warning(f"last poll failed: {exc}")
            self._check_publishers()
            for topic, entry in self._subs.items():
                if entry is not None:
                    self.writer.set_custom_data(f"dds_lost.{topic}", "n/a (several publishers)" if topic in self._multi
                                                else self.lost.get(topic, 0))
        for entry in list(self._subs.values()):
            if entry is not None:
                self._sub_node.destroy_subscription(entry[0])
        self._subs = {k: None for k in self._subs}
        return self.writer.close()


def summary_line(md, path, writer=None) -> str:
    """One line: messages per topic and, given the writer, how many came later than its
    reorder window (written in order in the open chunk) or out of log-time order."""
    per = ", ".join(f"{t.name}: {t.message_count}" for t in sorted(md.topics, key=lambda t: t.name))
    line = (f"recorder: wrote {md.message_count} messages in {md.duration_ns / 1e9:.3f} s to "
            f"{path} ({per or 'no topics'})")
    lost = {k[len("dds_lost."):]: v for k, v in md.custom_data.items() if k.startswith("dds_lost.")}
    if lost:
        bad = {k: v for k, v in lost.items() if str(v).isdigit() and str(v) != "0"}
        line += "; lost before taken (sequence gaps): " + (", ".join(f"{k}: {v}" for k, v in sorted(bad.items()))
                                                            if bad else "none")
    if writer is not None:
        line += (f"; log-time order: {writer.out_of_order_messages} out of order, "
                 f"{writer.late_messages} later than the reorder window but in place, "
                 f"latest arrival {writer.max_lateness_ns / 1e6:.1f} ms behind the newest")
    return line


def run(args=None) -> int:
    """Record until SIGINT/SIGTERM (deform_sim_ros.ros.shutdown: a flag, never an exception);
    close the bag; the exit code."""
    shutdown.init_rclpy(args=args)
    node = None
    try:
        try:
            node = Recorder()
        except (ParameterError, BagError, ParameterException, NameValidationException) as exc:
            print(f"recorder: error: {exc}", file=sys.stderr)
            return EXIT_BAD_PARAMETER
        if shutdown.requested():    # a signal while the node was being built
            return 0
        executor = SingleThreadedExecutor()
        executor.add_node(node)
        try:
            while rclpy.ok() and not shutdown.requested():
                executor.spin_once(timeout_sec=shutdown.SPIN_SLICE_S)
        except (KeyboardInterrupt, ExternalShutdownException):
            pass
        except (OSError, BagError) as exc:  # disk full, output removed, ...: keep what we have
            print(f"recorder: error: writing {node.writer.path} failed: {exc}", file=sys.stderr)
            return 1
        return 0
    finally:
        if node is not None:
            try:
                md = node.close()
                print(summary_line(md, node.writer.path, node.writer), flush=True)
            except (OSError, BagError) as exc:
                print(f"recorder: error: closing {node.writer.path} failed: {exc}; "
                      f"`deform-sim bag repair {node.writer.path}` recovers the complete chunks",
                      file=sys.stderr)
            node._sub_node.destroy_node()
            node.destroy_node()
        rclpy.try_shutdown()


def main(args=None):
    """The console script: :func:`run`, then exit with its code without the interpreter's
    module teardown (deform_sim_ros.ros.shutdown.exit_process)."""
    shutdown.exit_process(run(args))


if __name__ == "__main__":
    main()
