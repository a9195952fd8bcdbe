#!/usr/bin/env python3
"""Benchmark of the ROS nodes: physics rate and jitter, end-to-end haptic latency. Prints tables.

    .venv/bin/python scripts/bench_ros.py [--seconds 10] [--spin-windows 0,200,500] [--executors events,single]

A. sim_node with each of ``--scenes`` (default: the level-4 Navier sphere, 5120 triangles, and
   the co-rotational FEM sphere_fem, 2960 tetrahedra, 1280 triangles) publishing the mesh at 30 Hz
   while a probe presses the sphere at 1 kHz: achieved physics rate and tick-period jitter, from
   sim_node's own /diagnostics (period = time between tick starts, measured in the loop thread),
   and the inter-arrival times of /probe/wrench at a subscriber in this process. One row per
   ``spin_window_us`` setting (the yield-wait before each deadline: CPU traded for jitter), and
   per ``--mesh-publishers`` value (sim_node's ``mesh_publisher``: ``thread,process`` compares the
   mesh published from a thread of sim_node with one published from its child process, side by
   side). ``--mesh-sink`` adds a viewer's stand-in, a process subscribing /deformable/mesh (a
   publish with a subscriber costs more than one without); ``--busy N`` runs every row again
   beside N CPU-bound processes (a busy machine); ``--sim-param k:=v`` passes more sim_node
   parameters (e.g. ``column_prefetch:=false``). The level-6 ``sphere_l6_modal`` rows need its
   modes in the cache (the first start computes them, ~15-25 s).
B. End-to-end latency from an /operator/pose message to the /operator/force_feedback message it
   causes: this process publishes /operator/pose at 1 kHz through sim_node + probe_node for
   ``--seconds``, alternating every 10 ms between a pose 3 mm clear of the sphere's top and one
   2 mm into it. The latency of a phase change is the time from sending its first pose to
   receiving the first feedback that reflects it (non-zero force after a press, zero after a
   release); probe_node's rate limit and speed guard are opened up so that they do not filter
   the square wave. One row per executor kind.

C. Force at transport speed (issue 9's goals), in one run with the demo's load (sim_node on
   ``--transport-scene``, default sphere_fem, mesh at 30 Hz, and a recorder on the default topics):
   this process sends, at 1 kHz, the same poses to probe_node (/operator/pose: a press, then a
   stroke, 5 mm deep, 1 s cycles; identity mapping) and to a bare rclpy echo node in its own
   process (same QoS, same executor, same transport as probe_node's, same decode/encode/publish:
   the floor of any round trip).
   Latency of a pose = arrival here of the message stamped with its stamp − its send time (each
   of the two sends timed on its own, their order alternating from pose to pose):
   ``latency_p50_ms``/``latency_p99_ms`` for /operator/force_feedback, ``echo_p50_ms``/
   ``echo_p99_ms`` for the echo. ``force_rms_error_rel``: for every pose the simulation applied,
   the feedback rendered for it vs the simulation's force for it (its /probe/pose centre →
   /deformable/probe_applied → the /probe/wrench of that step), RMS over the press and the stroke
   / peak |F|. Then the same with a level-5 sphere (10,242 vertices; its physics is slower than
   1 kHz here): the feedback rate at the device vs the physics' real-time factor.
   The feedback and the echo each reach one reader in this process (table B's own feedback
   subscription is dropped during C: a second reader of the feedback only, whose callback could
   run before the tap's). ``--json FILE`` writes table C's figures. A control: with ``BENCH_ECHO_STREAMS=3`` the echo
   node also subscribes probe_node's two other 1 kHz streams (probe/local_model, probe/wrench)
   and ignores them; that did not slow it (echo p50 0.599 / 0.558 ms with them, 0.599 / 0.822 ms
   without, alternating runs at load 1.7–3.2), so the extra streams are not what makes
   probe_node's p50 longer.

Every process runs with ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST and one ROS_DOMAIN_ID (the
caller's, else 100–149 by pid). Numbers depend on the load of the machine: run it on a quiet one.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import re
import signal
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
TOP = 0.1 + 0.01            # sphere radius + probe radius, m


EXTRA_SIM_PARAMS = {}        # --sim-param k:=v (table A)
EXTRA_PROBE_PARAMS = {}      # --probe-param k:=v (table C)


def _env():
    env = dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST", PYTHONUNBUFFERED="1",
               PYTHONPATH=str(REPO))
    env.setdefault("ROS_DOMAIN_ID", str(100 + os.getpid() % 50))
    env.pop("ROS_STATIC_PEERS", None)
    os.environ.update(ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST", ROS_DOMAIN_ID=env["ROS_DOMAIN_ID"])
    return env


def _start(name, params, env, log_dir):
    argv = [sys.executable, "-m", f"deform_sim_ros.nodes.{name}", "--ros-args"]
    for k, v in params.items():
        argv += ["-p", f"{k}:={v}"]
    out = open(log_dir / f"{name}.log", "w")
    return subprocess.Popen(argv, stdout=out, stderr=subprocess.STDOUT, env=env, start_new_session=True)


def _stop(p):
    if p.poll() is None:
        os.killpg(p.pid, signal.SIGINT)
        try:
            p.wait(timeout=15)
        except subprocess.TimeoutExpired:
            os.killpg(p.pid, signal.SIGKILL)
            p.wait()


def _cpu_s(pid):
    """User + system CPU seconds of a process (Linux /proc)."""
    try:
        f = (Path("/proc") / str(pid) / "stat").read_text().rsplit(")", 1)[1].split()
        return (int(f[11]) + int(f[12])) / os.sysconf("SC_CLK_TCK")
    except (OSError, IndexError):
        return float("nan")


class Bench:
    """This process's node: publishers, subscribers, an EventsExecutor in a thread."""

    def __init__(self):
        import rclpy
        from diagnostic_msgs.msg import DiagnosticArray
        from geometry_msgs.msg import PoseStamped, WrenchStamped
        from rclpy.qos import QoSProfile

        from deform_sim_ros.ros import cdr, qos
        from deform_sim_ros.ros.executor import make_executor

        self.rclpy, self.cdr = rclpy, cdr
        rclpy.init()
        self.node = rclpy.create_node("bench_ros")
        self.lock = threading.Lock()
        self.wrench_rx, self.fb_rx, self.diag = [], [], []
        self.probe_pub = self.node.create_publisher(PoseStamped, "/probe/pose", qos.HAPTIC_PUB)
        self.op_pub = self.node.create_publisher(PoseStamped, "/operator/pose", qos.HAPTIC_PUB)
        self.wrench_sub = self.node.create_subscription(WrenchStamped, "/probe/wrench", self._on_wrench,
                                                        QoSProfile(depth=100), raw=True)
        self.fb_sub_args = (WrenchStamped, "/operator/force_feedback", self._on_fb, QoSProfile(depth=100))
        self.fb_sub = self.node.create_subscription(*self.fb_sub_args, raw=True)       # table B's
        self.node.create_subscription(DiagnosticArray, "/diagnostics", self._on_diag, QoSProfile(depth=50))
        self.ex = make_executor("events")
        self.ex.add_node(self.node)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._spin, daemon=True)
        self._thread.start()

    def _spin(self):
        from rclpy.task import Future
        never = Future()
        while not self._stop.is_set():
            self.ex.spin_until_future_complete(never, timeout_sec=0.1)

    def _on_wrench(self, buf):
        t = time.perf_counter()
        with self.lock:
            self.wrench_rx.append(t)

    def _on_fb(self, buf):
        t, wall = time.perf_counter(), time.time_ns()
        sec, nsec, _, f = self.cdr.decode_stamped_vector(buf, 6)
        with self.lock:
            # feedback stamp = stamp of the wrench = t0 + s·dt ≈ wall time at which step s started
            self.fb_rx.append((t, f[0] * f[0] + f[1] * f[1] + f[2] * f[2] > 0.0,
                               (wall - sec * 1_000_000_000 - nsec) * 1e-6))

    def _on_diag(self, arr):
        for st in arr.status:
            if st.name.startswith("sim_node"):
                with self.lock:
                    self.diag.append({kv.key: kv.value for kv in st.values})

    def wait(self, pred, timeout, what):
        t_end = time.monotonic() + timeout
        while time.monotonic() < t_end:
            if pred():
                return
            time.sleep(0.05)
        raise RuntimeError(f"timed out waiting for {what}")

    def close(self):
        self._stop.set()
        self._thread.join(timeout=5)
        self.node.destroy_node()
        self.rclpy.try_shutdown()


