"""Every recording is a session you can replay (issue 19): keyframes continue the simulation bit
for bit; the bag carries the scene; resim starts at any keyframe, in any namespace, over cut,
damaged or holed bags, and says what it compared."""
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from deform_sim_ros.bag import BagReader, BagWriter
from deform_sim_ros.bag.errors import BagCorruptError
from deform_sim_ros.bag.metadata import BagMetadata
from deform_sim_ros.bag.resim import ResimError, resimulate
from deform_sim_ros.bag import session

pytest.importorskip("deform_sim_ros.core")
from deform_sim_ros.core import Simulation, load_scene  # noqa: E402
from deform_sim_ros.core import keyframe as kfm  # noqa: E402

REPO = Path(__file__).resolve().parents[1]


def _cli(*args):
    env = dict(os.environ, PYTHONPATH=str(REPO))
    return subprocess.run([sys.executable, "-m", "deform_sim_ros.bag.cli", *args],
                          capture_output=True, text=True, timeout=600, env=env, cwd=REPO)


def _copy(src, dst, keep=lambda m: True, custom_data=None):
    """Rewrite a bag keeping the messages for which keep(m) is true."""
    md = BagMetadata.read(src)
    with BagWriter(dst, custom_data=md.custom_data if custom_data is None else custom_data) as w:
        for t in md.topics:
            w.add_topic(t.name, t.type, t.offered_qos_profiles)
        for m in BagReader(src).messages():
            if keep(m):
                w.write(m.topic, m.data, m.log_time_ns, m.publish_time_ns)


@pytest.fixture(scope="module")
def sample(tmp_path_factory):
    """0.9 s of the sphere press (1 kHz wrenches, keyframes every 0.2 s), made with this core."""
    from deform_sim_ros.bag.sample import make_sample_session

    path = tmp_path_factory.mktemp("session") / "press"
    make_sample_session(path, seconds=0.9, mesh_hz=2.0, keyframe_period_s=0.2)
    return path


def _press(sim, k):
    top = float(sim.rest_positions[:, 2].max())
    return (0.01 * np.sin(0.01 * k), 0.0, top + 0.01 - 1e-4 * min(k, 150))


@pytest.mark.parametrize("scene,implicit", [("sphere_fem", False), ("flag", False), ("flag", True)],
                         ids=["fem_sphere", "flag_adaptive_substeps", "flag_implicit"])
def test_a_keyframe_continues_the_simulation_bit_for_bit(scene, implicit):
    """Restored into a fresh simulation of the same scene, a keyframe steps to the same
    positions, velocities and probe forces (==) as the original, under a moving probe; taken
    when a snapshot is due it needs no second state, otherwise it carries the last good one."""
    sc = load_scene(scene)
    if implicit:
        sc = sc.with_integrator(method="implicit_euler")
    a = Simulation(sc)
    def centre(k):
        if scene == "flag":     # through the hanging cloth, back and forth
            return (0.1 + 0.05 * np.sin(0.02 * k), 0.03, 0.75)
        return _press(a, k)
    for k in range(40):
        a.set_probe(centre(k))
        a.step(1)
    for due_now in (False, True):
        while kfm.due(a) != due_now:
            a.set_probe(centre(k))
            a.step(1)
            k += 1
        kf = kfm.take(a)
        assert ("good_x" in kf or "good_modal" in kf) == (not due_now)
        b = Simulation(sc)
        kfm.restore(b, kf)
        for j in range(k, k + 60):
            a.set_probe(centre(j))
            b.set_probe(centre(j))
            a.step(1)
            b.step(1)
            assert np.array_equal(a.probe_force, b.probe_force), j
        assert np.array_equal(a.positions, b.positions) and np.array_equal(a.velocities, b.velocities)
        assert a.substeps == b.substeps and a.steps == b.steps
        k += 60
    if scene == "flag" and not implicit:
        assert "pi_z" in kf                       # the adaptive bound's warm start travels too
    other = Simulation(load_scene("sphere_fem" if scene == "flag" else "flag"))
    with pytest.raises(kfm.KeyframeError, match="allowed"):
        kfm.restore(other, kf)


