"""Re-simulation of recorded sessions (`deform-sim bag resim`) and the committed sample bag."""
import os
import struct
import subprocess
import sys
from pathlib import Path

import pytest

from deform_sim_ros.bag import BagReader, BagWriter
from deform_sim_ros.bag.cdr import stamped_doubles
from deform_sim_ros.bag.metadata import BagMetadata
from deform_sim_ros.bag.resim import ResimError, resimulate

pytest.importorskip("deform_sim_ros.core")

REPO = Path(__file__).resolve().parents[1]
SAMPLE = REPO / "bags" / "sample_sphere_press"      # synthetic: deform_sim_ros.bag.sample
SESSION = REPO / "bags" / "session_sphere_press"    # recorded from the live nodes
COMMITTED = pytest.mark.parametrize("bag", [SAMPLE, SESSION], ids=["sample", "session"])


def _cli(*args):
    env = dict(os.environ, PYTHONPATH=str(REPO))
    return subprocess.run([sys.executable, "-m", "deform_sim_ros.bag.cli", *args],
                          capture_output=True, text=True, timeout=600, env=env, cwd=REPO)


def _copy(src, dst, change=None, drop=()):
    """Rewrite a bag message by message; `change(topic, index, data) -> data` may alter one."""
    md = BagMetadata.read(src)
    seen = {}
    with BagWriter(dst, custom_data=md.custom_data) as w:
        for t in md.topics:
            if t.name not in drop:
                w.add_topic(t.name, t.type, t.offered_qos_profiles)
        for m in BagReader(src).messages():
            if m.topic in drop:
                continue
            i = seen[m.topic] = seen.get(m.topic, -1) + 1
            data = change(m.topic, i, m.data) if change else m.data
            w.write(m.topic, data, m.log_time_ns, m.publish_time_ns)


def _set_force_x(data: bytes, value: float) -> bytes:
    slen = struct.unpack_from("<I", data, 12)[0]
    pos = 4 + ((16 + slen - 4 + 7) & ~7)
    out = bytearray(data)
    struct.pack_into("<d", out, pos, value)
    return bytes(out)


@pytest.fixture(scope="module")
def fresh_session(tmp_path_factory):
    """A short session made now with the current core (what sim_node would record)."""
    from deform_sim_ros.bag.sample import make_sample_session

    path = tmp_path_factory.mktemp("resim") / "fresh"
    make_sample_session(path, seconds=0.6, mesh_hz=5.0)
    return path


@COMMITTED
def test_committed_bags_are_small_sphere_press_sessions(bag):
    md = BagMetadata.read(bag)
    size = sum(p.stat().st_size for p in bag.iterdir())
    assert size <= 5 * 2**20
    assert md.custom_data["scene"] == "sphere"
    counts = {t.name: t.message_count for t in md.topics}
    for topic in ("/operator/pose", "/probe/pose", "/probe/wrench", "/operator/force_feedback",
                  "/deformable/mesh", "/diagnostics", "/deformable/probe_applied"):
        assert counts.get(topic, 0) > 0, topic
    forces = [stamped_doubles(m.data, 6)[1][2] for m in BagReader(bag).messages(topics=["/probe/wrench"])]
    assert max(forces) > 1.0  # it is a press: the probe is pushed back up, newtons of force
    assert forces[0] == 0.0  # recorded from the start: the probe free, the body at rest


@COMMITTED
def test_resim_of_the_committed_bags_reproduces_their_wrench(bag):
    """Every wrench from the bag's first usable keyframe on is compared, none missing (a recorder
    that matched sim_node's topics after its first keyframe starts at the next one)."""
    import re
    r = _cli("resim", str(bag))
    assert r.returncode == 0, r.stdout + r.stderr
    t0 = re.search(r"from the keyframe at step \d+ \(t = (\d+)\.(\d{9}) s\)", r.stdout)
    assert t0, r.stdout
    t0_ns = int(t0.group(1)) * 1_000_000_000 + int(t0.group(2))
    n = sum(1 for m in BagReader(bag).messages(topics=["/probe/wrench"]) if stamped_doubles(m.data, 6)[0] >= t0_ns)
    assert n > 1000 and f"{n} wrenches compared, 0 missing" in r.stdout and "reproduced" in r.stdout
    assert "APPROXIMATE" not in r.stdout


def test_resim_is_exact_with_the_same_core(fresh_session):
    result = resimulate(fresh_session)
    assert result.compared == 600 and result.steps == 600
    assert result.max_diff == 0.0 and result.rms_diff == 0.0
    assert result.ok and not result.approximate


def test_resim_detects_a_changed_wrench(fresh_session, tmp_path):
    bad = tmp_path / "tampered"
    def nudge(topic, i, data):  # +1 uN on the force of the 401st wrench (step 401)
        if topic == "/probe/wrench" and i == 400:
            return _set_force_x(data, stamped_doubles(data, 6)[1][0] + 1e-6)
        return data

    _copy(fresh_session, bad, change=nudge)
    result = resimulate(bad)
    assert not result.ok
    assert result.first_mismatch_step == 401
    assert result.max_diff == pytest.approx(1e-6, rel=1e-6)
    r = _cli("resim", str(bad))
    assert r.returncode == 1 and "DIFFERS" in r.stdout and "step 401" in r.stdout
    r = _cli("resim", str(bad), "--tolerance", "1e-5")
    assert r.returncode == 0


def test_resim_without_applied_poses_is_approximate(fresh_session, tmp_path):
    path = tmp_path / "no_applied"
    _copy(fresh_session, path, drop=("/deformable/probe_applied",))
    result = resimulate(path)
    assert result.approximate
    assert "APPROXIMATE" in result.report()
    assert result.max_diff < 0.5  # same press, probe half a step late: close, not exact


def test_resim_errors_are_one_line(tmp_path, fresh_session):
    path = tmp_path / "no_wrench"
    _copy(fresh_session, path, drop=("/probe/wrench",))
    with pytest.raises(ResimError, match="no /probe/wrench"):
        resimulate(path)
    r = _cli("resim", str(path))
    assert r.returncode == 2 and r.stderr.startswith("bag resim: error:") and "Traceback" not in r.stderr
    r = _cli("resim", str(fresh_session), "--scene", "no_such_scene")
    assert r.returncode == 2 and "no_such_scene" in r.stderr and "Traceback" not in r.stderr
    r = _cli("resim", str(tmp_path / "absent"))
    assert r.returncode == 2 and "no such bag" in r.stderr


def test_sample_generator_refuses_existing_bag(fresh_session):
    from deform_sim_ros.bag import BagExistsError
    from deform_sim_ros.bag.sample import make_sample_session

    with pytest.raises(BagExistsError):
        make_sample_session(fresh_session, seconds=0.1)
