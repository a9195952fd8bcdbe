"""SIGINT and SIGTERM end every executable with exit code 0 within 2 s, on a loaded machine.

Issue #10 part 4: 50 of 50 tries under load. Beside each executable run two busy-loop processes
(the machine has two cores: both are taken) and a player looping the committed session bag, so
the node under test has messages arriving (sim_node probe poses, probe_node operator poses and
wrenches, the recorder and the channel something to take) while the signal comes. Each try
starts the executable, waits for its ready line, waits a random 0–0.4 s more (the signal lands
at any phase of its loops), sends SIGINT or SIGTERM (alternating) to its process group, as a
terminal or ``ros2 launch`` does, and requires exit code 0 within 2 s of the signal.

The default run makes 28 tries in all, four of each of the seven executables (two SIGINT, two
SIGTERM), within about 1.5 minutes here: the suite's share of this check (100 of 100 tries of
each passed when it was written). ``DEFORM_SIM_SHUTDOWN_TRIES=50`` makes 50 tries of each
(half of them SIGINT, half SIGTERM); ``DEFORM_SIM_SHUTDOWN_EXES=sim_node,probe_node`` picks
executables. With ``-s`` each executable prints its counts and its slowest time to exit.
"""
from __future__ import annotations

import os
import random
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

pytest.importorskip("rclpy")

REPO = Path(__file__).resolve().parents[1]
CONFIG = REPO / "config"
BAG = REPO / "bags" / "session_sphere_press"
EXIT_WITHIN_S = 2.0
DEFAULT_TOTAL_TRIES = 28
READY_TIMEOUT_S = 90.0

# executable -> (--ros-args arguments, the log text that says it is up)
EXECUTABLES = {
    "sim_node": (["--params-file", str(CONFIG / "sim_node.yaml"), "-p", "scene:=sphere_fem"], "ready:"),
    "probe_node": (["--params-file", str(CONFIG / "probe.yaml")], "ready:"),
    # alone, with no simulation: start_timeout_s 0 lets them move (their loop gate is test_nodes_params.py's)
    "operator_demo": (["--params-file", str(CONFIG / "operator_demo.yaml"), "-p", "scene:=sphere_fem",
                       "-p", "start_timeout_s:=0.0"], "ready:"),
    "virtual_device": (["--params-file", str(CONFIG / "virtual_device.yaml"), "-p", "scene:=sphere_fem",
                        "-p", "start_timeout_s:=0.0"], "ready:"),
    "channel": (["-p", "inputs:=['operator/pose','probe/wrench']",
                 "-p", "outputs:=['remote/operator/pose','remote/probe/wrench']",
                 "-p", "types:=['geometry_msgs/msg/PoseStamped','geometry_msgs/msg/WrenchStamped']",
                 "-p", "delay_ms:=20.0", "-p", "jitter_ms:=2.0"], "ready:"),
    "recorder": (["-p", "output:={out}"], "recording to"),
    "player": (["-p", f"bag:={BAG}", "-p", "loop:=true"], "ready: playing"),
}


def _selected() -> list[str]:
    text = os.environ.get("DEFORM_SIM_SHUTDOWN_EXES", "")
    names = [n.strip() for n in text.split(",") if n.strip()] or list(EXECUTABLES)
    unknown = [n for n in names if n not in EXECUTABLES]
    if unknown:
        raise pytest.UsageError(f"DEFORM_SIM_SHUTDOWN_EXES: {', '.join(unknown)}; allowed {', '.join(EXECUTABLES)}")
    return names


def tries_for(name: str) -> int:
    """DEFORM_SIM_SHUTDOWN_TRIES per executable, else DEFAULT_TOTAL_TRIES spread over all seven."""
    text = os.environ.get("DEFORM_SIM_SHUTDOWN_TRIES", "")
    if text:
        return int(text)
    names = list(EXECUTABLES)
    base, extra = divmod(DEFAULT_TOTAL_TRIES, len(names))
    return base + (1 if names.index(name) < extra else 0)


