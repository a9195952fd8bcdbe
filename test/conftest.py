"""Shared fixtures for tests that put real nodes on a real DDS graph — over loopback only.

- ``ros_domain``: a ROS_DOMAIN_ID of this test alone (10–99, hashed from the test id and the
  pid, distinct within the session), exported with ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST so
  that neither the test process nor anything it starts sends DDS traffic off the loopback.
  ``DEFORM_SIM_TEST_DOMAINS=40-60`` narrows the range (two test runs side by side on one machine
  then keep to ranges of their own).
- ``ros_env``: the environment for child processes (the above, unbuffered output, the repo on
  PYTHONPATH).
- ``launch``: start a node (``python -m deform_sim_ros.nodes.<name>`` or any argv) in its own
  process group, logging to a file in tmp_path; every process still running at teardown gets
  SIGINT, then SIGKILL for the whole group.
- ``graph``: an in-process rclpy context + node on that domain, spun in a thread, with helpers
  to collect messages, publish and call services.

At the end of the session the Fast DDS shared-memory segments that this session's processes left
in /dev/shm (the tests SIGKILL and SIGSTOP nodes on purpose; a killed participant cannot remove
its segment) are removed: those of this user, made since the session began, whose lock file no
live process holds (:func:`remove_dead_dds_segments`).

Waits are conditions with generous deadlines (discovery alone can take ~3 s here, and the box
is a busy 2-core machine); no test asserts on elapsed time.
"""
from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time
import zlib
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
SESSION_START = time.time()


def remove_dead_dds_segments(since: float, shm_dir: str = "/dev/shm") -> int:
    """Remove Fast DDS shared-memory segments left by dead processes: ``fastrtps_<16 hex>`` with
    its ``_el`` lock file, owned by this user and modified at or after ``since`` (s since the
    epoch), when an exclusive non-blocking flock on the lock file succeeds (a live participant
    holds it shared for as long as its segment is open: Fast DDS's own ``fastdds shm clean`` tells
    a zombie the same way). Ports (``fastrtps_port*``) are shared and left alone. Returns how
    many segments were removed."""
    import fcntl
    import re
    try:
        names = os.listdir(shm_dir)
    except OSError:
        return 0
    pattern = re.compile(r"fastrtps_[0-9a-f]{16}_el")
    removed = 0
    for name in names:
        if not pattern.fullmatch(name):
            continue
        lock = os.path.join(shm_dir, name)
        try:
            st = os.stat(lock)
            if st.st_uid != os.getuid() or st.st_mtime < since:
                continue
            with open(lock, "ab") as f:
                fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
                for path in (lock[:-3], lock):
                    try:
                        os.remove(path)
                    except OSError:
                        pass
            removed += 1
        except OSError:
            continue                          # held by a live process (or gone meanwhile)
    return removed


def pytest_collection_modifyitems(config, items):
    """Under pytest-xdist (``scripts/test.sh`` runs ``-n 2 --dist loadgroup``), the tests that put
    nodes on a DDS graph (those using the ``ros_domain`` fixture: launch, graph, ros_env) form one
    group, run one after another by one worker as in a serial run, and the ROS-free rest another,
    run beside them by the second worker at a lower CPU priority (:func:`_lower_priority`): the
    graph's timing sees what it sees in a serial run, and the idle core does the numerics."""
    if not config.pluginmanager.hasplugin("xdist") or not getattr(config.option, "numprocesses", None):
        return
    for item in items:
        group = "ros" if "ros_domain" in getattr(item, "fixturenames", ()) else "core"
        item.add_marker(pytest.mark.xdist_group(group))


CORE_NICENESS = 5     # the ROS-free worker beside the graph's: CFS weight 335 against 1024


@pytest.fixture(autouse=True)
def _lower_priority(request):
    """In the worker of the ROS-free group (pytest-xdist), lower this process's priority once by
    CORE_NICENESS: its numerics yield to the nodes of the other worker's tests."""
    if (os.environ.get("PYTEST_XDIST_WORKER") and "ros_domain" not in request.fixturenames
            and not getattr(_lower_priority, "done", False)):
        _lower_priority.done = True
        # every thread (the BLAS and numba pools started at import keep their own niceness on
        # Linux); threads started later inherit the main thread's
        for tid in os.listdir("/proc/self/task") if os.path.isdir("/proc/self/task") else [str(os.getpid())]:
            try:
                t = int(tid)
                os.setpriority(os.PRIO_PROCESS, t, min(19, os.getpriority(os.PRIO_PROCESS, t) + CORE_NICENESS))
            except (OSError, ValueError):
                pass
    yield