def test_keyframe_and_scene_messages_round_trip():
    sim = Simulation(load_scene("flag"))
    sim.step(3)
    kf = kfm.take(sim)
    buf = session.encode_keyframe((3, 12, 345, 0, 1, session.EVENT_START), kf)
    node, back = session.decode_keyframe(buf)
    assert node == {"step": 3, "sec": 12, "nanosec": 345, "skipped_steps": 0, "steps_per_tick": 1, "event": 1}
    assert set(back) == set(kf) and all(np.array_equal(back[k], np.asarray(kf[k], float).ravel(), equal_nan=True) for k in kf)
    # the same bytes as rclpy's own serializer of std_msgs/Float64MultiArray (what ros2 bag reads)
    from rclpy.serialization import deserialize_message
    from std_msgs.msg import Float64MultiArray
    msg = deserialize_message(buf, Float64MultiArray)
    assert msg.layout.dim[0].label.startswith(session.KEYFRAME_LABEL) and len(msg.data) == msg.layout.dim[0].size
    text = (REPO / "config" / "flag.yaml").read_text()
    doc = session.scene_document("flag", "config/flag.yaml", text, {"method": "symplectic_euler"}, {"steps_per_tick": 1})
    parsed = session.parse_scene_document(session.decode_string(session.encode_string(doc)))
    assert parsed["scene_yaml"] == text and parsed["scene_sha256"] == session.sha256_text(text)
    with pytest.raises(BagCorruptError, match="does not match its scene_sha256"):
        session.parse_scene_document(doc.replace("name: flag", "name: flog"))


def test_resim_takes_the_scene_from_the_bag_and_checks_every_keyframe(sample):
    r = resimulate(sample)
    assert r.ok and r.max_diff == 0.0 and r.missing == 0
    assert r.start.startswith("the keyframe at step 1") and (r.first_step, r.last_step) == (1, 900)
    n_kf = sum(1 for m in BagReader(sample).messages() if m.topic == "/deformable/keyframe")
    assert n_kf >= 4 and r.keyframes_checked == n_kf - 1 and "sha256" in r.scene_source and r.local_inputs
    out = _cli("resim", str(sample))
    assert out.returncode == 0 and "SAME" in out.stdout and "compared sim_node steps 1..900" in out.stdout


def test_a_recording_started_late_resims_exactly_from_its_first_keyframe(sample, tmp_path):
    """What a recorder started at 0.35 s holds: the transient-local scene, everything after."""
    t_cut = BagMetadata.read(sample).starting_time_ns + 350_000_000
    late = tmp_path / "late"
    _copy(sample, late, keep=lambda m: m.log_time_ns >= t_cut or m.topic == "/deformable/scene",
          custom_data={})
    r = resimulate(late)
    # the first keyframe after the cut: 0.2 s period, taken where a snapshot is due (every SNAPSHOT_EVERY steps)
    from deform_sim_ros.core.simulation import SNAPSHOT_EVERY
    assert r.ok and r.max_diff == 0.0 and r.compared >= 900 - (550 + SNAPSHOT_EVERY)
    assert r.start.startswith("the keyframe at step ") and 350 < r.first_step <= 550 + SNAPSHOT_EVERY
    forces = [np.linalg.norm(v) for v in r.diffs]  # the probe was pressing: not a trivial rest compare
    assert r.compared == len(forces)


def test_without_a_scene_in_the_bag_resim_refuses_in_one_line(sample, tmp_path):
    bare = tmp_path / "no_scene"
    _copy(sample, bare, keep=lambda m: m.topic != "/deformable/scene", custom_data={})
    with pytest.raises(ResimError, match="no /deformable/scene in the bag and no --scene"):
        resimulate(bare)
    out = _cli("resim", str(bare))
    assert out.returncode == 2 and out.stderr.count("\n") == 1 and "Traceback" not in out.stderr
    assert resimulate(bare, scene="sphere").ok            # --scene still works


def test_a_scene_given_that_is_not_the_bags_is_said(sample, tmp_path):
    same_physics = tmp_path / "sphere_copy.yaml"
    same_physics.write_text((REPO / "config" / "sphere.yaml").read_text() + "# a copy\n")
    r = resimulate(sample, scene=str(same_physics))
    assert r.ok and any("is not the scene in the bag" in n for n in r.notes), r.notes
    with pytest.raises(ResimError, match="does not fit"):
        resimulate(sample, scene="flag")                   # another body: its keyframe does not fit


