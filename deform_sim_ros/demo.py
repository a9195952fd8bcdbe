"""`demo_session`: a whole teleoperation session with no device, ended by itself, summarised.

    demo_session                       # the FEM sphere, 10 s, recorded to bags/demo_<UTC time>
    demo_session --scene flag --seconds 20 --out bags/flag_demo
    demo_session --namespace /robot1 --params-file my_session.yaml --no-record

The graph of ``launch/teleop.launch.py``, with the same options (``--scene --namespace
--record/--no-record --params-file --use-sim-time --operator --motion``; ``ros2 launch`` is not
installable here). Starts, as subprocesses in process groups of their own, ``recorder`` (if the
package has it), ``sim_node`` (scene sphere_fem, or ``--scene sphere|flag``), ``probe_node`` once
sim_node has logged "ready", and, once probe_node has, the operator (which moves only once its
loop is closed: deform_sim_ros/ros/loop_gate.py) — by default ``virtual_device`` (a modelled hand holding a simulated device, closed
loop: it feels the force), or with ``--operator operator_demo`` the open-loop script — moving
press for the sphere, push_flag for the flag (``--motion`` overrides), each with its YAML file
from config/, then ``--params-file`` if given, under ``--namespace`` if given. The recorder
starts first, and the operator only once the recorder's subscriptions to sim_node's and
probe_node's topics are matched (its "matched" log lines): the bag then holds the session from
rest, and ``deform-sim bag resim`` reproduces it exactly. Every
process gets ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST and one ROS_DOMAIN_ID: the
caller's if set, else one picked from 200–229 by pid. A small listener node of its own counts
the messages per topic, the peak |force| on /probe/wrench and /operator/force_feedback, and
reads sim_node's /diagnostics. The session clock starts when force feedback flows; after
``--seconds`` everything is stopped with SIGINT (operator first, recorder last), SIGKILL for a
group that does not end within 15 s, and a summary is printed. Exit code 0, or 1 if a node
crashed or did not come up (its log is printed), 2 for bad arguments. SIGINT or SIGTERM stops the
session as its end does (nodes stopped in the same order, summary, exit code 0).
"""
from __future__ import annotations

import argparse
import importlib.util
import math
import os
import re
import signal
import subprocess
import sys
import tempfile
import threading
import time
from datetime import datetime, timezone
from pathlib import Path

SESSION_TOPICS = ["/operator/pose", "/probe/pose", "/probe/wrench", "/operator/force_feedback",
                  "/deformable/mesh", "/deformable/probe_applied", "/deformable/time_anchor", "/diagnostics",
                  "/deformable/scene", "/deformable/keyframe", "/probe/local_model"]
# recorded (what `bag resim` reads: docs/bags.md) but not waited for: keyframes make any start
# re-simulable, and a scene without contact has no probe/local_model
NOT_WAITED_FOR = {"/operator/pose", "/deformable/scene", "/deformable/keyframe", "/probe/local_model"}
GLOBAL_TOPICS = {"/diagnostics", "/clock"}      # not moved by a namespace
# what sim_node and probe_node publish: the recorder must be matched to these before the operator
# starts (operator/pose is the operator's own and is picked up when it appears)
MATCH_BEFORE_OPERATOR = [t for t in SESSION_TOPICS if t not in NOT_WAITED_FOR]
NAMESPACE_RE = re.compile(r"^(/[A-Za-z_][A-Za-z0-9_]*)+$")


def in_namespace(topic: str, namespace: str) -> str:
    """The absolute name of a session topic under ``namespace`` ('' or '/robot1')."""
    return topic if not namespace or topic in GLOBAL_TOPICS else namespace + topic
STARTUP_TIMEOUT_S = 180.0      # sim_node compiles before "ready": up to 114 s seen on a cold, busy machine
OPERATORS = ("virtual_device", "operator_demo")
STOP_TIMEOUT_S = 15.0


