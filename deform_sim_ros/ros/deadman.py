"""A deadman beside probe_node: zero force at the device when probe_node itself stops running.

Why. probe_node's stale watchdog zeroes the feedback when its *inputs* go silent, but it runs in
probe_node's interpreter: when that process stops, so does the watchdog, and the device keeps the
last force it was sent. It stops when it is stopped (SIGSTOP, a debugger), starved of CPU, or
held by a neighbour: a publish into a stopped peer's shared-memory port waits on that port's mutex
with the GIL held (py-spy: ``Publisher.publish`` → ``SharedMemTransport::send`` →
``Port::try_push`` → ``interprocess_mutex::lock``; 4 of 400 SIGSTOPs of sim_node held probe_node
0.40–0.63 s while both were on shared memory). probe_node is now on UDPv4 only (ros/transport.py),
which removes that cause unless the user chose shared memory; the others remain. This process is
the answer for all of them: it has its own interpreter and DDS participant, and it publishes a
zero command on the device's topics when probe_node should have zeroed it by its own rule and has
not run to do so: the same promise as the watchdog's (zero within ``stale_timeout_s`` of the input
going silent), kept by a process that a stuck probe_node does not hold.

Protocol: a 56-byte block of shared memory, seven float64, times in time.monotonic() s
(CLOCK_MONOTONIC is one clock for every process of the host). The block is a file in /dev/shm,
unlinked as soon as probe_node has mapped it (nothing is left behind, even after a SIGKILL); the
child inherits its descriptor. The child is a plain ``python -m deform_sim_ros.ros.deadman``
(subprocess, in probe_node's process group; not ``multiprocessing``, whose resource tracker is
one more process that outlives the node), stopped by closing its stdin.

    [0] t_alive   probe_node's last sign of life: its watchdog tick, after it took the node's lock
                  (a tick blocked behind a stuck callback is no sign of life), or a feedback sent;
                  0 until its first feedback (before that the loop is not closed: nothing is sent)
    [1] timeout   s, probe_node's stale_timeout_s (live)
    [2] fired     episodes in which this process sent zeros (written here, read by probe_node)
    [3] t_fresh   at t_alive, the older of its last operator pose and last wrench (the inputs whose
                  silence zeroes the feedback; 0 while the clutch is disengaged)
    [4] margin    s without a sign of life that counts as not running: 3 watchdog periods
    [5] ready     the child's pid once its publishers exist (written here)
    [6] readers   subscriptions matched to its first publisher (operator/force_feedback), every 0.5 s

The deadman zeroes the device while

    now − t_alive > margin   and   now − t_fresh > timeout                                  (1)

i.e. probe_node has stopped running and, by the inputs it had when it stopped, its own stale rule
would have zeroed the force by now. A probe_node that runs zeroes it itself; a starved one whose
inputs are fresh is not second-guessed (that would be a dip in a steady press). Zero follows
within ``timeout`` of the last input probe_node had, plus one check period (``rate_hz``), even when
probe_node stops after its inputs did (a stall in the publish of probe/pose into a sim_node frozen
a moment before, the case that was found).

While (1) holds it publishes a zero at ``rate_hz`` on every target topic (WrenchStamped, stamped
with its clock; Wrench; Vector3) and counts one episode; when probe_node runs again it sees
``fired`` changed and brings the force back with its soft start (from zero, at
``reacquire_force_rate_n_per_s``), as after any stale zero: the hand feels no step back up. A torn
read of a float is excluded by reading it twice.

Transport. The deadman never uses shared memory: a probe_node stopped in the middle of a publish
into the *device's* port holds that port's mutex, and every other shared-memory sender to the
device — the deadman too — waits on it (seen: 1 of 150 SIGSTOPs of probe_node held the deadman's
zero 0.4 s). :func:`ros.transport.udp_only_environment` gives the child UDPv4 only (under
``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST`` a loopback-only Fast DDS profile; probe_node itself is
on UDPv4 too, ros/transport.py). A user's own Fast DDS profile, or another RMW, is left as it is.

The child ignores SIGINT (probe_node decides when it stops; a Ctrl-C reaches the whole group).
It ends when probe_node closes its stdin, exits or is killed (its stdin reaches end of file; the
parent's pid is also checked every :data:`PARENT_CHECK_S`), sending three zeros first: a
probe_node that is gone leaves no force on the device.
"""
from __future__ import annotations

import argparse
import mmap
import os
import select
import signal
import struct
import subprocess
import sys
import tempfile
import threading
import time

from .transport import udp_only_environment

PARENT_CHECK_S = 0.5         # the child looks for its parent at least this often
BLOCK = struct.Struct("<7d")
KINDS = ("wrench_stamped", "wrench", "vector3")


def _read(buf, i: int) -> float:
    """Field ``i`` of the block, read until two reads agree (no torn value)."""
    while True:
        a = struct.unpack_from("<d", buf, 8 * i)[0]
        b = struct.unpack_from("<d", buf, 8 * i)[0]
        if a == b or (a != a and b != b):
            return a