def pytest_sessionfinish(session, exitstatus):
    if sys.platform.startswith("linux") and not os.environ.get("PYTEST_XDIST_WORKER"):   # once, at the very end
        remove_dead_dds_segments(SESSION_START - 1.0)


def _domain_range() -> range:
    text = os.environ.get("DEFORM_SIM_TEST_DOMAINS", "")
    if not text:
        r = range(10, 100)
    else:
        lo, _, hi = text.partition("-")
        try:
            r = range(int(lo), int(hi or lo) + 1)
        except ValueError:
            raise pytest.UsageError(f"DEFORM_SIM_TEST_DOMAINS={text!r}: allowed 'LO-HI', domain ids 0-232") from None
        if not r or r.start < 0 or r.stop > 233:
            raise pytest.UsageError(f"DEFORM_SIM_TEST_DOMAINS={text!r}: allowed 'LO-HI', domain ids 0-232")
    # pytest-xdist: each worker keeps to a slice of its own (no two workers share a domain)
    worker, count = os.environ.get("PYTEST_XDIST_WORKER", ""), int(os.environ.get("PYTEST_XDIST_WORKER_COUNT", "1"))
    if worker.startswith("gw") and count > 1:
        k, n = int(worker[2:]), len(r) // count
        if n < 1:
            raise pytest.UsageError(f"DEFORM_SIM_TEST_DOMAINS={text!r}: {len(r)} domains for {count} workers; "
                                    "allowed: at least one per worker")
        r = range(r.start + k * n, r.start + (k + 1) * n)
    return r


DOMAIN_RANGE = _domain_range()
_used_domains: set[int] = set()


def domain_id_for(test_id: str) -> int:
    """A domain in DOMAIN_RANGE (10–99) from crc32(test id, pid), skipping ids already used in
    this session."""
    n = len(DOMAIN_RANGE)
    base = zlib.crc32(f"{test_id}:{os.getpid()}".encode()) % n
    for i in range(n):
        d = DOMAIN_RANGE[(base + i) % n]
        if d not in _used_domains:
            _used_domains.add(d)
            return d
    return DOMAIN_RANGE[base]