def config_file(name: str) -> Path:
    """config/<name> from the ROS install (share/deform_sim_ros/config) or from this checkout."""
    try:
        from ament_index_python.packages import get_package_share_directory
        p = Path(get_package_share_directory("deform_sim_ros")) / "config" / name
        if p.is_file():
            return p
    except Exception:  # noqa: BLE001 - not installed as a ROS package: use the checkout
        pass
    p = Path(__file__).resolve().parents[1] / "config" / name
    if not p.is_file():
        raise FileNotFoundError(f"config file {name!r}: not in share/deform_sim_ros/config nor {p.parent}")
    return p


def session_env() -> dict:
    """The environment of every process of the session: loopback discovery, one domain id."""
    env = dict(os.environ)
    env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    env.pop("ROS_STATIC_PEERS", None)
    if not env.get("ROS_DOMAIN_ID"):
        env["ROS_DOMAIN_ID"] = str(200 + os.getpid() % 30)
    env.setdefault("PYTHONUNBUFFERED", "1")
    env.setdefault("RCUTILS_LOGGING_BUFFERED_STREAM", "0")
    return env


class Child:
    """One node process, in its own process group, logging to a file."""

    def __init__(self, name: str, argv: list[str], env: dict, log_dir: Path):
        self.name, self.argv = name, argv
        self.log = log_dir / f"{name}.log"
        self._out = open(self.log, "w")
        self.proc = subprocess.Popen(argv, stdout=self._out, stderr=subprocess.STDOUT, env=env,
                                     start_new_session=True)
        self.rc_before_stop: int | None = None
        self.rc: int | None = None
        self.killed = False

    def text(self) -> str:
        try:
            return self.log.read_text(errors="replace")
        except OSError:
            return ""

    def stop(self) -> int | None:
        """SIGINT the group, wait, SIGKILL it if needed; the exit code (None if killed)."""
        self.rc_before_stop = self.proc.poll()
        if self.rc_before_stop is None:
            try:
                os.killpg(self.proc.pid, signal.SIGINT)
            except ProcessLookupError:
                pass
            try:
                self.rc = self.proc.wait(timeout=STOP_TIMEOUT_S)
            except subprocess.TimeoutExpired:
                self.killed = True
        else:
            self.rc = self.rc_before_stop
        try:
            os.killpg(self.proc.pid, signal.SIGKILL)       # whatever is left of the group
        except ProcessLookupError:
            pass
        try:
            self.proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            pass
        self._out.close()
        return self.rc

    @property
    def crashed(self) -> bool:
        return self.killed or self.rc_before_stop is not None or (self.rc not in (0, None))


class Listener:
    """The session's own observer: counts per topic, peak forces, sim_node's last diagnostics."""

    def __init__(self, namespace: str = ""):
        import rclpy
        from diagnostic_msgs.msg import DiagnosticArray
        from geometry_msgs.msg import PoseStamped, WrenchStamped
        from rclpy.qos import QoSProfile
        from std_msgs.msg import Float64MultiArray, String
        from visualization_msgs.msg import Marker

        from .ros import cdr

        self._rclpy = rclpy
        from rclpy.signals import SignalHandlerOptions

        rclpy.init(args=["demo_session"], signal_handler_options=SignalHandlerOptions.NO)   # main()'s handlers
        self.node = rclpy.create_node("demo_session_listener")
        self.counts = {t: 0 for t in SESSION_TOPICS}      # keyed by the names without the namespace
        self.first_rx: dict[str, float] = {}
        self.peak = {"/probe/wrench": 0.0, "/operator/force_feedback": 0.0}
        self.sim_status: dict[str, str] = {}
        self.sim_level = None
        self._lock = threading.Lock()
        types = {"/operator/pose": PoseStamped, "/probe/pose": PoseStamped, "/probe/wrench": WrenchStamped,
                 "/operator/force_feedback": WrenchStamped, "/deformable/mesh": Marker,
                 "/deformable/probe_applied": PoseStamped, "/deformable/time_anchor": Float64MultiArray,
                 "/diagnostics": DiagnosticArray, "/deformable/scene": String,
                 "/deformable/keyframe": Float64MultiArray, "/probe/local_model": Float64MultiArray}
        decode = cdr.decode_stamped_vector

        def counter(topic):
            def cb(msg):
                with self._lock:
                    self.counts[topic] += 1
                    self.first_rx.setdefault(topic, time.monotonic())
                    if topic in self.peak:
                        f = decode(msg, 6)[3]
                        self.peak[topic] = max(self.peak[topic], math.sqrt(f[0] ** 2 + f[1] ** 2 + f[2] ** 2))
            return cb

        for t, typ in types.items():
            if t == "/diagnostics":
                continue
            self.node.create_subscription(typ, in_namespace(t, namespace), counter(t), QoSProfile(depth=100),
                                          raw=True)
        self.node.create_subscription(DiagnosticArray, "/diagnostics", self._on_diag, QoSProfile(depth=50))
        from .ros.executor import make_executor

        self._executor = make_executor("events")
        self._executor.add_node(self.node)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._spin, daemon=True)
        self._thread.start()

    def _on_diag(self, arr):
        with self._lock:
            self.counts["/diagnostics"] += 1
            for st in arr.status:
                if st.name.startswith("sim_node"):
                    self.sim_status = {kv.key: kv.value for kv in st.values}
                    self.sim_level = st.level

    def _spin(self):
        from rclpy.task import Future

        never = Future()
        while not self._stop.is_set() and self._rclpy.ok():
            try:
                self._executor.spin_until_future_complete(never, timeout_sec=0.1)
            except Exception:  # noqa: BLE001 - shutting down
                return

    def reset_counts(self):
        with self._lock:
            for t in self.counts:
                self.counts[t] = 0
            for t in self.peak:
                self.peak[t] = 0.0

    def close(self):
        self._stop.set()
        self._thread.join(timeout=5)
        self.node.destroy_node()
        self._rclpy.try_shutdown()


