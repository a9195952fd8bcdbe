"""`player`: publish a bag's messages at their recorded timing.

    ros2 run deform_sim_ros player bags/sample_sphere_press --rate 2.0
    ros2 run deform_sim_ros player --ros-args -p bag:=bags/x -p loop:=true -p clock:=true

Options (command-line flags, or the ROS parameters of the same name, which win; read-only while
it plays):
  bag (string)               bag directory or .mcap file (positional argument or -p bag:=...)
  rate (double)              playback speed factor (> 0; 2.0 = twice as fast)
  start_offset_s (double)    skip the first S seconds of the bag (>= 0)
  loop (bool)                start again at the end, until interrupted
  topics (string[])          play only these topics (default all)
  remap (string[])           'from:=to' topic renames (on the command line: --remap /a=/b)
                             (relative names in both resolve against the player's namespace)
  clock (bool)               publish /clock (rosgraph_msgs/Clock) with the bag time, from 0.2 s
                             before the first message of each pass
  clock_rate_hz (double)     /clock publications per second (> 0)
  delay_s (double)           wait before the first message (s), so subscribers can connect
  wait_for_subscribers_s (double)  wait up to S s until every played topic has a subscriber
  wait_acked_s (double)      at the end, wait up to S s until reliable subscribers acknowledged
                             every message (default 5)
  skip_corrupt (bool)        play a bag with damaged chunks, leaving them out (default false:
                             refuse it)

Messages are published as the serialized bytes stored in the bag (no deserialisation), each at
wall time start + (log_time - bag_start) / rate. Publishers offer the recorded QoS
(reliability, durability) with a local keep_last history. A bag that is missing, truncated
(run `deform-sim bag repair`) or not a bag exits 2 with a one-line error. Before the first
message is published, every chunk the playback will read (log times from the start offset on)
is checked (decompression, size, CRC, records: BagReader.verify): a bag with a damaged chunk is
refused (exit 2, the chunks named), or with ``skip_corrupt`` played without those chunks, said
in a warning that names them; no message of a damaged chunk is ever published. It logs ``ready:``
when the first pass starts; SIGINT or SIGTERM ends the playback within ~50 ms and exits 0 (the
signals only set a flag: deform_sim_ros.ros.shutdown).
"""
import argparse
import sys
import time

import rclpy
from rcl_interfaces.msg import ParameterDescriptor
from rclpy import qos as rqos
from rclpy.duration import Duration
from rclpy.exceptions import NameValidationException, ParameterException, ParameterUninitializedException
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.utilities import remove_ros_args
from rosgraph_msgs.msg import Clock

from ..bag import BagError, BagReader
from ..bag import qos as bag_qos
from ..ros import params as P
from ..ros import shutdown
from .recorder import message_class

EXIT_ERROR = 2
CLOCK_LEAD_S = 0.2  # s between the first /clock and the first message of a pass
ACK_SLICE_S = 0.05  # s: wait_for_acks looks at running() this often


class PlayerError(ValueError):
    """An option value that is not allowed, or a bag that cannot be played."""


def parse_remaps(items, resolve=None) -> dict:
    """{'from': 'to'} from ['from:=to', ...] ('from=to' too: on the command line rcl would take
    'a:=b' as a node-wide remap rule); PlayerError names a malformed item. ``resolve`` (name →
    absolute name) expands relative names; without it both names must be absolute."""
    out = {}
    for item in items or []:
        sep = ":=" if ":=" in item else "="
        if sep not in item:
            raise PlayerError(f"remap: {item!r}, expected 'from:=to'")
        src, dst = (s.strip() for s in item.split(sep, 1))
        if resolve is not None and src and dst:
            try:
                src, dst = resolve(src), resolve(dst)
            except Exception as exc:  # noqa: BLE001 - rclpy raises several types for a bad name
                raise PlayerError(f"remap: {item!r}: {exc}") from None
        if not src.startswith("/") or not dst.startswith("/"):
            raise PlayerError(f"remap: {item!r}, both names must be absolute (start with '/')")
        out[src] = dst
    return out