class Deadman:
    """Parent side (probe_node): start the child, show signs of life, read its episodes.

    ``targets``: (fully resolved topic, kind) pairs, kind one of :data:`KINDS`; ``frame_id`` of the
    WrenchStamped zeros; ``node_name``/``namespace`` of the child's node; ``rate_hz`` of its check.
    """

    def __init__(self, targets, frame_id: str, node_name: str, namespace: str, timeout_s: float,
                 margin_s: float, rate_hz: float = 200.0):
        for topic, kind in targets:
            if kind not in KINDS:
                raise ValueError(f"deadman target {topic!r}: kind {kind!r}; allowed: {', '.join(KINDS)}")
        fd, path = tempfile.mkstemp(prefix="deform_sim_deadman_", dir="/dev/shm" if os.path.isdir("/dev/shm") else None)
        os.unlink(path)                                 # the open fd keeps it: nothing to clean up
        os.ftruncate(fd, BLOCK.size)
        self._fd = fd
        self._map = mmap.mmap(fd, BLOCK.size)
        self._buf = memoryview(self._map)
        BLOCK.pack_into(self._buf, 0, 0.0, float(timeout_s), 0.0, 0.0, float(margin_s), 0.0, 0.0)
        self._seen = 0.0
        self.episodes = 0
        self._args = (list(targets), frame_id, node_name, namespace, float(rate_hz))
        self._proc = None
        self.restarts = -1
        self.start()

    def start(self) -> None:
        """(Re)start the child; the block (and its counts) is kept."""
        targets, frame_id, node_name, namespace, rate_hz = self._args
        argv = [sys.executable, "-m", "deform_sim_ros.ros.deadman", "--fd", str(self._fd),
                "--parent", str(os.getpid()), "--frame", frame_id, "--name", node_name,
                "--namespace", namespace or "/", "--rate", repr(rate_hz)]
        for topic, kind in targets:
            argv += ["--target", f"{kind}:{topic}"]
        env = udp_only_environment(os.environ)
        here = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
        env["PYTHONPATH"] = here + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
        self._proc = subprocess.Popen(argv, stdin=subprocess.PIPE, pass_fds=(self._fd,), env=env)
        self.restarts += 1

    def alive(self) -> bool:
        return self._proc is not None and self._proc.poll() is None

    def ready(self) -> bool:
        """The child runs and its publishers exist."""
        return self.alive() and self._buf is not None and _read(self._buf, 5) == float(self._proc.pid)

    def readers(self) -> int:
        """Subscriptions the child's zero reaches (operator/force_feedback's), as it last counted."""
        return int(_read(self._buf, 6)) if self.ready() else 0

    def state(self) -> str:
        """``running`` (ready), ``starting`` or ``down``: for /diagnostics."""
        return "running" if self.ready() else ("starting" if self.alive() else "down")

    def beat(self, now: float, t_fresh: float) -> None:
        """probe_node is running at ``now`` with inputs fresh since ``t_fresh`` (time.monotonic(), s).
        t_fresh first: the child never sees a new t_alive with an old t_fresh."""
        if self._buf is not None:
            struct.pack_into("<d", self._buf, 24, t_fresh)
            struct.pack_into("<d", self._buf, 0, now)

    def set_timeout(self, timeout_s: float, margin_s: float) -> None:
        if self._buf is not None:
            struct.pack_into("<d", self._buf, 8, float(timeout_s))
            struct.pack_into("<d", self._buf, 32, float(margin_s))

    def fired(self) -> bool:
        """True once after each episode in which the child zeroed the device (probe_node then
        restarts its force from zero, softly)."""
        if self._buf is None:
            return False
        f = _read(self._buf, 2)
        if f != self._seen:
            self.episodes += int(f - self._seen)
            self._seen = f
            return True
        return False

    def ask_to_stop(self) -> None:
        """Close the child's stdin: it sends its zeros and exits (returns at once; :meth:`close`
        waits for it). Called first thing when probe_node stops, so that the child's exit overlaps
        probe_node's own."""
        if self._proc is not None and not self._proc.stdin.closed:
            try:
                self._proc.stdin.close()
            except OSError:
                pass

    def close(self, timeout: float = 0.3) -> None:
        """Stop the child: closing its stdin asks it to send its zeros and exit; one that has not
        within ``timeout`` s (a loaded machine), or is still starting (no publisher yet: nothing to
        send), is killed, so that probe_node's own exit is never held by it (probe_node sends its
        last zero itself). Then free the block."""
        if self._proc is not None:
            ready = self.ready()
            self.ask_to_stop()
            try:
                if not ready:
                    self._proc.kill()
                self._proc.wait(timeout)
            except subprocess.TimeoutExpired:
                self._proc.kill()                   # SIGKILL also ends a stopped child
                self._proc.wait(1.0)
        buf, self._buf = self._buf, None
        try:
            buf.release()
            self._map.close()
            os.close(self._fd)
        except (OSError, BufferError, ValueError):
            pass


