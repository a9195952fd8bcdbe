"""The recorder and player executables against real rclpy publishers and subscribers.

Every process runs headless on loopback DDS (ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST) in a
domain of its own test, in its own process group, and is stopped (SIGINT, then SIGKILL) when
the test ends. Timing asserts are loose: the box may be a busy 2-core machine.
"""
import json
import os
import signal
import struct
import subprocess
import sys
import textwrap
import time
import zlib
from pathlib import Path

import pytest

from deform_sim_ros.bag import BagReader, BagWriter, msgdefs, qos
from deform_sim_ros.bag.metadata import BagMetadata
from deform_sim_ros.bag.repair import repair

pytest.importorskip("rclpy")

REPO = Path(__file__).resolve().parents[1]

PUBLISHER = textwrap.dedent('''
    """Publish N messages per topic once every topic has a subscriber; field x (or force.x) = i."""
    import json, os, sys, time
    import rclpy
    from rclpy.node import Node
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from geometry_msgs.msg import PoseStamped, WrenchStamped
    spec = json.loads(sys.argv[1])  # {"topics": {name: type}, "count": N, "rate_hz": R, ...}
    rclpy.init()
    node = Node(spec.get("node", "test_publisher"))
    rel = ReliabilityPolicy.BEST_EFFORT if spec.get("best_effort") else ReliabilityPolicy.RELIABLE
    classes = {"pose": PoseStamped, "wrench": WrenchStamped}
    pubs = {t: node.create_publisher(classes[k], t, QoSProfile(depth=1000, reliability=rel))
            for t, k in spec["topics"].items()}
    deadline = time.time() + spec.get("wait_s", 30)
    while time.time() < deadline and not all(p.get_subscription_count() > 0 for p in pubs.values()):
        time.sleep(0.05)
    print("subscribed", flush=True)
    time.sleep(0.3)
    period = 1.0 / spec["rate_hz"]
    t0 = time.monotonic()
    for i in range(spec["count"]):
        for t, k in spec["topics"].items():
            m = classes[k]()
            m.header.frame_id = "world"
            if k == "pose":
                m.pose.position.x = float(i)
            else:
                m.wrench.force.x = float(i)
            pubs[t].publish(m)
        if i % 100 == 0:
            print("sent", i, flush=True)
        time.sleep(max(0.0, t0 + (i + 1) * period - time.monotonic()))
    print("done", spec["count"], flush=True)
    time.sleep(spec.get("linger_s", 1.0))
''')

SUBSCRIBER = textwrap.dedent('''
    """Collect messages on the given topics until `count` arrived or `timeout_s`; write JSON."""
    import json, os, sys, time
    import rclpy
    from rclpy.node import Node
    from rclpy.qos import QoSProfile
    from geometry_msgs.msg import PoseStamped, WrenchStamped
    from rosgraph_msgs.msg import Clock
    spec = json.loads(sys.argv[1])
    rclpy.init()
    node = Node("test_subscriber")
    got = {t: [] for t in spec["topics"]}
    classes = {"pose": PoseStamped, "wrench": WrenchStamped, "wrench_z": WrenchStamped, "clock": Clock}
    def cb(topic, kind):
        def f(m):
            if kind == "clock":
                v = m.clock.sec * 1_000_000_000 + m.clock.nanosec
            elif kind == "pose":
                v = m.pose.position.x
            elif kind == "wrench_z":
                v = m.wrench.force.z
            else:
                v = m.wrench.force.x
            got[topic].append((time.monotonic(), v))
        return f
    for t, k in spec["topics"].items():
        # deep reader history: a busy box may stall this Python loop for a second or more
        node.create_subscription(classes[k], t, cb(t, k), QoSProfile(depth=20000))
    print("ready", flush=True)
    deadline = time.time() + spec["timeout_s"]
    while time.time() < deadline and len(got[spec["until"]]) < spec["count"]:
        rclpy.spin_once(node, timeout_sec=0.05)
    end = time.time() + spec.get("drain_s", 0.5)
    while time.time() < end:
        rclpy.spin_once(node, timeout_sec=0.05)
    with open(spec["out"] + ".part", "w") as f:
        json.dump(got, f)
    os.replace(spec["out"] + ".part", spec["out"])
    # done: leave without the interpreter's teardown of the DDS participant (once it did not
    # return in 120 s after the whole file was written, and the test failed on this helper)
    os._exit(0)
''')