def _cli(argv):
    ap = argparse.ArgumentParser(prog="player", description="publish a bag at its recorded timing")
    ap.add_argument("bag", nargs="?", default="")
    ap.add_argument("--rate", type=float, default=1.0)
    ap.add_argument("--start-offset", dest="start_offset_s", type=float, default=0.0)
    ap.add_argument("--loop", action="store_true")
    ap.add_argument("--topics", nargs="*", default=[])
    ap.add_argument("--remap", nargs="*", default=[])
    ap.add_argument("--clock", action="store_true")
    ap.add_argument("--clock-rate", dest="clock_rate_hz", type=float, default=100.0)
    ap.add_argument("--delay", dest="delay_s", type=float, default=0.0)
    ap.add_argument("--wait-for-subscribers", dest="wait_for_subscribers_s", type=float, default=0.0)
    ap.add_argument("--wait-acked", dest="wait_acked_s", type=float, default=5.0)
    ap.add_argument("--skip-corrupt", dest="skip_corrupt", action="store_true")
    return ap.parse_args(argv)


class Playback:
    """The publishing loop, separate from option parsing; `run()` returns counts per topic."""

    def __init__(self, node, reader, rate=1.0, start_offset_s=0.0, loop=False, topics=None,
                 remap=None, clock=False, clock_rate_hz=100.0, depth=1000):
        if not rate > 0:
            raise PlayerError(f"rate: {rate!r}, must be > 0")
        if start_offset_s < 0:
            raise PlayerError(f"start_offset_s: {start_offset_s!r}, must be >= 0 s")
        if not clock_rate_hz > 0:
            raise PlayerError(f"clock_rate_hz: {clock_rate_hz!r}, must be > 0")
        self.node, self.reader = node, reader
        self.rate, self.loop, self.clock = float(rate), bool(loop), bool(clock)
        self.clock_period_ns = int(1e9 / clock_rate_hz)
        md = reader.metadata
        known = {t.name: t for t in md.topics}
        if topics:
            missing = [t for t in topics if t not in known]
            if missing:
                raise PlayerError(f"topics: {', '.join(missing)} not in the bag "
                                  f"(it has {', '.join(sorted(known)) or 'no topics'})")
            known = {n: known[n] for n in topics}
        self.remap = remap or {}
        self.start_ns = md.starting_time_ns + int(start_offset_s * 1e9)
        self.publishers = {}
        for name, info in known.items():
            try:
                cls = message_class(info.type)
            except (ImportError, AttributeError, ValueError):
                node.get_logger().warning(f"{name}: type {info.type} not installed; skipped")
                continue
            profiles = info.offered_qos_profiles
            same = profiles and all((p["reliability"], p["durability"]) ==
                                    (profiles[0]["reliability"], profiles[0]["durability"])
                                    for p in profiles)
            qos = bag_qos.to_rclpy(profiles[0] if same else {}, rqos, depth=depth)
            self.publishers[name] = node.create_publisher(cls, self.remap.get(name, name), qos)
        if not self.publishers:
            raise PlayerError(f"{reader.path}: nothing to play (no playable topic)")
        self.clock_pub = None
        if self.clock:
            self._clock_msg = Clock()
            self.clock_pub = node.create_publisher(Clock, "/clock", rqos.QoSProfile(depth=10))
        self.counts = {n: 0 for n in self.publishers}
        self.skip_corrupt = False            # set by Player._verify when the user asked for it
        self.running = node.context.ok      # False ends the playback (main(): also on SIGINT/SIGTERM)

    def wait_for_subscribers(self, timeout_s: float) -> bool:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline and self.running():
            if all(p.get_subscription_count() > 0 for p in self.publishers.values()):
                return True
            time.sleep(0.05)
        return False

    def _publish_clock(self, bag_ns: int):
        m = self._clock_msg
        m.clock.sec, m.clock.nanosec = divmod(int(bag_ns), 1_000_000_000)
        self.clock_pub.publish(m)

    def _sleep_until(self, target_wall_ns: int, wall0: int):
        while True:
            now = time.monotonic_ns()
            if now >= target_wall_ns:
                return
            wait = target_wall_ns - now
            if self.clock_pub is not None:
                if now >= self._next_clock:
                    self._publish_clock(self.start_ns + int((now - wall0) * self.rate))
                    self._next_clock = now + self.clock_period_ns
                wait = min(wait, max(self._next_clock - now, 0))
            if wait > 50_000_000:  # long gap in the bag: stay responsive to shutdown
                if not self.running():
                    return
                wait = 50_000_000
            time.sleep(wait / 1e9)

    def run_once(self) -> bool:
        """One pass over the bag; False when ROS was shut down (SIGINT/SIGTERM) meanwhile."""
        if self.clock_pub is not None:
            # the bag's start time goes out first, so a use_sim_time node has a clock before
            # the first message arrives
            self._publish_clock(self.start_ns)
            time.sleep(CLOCK_LEAD_S)
        wall0 = time.monotonic_ns()
        self._next_clock = wall0
        pubs, counts, ok = self.publishers, self.counts, self.running
        for m in self.reader.messages(topics=list(pubs), start_ns=self.start_ns, skip_corrupt=self.skip_corrupt):
            target = wall0 + int((m.log_time_ns - self.start_ns) / self.rate)
            self._sleep_until(target, wall0)
            if not ok():
                return False
            pubs[m.topic].publish(m.data)
            counts[m.topic] += 1
        return True

    def run(self) -> dict:
        while self.run_once() and self.loop:
            pass
        return self.counts

    def wait_for_acks(self, timeout_s: float) -> bool:
        """Wait until reliable subscribers acknowledged everything (else the last messages
        may die with the process); True when all did within timeout_s in total. Waits in
        slices of ACK_SLICE_S, so that a stop (``running()`` false) ends it at once."""
        deadline = time.monotonic() + timeout_s
        ok = True
        for pub in self.publishers.values():
            while True:
                left = max(0.0, deadline - time.monotonic())
                if pub.wait_for_all_acked(Duration(nanoseconds=int(min(left, ACK_SLICE_S) * 1e9))):
                    break
                if left <= ACK_SLICE_S or not self.running():
                    ok = False
                    break
        return ok


