"""demo_session runs a whole session with no device, ends by itself, summarises, leaves nothing."""
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

pytest.importorskip("rclpy")

REPO = Path(__file__).resolve().parents[1]
pytestmark = pytest.mark.timeout(300)


def _session_processes(domain: int) -> list[str]:
    """Command lines of live processes of this package running in ``domain``."""
    found = []
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        try:
            env = (d / "environ").read_bytes().split(b"\0")
            cmd = (d / "cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
        except OSError:
            continue
        if f"ROS_DOMAIN_ID={domain}".encode() in env and "deform_sim_ros" in cmd:
            found.append(f"{d.name}: {cmd}")
    return found


def _run(ros_env, tmp_path, *args, timeout=240):
    return subprocess.run([sys.executable, "-m", "deform_sim_ros.demo", "--log-dir", str(tmp_path / "logs"), *args],
                          env=ros_env, cwd=tmp_path, capture_output=True, text=True, timeout=timeout,
                          start_new_session=True)


def test_sphere_session_runs_records_and_prints_a_summary(ros_env, ros_domain, tmp_path):
    bag = tmp_path / "bag"
    r = _run(ros_env, tmp_path, "--seconds", "4", "--out", str(bag))
    out = r.stdout + r.stderr
    assert r.returncode == 0, out
    assert f"ROS_DOMAIN_ID={ros_domain}" in out                        # the caller's domain is honoured
    counts = dict(re.findall(r"^(/\S+)\s+(\d+)\s", r.stdout, re.M))
    for topic in ("/operator/pose", "/probe/pose", "/probe/wrench", "/operator/force_feedback",
                  "/deformable/mesh", "/diagnostics"):
        assert int(counts[topic]) > 0, topic
    assert int(counts["/probe/wrench"]) > 500    # a haptic-rate stream (~4000 in 4 s; the rate itself is bench_ros.py's)
    rate = re.search(r"achieved physics rate: ([\d.]+) Hz", r.stdout)
    assert rate and float(rate.group(1)) > 0
    peak = re.search(r"peak force: ([\d.]+) N on /probe/wrench .* ([\d.]+) N on /operator/force_feedback", r.stdout)
    assert peak and float(peak.group(1)) > 0                          # the scripted press touched the sphere
    assert float(peak.group(2)) <= 3.3                                # saturated at max_force_n
    assert "operator virtual_device" in r.stdout                       # the closed-loop operator by default
    assert "nodes: recorder ok, sim_node ok, probe_node ok, virtual_device ok" in r.stdout
    assert (bag / "metadata.yaml").is_file() and list(bag.glob("*.mcap"))
    assert _session_processes(ros_domain) == []
    # the recorder was matched before the operator started: the bag holds the session from rest
    # and re-simulates bit for bit
    from deform_sim_ros.bag.resim import resimulate

    res = resimulate(bag)
    assert res.scene == "sphere_fem" and not res.approximate, res.report()
    assert not [n for n in res.notes if "mid-session" in n], res.report()
    assert res.compared > 500 and res.max_diff == 0.0, res.report()


def test_flag_session_in_a_namespace_with_a_params_file_without_recording_open_loop(ros_env, ros_domain, tmp_path):
    session = tmp_path / "session.yaml"                              # applied after config/probe.yaml
    session.write_text("/**/probe_node:\n  ros__parameters:\n    max_force_n: 0.5\n")
    r = _run(ros_env, tmp_path, "--scene", "flag", "--seconds", "4", "--no-record", "--operator", "operator_demo",
             "--namespace", "/robot1", "--params-file", str(session))
    assert r.returncode == 0, r.stdout + r.stderr
    assert "scene flag" in r.stdout and "bag: not recorded" in r.stdout
    assert "nodes: sim_node ok, probe_node ok, operator_demo ok" in r.stdout
    counts = dict(re.findall(r"^(/\S+)\s+(\d+)\s", r.stdout, re.M))
    assert int(counts["/robot1/probe/wrench"]) > 0 and int(counts["/diagnostics"]) > 0   # moved / global
    peak = re.search(r"peak force: ([\d.]+) N on /probe/wrench .* ([\d.]+) N on /operator/force_feedback", r.stdout)
    assert peak and float(peak.group(1)) > 0                          # push_flag met the cloth
    assert float(peak.group(2)) <= 0.5 + 1e-9                         # the params file's max_force_n
    assert _session_processes(ros_domain) == []


def test_bad_options_exit_2(ros_env, tmp_path):
    for args in (["--namespace", "robot1"], ["--params-file", str(tmp_path / "missing.yaml")]):
        r = _run(ros_env, tmp_path, *args, timeout=60)
        assert r.returncode == 2 and args[0] in r.stderr, r.stderr


def test_a_node_that_fails_makes_the_session_fail(ros_env, ros_domain, tmp_path):
    r = _run(ros_env, tmp_path, "--scene", "no_such_scene", "--seconds", "3", "--no-record")
    assert r.returncode == 1
    # sim_node and virtual_device both load the scene: whichever stops first ends the start-up
    assert re.search(r"(sim_node|virtual_device) exited with code 2 during start-up", r.stdout)
    assert "crashed (exit code 2)" in r.stdout and "'scene' = 'no_such_scene'" in r.stdout
    assert _session_processes(ros_domain) == []


def test_sigterm_ends_the_session_as_its_end_does(ros_env, ros_domain, tmp_path):
    """SIGTERM (as SIGINT) stops the nodes in order, prints the summary, exits 0, leaves nothing."""
    import signal
    import time

    log = tmp_path / "demo.log"
    with open(log, "w") as out:
        p = subprocess.Popen([sys.executable, "-m", "deform_sim_ros.demo", "--log-dir", str(tmp_path / "logs"),
                              "--seconds", "120", "--no-record", "--operator", "operator_demo"],
                             env=ros_env, cwd=tmp_path, stdout=out, stderr=subprocess.STDOUT, start_new_session=True)
    try:
        deadline = time.monotonic() + 180
        while "running for" not in log.read_text() and time.monotonic() < deadline and p.poll() is None:
            time.sleep(0.1)
        assert "running for" in log.read_text(), log.read_text()
        os.kill(p.pid, signal.SIGTERM)
        assert p.wait(timeout=30) == 0, log.read_text()
    finally:
        if p.poll() is None:
            os.killpg(p.pid, signal.SIGKILL)
            p.wait(timeout=10)
    text = log.read_text()
    assert "demo_session: interrupted" in text and "nodes: sim_node ok, probe_node ok, operator_demo ok" in text
    assert _session_processes(ros_domain) == []