def _domain_id(name: str) -> int:
    return 150 + zlib.crc32(f"{name}:{os.getpid()}".encode()) % 50


class Procs:
    """Processes of one test, each in its own process group; all stopped at teardown."""

    def __init__(self, tmp_path: Path, domain: int):
        self.tmp, self.procs = tmp_path, []
        self.env = dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST",
                        ROS_DOMAIN_ID=str(domain), PYTHONPATH=str(REPO), PYTHONUNBUFFERED="1")
        self.env.pop("ROS_STATIC_PEERS", None)
        self.env.pop("ROS_LOCALHOST_ONLY", None)

    def start(self, name, args):
        out = open(self.tmp / f"{name}.log", "w")
        p = subprocess.Popen([sys.executable, *args], stdout=out, stderr=subprocess.STDOUT,
                             env=self.env, cwd=self.tmp, start_new_session=True)
        p.log = self.tmp / f"{name}.log"
        self.procs.append(p)
        return p

    def script(self, name, source, spec):
        path = self.tmp / f"{name}.py"
        path.write_text(source)
        return self.start(name, [str(path), json.dumps(spec)])

    def recorder(self, *params, name="recorder"):
        args = ["-m", "deform_sim_ros.nodes.recorder", "--ros-args"]
        for p in params:
            args += ["-p", p]
        return self.start(name, args)

    @staticmethod
    def wait_for(proc, text, timeout=60.0):
        deadline = time.time() + timeout
        while time.time() < deadline:
            if text in proc.log.read_text():
                return
            if proc.poll() is not None:
                break
            time.sleep(0.1)
        raise AssertionError(f"{proc.log.name}: no {text!r} within {timeout} s:\n{proc.log.read_text()}")

    @staticmethod
    def stop(proc, sig=signal.SIGINT, timeout=30.0) -> int:
        if proc.poll() is None:
            os.killpg(proc.pid, sig)
        return proc.wait(timeout=timeout)

    def close(self):
        for p in self.procs:
            if p.poll() is None:
                try:
                    os.killpg(p.pid, signal.SIGINT)
                    p.wait(timeout=10)
                except (subprocess.TimeoutExpired, ProcessLookupError):
                    try:
                        os.killpg(p.pid, signal.SIGKILL)
                    except ProcessLookupError:
                        pass
                    p.wait(timeout=10)


@pytest.fixture
def procs(tmp_path, request):
    ps = Procs(tmp_path, _domain_id(request.node.name))
    yield ps
    ps.close()


def _values(bag, topic, kind):
    from rclpy.serialization import deserialize_message
    from geometry_msgs.msg import PoseStamped, WrenchStamped

    out = []
    for m in BagReader(bag).messages(topics=[topic]):
        if kind == "pose":
            out.append(deserialize_message(m.data, PoseStamped).pose.position.x)
        else:
            out.append(deserialize_message(m.data, WrenchStamped).wrench.force.x)
    return out


@pytest.mark.timeout(180)
def test_records_real_publishers_picks_up_late_topic_and_sigint_finalises(procs, tmp_path):
    bag = tmp_path / "session"
    rec = procs.recorder(f"output:={bag}", "topics:=['/probe/pose', '/probe/wrench', '/late/wrench']",
                         "discovery_period_s:=0.2", "custom_data:=['scene=sphere']")
    procs.wait_for(rec, "recording to")
    pub = procs.script("pub", PUBLISHER, {"topics": {"/probe/pose": "pose", "/probe/wrench": "wrench"},
                                          "count": 400, "rate_hz": 400})
    procs.wait_for(pub, "done 400", timeout=90)
    late = procs.script("late", PUBLISHER, {"topics": {"/late/wrench": "wrench"}, "count": 50,
                                            "rate_hz": 100, "node": "late_publisher"})
    procs.wait_for(late, "done 50", timeout=90)
    time.sleep(0.5)
    assert procs.stop(rec, signal.SIGINT) == 0
    log = rec.log.read_text()
    assert "recorder: wrote 850 messages" in log, log
    md = BagMetadata.read(bag)
    assert {t.name: t.message_count for t in md.topics} == {
        "/probe/pose": 400, "/probe/wrench": 400, "/late/wrench": 50}
    # the user's entries, and the recorder's count of messages lost before it took them (issue 19)
    assert {k: v for k, v in md.custom_data.items() if not k.startswith("dds_lost.")} == {"scene": "sphere"}
    assert all(v == "0" for k, v in md.custom_data.items() if k.startswith("dds_lost.")), md.custom_data
    assert _values(bag, "/probe/pose", "pose") == [float(i) for i in range(400)]
    assert _values(bag, "/probe/wrench", "wrench") == [float(i) for i in range(400)]
    assert _values(bag, "/late/wrench", "wrench") == [float(i) for i in range(50)]
    t = md.topic("/probe/wrench")
    assert t.type == "geometry_msgs/msg/WrenchStamped"
    assert t.type_description_hash == msgdefs.type_description_hash(t.type)
    assert t.offered_qos_profiles and t.offered_qos_profiles[0]["reliability"] == "reliable"
    assert not BagReader(bag).truncated