def _read_only():
    """Every player option as a parameter: `ros2 param set` is refused (a pass is set up at start)."""
    return ParameterDescriptor(read_only=True, description="read-only: the playback is set up at start-up; "
                               "restart the player to change it")


class Player(Node):
    """The player node: options (ROS parameters, the command-line flags as their defaults) and
    the :class:`Playback` of the bag they name; :meth:`play` runs it."""

    def __init__(self, opts):
        super().__init__("player")
        values = {}
        for name, default in (("bag", opts.bag), ("rate", opts.rate),
                              ("start_offset_s", opts.start_offset_s), ("loop", opts.loop),
                              ("clock", opts.clock), ("clock_rate_hz", opts.clock_rate_hz),
                              ("delay_s", opts.delay_s),
                              ("wait_for_subscribers_s", opts.wait_for_subscribers_s),
                              ("wait_acked_s", opts.wait_acked_s), ("skip_corrupt", opts.skip_corrupt)):
            values[name] = self.declare_parameter(name, default, _read_only()).value
        for name, default in (("topics", opts.topics), ("remap", opts.remap)):
            self.declare_parameter(name, default if default else Parameter.Type.STRING_ARRAY, _read_only())
            try:
                values[name] = list(self.get_parameter(name).value or [])
            except ParameterUninitializedException:
                values[name] = []
        try:                # a typo in a -p or in this node's block of a params file stops it, named
            P.reject_unknown_overrides(self, self._parameters)
        except P.ParameterError as exc:
            raise PlayerError(str(exc)) from None
        P.guard_unknown_names(self)     # and `ros2 param set` of an unknown name says which names exist
        if not values["bag"]:
            raise PlayerError("bag: not given (player BAG, or --ros-args -p bag:=DIR)")
        # relative names in the filter and the remaps resolve against the player's namespace
        resolve = lambda name: self.resolve_topic_name(name, only_expand=True)  # noqa: E731
        try:
            values["topics"] = [resolve(t) for t in values["topics"]]
        except Exception as exc:  # noqa: BLE001 - rclpy raises several types for a bad name
            raise PlayerError(f"topics: {values['topics']!r}: {exc}") from None
        self.values = values
        reader = BagReader(values["bag"], allow_truncated=False)
        self.playback = Playback(self, reader, rate=float(values["rate"]),
                                 start_offset_s=float(values["start_offset_s"]), loop=values["loop"],
                                 topics=values["topics"], remap=parse_remaps(values["remap"], resolve),
                                 clock=values["clock"], clock_rate_hz=float(values["clock_rate_hz"]))
        self._verify(reader, bool(values["skip_corrupt"]))

    def _verify(self, reader, skip: bool) -> None:
        """Check every chunk the playback will read before anything is published."""
        from ..bag.info import describe_bad_chunk
        start = self.playback.start_ns
        bad = [c for c in reader.verify() if c["end_ns"] is None or c["end_ns"] >= start]
        if not bad:
            return
        names = "; ".join(describe_bad_chunk(c) for c in bad)
        if not skip:
            raise PlayerError(f"{reader.path}: {len(bad)} damaged chunk(s) in the range to play ({names}); "
                              f"nothing was published. `deform-sim bag repair {reader.path}` keeps every good "
                              "chunk, or play with --skip-corrupt (-p skip_corrupt:=true)")
        self.playback.skip_corrupt = True
        self.get_logger().warning(f"skip_corrupt: playing only the chunks that pass their check; left out "
                                  f"{len(bad)} damaged chunk(s), {sum(c['messages'] for c in bad)} messages: {names}")

    def play(self) -> None:
        """Wait for subscribers / the delay, play (every pass), wait for the acknowledgements."""
        values, playback = self.values, self.playback
        if values["wait_for_subscribers_s"] > 0:
            playback.wait_for_subscribers(float(values["wait_for_subscribers_s"]))
        if values["delay_s"] > 0:
            end = time.monotonic() + float(values["delay_s"])
            while time.monotonic() < end and playback.running():
                time.sleep(min(0.05, max(0.0, end - time.monotonic())))
        self.get_logger().info(f"ready: playing {playback.reader.path} at rate {playback.rate:g}"
                               f"{', looping' if playback.loop else ''} ({len(playback.publishers)} topics)")
        playback.run()
        if not playback.running():          # stopped by a signal: nothing more to wait for
            return
        if not playback.wait_for_acks(float(values["wait_acked_s"])):
            self.get_logger().warning(f"not every subscriber acknowledged the last messages "
                                      f"within {values['wait_acked_s']} s")