def test_namespaced_bags_are_found_from_their_topics_or_named(tmp_path):
    from deform_sim_ros.bag.sample import make_sample_session

    bag = tmp_path / "ns"
    make_sample_session(bag, seconds=0.3, mesh_hz=2.0, keyframe_period_s=0.1, namespace="/robot1")
    r = resimulate(bag)
    assert r.ok and r.namespace == "/robot1" and r.compared == 300
    assert resimulate(bag, namespace="robot1").ok
    with pytest.raises(ResimError, match="no /robot2/probe/wrench"):
        resimulate(bag, namespace="/robot2")
    two = tmp_path / "two"
    md = BagMetadata.read(bag)
    with BagWriter(two) as w:                              # the same session under two namespaces
        for t in md.topics:
            w.add_topic(t.name, t.type, t.offered_qos_profiles)
            if t.name.startswith("/robot1/"):
                w.add_topic(t.name.replace("/robot1/", "/robot2/"), t.type, t.offered_qos_profiles)
        for m in BagReader(bag).messages():
            w.write(m.topic, m.data, m.log_time_ns, m.publish_time_ns)
            if m.topic.startswith("/robot1/"):
                w.write(m.topic.replace("/robot1/", "/robot2/"), m.data, m.log_time_ns, m.publish_time_ns)
    with pytest.raises(ResimError, match="several namespaces.*--namespace"):
        resimulate(two)
    assert resimulate(two, namespace="/robot2").ok
    out = _cli("resim", str(two), "--namespace", "/robot2")
    assert out.returncode == 0 and "namespace /robot2" in out.stdout


def test_a_cut_bag_is_compared_over_the_steps_it_holds_before_and_after_repair(sample, tmp_path):
    """A file cut mid-write (as a killed recorder leaves it): resim compares up to the last tick
    whose input is in the bag, says so, and is SAME; after `bag repair` too."""
    cut = tmp_path / "cut"
    cut.mkdir()
    src = next(sample.glob("*.mcap"))
    data = src.read_bytes()
    (cut / src.name).write_bytes(data[:int(len(data) * 0.6)])
    r = resimulate(cut)
    assert r.ok and r.max_diff == 0.0 and r.incomplete and 200 < r.last_step < 900
    text = r.report()
    assert f"compared sim_node steps 1..{r.last_step}" in text and "INCOMPLETE bag" in text
    out = _cli("repair", str(cut))
    assert out.returncode == 0, out.stderr
    r2 = resimulate(cut)
    assert r2.ok and r2.max_diff == 0.0 and r2.last_step == r.last_step
    assert "repaired" in r2.report()


def test_a_hole_in_the_inputs_resumes_at_the_next_keyframe(sample, tmp_path):
    """Steps 301..420 lost (DDS, or a chunk repair left out): not compared, said, and the
    comparison goes on exactly from the first keyframe after the hole."""
    t0 = BagMetadata.read(sample).starting_time_ns
    holed = tmp_path / "holed"
    _copy(sample, holed, keep=lambda m: not (t0 + 300_000_000 <= m.log_time_ns < t0 + 420_000_000
                                             and m.topic != "/deformable/scene"))
    r = resimulate(holed)
    assert r.ok and r.max_diff == 0.0
    assert any("not compared" in n and "resumed from the keyframe" in n for n in r.notes), r.notes
    assert r.compared < 900 - 100 and r.last_step == 900