def _pose_bytes(enc, x, y, z):
    ns = time.time_ns()
    return enc.encode((ns // 1_000_000_000, ns % 1_000_000_000), (x, y, z, 0.0, 0.0, 0.0, 1.0))


def bench_rate(b: Bench, env, log_dir, seconds, spin_us, rt=0, scene="sphere", mesh_publisher="auto"):
    from deform_sim_ros.ros import cdr
    from deform_sim_ros.ros.rate import RateLoop

    sim = _start("sim_node", {"scene": scene, "mesh_rate_hz": 30.0, "spin_window_us": spin_us,
                              "realtime_priority": rt, "mesh_publisher": mesh_publisher, **EXTRA_SIM_PARAMS},
                 env, log_dir)
    enc = cdr.pose_stamped_encoder("world")
    try:
        b.wait(lambda: len(b.wrench_rx) > 100 and b.probe_pub.get_subscription_count() > 0, 120, "sim_node")
        # a probe pressing 5 mm into the top and sliding slowly, published at 1 kHz
        loop = RateLoop(1000.0, lambda k: b.probe_pub.publish(
            _pose_bytes(enc, 0.02 * np.sin(k * 1e-3), 0.0, TOP - 0.005)), "bench_probe").start()
        time.sleep(2.0)                                     # let the loop reach a steady state
        with b.lock:
            b.wrench_rx.clear()
            n_diag = len(b.diag)
        cpu0, t0 = _cpu_s(sim.pid), time.monotonic()
        time.sleep(seconds)
        cpu = (_cpu_s(sim.pid) - cpu0) / (time.monotonic() - t0)
        loop.stop()
        b.wait(lambda: len(b.diag) > n_diag + 1, 10, "diagnostics")
        with b.lock:
            rx = np.array(b.wrench_rx)
            reports = b.diag[n_diag:]
        d = reports[-1]
        rates = [float(r["achieved_rate_hz"]) for r in reports if r["achieved_rate_hz"] != "nan"]
        gaps = np.diff(rx) * 1e3
        return {"scene": scene, "mesh_publisher": d.get("mesh_publisher", "?"),
                "recon": float(d.get("mesh_reconstruct_p50_ms", "nan")),
                "lag99": float(d.get("lag_ms", "nan")), "reanchors": int(d.get("reanchors", 0)), "spin_us": spin_us, "rt": d.get("realtime", "?"), "rate": np.mean(rates), "rate_min": np.min(rates),
                "p50": float(d["period_p50_ms"]), "p99": float(d["period_p99_ms"]), "max": float(d["period_max_ms"]),
                "step50": float(d["step_time_p50_ms"]), "step99": float(d["step_time_p99_ms"]),
                "rx_rate": len(rx) / seconds, "rx_p99": np.percentile(gaps, 99), "rx_max": gaps.max(),
                "mesh": float(d["mesh_rate_hz"]), "mesh_enc": float(d["mesh_encode_p50_ms"]),
                "mesh_pub": float(d["mesh_publish_p50_ms"]), "cpu": cpu * 100}
    finally:
        _stop(sim)


def bench_latency(b: Bench, env, log_dir, seconds, executor, spin_us, rt=0):
    from deform_sim_ros.ros import cdr
    from deform_sim_ros.ros.rate import RateLoop

    sim = _start("sim_node", {"scene": "sphere", "mesh_rate_hz": 30.0, "executor": executor,
                              "spin_window_us": spin_us, "realtime_priority": rt}, env, log_dir)
    probe = _start("probe_node", {"max_force_rate_n_per_s": 1.0e6, "max_speed_mps": 10.0, "executor": executor,
                                  "stale_timeout_s": 0.5}, env, log_dir)
    enc = cdr.pose_stamped_encoder("device")
    half = 10                                               # poses per phase (10 ms at 1 kHz)
    z_out, z_in = TOP + 0.003, TOP - 0.002
    sent = []                                               # (send time, in contact?) of each phase's first pose

    def tick(k):
        inside = (k // half) % 2 == 1
        if k % half == 0:
            sent.append((time.perf_counter(), inside))
        b.op_pub.publish(_pose_bytes(enc, 0.0, 0.0, z_in if inside else z_out))

    try:
        b.wait(lambda: b.op_pub.get_subscription_count() > 0 and b.node.count_publishers("/operator/force_feedback")
               and b.node.count_publishers("/probe/wrench"), 120, "sim_node, probe_node")
        warm = RateLoop(1000.0, lambda k: b.op_pub.publish(_pose_bytes(enc, 0.0, 0.0, z_out)), "warmup").start()
        b.wait(lambda: len(b.fb_rx) > 100, 60, "force feedback")
        time.sleep(1.0)
        warm.stop()
        with b.lock:
            b.fb_rx.clear()
        cpu0 = (_cpu_s(sim.pid), _cpu_s(probe.pid))
        t0 = time.monotonic()
        loop = RateLoop(1000.0, tick, "bench_operator").start()
        time.sleep(seconds)
        loop.stop()
        el = time.monotonic() - t0
        cpu = ((_cpu_s(sim.pid) - cpu0[0]) / el * 100, (_cpu_s(probe.pid) - cpu0[1]) / el * 100)
        time.sleep(0.2)
        with b.lock:
            fb = list(b.fb_rx)
        ft = np.array([t for t, _, _ in fb])
        fs = np.array([s for _, s, _ in fb])
        back = np.array([d for _, s, d in fb if d < 1000.0])      # step start → feedback here, ms
        lat, missed = [], 0
        for i, (ts, inside) in enumerate(sent[1:], start=1):
            t_next = sent[i + 1][0] if i + 1 < len(sent) else ts + half * 1e-3
            j = np.searchsorted(ft, ts)
            hit = np.nonzero(fs[j:] == inside)[0]
            if len(hit) and ft[j + hit[0]] < t_next + 0.05:
                lat.append(ft[j + hit[0]] - ts)
            else:
                missed += 1
        lat = np.array(lat) * 1e3
        return {"executor": executor + (f" rt{rt}" if rt else ""), "n": len(lat), "missed": missed, "p50": np.percentile(lat, 50),
                "back50": np.percentile(back, 50), "back99": np.percentile(back, 99),
                "p90": np.percentile(lat, 90), "p99": np.percentile(lat, 99), "max": lat.max(),
                "fb_rate": len(fb) / seconds, "cpu_sim": cpu[0], "cpu_probe": cpu[1]}
    finally:
        _stop(probe)
        _stop(sim)


def mesh_sink_main():
    """A viewer's stand-in: subscribes /deformable/mesh (the mesh QoS, raw bytes) and, at SIGINT,
    prints how many frames and bytes it received and their rate."""
    import rclpy
    from visualization_msgs.msg import Marker

    from deform_sim_ros.ros import qos

    rclpy.init()
    node = rclpy.create_node("bench_mesh_sink")
    got = []
    node.create_subscription(Marker, "/deformable/mesh", lambda b: got.append((time.monotonic(), len(b))),
                             qos.MESH, raw=True)

    def report():
        if len(got) > 1:
            print(f"mesh sink: {len(got)} frames, {got[-1][1]} bytes each, "
                  f"{(len(got) - 1) / (got[-1][0] - got[0][0]):.2f} Hz", flush=True)
    _spin_bare(node, "mesh sink ready", report)


def _spin_bare(node, ready: str, on_exit=None):
    """Spin ``node`` on the events executor until SIGINT, saying ``ready`` first; ``on_exit()``
    before rclpy shuts down."""
    import rclpy

    from deform_sim_ros.ros.executor import make_executor, spin

    ex = make_executor("events")
    ex.add_node(node)
    print(ready, flush=True)
    try:
        spin(ex)
    except KeyboardInterrupt:
        pass
    finally:
        if on_exit is not None:
            on_exit()
        rclpy.try_shutdown()


def echo_node_main():
    """A bare rclpy echo: PoseStamped in (best effort, depth 1, raw), WrenchStamped out with the
    same stamp (reliable, the haptic QoS), the events executor: what any round trip costs."""
    import rclpy
    from geometry_msgs.msg import PoseStamped, WrenchStamped

    from deform_sim_ros.ros import cdr, qos

    rclpy.init()
    node = rclpy.create_node("bench_echo")
    enc = cdr.wrench_stamped_encoder("device")
    pub = node.create_publisher(WrenchStamped, "/bench/echo_out", qos.HAPTIC_PUB)

    def on_pose(buf):
        sec, nsec, _fid, v = cdr.decode_stamped_vector(buf, 7)
        pub.publish(enc.encode((sec, nsec), (v[0], v[1], v[2], 0.0, 0.0, 0.0)))
    node.create_subscription(PoseStamped, "/bench/echo_in", on_pose, qos.HAPTIC_SUB, raw=True)
    if os.environ.get("BENCH_ECHO_STREAMS") == "3":     # probe_node's other two 1 kHz streams, ignored
        from std_msgs.msg import Float64MultiArray
        node.create_subscription(Float64MultiArray, "/probe/local_model", lambda b: None, qos.HAPTIC_SUB, raw=True)
        node.create_subscription(WrenchStamped, "/probe/wrench", lambda b: None, qos.HAPTIC_SUB, raw=True)
    _spin_bare(node, "echo ready")


class TransportTap:
    """Subscriptions of table C, kept apart from Bench's: stamps and values of every message."""

    def __init__(self, b):
        from geometry_msgs.msg import PoseStamped, WrenchStamped
        from rclpy.qos import QoSProfile

        from deform_sim_ros.ros import qos

        self.b = b
        self.fb, self.echo, self.probe, self.applied, self.wrench = {}, {}, {}, {}, {}
        rel = QoSProfile(depth=1000)
        n = b.node
        self.echo_pub = n.create_publisher(PoseStamped, "/bench/echo_in", qos.HAPTIC_PUB)
        self.subs = [
            n.create_subscription(WrenchStamped, "/operator/force_feedback", lambda m: self._rx(self.fb, m, 6), rel, raw=True),
            n.create_subscription(WrenchStamped, "/bench/echo_out", lambda m: self._rx(self.echo, m, 6), rel, raw=True),
            n.create_subscription(PoseStamped, "/probe/pose", lambda m: self._rx(self.probe, m, 7), rel, raw=True),
            n.create_subscription(PoseStamped, "/deformable/probe_applied", lambda m: self._rx(self.applied, m, 7),
                                  qos.APPLIED, raw=True),
            n.create_subscription(WrenchStamped, "/probe/wrench", lambda m: self._rx(self.wrench, m, 6), rel, raw=True),
        ]

    def _rx(self, d, buf, n_float64):
        t = time.perf_counter()
        sec, nsec, _fid, v = self.b.cdr.decode_stamped_vector(buf, n_float64)
        with self.b.lock:
            d.setdefault(sec * 1_000_000_000 + nsec, (t, v[:3]))

    def clear(self):
        with self.b.lock:
            for d in (self.fb, self.echo, self.probe, self.wrench):
                d.clear()

    def close(self):
        for s_ in self.subs:
            self.b.node.destroy_subscription(s_)
        self.b.node.destroy_publisher(self.echo_pub)


def _level5_scene(log_dir) -> Path:
    """config/sphere.yaml at level 5 (10,242 vertices), written next to the logs."""
    text = (REPO / "config" / "sphere.yaml").read_text()
    text, n = re.subn(r"(level:\s*)4", r"\g<1>5", text, count=1)
    if n != 1:
        raise RuntimeError("config/sphere.yaml: no 'level: 4' to raise to 5")
    p = log_dir / "sphere_l5.yaml"
    p.write_text(text)
    return p


def bench_transport(b: Bench, env, log_dir, seconds, scene, record=True):
    """Table C (module docstring) for one scene: dict of its figures."""
    from deform_sim_ros.core import load_scene
    from deform_sim_ros.ros import cdr
    from deform_sim_ros.ros.rate import RateLoop
    from deform_sim_ros.ros.trajectories import Motion

    sc = load_scene(str(scene))
    bd = sc.body
    motions = [Motion(kind=k, center=tuple(bd.center), radius=bd.radius, probe_radius=sc.contact.probe_radius,
                      depth=0.005, period=1.0, stroke_angle=0.3) for k in ("press", "stroke")]
    procs = [_start("sim_node", {"scene": scene, "mesh_rate_hz": 30.0}, env, log_dir),
             _start("probe_node", {"max_force_n": 20.0, **EXTRA_PROBE_PARAMS}, env, log_dir)]   # the ceiling: the model, not a device limit
    from deform_sim_ros.ros.transport import avoid_shared_memory_stalls
    echo_env = dict(env)
    avoid_shared_memory_stalls(echo_env)                    # the echo's transport is probe_node's
    echo = subprocess.Popen([sys.executable, str(Path(__file__).resolve()), "--echo-node"], env=echo_env,
                            stdout=open(log_dir / "echo.log", "w"), stderr=subprocess.STDOUT, start_new_session=True)
    procs.append(echo)
    if record:
        procs.append(_start("recorder", {"output": str(log_dir / f"bag_{Path(str(scene)).stem}_{time.time_ns()}")},
                            env, log_dir))
    # the feedback and the echo each reach one reader in this process, the tap's: table B's own
    # feedback subscription would be a second reader of the feedback only, whose callback can run
    # before the tap's (issue 16: a measurement asymmetry, not probe_node's latency)
    b.node.destroy_subscription(b.fb_sub)
    tap = TransportTap(b)
    enc = cdr.pose_stamped_encoder("device")
    phase = {"motion": motions[0], "t0": 0.0}
    sent, sent_echo = {}, {}

    def tick(k):
        m, t0 = phase["motion"], phase["t0"]
        x, y, z = m.world(time.perf_counter() - t0)
        ns = time.time_ns()
        st = (ns // 1_000_000_000, ns % 1_000_000_000)
        buf = enc.encode(st, (x, y, z, 0.0, 0.0, 0.0, 1.0))
        # each from its own send time; the order alternates so that neither waits for the other
        pubs = (b.op_pub, tap.echo_pub) if k % 2 == 0 else (tap.echo_pub, b.op_pub)
        for pub in pubs:
            t = time.perf_counter()
            pub.publish(buf)
            (sent if pub is b.op_pub else sent_echo)[ns] = t

    try:
        b.wait(lambda: b.op_pub.get_subscription_count() > 0 and tap.echo_pub.get_subscription_count() > 0
               and b.node.count_publishers("/operator/force_feedback") and b.node.count_publishers("/probe/local_model")
               and b.node.count_publishers("/bench/echo_out"), 120, "sim_node, probe_node, echo")
        phase["t0"] = time.perf_counter()
        loop = RateLoop(1000.0, tick, "bench_operator").start()
        b.wait(lambda: len(tap.fb) > 200 and len(tap.echo) > 200, 60, "feedback and echo")
        time.sleep(0.5)
        loop.stop()
        tap.clear()
        sent.clear()
        sent_echo.clear()
        cpu0 = {p.pid: _cpu_s(p.pid) for p in procs}
        t_start = time.monotonic()
        for m in motions:                                   # each from its start: 2 cycles
            phase["motion"], phase["t0"] = m, time.perf_counter()
            loop = RateLoop(1000.0, tick, "bench_operator").start()
            time.sleep(seconds / len(motions))
            loop.stop()
        el = time.monotonic() - t_start
        cpu = {p.pid: (_cpu_s(p.pid) - cpu0[p.pid]) / el * 100 for p in procs}
        time.sleep(0.5)
        diag = b.diag[-1] if b.diag else {}
        with b.lock:
            fb, ec, probe, applied, wrench = (dict(tap.fb), dict(tap.echo), dict(tap.probe),
                                              dict(tap.applied), dict(tap.wrench))
        lat = np.array([fb[s][0] - sent[s] for s in sent if s in fb]) * 1e3
        elat = np.array([ec[s][0] - sent_echo[s] for s in sent_echo if s in ec]) * 1e3
        # the step that applied a pose: the first application of its centre stamped at or after
        # the pose's stamp (a centre can recur: holds, the stroke starting where the press did)
        by_centre = {}
        for st_, (_t, v) in sorted(applied.items()):
            by_centre.setdefault(tuple(v), []).append(st_)
        pairs = []
        for s, (_t, f) in fb.items():
            c = probe.get(s)
            steps = by_centre.get(tuple(c[1]), []) if c is not None else []
            j = np.searchsorted(steps, s - 1_000_000)
            if j < len(steps) and steps[j] - s < 50_000_000 and steps[j] in wrench:
                pairs.append((f, wrench[steps[j]][1], s))
        pairs.sort(key=lambda p: p[2])
        rendered = np.array([p[0] for p in pairs])
        truth = np.array([p[1] for p in pairs])
        np.savez(log_dir / f"transport_{Path(str(scene)).stem}.npz", rendered=rendered, truth=truth,
                 stamp=np.array([p[2] for p in pairs]), lat=lat, echo=elat)
        peak = float(np.max(np.linalg.norm(truth, axis=1))) if len(truth) else float("nan")
        rms = float(np.sqrt(np.mean(np.sum((rendered - truth) ** 2, axis=1)))) if len(truth) else float("nan")
        fb_times = np.sort([t for t, _ in fb.values()])
        w_times = np.sort([t for t, _ in wrench.values()])
        return {"scene": Path(str(scene)).stem, "transport": echo_env.get("FASTDDS_BUILTIN_TRANSPORTS", "DEFAULT"),
                "poses": len(sent), "feedback": len(lat), "echoes": len(elat),
                "latency_p50_ms": float(np.percentile(lat, 50)), "latency_p99_ms": float(np.percentile(lat, 99)),
                "echo_p50_ms": float(np.percentile(elat, 50)), "echo_p99_ms": float(np.percentile(elat, 99)),
                "force_rms_error_rel": rms / peak, "force_peak_n": peak, "pairs": len(pairs),
                "pose_rate_hz": len(sent) / el, "feedback_rate_hz": len(fb_times) / el, "wrench_rate_hz": len(w_times) / el,
                "real_time_factor": float(diag.get("real_time_factor", "nan")),
                "lag_ms": float(diag.get("lag_ms", "nan")), "reanchors": int(diag.get("reanchors", 0)),
                "cpu_sim": cpu[procs[0].pid], "cpu_probe": cpu[procs[1].pid], "cpu_echo": cpu[echo.pid]}
    finally:
        tap.close()
        b.fb_sub = b.node.create_subscription(*b.fb_sub_args, raw=True)
        for p in reversed(procs):
            _stop(p)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seconds", type=float, default=10.0)
    ap.add_argument("--spin-windows", default="0,200,500", help="spin_window_us values for table A (µs)")
    ap.add_argument("--latency-spin-window", type=float, default=200.0, help="spin_window_us for table B (µs)")
    ap.add_argument("--executors", default="events,single", help="executor kinds for table B")
    ap.add_argument("--realtime", type=int, default=0,
                    help="also run each table with sim_node realtime_priority at this SCHED_FIFO priority")
    ap.add_argument("--scenes", default="sphere,sphere_fem", help="scenes for table A (comma-separated)")
    ap.add_argument("--mesh-publishers", default="auto",
                    help="table A: sim_node mesh_publisher values to compare, side by side (e.g. thread,process)")
    ap.add_argument("--busy", type=int, default=0,
                    help="table A: also run every row with this many CPU-bound neighbour processes (a busy machine)")
    ap.add_argument("--sim-param", action="append", default=[], metavar="NAME:=VALUE",
                    help="table A: an extra sim_node parameter (repeatable)")
    ap.add_argument("--probe-param", action="append", default=[], metavar="NAME:=VALUE",
                    help="table C: an extra probe_node parameter (repeatable), e.g. local_model_type:=tracking")
    ap.add_argument("--mesh-sink", action="store_true",
                    help="table A: a viewer's stand-in subscribes /deformable/mesh in its own process")
    ap.add_argument("--skip-rate", action="store_true")
    ap.add_argument("--skip-latency", action="store_true")
    ap.add_argument("--skip-transport", action="store_true")
    ap.add_argument("--transport-scene", default="sphere_fem", help="scene for table C")
    ap.add_argument("--no-level5", action="store_true", help="table C without the level-5 sphere")
    ap.add_argument("--json", type=Path, help="write table C's figures here")
    ap.add_argument("--echo-node", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--mesh-sink-node", action="store_true", help=argparse.SUPPRESS)
    a = ap.parse_args(argv)
    if a.echo_node:
        return echo_node_main()
    if a.mesh_sink_node:
        return mesh_sink_main()
    for kv in a.sim_param:
        k, _, v = kv.partition(":=")
        EXTRA_SIM_PARAMS[k] = v
    for kv in a.probe_param:
        k, _, v = kv.partition(":=")
        EXTRA_PROBE_PARAMS[k] = v
    env = _env()
    log_dir = Path(tempfile.mkdtemp(prefix="bench_ros_"))
    load = os.getloadavg()
    print(f"bench_ros: ROS_DOMAIN_ID={env['ROS_DOMAIN_ID']} (loopback), {os.cpu_count()} CPUs, "
          f"load average {load[0]:.2f} {load[1]:.2f} {load[2]:.2f}, logs {log_dir}", flush=True)
    b = Bench()
    try:
        if not a.skip_rate:
            sink = None
            if a.mesh_sink:
                sink = subprocess.Popen([sys.executable, str(Path(__file__).resolve()), "--mesh-sink-node"],
                                        stdout=open(log_dir / "mesh_sink.log", "w"), stderr=subprocess.STDOUT,
                                        env=env, start_new_session=True)
            rows = []
            for busy in sorted({0, a.busy}):
                hogs = [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(busy)]
                try:
                    for sc in a.scenes.split(","):
                        for s in a.spin_windows.split(","):
                            for mp in a.mesh_publishers.split(","):
                                rows.append(dict(bench_rate(b, env, log_dir, a.seconds, float(s), 0, sc, mp), busy=busy))
                finally:
                    for h in hogs:
                        h.kill()
                        h.wait()
            if a.realtime:
                rows += [dict(bench_rate(b, env, log_dir, a.seconds, float(s), a.realtime, sc), busy=0)
                         for sc in a.scenes.split(",") for s in a.spin_windows.split(",")]
            print(f"\nA. sim_node ({a.scenes}), mesh 30 Hz, probe pressing at 1 kHz, {a.seconds:g} s")
            print("   target: >= 1000 Hz sustained, tick period p99 <= 1.5 ms")
            hdr = (f"{'scene':>15} {'mesh pub':>8} {'busy':>4} {'scheduling':>14} {'spin µs':>8} {'rate Hz':>8} {'min Hz':>7} {'per p50':>8} {'per p99':>8} {'per max':>8} "
                   f"{'step p50':>9} {'step p99':>9} {'rx Hz':>7} {'rx p99':>7} {'rx max':>7} {'mesh Hz':>8} "
                   f"{'enc ms':>7} {'pub ms':>7} {'rec ms':>7} {'lag p99':>8} {'re-anc':>7} {'CPU %':>6}")
            print(hdr)
            for r in rows:
                print(f"{r['scene']:>15} {r['mesh_publisher']:>8} {r.get('busy', 0):>4} {r['rt']:>14} {r['spin_us']:>8.0f} {r['rate']:>8.1f} {r['rate_min']:>7.1f} {r['p50']:>8.3f} {r['p99']:>8.3f} "
                      f"{r['max']:>8.2f} {r['step50']:>9.3f} {r['step99']:>9.3f} {r['rx_rate']:>7.1f} "
                      f"{r['rx_p99']:>7.2f} {r['rx_max']:>7.2f} {r['mesh']:>8.1f} {r['mesh_enc']:>7.3f} "
                      f"{r['mesh_pub']:>7.3f} {r['recon']:>7.3f} {r['lag99']:>8.2f} {r['reanchors']:>7d} "
                      f"{r['cpu']:>6.0f}", flush=True)
            print("   per = sim_node tick period (ms, its diagnostics); step = sim.step() (ms); rx = /probe/wrench "
                  "inter-arrival here (ms); enc/pub = mesh CDR encode / publish (ms, in the mesh process for "
                  "'process'); rec = positions for a frame (ms, mesh thread); lag p99 = ROS time - stamp (ms); "
                  "re-anc = stamp re-anchors; CPU = sim_node (not its mesh process), % of one core")
            if sink is not None:
                _stop(sink)
                print("   " + (log_dir / "mesh_sink.log").read_text().strip().splitlines()[-1])
        if not a.skip_latency:
            b.node.destroy_subscription(b.wrench_sub)           # this process listens to feedback only
            rows = [bench_latency(b, env, log_dir, a.seconds, ex, a.latency_spin_window)
                    for ex in a.executors.split(",")]
            if a.realtime:
                rows.append(bench_latency(b, env, log_dir, a.seconds, "events", a.latency_spin_window, a.realtime))
            print(f"\nB. /operator/pose -> /operator/force_feedback, 1 kHz input, {a.seconds:g} s, "
                  f"sim_node spin window {a.latency_spin_window:g} µs")
            print("   target: p50 <= 1 ms, p99 <= 3 ms")
            print(f"{'executor':>12} {'samples':>8} {'missed':>7} {'p50 ms':>7} {'p90 ms':>7} {'p99 ms':>7} {'max ms':>7} "
                  f"{'back p50':>9} {'back p99':>9} {'fb Hz':>7} {'CPU sim':>8} {'CPU probe':>10}")
            for r in rows:
                print(f"{r['executor']:>12} {r['n']:>8} {r['missed']:>7} {r['p50']:>7.3f} {r['p90']:>7.3f} "
                      f"{r['p99']:>7.3f} {r['max']:>7.2f} {r['back50']:>9.3f} {r['back99']:>9.3f} "
                      f"{r['fb_rate']:>7.1f} {r['cpu_sim']:>8.0f} {r['cpu_probe']:>10.0f}", flush=True)
            print("   back = from the start of the physics step (its wrench stamp t0 + s·dt) to the feedback "
                  "arriving here, ms: step + 2 DDS hops + probe_node; the rest of the latency is the way in "
                  "(2 hops + probe_node) and the wait for the next tick (0–1 ms)")
        if not a.skip_transport:
            rows = [bench_transport(b, env, log_dir, a.seconds, a.transport_scene)]
            if not a.no_level5:
                rows.append(bench_transport(b, env, log_dir, a.seconds, _level5_scene(log_dir), record=False))
            print(f"\nC. force at transport speed: press + stroke at 1 kHz, {a.seconds:g} s; local model in "
                  f"probe_node vs a bare echo, same run")
            print("   goals: latency <= 1.3x echo at p50 and p99; force_rms_error_rel <= 5 %; feedback 1 kHz "
                  "when the physics is slower")
            print(f"{'scene':>11} {'lat p50':>8} {'lat p99':>8} {'echo p50':>9} {'echo p99':>9} {'x p50':>6} "
                  f"{'x p99':>6} {'F err':>7} {'peak N':>7} {'pairs':>6} {'fb Hz':>7} {'wrench Hz':>10} "
                  f"{'RTF':>5} {'lag ms':>7} {'CPU sim':>8} {'probe':>6} {'echo':>5}")
            for r in rows:
                print(f"{r['scene']:>11} {r['latency_p50_ms']:>8.3f} {r['latency_p99_ms']:>8.3f} "
                      f"{r['echo_p50_ms']:>9.3f} {r['echo_p99_ms']:>9.3f} "
                      f"{r['latency_p50_ms'] / r['echo_p50_ms']:>6.2f} {r['latency_p99_ms'] / r['echo_p99_ms']:>6.2f} "
                      f"{100 * r['force_rms_error_rel']:>6.2f}% {r['force_peak_n']:>7.3f} {r['pairs']:>6} {r['pose_rate_hz']:>8.1f} "
                      f"{r['feedback_rate_hz']:>7.1f} {r['wrench_rate_hz']:>10.1f} {r['real_time_factor']:>5.2f} "
                      f"{r['lag_ms']:>7.2f} {r['cpu_sim']:>8.0f} {r['cpu_probe']:>6.0f} {r['cpu_echo']:>5.0f}",
                      flush=True)
            print("   lat = a pose's send → the feedback stamped with its stamp arriving here (ms); echo = the same "
                  "through the echo node; x = lat / echo; F err = RMS |rendered − simulated| / peak over the poses "
                  "the simulation applied; RTF, lag = sim_node's real_time_factor and stamp lag p99 (diagnostics)")
            if a.json:
                main_row = rows[0]
                out = {k: main_row[k] for k in ("latency_p50_ms", "latency_p99_ms", "echo_p50_ms", "echo_p99_ms",
                                                 "force_rms_error_rel")}
                out.update(scene=main_row["scene"], seconds=a.seconds, load_average=list(os.getloadavg()),
                           rows=rows)
                a.json.parent.mkdir(parents=True, exist_ok=True)
                a.json.write_text(json.dumps(out, indent=2) + "\n")
                print(f"   wrote {a.json}")
    finally:
        b.close()


if __name__ == "__main__":
    main()