def _node_argv(module: str, params_files: list, params: dict, namespace: str = "") -> list[str]:
    """``python -m deform_sim_ros.nodes.<module> --ros-args [-r __ns:=NS] --params-file F ... -p k:=v ...``:
    the files in order (a later one wins), then the values, as teleop.launch.py gives them."""
    argv = [sys.executable, "-m", f"deform_sim_ros.nodes.{module}", "--ros-args"]
    if namespace:
        argv += ["-r", f"__ns:={namespace}"]
    for f in params_files:
        argv += ["--params-file", str(f)]
    for k, v in params.items():
        argv += ["-p", f"{k}:={v}"]
    return argv


class Interrupted(Exception):
    """SIGINT or SIGTERM reached demo_session (deform_sim_ros.ros.shutdown's flag)."""


def _check_signal() -> None:
    from .ros import shutdown

    if shutdown.requested():
        raise Interrupted()


def _wait(children: list, ready, what: str, deadline: float) -> None:
    """Poll ``ready()`` until true; RuntimeError if a child exits or ``deadline`` passes."""
    while time.monotonic() < deadline:
        _check_signal()
        dead = [c for c in children if c.proc.poll() is not None]
        if dead:
            raise RuntimeError(f"{dead[0].name} exited with code {dead[0].proc.returncode} during start-up")
        if ready():
            return
        time.sleep(0.05)
    raise RuntimeError(f"{what} within {STARTUP_TIMEOUT_S:g} s")


