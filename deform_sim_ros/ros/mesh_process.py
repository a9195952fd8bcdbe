"""/deformable/mesh published from a process of its own, so a large mesh costs the physics thread nothing.

Why: rclpy holds the interpreter lock for the whole of ``Publisher.publish()``. For the level-6
sphere's 81 920 triangles (a 5.9 MB Marker with colours) one publish took 5 ms (p50) and up to
12 ms with a subscriber on this machine, and a second thread of the same process saw gaps of up
to 13.7 ms in that time (measured by hand: a 9.8 MB Marker published 60 times beside a thread
timing its own loop). A 1 kHz physics thread in that process would be held as long: 30 times a
second, a stamp more than ``max_stamp_lag_ms`` late. Here the marker is encoded and published by
a child process with its own interpreter (and its own DDS participant, node
``<sim_node's name>_mesh`` in sim_node's namespace, publishing the topic name sim_node resolved,
remaps included); sim_node's mesh thread only reconstructs the positions (a reduced model's
x = X + Φz: no interpreter lock, :meth:`~deform_sim_ros.core.simulation.Simulation.frame_positions`)
and writes them to a pipe (one write of 24 N bytes, the lock released while the kernel copies).

Protocol (``multiprocessing`` "spawn", a duplex pipe): the child sends ``("ready",)`` when its
publisher exists; per frame the parent sends ``("frame", sec, nanosec, full_scale_m)`` then the
positions' bytes; the child answers ``("done", encode_s, publish_s)``. A frame is only sent when
the previous one is done (a slow consumer drops frames instead of queueing them: keep_last 1, as
the topic's QoS). ``("stop",)`` ends the child; so does the pipe closing (sim_node killed,
even by SIGKILL), within a second. The child ignores SIGINT: a Ctrl-C at a terminal reaches the
whole process group, and sim_node, not the child, decides when the mesh stops.
"""
from __future__ import annotations

import multiprocessing as mp
import os
import signal
import threading
import time

import numpy as np

READY_TIMEOUT_S = 60.0      # imports + a DDS participant; seconds on a loaded machine
MESH_NICE = 10              # the mesh process's nice increment (the physics thread has priority)
PARENT_CHECK_S = 1.0        # the child looks for its parent at least this often