@pytest.mark.timeout(180)
def test_sigterm_finalises_and_best_effort_publisher_is_matched(procs, tmp_path):
    bag = tmp_path / "term"
    rec = procs.recorder(f"output:={bag}", "topics:=['/probe/wrench']", "discovery_period_s:=0.2")
    procs.wait_for(rec, "recording to")
    pub = procs.script("pub", PUBLISHER, {"topics": {"/probe/wrench": "wrench"}, "count": 100,
                                          "rate_hz": 100, "best_effort": True})
    procs.wait_for(pub, "done 100", timeout=90)
    time.sleep(0.5)
    assert procs.stop(rec, signal.SIGTERM) == 0
    md = BagMetadata.read(bag)
    t = md.topic("/probe/wrench")
    assert t.offered_qos_profiles[0]["reliability"] == "best_effort"
    assert 0 < t.message_count <= 100  # best effort on loopback: nearly all, never more
    assert "best_effort" in rec.log.read_text()


@pytest.mark.timeout(180)
def test_sigkill_mid_session_keeps_complete_chunks_and_repair_restores(procs, tmp_path):
    bag = tmp_path / "killed"
    # reorder_window_s 0.5: a message reaches a chunk W after it arrives (the default 3 s would hold
    # the whole 2 s of this test in memory, which SIGKILL loses by design: docs/bags.md)
    rec = procs.recorder(f"output:={bag}", "topics:=['/probe/wrench']", "chunk_interval_s:=0.2",
                         "reorder_window_s:=0.5",
                         "discovery_period_s:=0.2")
    procs.wait_for(rec, "recording to")
    pub = procs.script("pub", PUBLISHER, {"topics": {"/probe/wrench": "wrench"}, "count": 3000,
                                          "rate_hz": 500})
    procs.wait_for(pub, "sent 1000", timeout=90)
    procs.stop(rec, signal.SIGKILL)
    assert not (bag / "metadata.yaml").exists()
    got = _values(bag, "/probe/wrench", "wrench")
    # every message from the complete chunks, in order, no gap, nothing partial
    assert len(got) >= 500, len(got)
    assert got == [float(i) for i in range(len(got))]
    report = repair(bag)
    md = BagMetadata.read(bag)
    assert md.message_count == len(got) == md.topic("/probe/wrench").message_count
    assert report.metadata.message_count == len(got)
    assert _values(bag, "/probe/wrench", "wrench") == got
    assert BagReader(bag, allow_truncated=False).truncated == []


@pytest.mark.timeout(180)
def test_all_topics_mode_and_player_stops_on_sigterm(procs, tmp_path):
    bag = tmp_path / "all"
    rec = procs.recorder(f"output:={bag}", "all_topics:=true", "discovery_period_s:=0.2")
    procs.wait_for(rec, "recording to")
    pub = procs.script("pub", PUBLISHER, {"topics": {"/any/wrench": "wrench", "/other/pose": "pose"},
                                          "count": 100, "rate_hz": 200, "wait_s": 5})
    procs.wait_for(pub, "done 100", timeout=90)
    time.sleep(0.5)
    assert procs.stop(rec) == 0
    counts = {t.name: t.message_count for t in BagMetadata.read(bag).topics}
    assert counts.get("/any/wrench") == 100 and counts.get("/other/pose") == 100, counts
    assert "/rosout" not in counts and "/parameter_events" not in counts
    player = procs.start("player", ["-m", "deform_sim_ros.nodes.player", str(bag), "--loop"])
    time.sleep(6.0)  # start-up, then a few loops of the 0.5 s bag
    assert player.poll() is None  # looping
    assert procs.stop(player, signal.SIGTERM) == 0
    assert "player: published" in player.log.read_text()