def parse_args(argv=None):
    ap = argparse.ArgumentParser(prog="demo_session", description=__doc__.split("\n\n")[0])
    ap.add_argument("--scene", default="sphere_fem",
                    help="sphere_fem (default: the recommended co-rotational FEM sphere), sphere (the paper's "
                         "Navier sphere), flag, flag_wind, or a scene file")
    ap.add_argument("--seconds", type=float, default=10.0, help="session length after start-up, s (default 10)")
    ap.add_argument("--out", default=None, help="bag directory (default bags/demo_<UTC time>)")
    ap.add_argument("--record", action=argparse.BooleanOptionalAction, default=True,
                    help="start the recorder first (default; --no-record: do not)")
    ap.add_argument("--namespace", default="",
                    help="namespace of the whole graph, e.g. /robot1 (/diagnostics and /clock stay global)")
    ap.add_argument("--params-file", default=None,
                    help="parameters file for sim_node, probe_node and the operator (/**/node_name: blocks), "
                         "applied after each node's own config/<node>.yaml")
    ap.add_argument("--use-sim-time", action="store_true",
                    help="every node on /clock, which sim_node publishes (its simulated time)")
    ap.add_argument("--motion", default="auto", help="operator motion: auto, press, stroke, push_flag, hold")
    ap.add_argument("--operator", default="virtual_device", choices=OPERATORS,
                    help="virtual_device (default: a hand-held device that feels the force) or operator_demo "
                         "(open loop)")
    ap.add_argument("--log-dir", default=None, help="where node logs go (default a new temporary directory)")
    ap.add_argument("--mesh-rate", type=float, default=None,
                    help="sim_node mesh_rate_hz (default: config/sim_node.yaml's; a low rate keeps a bag small)")
    a = ap.parse_args(argv)
    if a.mesh_rate is not None and not (a.mesh_rate >= 0 and math.isfinite(a.mesh_rate)):
        ap.error(f"--mesh-rate {a.mesh_rate}: allowed a finite number >= 0 (Hz)")
    if not (a.seconds > 0 and math.isfinite(a.seconds)):
        ap.error(f"--seconds {a.seconds}: allowed > 0")
    if a.namespace and not NAMESPACE_RE.match(a.namespace):
        ap.error(f"--namespace {a.namespace!r}: allowed '' or /name[/name...] (letters, digits, _)")
    if a.params_file is not None and not Path(a.params_file).is_file():
        ap.error(f"--params-file {a.params_file}: allowed an existing file")
    return a


def main(argv=None) -> int:
    a = parse_args(argv)
    from .ros import shutdown

    shutdown.install()      # SIGINT/SIGTERM: stop the session like its end (never an exception mid-cleanup)
    env = session_env()
    os.environ.update({k: env[k] for k in ("ROS_AUTOMATIC_DISCOVERY_RANGE", "ROS_DOMAIN_ID")})
    os.environ.pop("ROS_STATIC_PEERS", None)
    log_dir = Path(a.log_dir) if a.log_dir else Path(tempfile.mkdtemp(prefix="demo_session_"))
    log_dir.mkdir(parents=True, exist_ok=True)
    out = a.out or "bags/demo_" + datetime.now(timezone.utc).strftime("%Y%m%dT%H%M%SZ")
    print(f"demo_session: scene {a.scene}, {a.seconds:g} s, ROS_DOMAIN_ID={env['ROS_DOMAIN_ID']} (loopback only), "
          f"logs in {log_dir}", flush=True)

    record = a.record and importlib.util.find_spec("deform_sim_ros.nodes.recorder") is not None
    if a.record and not record:
        print("demo_session: warning: deform_sim_ros.nodes.recorder is not available; not recording", flush=True)
    listener = Listener(a.namespace)
    children: list[Child] = []
    failed = False
    t_start = None
    ns = a.namespace
    extra = [a.params_file] if a.params_file else []
    sim_time = {"use_sim_time": "true"} if a.use_sim_time else {}

    def files(own: str) -> list:
        return [config_file(own)] + extra

    try:
        deadline = time.monotonic() + STARTUP_TIMEOUT_S
        if record:      # first, so that it is matched to sim_node's and probe_node's topics in time
            topics = "[" + ",".join(f"'{t.lstrip('/') if t not in GLOBAL_TOPICS else t}'" for t in SESSION_TOPICS) + "]"
            rec = Child("recorder", _node_argv("recorder", [], {
                "output": out, "topics": topics, "discovery_period_s": 0.2,
                "custom_data": f"['scene={a.scene}','source=demo_session']", **sim_time}, ns), env, log_dir)
            children.append(rec)
            _wait(children, lambda: "recording to" in rec.text(), "the recorder did not start", deadline)
        sim_params = {"scene": a.scene, **sim_time}
        if a.mesh_rate is not None:
            sim_params["mesh_rate_hz"] = a.mesh_rate
        if a.use_sim_time:
            sim_params["publish_clock"] = "true"
        sim = Child("sim_node", _node_argv("sim_node", files("sim_node.yaml"), sim_params, ns), env, log_dir)
        children.append(sim)
        # in order, as teleop.launch.py: probe_node once sim_node is ready, the operator once probe_node is
        _wait(children, lambda: "ready: " in sim.text(), "sim_node did not get ready", deadline)
        probe = Child("probe_node", _node_argv("probe_node", files("probe.yaml"), dict(sim_time), ns), env, log_dir)
        children.append(probe)
        _wait(children, lambda: "ready: " in probe.text(), "probe_node did not get ready", deadline)
        if record:      # the bag holds the session from rest: every publisher matched before the operator moves
            wanted = [f"matched {in_namespace(t, ns)} " for t in MATCH_BEFORE_OPERATOR]
            _wait(children, lambda: all(w in rec.text() for w in wanted),
                  "the recorder was not matched to sim_node's and probe_node's topics", deadline)
        children.append(Child(a.operator, _node_argv(a.operator, files(f"{a.operator}.yaml"),
                                                     {"scene": a.scene, "motion": a.motion, "duration_s": 0.0,
                                                      **sim_time}, ns),
                              env, log_dir))
        _wait(children, lambda: listener.counts["/operator/force_feedback"] > 0 and listener.counts["/probe/wrench"] > 0
              and listener.counts["/operator/pose"] > 0, "no force feedback flowing", deadline)
        listener.reset_counts()
        t_start = time.monotonic()
        print(f"demo_session: running for {a.seconds:g} s ...", flush=True)
        while time.monotonic() - t_start < a.seconds:
            dead = [c for c in children if c.proc.poll() is not None]
            if dead:
                raise RuntimeError(f"{dead[0].name} exited with code {dead[0].proc.returncode} during the session")
            _check_signal()
            time.sleep(0.05)
    except RuntimeError as e:
        print(f"demo_session: error: {e}", flush=True)
        failed = True
    except (KeyboardInterrupt, Interrupted):
        print("demo_session: interrupted", flush=True)
    finally:
        elapsed = time.monotonic() - t_start if t_start is not None else 0.0
        counts = dict(listener.counts)
        peak = dict(listener.peak)
        sim_status = dict(listener.sim_status)
        order = [a.operator, "probe_node", "sim_node", "recorder"]
        for name in order:
            for c in children:
                if c.name == name:
                    c.stop()
        listener.close()

    _print_summary(a, out if record else None, elapsed, counts, peak, sim_status, children)
    crashed = [c for c in children if c.crashed]
    for c in crashed:
        why = "killed after SIGINT timed out" if c.killed else f"exit code {c.rc}"
        print(f"\n--- {c.name} crashed ({why}); last lines of {c.log}:\n" + "\n".join(c.text().splitlines()[-25:]))
    return 1 if failed or crashed else 0


