"""First start: ``deform-sim warm`` fills numba's cache with what a node calls, and a stop while a
node is still starting (loading its scene, compiling kernels) ends it at once.

The ready time itself (cold vs warm cache) is a speed: scripts/bench_startup.py measures it."""
from __future__ import annotations

import os
import signal
import subprocess
import sys
import time

import pytest

pytest.importorskip("rclpy")

from conftest import REPO  # noqa: E402

_CHECK = """
import sys
from deform_sim_ros.core.warm import warm_scene
for name in sys.argv[1:]:
    warm_scene(name)                                 # what a node does with its scene
from numba.core.registry import CPUDispatcher
import deform_sim_ros.core.kernels as kn, deform_sim_ros.core.contact as ct
missed = {}
for mod in (kn, ct):
    for name in dir(mod):
        d = getattr(mod, name)
        if isinstance(d, CPUDispatcher) and d.stats.cache_misses:
            missed[name] = dict(d.stats.cache_misses)
print("MISSED", missed)
"""


def test_after_the_set_up_a_node_compiles_nothing(ros_env):
    """After the README's set-up (scripts/bootstrap.sh runs ``deform-sim warm``; scripts/test.sh
    runs it first), a fresh process doing what a node does with the shipped scenes finds every
    kernel in numba's cache (the one beside the sources): a first start compiles nothing. A
    kernel edited since the last set-up is reported here until the set-up runs again."""
    env = {k: v for k, v in ros_env.items() if k != "NUMBA_CACHE_DIR"}
    r = subprocess.run([sys.executable, "-c", _CHECK, "flag", "sphere", "sphere_fem"], env=env, cwd=REPO,
                       capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr[-2000:]
    assert "MISSED {}" in r.stdout, ("kernels compiled at a first start (run scripts/bootstrap.sh): "
                                     + r.stdout[-2000:])


@pytest.mark.skipif(not os.environ.get("DEFORM_SIM_COLD_WARM_TEST"),
                    reason="compiles the flag's kernels from an empty cache (30-80 s); "
                           "DEFORM_SIM_COLD_WARM_TEST=1 runs it")
def test_warm_fills_an_empty_cache_with_every_kernel_the_scene_calls(tmp_path, ros_env):
    """After ``deform-sim warm flag`` into an empty cache, a fresh process doing what a node does
    with the flag compiles nothing: every kernel comes from the cache."""
    env = dict(ros_env, NUMBA_CACHE_DIR=str(tmp_path / "numba"))
    r = subprocess.run([sys.executable, "-m", "deform_sim_ros.cli", "warm", "flag"], env=env, cwd=REPO,
                       capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr[-2000:]
    assert "warm: flag" in r.stdout
    assert any((tmp_path / "numba").rglob("*.nbc")), "no cache files written"
    r = subprocess.run([sys.executable, "-c", _CHECK, "flag"], env=env, cwd=REPO, capture_output=True,
                       text=True, timeout=600)
    assert r.returncode == 0, r.stderr[-2000:]
    assert "MISSED {}" in r.stdout, r.stdout[-2000:]


def _calibration_s() -> float:
    """Wall time this machine takes, now, to start a Python interpreter and import numpy: the unit
    of its present sluggishness (two busy neighbours make it several times longer)."""
    t = time.monotonic()
    subprocess.run([sys.executable, "-c", "import numpy"], check=True, timeout=120)
    return time.monotonic() - t


@pytest.mark.timeout(300)
@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
def test_a_stop_while_sim_node_starts_on_a_cold_cache_ends_it_at_once(sig, tmp_path, ros_env):
    """sim_node on an empty numba cache (its kernels compile for tens of seconds before "ready")
    gets a stop 0.5 s into its start: it exits 0 before ready, within a bound derived from this
    machine (5 × the time to start Python and import numpy, at least 2 s), far below the start."""
    env = dict(ros_env, NUMBA_CACHE_DIR=str(tmp_path / "cold"))
    log = tmp_path / "sim_node.log"
    with open(log, "w") as out:
        proc = subprocess.Popen([sys.executable, "-m", "deform_sim_ros.nodes.sim_node", "--ros-args",
                                 "-p", "scene:=sphere"], stdout=out, stderr=subprocess.STDOUT, env=env,
                                cwd=tmp_path, start_new_session=True)
    try:
        deadline = time.monotonic() + 120
        while "starting:" not in log.read_text() and time.monotonic() < deadline and proc.poll() is None:
            time.sleep(0.02)
        assert "starting:" in log.read_text(), log.read_text()[-2000:]
        time.sleep(0.5)                                       # inside the scene's load / kernel compile
        bound = max(2.0, 5.0 * _calibration_s())
        t = time.monotonic()
        os.kill(proc.pid, sig)
        rc = proc.wait(timeout=bound)
        took = time.monotonic() - t
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait(timeout=10)
    text = log.read_text()
    print(f"\n{sig.name} while starting: exit {rc} after {took:.3f} s (bound {bound:.2f} s)")
    assert rc == 0, text[-2000:]
    assert f"{sig.name} while starting; stopped before ready" in text, text[-2000:]
    assert "ready:" not in text
