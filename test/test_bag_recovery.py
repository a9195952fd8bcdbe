"""Damaged bags: truncated files keep their complete chunks, repair restores a complete bag,
and corrupt or non-bag inputs get a one-line error naming the problem."""
import os
import struct
import subprocess
import sys
from pathlib import Path

import pytest

from deform_sim_ros.bag import (BagCorruptError, BagNotFoundError, BagReader, BagTruncatedError,
                                BagWriter, NotABagError)
from deform_sim_ros.bag.metadata import BagMetadata
from deform_sim_ros.bag.reader import MAGIC, OP_CHUNK
from deform_sim_ros.bag.repair import repair

REPO = Path(__file__).resolve().parents[1]
TYPE = "geometry_msgs/msg/WrenchStamped"


def _wrench_cdr(i: int) -> bytes:
    # CDR of a WrenchStamped: encapsulation, stamp, frame_id "world", 6 float64
    head = b"\x00\x01\x00\x00" + struct.pack("<iI", i // 1000, (i % 1000) * 1_000_000)
    frame = struct.pack("<I", 6) + b"world\x00"
    body = head + frame
    body += b"\x00" * ((-(len(body) - 4)) % 8)
    return body + struct.pack("<6d", float(i), -float(i), 0.5 * i, 0.0, 0.0, 0.0)


def _make_bag(path, n=4000, chunk_size=32 * 1024, close=True):
    w = BagWriter(path, chunk_size=chunk_size, custom_data={"scene": "sphere"})
    w.add_topic("/probe/wrench", TYPE)
    w.add_topic("/probe/pose", "geometry_msgs/msg/PoseStamped")
    t0 = 1_700_000_000_000_000_000
    msgs = [("/probe/wrench", _wrench_cdr(i), t0 + i * 1_000_000) for i in range(n)]
    for topic, data, t in msgs:
        w.write(topic, data, t)
    if close:
        w.close()
    return w, msgs


def _chunk_offsets(path):
    """(start, end) byte ranges of the chunk records in an MCAP file."""
    data = Path(path).read_bytes()
    pos, out = len(MAGIC), []
    while pos + 9 <= len(data):
        op, length = data[pos], struct.unpack_from("<Q", data, pos + 1)[0]
        if op == OP_CHUNK:
            out.append((pos, pos + 9 + length))
        if op == 0x02:
            break
        pos += 9 + length
    return out


def _cli(*args):
    env = dict(os.environ, PYTHONPATH=str(REPO))
    return subprocess.run([sys.executable, "-m", "deform_sim_ros.bag.cli", *args], capture_output=True,
                          text=True, timeout=120, env=env, cwd=REPO)


@pytest.mark.parametrize("cut", ["mid_chunk", "after_chunk", "in_summary"])
def test_truncated_file_yields_exactly_its_complete_chunks(tmp_path, cut):
    path = tmp_path / "b"
    _, msgs = _make_bag(path)
    mcap = path / "b_0.mcap"
    chunks = _chunk_offsets(mcap)
    assert len(chunks) > 5
    size = {"mid_chunk": (chunks[3][0] + chunks[3][1]) // 2, "after_chunk": chunks[3][1],
            "in_summary": mcap.stat().st_size - 40}[cut]
    os.truncate(mcap, size)
    (path / "metadata.yaml").unlink()
    reader = BagReader(path)
    assert reader.truncated == [mcap]
    got = [(m.topic, m.data, m.log_time_ns) for m in reader.messages()]
    # complete chunks only: a prefix of what was written, never a partial message
    assert got == msgs[:len(got)]
    if cut == "in_summary":
        assert len(got) == len(msgs)
    else:
        per_chunk = len(msgs) / len(chunks)
        assert len(got) >= 3 * per_chunk * 0.5
    with pytest.raises(BagTruncatedError, match="bag repair"):
        BagReader(path, allow_truncated=False)


def test_repair_restores_a_complete_readable_bag(tmp_path):
    path = tmp_path / "killed"
    w, msgs = _make_bag(path, close=False)  # never closed: what SIGKILL leaves
    chunks = w.chunks_written
    assert chunks > 3 and not (path / "metadata.yaml").exists()
    before = [(m.topic, m.data, m.log_time_ns) for m in BagReader(path).messages()]
    assert before and before == msgs[:len(before)]
    report = repair(path, keep_original=True)
    assert report.rewritten == [path / "killed_0.mcap"]
    assert (path / "killed_0.mcap.truncated").exists()
    md = BagMetadata.read(path)
    assert md.message_count == len(before)
    assert {t.name: t.message_count for t in md.topics} == {"/probe/wrench": len(before),
                                                           "/probe/pose": 0}
    assert md.custom_data == {"scene": "sphere"}
    r = BagReader(path, allow_truncated=False)
    assert [(m.topic, m.data, m.log_time_ns) for m in r.messages()] == before
    from mcap.reader import make_reader

    with open(path / "killed_0.mcap", "rb") as f:
        summary = make_reader(f).get_summary()
    assert summary.statistics.message_count == len(before)
    assert {c.topic for c in summary.channels.values()} == {"/probe/wrench", "/probe/pose"}
    assert all("offered_qos_profiles" in c.metadata for c in summary.channels.values())


def test_repair_of_a_complete_bag_only_rewrites_metadata(tmp_path):
    path = tmp_path / "ok"
    _make_bag(path, n=300)
    mcap_before = (path / "ok_0.mcap").read_bytes()
    (path / "metadata.yaml").unlink()
    report = repair(path)
    assert report.rewritten == []
    assert (path / "ok_0.mcap").read_bytes() == mcap_before
    assert BagMetadata.read(path).message_count == 300


def test_corrupt_chunk_is_a_clear_error(tmp_path):
    path = tmp_path / "c"
    _make_bag(path)
    mcap = path / "c_0.mcap"
    start, end = _chunk_offsets(mcap)[2]
    data = bytearray(mcap.read_bytes())
    mid = (start + end) // 2
    data[mid:mid + 16] = b"\xa5" * 16
    mcap.write_bytes(bytes(data))
    with pytest.raises(BagCorruptError, match=rf"c_0.mcap at byte {start}: chunk"):
        list(BagReader(path).messages())
    r = _cli("info", str(path))  # info checks every chunk (issue 19): names the bad one, exit 1
    assert r.returncode == 1 and "Traceback" not in r.stderr
    assert f"chunk at byte {start}" in r.stdout and "Corrupt:" in r.stdout
    (path / "metadata.yaml").unlink()
    r = _cli("info", str(path))
    assert r.returncode == 1 and "Traceback" not in r.stderr
    assert f"chunk at byte {start}" in r.stdout and len(r.stderr.strip().splitlines()) == 1


def test_damaged_record_length_in_a_closed_file_is_corrupt_not_truncated(tmp_path):
    path = tmp_path / "len"
    _make_bag(path)
    mcap = path / "len_0.mcap"
    start, _ = _chunk_offsets(mcap)[1]
    data = bytearray(mcap.read_bytes())
    struct.pack_into("<Q", data, start + 1, 2**40)
    mcap.write_bytes(bytes(data))
    with pytest.raises(BagCorruptError, match=rf"at byte {start}: record 0x06 claims"):
        list(BagReader(path).messages())


def test_not_a_bag_missing_and_garbage_inputs(tmp_path):
    with pytest.raises(BagNotFoundError, match="no such bag"):
        BagReader(tmp_path / "nope")
    (tmp_path / "empty").mkdir()
    with pytest.raises(NotABagError, match="no metadata.yaml and no .mcap"):
        BagReader(tmp_path / "empty")
    junk = tmp_path / "junk"
    junk.mkdir()
    (junk / "x.mcap").write_bytes(b"definitely not mcap" * 10)
    with pytest.raises(NotABagError, match="bad magic"):
        BagReader(junk)
    bad_yaml = tmp_path / "bad_yaml"
    _make_bag(bad_yaml, n=10)
    (bad_yaml / "metadata.yaml").write_text("rosbag2_bagfile_information: [1, 2\n")
    with pytest.raises(BagCorruptError, match="not valid YAML"):
        BagReader(bad_yaml)
    (bad_yaml / "metadata.yaml").write_text("something_else: {}\n")
    with pytest.raises(BagCorruptError, match="rosbag2_bagfile_information"):
        BagReader(bad_yaml)
    missing = tmp_path / "missing"
    _make_bag(missing, n=10)
    (missing / "missing_0.mcap").unlink()
    with pytest.raises(BagCorruptError, match="lists missing_0.mcap, which is missing"):
        BagReader(missing)
    for p in (tmp_path / "nope", tmp_path / "empty", junk, missing):
        r = _cli("info", str(p))
        assert r.returncode == 2, r.stderr
        assert "Traceback" not in r.stderr and r.stderr.startswith("bag info: error: ")


def test_cli_info_and_repair(tmp_path):
    path = tmp_path / "cli"
    _make_bag(path, n=2000, close=False)
    r = _cli("info", str(path))
    assert r.returncode == 0 and "truncated" in r.stderr and "bag repair" in r.stderr
    assert "Topic: /probe/wrench | Type: geometry_msgs/msg/WrenchStamped" in r.stdout
    r = _cli("repair", str(path))
    assert r.returncode == 0, r.stderr
    assert "metadata.yaml written" in r.stdout
    r = _cli("info", str(path))
    assert r.returncode == 0 and r.stderr == ""