@pytest.fixture(scope="module")
def cpu_hog():
    """Two busy loops (both cores of this machine), killed at the end."""
    hogs = [subprocess.Popen([sys.executable, "-c", "while True: pass"], start_new_session=True)
            for _ in range(2)]
    yield hogs
    for h in hogs:
        h.kill()
        h.wait(timeout=10)


@pytest.fixture
def traffic(launch):
    """The committed session bag, looped: 1 kHz poses and wrenches on the session's topics."""
    p = launch("player", "-p", f"bag:={BAG}", "-p", "loop:=true", log_name="traffic_player")
    p.wait_for_log("ready: playing", timeout=READY_TIMEOUT_S)
    return p


def _start(name: str, ros_env: dict, tmp_path: Path, i: int) -> tuple[subprocess.Popen, Path]:
    args, _ = EXECUTABLES[name]
    args = [a.replace("{out}", str(tmp_path / f"bag_{i}")) for a in args]
    log = tmp_path / f"{name}_{i}.log"
    with open(log, "w") as out:
        proc = subprocess.Popen([sys.executable, "-m", f"deform_sim_ros.nodes.{name}", "--ros-args", *args],
                                stdout=out, stderr=subprocess.STDOUT, env=ros_env, cwd=tmp_path,
                                start_new_session=True)
    return proc, log


def _wait_ready(proc: subprocess.Popen, log: Path, needle: str) -> None:
    deadline = time.monotonic() + READY_TIMEOUT_S
    while time.monotonic() < deadline:
        if needle in log.read_text(errors="replace"):
            return
        if proc.poll() is not None:
            break
        time.sleep(0.02)
    raise AssertionError(f"{log.name}: no {needle!r} (rc={proc.poll()}):\n{log.read_text(errors='replace')[-3000:]}")


def _kill_group(proc: subprocess.Popen) -> None:
    try:
        os.killpg(proc.pid, signal.SIGKILL)
    except ProcessLookupError:
        pass
    proc.wait(timeout=10)


@pytest.mark.timeout(3600)
@pytest.mark.parametrize("name", _selected())
def test_sigint_and_sigterm_end_the_executable_with_exit_0_within_2_s(name, cpu_hog, traffic, ros_env, tmp_path):
    n = tries_for(name)
    rng = random.Random(f"{name}:{n}")
    needle = EXECUTABLES[name][1]
    results = []          # (signal name, exit code or None, seconds from the signal to the exit)
    failures = []
    for i in range(n):
        sig = signal.SIGINT if i % 2 == 0 else signal.SIGTERM
        proc, log = _start(name, ros_env, tmp_path, i)
        rc = None
        try:
            _wait_ready(proc, log, needle)
            time.sleep(rng.uniform(0.0, 0.4))
            t = time.monotonic()
            os.killpg(proc.pid, sig)
            try:
                rc = proc.wait(timeout=EXIT_WITHIN_S)
            except subprocess.TimeoutExpired:
                rc = None
            took = time.monotonic() - t
        finally:
            if proc.poll() is None or rc is None:
                _kill_group(proc)
        results.append((sig.name, rc, took))
        if rc != 0:
            failures.append(f"try {i} {sig.name}: exit code {rc} after {took:.3f} s; log:\n"
                            + log.read_text(errors="replace")[-2000:])
    worst = max(r[2] for r in results)
    for s in ("SIGINT", "SIGTERM"):
        mine = [r for r in results if r[0] == s]
        ok = sum(1 for r in mine if r[1] == 0)
        print(f"\n{name}: {s} {ok}/{len(mine)} exit 0 within {EXIT_WITHIN_S:g} s"
              + (f", slowest {max(r[2] for r in mine):.3f} s" if mine else ""), end="")
    print(f"\n{name}: worst time to exit {worst:.3f} s over {len(results)} tries")
    assert not failures, "\n\n".join(failures)
    assert traffic.proc.poll() is None, "the traffic player ended: the node had no messages arriving"