class MeshProcess:
    """Parent side: start the child, send frames, collect their timings.

    ``faces`` (M,3), ``rest_positions`` (N,3) m, ``frame_id``, ``topic`` (fully resolved),
    ``node_name``/``namespace`` of the child's node, ``full_scale_m`` (colours; 0: none),
    ``environ``: variables the child sets (None: unsets) before it starts ROS.
    """

    def __init__(self, faces, rest_positions, frame_id: str, topic: str, node_name: str, namespace: str,
                 full_scale_m: float, environ: dict | None = None):
        ctx = mp.get_context("spawn")
        self._conn, child = ctx.Pipe(duplex=True)
        self.n_vertices = len(rest_positions)
        self._proc = ctx.Process(
            target=child_main, name="mesh_publisher", daemon=True,
            args=(child, np.ascontiguousarray(faces), np.ascontiguousarray(rest_positions, dtype=np.float64),
                  frame_id, topic, node_name, namespace, float(full_scale_m), os.getpid(), dict(environ or {})))
        self._proc.start()
        child.close()
        self.busy = False
        self.timings = []                     # (encode_s, publish_s) of the frames done since last read
        self.dropped = 0                      # frames not sent: the previous one was still being published
        self.error = None

    @property
    def pid(self) -> int:
        return self._proc.pid

    def alive(self) -> bool:
        return self._proc.is_alive()

    def wait_ready(self, timeout: float = READY_TIMEOUT_S) -> bool:
        """True once the child's publisher exists; False if it died or took longer than ``timeout``."""
        t_end = time.monotonic() + timeout
        while time.monotonic() < t_end:
            if self._conn.poll(0.1):
                try:
                    msg = self._conn.recv()
                except (EOFError, OSError):
                    return False
                if msg[0] == "ready":
                    return True
                if msg[0] == "error":
                    self.error = msg[1]
                    return False
            if not self._proc.is_alive():
                return False
        return False

    def collect(self) -> None:
        """Read the child's answers so far (never blocks)."""
        try:
            while self._conn.poll():
                msg = self._conn.recv()
                if msg[0] == "done":
                    self.busy = False
                    self.timings.append((msg[1], msg[2]))
                elif msg[0] == "error":
                    self.error = msg[1]
                    self.busy = False
        except (EOFError, OSError):
            self.busy = True                  # the child is gone: nothing more is sent

    def submit(self, positions: np.ndarray, stamp: tuple[int, int], full_scale_m: float) -> bool:
        """Send one frame (positions (N,3) float64 m, stamp (sec, nanosec)); False when the previous
        frame is still being published (this one is dropped) or the child is gone."""
        self.collect()
        if self.busy or not self._proc.is_alive():
            self.dropped += 1
            return False
        try:
            self._conn.send(("frame", int(stamp[0]), int(stamp[1]), float(full_scale_m)))
            self._conn.send_bytes(np.ascontiguousarray(positions, dtype=np.float64).reshape(-1).view(np.uint8))
        except (BrokenPipeError, OSError):
            self.busy = True
            return False
        self.busy = True
        return True

    def close(self, timeout: float = 2.0) -> None:
        """Ask the child to stop, wait ``timeout`` s, then kill it. The request is sent from a
        helper thread: a stopped child (SIGSTOP) with a full pipe would block a send, and a node
        shutting down must not hang on its mesh."""
        def ask():
            try:
                self._conn.send(("stop",))
            except (BrokenPipeError, OSError, ValueError):
                pass
        t = threading.Thread(target=ask, name="mesh_stop", daemon=True)
        t.start()
        t.join(min(timeout, 0.5))
        self._proc.join(timeout)
        if self._proc.is_alive():
            self._proc.kill()                 # SIGKILL also ends a stopped process
            self._proc.join(5.0)              # reaped here, not left to whoever inherits it
        if not t.is_alive():
            self._conn.close()


def child_main(conn, faces, rest, frame_id, topic, node_name, namespace, full_scale_m, parent_pid, environ=None):
    """The child: one node with one publisher; encodes and publishes each frame it is sent."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    for k, v in (environ or {}).items():
        if v is None:
            os.environ.pop(k, None)
        else:
            os.environ[k] = v
    try:
        os.nice(MESH_NICE)                    # a contended core goes to sim_node's physics thread
    except OSError:
        pass
    try:
        import rclpy
        from rclpy.node import Node
        from visualization_msgs.msg import Marker

        from . import qos
        from .mesh_marker import MeshMarkerEncoder

        rclpy.init(args=[])
        node = Node(node_name, namespace=namespace or "/", use_global_arguments=False,
                    start_parameter_services=False, enable_rosout=False)
        pub = node.create_publisher(Marker, topic, qos.MESH)
        enc = MeshMarkerEncoder(faces, rest, frame_id, full_scale_m=full_scale_m)
        buf = np.empty((len(rest), 3))
        raw = buf.reshape(-1).view(np.uint8)      # recv_bytes_into counts a buffer's first axis
    except Exception as e:  # noqa: BLE001 - reported to the parent, which logs it
        conn.send(("error", f"{type(e).__name__}: {e}"))
        return
    conn.send(("ready",))
    try:
        while True:
            if not conn.poll(PARENT_CHECK_S):
                if os.getppid() != parent_pid:
                    break
                continue
            msg = conn.recv()
            if msg[0] == "stop":
                break
            _, sec, nsec, full_scale = msg
            conn.recv_bytes_into(raw)
            t = time.perf_counter()
            enc.full_scale_m = full_scale
            data = enc.encode(buf, (sec, nsec))
            t1 = time.perf_counter()
            pub.publish(data)
            conn.send(("done", t1 - t, time.perf_counter() - t1))
    except (EOFError, OSError, KeyboardInterrupt):
        pass
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