def child_main(fd, targets, frame_id, node_name, namespace, rate_hz, parent_pid):
    """The child: one node, a publisher per target; zeros while probe_node shows no life."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    block = mmap.mmap(fd, BLOCK.size)                   # probe_node's block, its descriptor inherited
    os.close(fd)
    buf = memoryview(block)
    node = None
    try:
        import rclpy
        from geometry_msgs.msg import Vector3, Wrench, WrenchStamped
        from rclpy.node import Node

        from . import cdr, qos

        from rclpy.signals import SignalHandlerOptions
        rclpy.init(args=[], signal_handler_options=SignalHandlerOptions.NO)    # SIGINT stays ignored
        node = Node(node_name, namespace=namespace or "/", use_global_arguments=False,
                    start_parameter_services=False, enable_rosout=False)
        types = {"wrench_stamped": WrenchStamped, "wrench": Wrench, "vector3": Vector3}
        pubs = [(node.create_publisher(types[k], t, qos.HAPTIC_PUB), k) for t, k in targets]
        enc = cdr.wrench_stamped_encoder(frame_id)
        zero_wrench, zero_vec = Wrench(), Vector3()
        period = 1.0 / rate_hz
        in_episode = False
        enc.encode((0, 0), (0.0,) * 6)                      # the first encode and log line cost ms: not in a stop
        node.get_logger().info(f"ready: zero force on {', '.join(t for t, _ in targets)} when probe_node stops")
        struct.pack_into("<d", buf, 48, float(pubs[0][0].get_subscription_count()))
        struct.pack_into("<d", buf, 40, float(os.getpid()))
        t_parent = time.monotonic()

        def zero():
            stamp = cdr.split_stamp(node.get_clock().now().nanoseconds)
            for pub, kind in pubs:
                if kind == "wrench_stamped":
                    pub.publish(enc.encode(stamp, (0.0, 0.0, 0.0, 0.0, 0.0, 0.0)))
                else:
                    pub.publish(zero_wrench if kind == "wrench" else zero_vec)

        while True:
            if select.select([sys.stdin], [], [], 0.0)[0] or (
                    time.monotonic() - t_parent >= PARENT_CHECK_S and os.getppid() != parent_pid):
                # probe_node closed our stdin, exited or was killed: its last force must not stay
                # on the device (once the loop was closed; a few zeros: best-effort readers)
                if _read(buf, 0) > 0.0 and rclpy.ok():
                    for _ in range(3):
                        zero()
                        time.sleep(period)
                    node.get_logger().info("probe_node stopped or is gone: zero force sent to the device, exiting")
                # out at once: the node leaves the ROS graph (destroy_node), the participant is not torn
                # down (rclpy's shutdown takes ~1 s on a loaded machine and probe_node waits for us)
                node.destroy_node()
                os._exit(0)
            now = time.monotonic()
            if now - t_parent >= PARENT_CHECK_S:
                t_parent = now
                struct.pack_into("<d", buf, 48, float(pubs[0][0].get_subscription_count()))
            t_alive, timeout, margin = _read(buf, 0), _read(buf, 1), _read(buf, 4)
            t_fresh = _read(buf, 3)
            if t_alive > 0.0 and now - t_alive > margin and now - t_fresh > timeout:     # (1)
                zero()                                      # the zero first, the bookkeeping after
                if not in_episode:
                    in_episode = True
                    struct.pack_into("<d", buf, 16, _read(buf, 2) + 1.0)
                    node.get_logger().warning(
                        f"probe_node has not run for {now - t_alive:.3f} s and its inputs are "
                        f"{now - t_fresh:.3f} s old (stale after {timeout:g} s): zero force sent to the device "
                        f"until it runs again")
            else:
                in_episode = False
            time.sleep(max(0.0, period - (time.monotonic() - now)))
    except (EOFError, OSError, KeyboardInterrupt):
        pass
    finally:
        if node is not None:
            node.destroy_node()
        try:
            import rclpy
            rclpy.try_shutdown()
        except Exception:  # noqa: BLE001
            pass
        buf.release()
        block.close()


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description="probe_node's deadman (started by probe_node)")
    ap.add_argument("--fd", type=int, required=True)
    ap.add_argument("--parent", type=int, required=True)
    ap.add_argument("--frame", default="device")
    ap.add_argument("--name", default="probe_node_deadman")
    ap.add_argument("--namespace", default="/")
    ap.add_argument("--rate", type=float, default=200.0)
    ap.add_argument("--target", action="append", default=[], help="kind:topic")
    a = ap.parse_args(argv)
    targets = [tuple(reversed(t.split(":", 1))) for t in a.target]
    child_main(a.fd, targets, a.frame, a.name, a.namespace, a.rate, a.parent)


def close_in_background(deadman: Deadman, timeout: float = 0.3) -> threading.Thread:
    """:meth:`Deadman.close` from a helper thread (a node shutting down never hangs on it)."""
    t = threading.Thread(target=deadman.close, args=(timeout,), name="deadman_stop", daemon=True)
    t.start()
    return t


if __name__ == "__main__":
    main()