@pytest.fixture
def ros_domain(request, monkeypatch) -> int:
    d = domain_id_for(request.node.nodeid)
    monkeypatch.setenv("ROS_DOMAIN_ID", str(d))
    monkeypatch.setenv("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    monkeypatch.delenv("ROS_STATIC_PEERS", raising=False)
    monkeypatch.delenv("ROS_LOCALHOST_ONLY", raising=False)
    return d


@pytest.fixture
def ros_env(ros_domain) -> dict:
    env = dict(os.environ)
    env.update(PYTHONUNBUFFERED="1", RCUTILS_LOGGING_BUFFERED_STREAM="0",
               RCUTILS_COLORIZED_OUTPUT="0", MPLBACKEND="Agg",
               PYTHONPATH=os.pathsep.join(filter(None, [str(REPO), env.get("PYTHONPATH", "")])))
    return env


def group_members(pgid: int) -> list[str]:
    """'pid state ppid cmdline' of every process still in the process group (zombies included)."""
    out = []
    for d in os.listdir("/proc"):
        if not d.isdigit():
            continue
        try:
            stat = open(f"/proc/{d}/stat").read()
            fields = stat[stat.rindex(")") + 2:].split()
            if int(fields[2]) != pgid:
                continue
            cmd = open(f"/proc/{d}/cmdline").read().replace("\0", " ").strip()
        except (OSError, ValueError):
            continue
        out.append(f"{d} {fields[0]} ppid {fields[1]} {cmd[:120]}")
    return out


def group_alive(pgid: int) -> bool:
    """Whether any process of the process group still exists."""
    try:
        os.killpg(pgid, 0)
        return True
    except ProcessLookupError:
        return False
    except PermissionError:
        return True


class NodeProcess:
    """A child process in its own process group (pgid = pid), output in ``log``."""

    def __init__(self, argv, env, log: Path, cwd: Path):
        self.argv, self.log = list(argv), log
        self._out = open(log, "w")
        self.proc = subprocess.Popen(self.argv, stdout=self._out, stderr=subprocess.STDOUT, env=env,
                                     cwd=cwd, start_new_session=True)
        self.pid = self.proc.pid

    def text(self) -> str:
        return self.log.read_text(errors="replace")

    def wait_for_log(self, needle: str, timeout: float = 60.0) -> None:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if needle in self.text():
                return
            if self.proc.poll() is not None:
                break
            time.sleep(0.05)
        raise AssertionError(f"{self.log.name}: no {needle!r} within {timeout} s "
                             f"(rc={self.proc.poll()}):\n{self.text()[-4000:]}")

    def wait(self, timeout: float = 60.0) -> int:
        return self.proc.wait(timeout=timeout)

    def stop(self, sig=signal.SIGINT, timeout: float = 20.0) -> int | None:
        """Signal the whole group, wait; SIGKILL the group if it does not end. The exit code of
        the leader (None if it had to be killed)."""
        rc = self.proc.poll()
        if rc is None:
            try:
                os.killpg(self.pid, sig)
            except ProcessLookupError:
                pass
            try:
                rc = self.proc.wait(timeout=timeout)
            except subprocess.TimeoutExpired:
                rc = None
        self.kill_group()
        return rc

    def kill_group(self) -> None:
        if group_alive(self.pid):
            try:
                os.killpg(self.pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
        try:
            self.proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            pass
        self._out.close()


@pytest.fixture
def launch(ros_env, tmp_path):
    """``launch(name, *ros_args, module=None, argv=None, params=None, params_file=None)``.

    By default runs ``python -m deform_sim_ros.nodes.<name> --ros-args [--params-file F]
    [-p k:=v ...] *ros_args``; ``argv`` replaces the whole command line.
    """
    procs: list[NodeProcess] = []

    def start(name: str, *ros_args: str, module: str | None = None, argv=None, params: dict | None = None,
              params_file: str | Path | None = None, log_name: str | None = None) -> NodeProcess:
        if argv is None:
            argv = [sys.executable, "-m", module or f"deform_sim_ros.nodes.{name}", "--ros-args"]
            if params_file is not None:
                argv += ["--params-file", str(params_file)]
            for k, v in (params or {}).items():
                argv += ["-p", f"{k}:={_param_text(v)}"]
            argv += list(ros_args)
        p = NodeProcess(argv, ros_env, tmp_path / f"{log_name or name}.log", tmp_path)
        procs.append(p)
        return p

    yield start
    for p in procs:
        p.stop(signal.SIGINT, timeout=10)


def _param_text(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (list, tuple)):
        return "[" + ",".join(_param_text(x) for x in v) + "]"
    if isinstance(v, str):
        return v if v else "''"
    return repr(v)


class Graph:
    """An rclpy node of the test process on the test's domain, spun in a background thread."""

    def __init__(self, domain: int):
        import rclpy
        from rclpy.context import Context
        from rclpy.executors import SingleThreadedExecutor

        self.rclpy = rclpy
        self.context = Context()
        rclpy.init(context=self.context, domain_id=domain)
        self.node = rclpy.create_node("test_graph", context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._spin, daemon=True)
        self._thread.start()

    def _spin(self):
        while not self._stop.is_set() and self.context.ok():
            try:
                self.executor.spin_once(timeout_sec=0.05)
            except Exception:  # noqa: BLE001 - context shut down under us
                if not self.context.ok():
                    return
                raise

    def collect(self, topic: str, msg_type, qos=None, raw: bool = False) -> list:
        """A list that fills with (receive monotonic s, message) as messages arrive."""
        from rclpy.qos import QoSProfile

        out: list = []

        def cb(m):
            with self._lock:
                out.append((time.monotonic(), m))

        self.node.create_subscription(msg_type, topic, cb, qos or QoSProfile(depth=1000), raw=raw)
        return out

    def publisher(self, topic: str, msg_type, qos=None):
        from rclpy.qos import QoSProfile

        return self.node.create_publisher(msg_type, topic, qos or QoSProfile(depth=100))

    def call(self, srv_type, name: str, request, timeout: float = 30.0):
        """Call a service and return the response (fails the test if none comes)."""
        cli = self.node.create_client(srv_type, name)
        assert cli.wait_for_service(timeout_sec=timeout), f"service {name} not available"
        fut = cli.call_async(request)
        deadline = time.monotonic() + timeout
        while not fut.done() and time.monotonic() < deadline:
            time.sleep(0.01)
        assert fut.done(), f"service {name}: no response within {timeout} s"
        return fut.result()

    def snapshot(self, items: list) -> list:
        with self._lock:
            return list(items)

    def close(self):
        self._stop.set()
        self._thread.join(timeout=5)
        try:
            self.node.destroy_node()
        finally:
            self.rclpy.try_shutdown(context=self.context)


def wait_until(predicate, timeout: float = 30.0, interval: float = 0.02, what: str = "condition"):
    """Poll ``predicate()`` until it is truthy (returned) or fail after ``timeout`` s."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        v = predicate()
        if v:
            return v
        time.sleep(interval)
    raise AssertionError(f"timed out after {timeout} s waiting for {what}")


@pytest.fixture
def graph(ros_domain):
    pytest.importorskip("rclpy")
    g = Graph(ros_domain)
    yield g
    g.close()