@pytest.mark.timeout(120)
def test_recorder_refuses_an_existing_bag(procs, tmp_path):
    bag = tmp_path / "exists"
    with BagWriter(bag) as w:
        w.add_topic("/probe/wrench", "geometry_msgs/msg/WrenchStamped")
    before = (bag / "exists_0.mcap").read_bytes()
    rec = procs.recorder(f"output:={bag}")
    assert rec.wait(timeout=60) == 2
    log = rec.log.read_text()
    assert "already holds a bag" in log and "Traceback" not in log
    assert (bag / "exists_0.mcap").read_bytes() == before
    rec2 = procs.recorder("output:=x", "queue_depth:=0", name="bad_param")
    assert rec2.wait(timeout=60) == 2
    assert "queue_depth: 0, must be >= 1" in rec2.log.read_text()
    rec3 = procs.recorder("output:=win_bag", "reorder_window_s:=20.0", name="bad_window")
    assert rec3.wait(timeout=60) == 2
    assert "reorder_window_s: 20.0, allowed 0 <= s <= 10" in rec3.log.read_text()
    assert not (tmp_path / "win_bag").exists()


def _wrench_cdr(i: int, stamp_ns: int) -> bytes:
    head = b"\x00\x01\x00\x00" + struct.pack("<iI", *divmod(stamp_ns, 1_000_000_000))
    body = head + struct.pack("<I", 6) + b"world\x00"
    body += b"\x00" * ((-(len(body) - 4)) % 8)
    return body + struct.pack("<6d", float(i), 0.0, 0.0, 0.0, 0.0, 0.0)


def _play_bag(path, n=200, period_ns=10_000_000):
    t0 = 1_700_000_000_000_000_000
    with BagWriter(path) as w:
        for topic in ("/probe/wrench", "/operator/force_feedback"):
            w.add_topic(topic, "geometry_msgs/msg/WrenchStamped", [qos.profile(history="unknown", depth=0)])
        for i in range(n):
            t = t0 + i * period_ns
            w.write("/probe/wrench", _wrench_cdr(i, t), t)
            w.write("/operator/force_feedback", _wrench_cdr(-i, t), t + 1)
    return t0, t0 + (n - 1) * period_ns


@pytest.mark.timeout(180)
def test_player_replays_with_rate_filter_remap_and_clock(procs, tmp_path):
    bag = tmp_path / "play"
    start_ns, end_ns = _play_bag(bag)  # 200 messages over 1.99 s
    out = tmp_path / "received.json"
    sub = procs.script("sub", SUBSCRIBER, {
        "topics": {"/replay/wrench": "wrench", "/operator/force_feedback": "wrench", "/clock": "clock"},
        "until": "/replay/wrench", "count": 200, "timeout_s": 60, "out": str(out), "drain_s": 1.0})
    procs.wait_for(sub, "ready")
    player = procs.start("player", ["-m", "deform_sim_ros.nodes.player", str(bag), "--rate", "2.0",
                                    "--topics", "/probe/wrench", "--remap", "/probe/wrench=/replay/wrench",
                                    "--clock", "--wait-for-subscribers", "30", "--delay", "1.0"])
    assert player.wait(timeout=90) == 0, player.log.read_text()
    assert "player: published 200 messages" in player.log.read_text()
    assert sub.wait(timeout=90) == 0, sub.log.read_text()
    got = json.loads(out.read_text())
    values = [v for _, v in got["/replay/wrench"]]
    assert values == [float(i) for i in range(200)]
    assert got["/operator/force_feedback"] == []  # filtered out
    span = got["/replay/wrench"][-1][0] - got["/replay/wrench"][0][0]
    assert 0.6 < span < 2.0, span  # 1.99 s of bag at rate 2 -> ~1.0 s
    clock = [v for _, v in got["/clock"]]
    assert len(clock) > 10 and clock == sorted(clock)
    assert start_ns <= clock[0] and clock[-1] <= end_ns + 50_000_000