def run(args=None) -> int:
    """Play the bag until its end or SIGINT/SIGTERM (deform_sim_ros.ros.shutdown: a flag, never an
    exception); the exit code."""
    argv = list(sys.argv if args is None else args)
    opts = _cli(remove_ros_args(argv)[1:])
    shutdown.init_rclpy(args=argv)
    started = time.monotonic()
    node = None
    try:
        node = Player(opts)
        context_ok = node.context.ok
        node.playback.running = lambda: context_ok() and not shutdown.requested()
        node.play()
        return 0
    except (BagError, PlayerError, ParameterException, NameValidationException) as exc:
        print(f"player: error: {exc}", file=sys.stderr)
        return EXIT_ERROR
    except (KeyboardInterrupt, ExternalShutdownException):
        return 0
    except Exception:
        if not rclpy.ok():  # shut down by a signal between the check and the publish
            return 0
        raise
    finally:
        if node is not None:
            counts = node.playback.counts if hasattr(node, "playback") else {}
            if hasattr(node, "playback"):
                total = sum(counts.values())
                per = ", ".join(f"{k}: {v}" for k, v in sorted(counts.items()))
                print(f"player: published {total} messages in {time.monotonic() - started:.3f} s ({per})",
                      flush=True)
            node.destroy_node()
        rclpy.try_shutdown()


def main(args=None):
    """The console script: :func:`run`, then exit with its code without the interpreter's
    module teardown (deform_sim_ros.ros.shutdown.exit_process)."""
    shutdown.exit_process(run(args))


if __name__ == "__main__":
    main()