def _print_summary(a, bag, elapsed, counts, peak, sim_status, children):
    print(f"\nsession summary: scene {a.scene}, operator {a.operator}, {elapsed:.2f} s")
    print(f"{'topic':<30}{'messages':>10}{'rate /s':>10}")
    for t in SESSION_TOPICS:
        rate = counts[t] / elapsed if elapsed > 0 else float("nan")
        print(f"{in_namespace(t, a.namespace):<30}{counts[t]:>10}{rate:>10.1f}")
    rate = sim_status.get("achieved_rate_hz", "n/a")
    print(f"achieved physics rate: {rate} Hz (target {sim_status.get('target_rate_hz', '?')} Hz, "
          f"tick period p99 {sim_status.get('period_p99_ms', '?')} ms, "
          f"step time p50 {sim_status.get('step_time_p50_ms', '?')} ms)")
    print(f"peak force: {peak['/probe/wrench']:.3f} N on /probe/wrench (world), "
          f"{peak['/operator/force_feedback']:.3f} N on /operator/force_feedback (device, saturated)")
    if sim_status.get("diverged_steps", "0") != "0":
        print(f"divergences: {sim_status['diverged_steps']} steps ({sim_status.get('last_divergence', '')})")
    if bag:
        rec = next((c for c in children if c.name == "recorder"), None)
        line = [ln for ln in rec.text().splitlines() if ln.strip() and not ln.startswith("[")] if rec else []
        print(f"bag: {bag}" + (f" — {line[-1]}" if line else ""))
    else:
        print("bag: not recorded")
    print("nodes: " + ", ".join(f"{c.name} {'ok' if not c.crashed else 'CRASHED'}" for c in children))


if __name__ == "__main__":
    sys.exit(main())