@pytest.mark.timeout(180)
def test_player_start_offset_and_loop_by_parameters(procs, tmp_path):
    bag = tmp_path / "loop"
    _play_bag(bag, n=100)  # 0.99 s
    out = tmp_path / "received.json"
    sub = procs.script("sub", SUBSCRIBER, {
        "topics": {"/probe/wrench": "wrench"}, "until": "/probe/wrench", "count": 100,
        "timeout_s": 60, "out": str(out)})
    procs.wait_for(sub, "ready")
    player = procs.start("player", ["-m", "deform_sim_ros.nodes.player", "--ros-args",
                                    "-p", f"bag:={bag}", "-p", "start_offset_s:=0.5", "-p", "loop:=true",
                                    "-p", "topics:=['/probe/wrench']", "-p", "rate:=4.0",
                                    "-p", "wait_for_subscribers_s:=30.0", "-p", "delay_s:=1.0"])
    assert sub.wait(timeout=90) == 0
    got = [v for _, v in json.loads(out.read_text())["/probe/wrench"]]
    assert len(got) >= 100
    assert got[:50] == [float(i) for i in range(50, 100)]      # offset 0.5 s skips the first 50
    assert got[50:100] == [float(i) for i in range(50, 100)]   # and the loop starts there again
    assert procs.stop(player, signal.SIGINT) == 0


@pytest.mark.timeout(180)
def test_player_plays_the_committed_sample_session(procs, tmp_path):
    from deform_sim_ros.bag.cdr import stamped_doubles

    sample = REPO / "bags" / "sample_sphere_press"
    recorded = [stamped_doubles(m.data, 6)[1][2]
                for m in BagReader(sample).messages(topics=["/probe/wrench"])]
    out = tmp_path / "received.json"
    sub = procs.script("sub", SUBSCRIBER, {
        "topics": {"/probe/wrench": "wrench_z", "/operator/pose": "pose"}, "until": "/probe/wrench",
        "count": len(recorded), "timeout_s": 90, "out": str(out)})
    procs.wait_for(sub, "ready")
    player = procs.start("player", ["-m", "deform_sim_ros.nodes.player", str(sample),
                                    "--topics", "/probe/wrench", "--wait-for-subscribers", "30",
                                    "--delay", "2.0"])
    assert player.wait(timeout=120) == 0, player.log.read_text()
    assert sub.wait(timeout=120) == 0
    got = json.loads(out.read_text())
    values = [v for _, v in got["/probe/wrench"]]
    assert len(values) == len(recorded), [i for i, (a, b) in enumerate(zip(values, recorded)) if a != b][:5]
    assert values == recorded
    assert got["/operator/pose"] == []
    span = got["/probe/wrench"][-1][0] - got["/probe/wrench"][0][0]
    assert 1.5 < span < 4.0, span  # 2.0 s session at rate 1


@pytest.mark.timeout(180)
def test_recording_a_replay_on_its_clock_keeps_the_bag_times(procs, tmp_path):
    """player --clock + recorder use_sim_time: the copy's log times are the original's."""
    import numpy as np

    sample = REPO / "bags" / "sample_sphere_press"
    copy = tmp_path / "replay"
    rec = procs.recorder(f"output:={copy}", "use_sim_time:=true", "topics:=['/probe/wrench']",
                         "discovery_period_s:=0.1")
    procs.wait_for(rec, "recording to")
    player = procs.start("player", ["-m", "deform_sim_ros.nodes.player", str(sample), "--clock",
                                    "--topics", "/probe/wrench", "--wait-for-subscribers", "30",
                                    "--delay", "2.0"])
    assert player.wait(timeout=120) == 0, player.log.read_text()
    time.sleep(1.0)
    assert procs.stop(rec) == 0
    a = np.array([m.log_time_ns for m in BagReader(sample).messages(topics=["/probe/wrench"])])
    b = np.array([m.log_time_ns for m in BagReader(copy).messages(topics=["/probe/wrench"])])
    assert len(b) == len(a)
    err = np.abs(b - a) / 1e6  # ms; /clock comes at 100 Hz, so ~10 ms granularity
    assert np.median(err) < 50 and err.max() < 500, (np.median(err), err.max())
    assert [m.data for m in BagReader(copy).messages()] == \
        [m.data for m in BagReader(sample).messages(topics=["/probe/wrench"])]