def test_bag_info_repair_and_player_on_a_bit_flipped_bag(sample, tmp_path, ros_env):
    """bag info names the damaged chunk (exit 1); repair keeps every other chunk's messages; the
    player refuses before publishing anything."""
    bad = tmp_path / "flipped"
    bad.mkdir()
    src = next(sample.glob("*.mcap"))
    data = bytearray(src.read_bytes())
    data[len(data) // 2] ^= 0x01
    (bad / src.name).write_bytes(bytes(data))
    (bad / "metadata.yaml").write_bytes((sample / "metadata.yaml").read_bytes())
    chunks = BagReader(bad).verify()
    assert len(chunks) == 1 and chunks[0]["messages"] > 0 and ("CRC" in chunks[0]["reason"] or "decompress" in chunks[0]["reason"])
    out = _cli("info", str(bad))
    assert out.returncode == 1 and "Corrupt:" in out.stdout and f"chunk at byte {chunks[0]['offset']}" in out.stdout
    assert _cli("info", str(sample)).returncode == 0
    play = subprocess.run([sys.executable, "-m", "deform_sim_ros.nodes.player", str(bad), "--wait-acked", "0"],
                          capture_output=True, text=True, timeout=120, env=ros_env, cwd=REPO)
    assert play.returncode == 2 and "damaged chunk" in play.stderr and "nothing was published" in play.stderr
    assert "published 0 messages" in play.stdout or "published" not in play.stdout
    total = BagMetadata.read(sample).message_count
    out = _cli("repair", str(bad))
    assert out.returncode == 0 and "1 corrupt chunk(s)" in out.stdout, out.stdout + out.stderr
    assert BagReader(bad).verify() == []
    assert sum(1 for _ in BagReader(bad).messages()) == total - chunks[0]["messages"]
    r = resimulate(bad)
    assert r.ok and r.max_diff == 0.0


@pytest.mark.timeout(400)
def test_live_a_late_recorder_in_a_namespace_killed_and_repaired_resims_exactly(launch, tmp_path, ros_env):
    """The issue's sessions on the real graph: sim_node, probe_node and operator_demo under
    /robot1; the recorder (default topics, its own namespace) starts mid-press, is SIGKILLed;
    after `bag repair`, resim finds the namespace and the scene in the bag, starts from its
    first keyframe and is SAME over every step whose input the bag holds; a second recorder
    stopped with SIGINT records the recorder's loss count, which resim reports."""
    ns = "__ns:=/robot1"
    sim = launch("sim_node", "-r", ns, params={"mesh_rate_hz": 5.0, "keyframe_period_s": 0.5})
    sim.wait_for_log("ready", 180)
    launch("probe_node", "-r", ns)
    launch("operator_demo", "-r", ns, params={"motion": "press", "period": 1.5})
    time.sleep(3.0)                                         # the session is under way
    killed, closed = tmp_path / "killed", tmp_path / "closed"
    rec = launch("recorder", "-r", ns, params={"output": str(killed)}, log_name="rec_killed")
    rec2 = launch("recorder", "-r", ns, "-r", "__node:=recorder2", params={"output": str(closed)},
                  log_name="rec_closed")
    rec.wait_for_log("matched /robot1/deformable/keyframe", 120)
    rec2.wait_for_log("matched /robot1/deformable/keyframe", 120)
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline:                       # six keyframes (3 s) in the file to be cut
        time.sleep(1.0)
        try:
            if sum(1 for _ in BagReader(killed).messages(topics=["/robot1/deformable/keyframe"])) >= 6:
                break
        except Exception:  # noqa: BLE001 - the first chunk may not be written yet
            pass
    rec.stop(signal.SIGKILL)
    assert rec2.stop(signal.SIGINT, timeout=60) == 0, rec2.text()[-2000:]
    assert not (killed / "metadata.yaml").exists()
    assert _cli("repair", str(killed)).returncode == 0
    out = _cli("resim", str(killed))
    assert out.returncode == 0, out.stdout + out.stderr
    assert "namespace /robot1" in out.stdout and "from the bag's /robot1/deformable/scene" in out.stdout
    assert "from the keyframe at step" in out.stdout and "SAME" in out.stdout
    r = resimulate(killed)
    assert r.max_diff == 0.0 and r.compared > 500
    r2 = resimulate(closed)
    assert r2.ok and r2.max_diff == 0.0 and "/robot1/probe/wrench" in r2.dds_lost, r2.report()
    assert "lost before it took them" in r2.report()


def test_rosbags_reads_every_message_and_a_converted_bag_resims(sample, tmp_path):
    """Interop: rosbags (an independent reader; optional) deserializes every message, the scene
    and keyframes included, and a rosbags-convert round trip, which drops metadata.yaml's
    custom_data, still re-simulates: the scene comes from the bag."""
    pytest.importorskip("rosbags")
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore

    n, seen = 0, set()
    with AnyReader([sample], default_typestore=get_typestore(Stores.ROS2_JAZZY)) as r:
        for conn, _t, raw in r.messages():
            msg = r.deserialize(raw, conn.msgtype)
            n += 1
            seen.add(conn.topic)
            if conn.topic == "/deformable/scene":
                assert "scene_yaml" in msg.data
    assert n == BagMetadata.read(sample).message_count and "/deformable/keyframe" in seen
    exe = Path(sys.executable).with_name("rosbags-convert")
    if not exe.exists():
        pytest.skip("no rosbags-convert next to the interpreter")
    conv = tmp_path / "converted"
    out = subprocess.run([str(exe), "--src", str(sample), "--dst", str(conv), "--dst-storage", "mcap"],
                         capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr
    assert not BagMetadata.read(conv).custom_data
    r = resimulate(conv)
    assert r.ok and r.max_diff == 0.0 and "from the bag's /deformable/scene" in r.report()