@pytest.mark.timeout(120)
def test_player_clear_errors(procs, tmp_path):
    truncated = tmp_path / "trunc"
    w = BagWriter(truncated, chunk_size=4096)
    w.add_topic("/probe/wrench", "geometry_msgs/msg/WrenchStamped")
    for i in range(500):
        w.write("/probe/wrench", _wrench_cdr(i, i), i)
    (tmp_path / "plain").mkdir()
    cases = {"missing": (tmp_path / "nope", "no such bag"),
             "truncated": (truncated, "bag repair"),
             "plain": (tmp_path / "plain", "not a bag")}
    for name, (path, text) in cases.items():
        p = procs.start(f"player_{name}", ["-m", "deform_sim_ros.nodes.player", str(path)])
        assert p.wait(timeout=60) == 2
        log = p.log.read_text()
        assert text in log and "Traceback" not in log, log
        assert [line for line in log.splitlines() if line.startswith("player: error:")]
    w.close()


@pytest.mark.timeout(420)
def test_default_recording_of_the_live_graph_is_in_log_time_order_and_resims_exactly(procs, tmp_path):
    """recorder with its default topics, sim_node at 1 kHz, probe_node, operator_demo (press):
    the file passes the strict message-order check and `bag resim` reproduces it (exit 0)."""
    from deform_sim_ros.nodes.recorder import DEFAULT_TOPICS
    from test_bag_order import assert_strict_order

    assert "deformable/probe_applied" in DEFAULT_TOPICS            # relative: resolved in its namespace
    bag = tmp_path / "live"
    rec = procs.recorder(f"output:={bag}", "custom_data:=['scene=sphere']", "discovery_period_s:=0.2")
    procs.wait_for(rec, "recording to")
    sim = procs.start("sim_node", ["-m", "deform_sim_ros.nodes.sim_node", "--ros-args",
                                   "-p", "mesh_rate_hz:=10.0"])
    probe = procs.start("probe_node", ["-m", "deform_sim_ros.nodes.probe_node"])
    for topic in ("/probe/wrench", "/deformable/probe_applied", "/probe/pose", "/deformable/mesh"):
        procs.wait_for(rec, f"recording {topic} ", timeout=120)
    # sim_node's loop publishes some seconds after "ready" here: wait until wrenches flow
    flow = procs.script("flow", SUBSCRIBER, {"topics": {"/probe/wrench": "wrench"}, "until": "/probe/wrench",
                                             "count": 200, "timeout_s": 120, "out": str(tmp_path / "flow.json"),
                                             "drain_s": 0.0})
    assert flow.wait(timeout=180) == 0
    assert len(json.loads((tmp_path / "flow.json").read_text())["/probe/wrench"]) >= 200
    op = procs.start("operator_demo", ["-m", "deform_sim_ros.nodes.operator_demo", "--ros-args",
                                       "-p", "motion:=press", "-p", "duration_s:=5.0"])
    assert op.wait(timeout=180) == 0, op.log.read_text()
    time.sleep(1.0)
    for p in (probe, sim):
        assert procs.stop(p) == 0, p.log.read_text()[-2000:]
    assert procs.stop(rec) == 0, rec.log.read_text()
    log = rec.log.read_text()
    assert "0 out of order" in log, log
    md = BagMetadata.read(bag)
    counts = {t.name: t.message_count for t in md.topics}
    assert counts["/probe/wrench"] > 3000 and counts["/deformable/probe_applied"] > 100, counts
    assert assert_strict_order(bag) == md.message_count
    r = subprocess.run([sys.executable, "-m", "deform_sim_ros.bag.cli", "resim", str(bag)],
                       capture_output=True, text=True, timeout=300, env=procs.env, cwd=REPO)
    assert r.returncode == 0, r.stdout + r.stderr
    assert "reproduced" in r.stdout and "APPROXIMATE" not in r.stdout
    print(log.splitlines()[-1])
    print(r.stdout)
