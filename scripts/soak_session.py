#!/usr/bin/env python3
"""Soak the recorder in a whole session on a busy machine: nothing lost, in order, RSS flat.

    .venv/bin/python scripts/soak_session.py [--seconds 600] [--busy 2] [--scene sphere_fem] [--json F]

Starts ``--busy`` CPU-bound neighbours (``yes > /dev/null``), then ``demo_session`` (recorder
with the session's topics, sim_node, probe_node, the virtual device) for ``--seconds``, in its own
ROS domain (``--domain``). While it runs, the recorder's resident set (VmRSS from
/proc/<pid>/status) is sampled every ``--rss-period`` s. After it: the recorder's summary line
(messages lost before it took them, log-time order figures), the strict message-order check of
the file (every message's log time at or after the previous one's in the file, each chunk's
messages inside its time range, chunk ranges not overlapping: what ``mcap doctor
--strict-message-order`` checks), ``bag resim`` (wrenches compared and missing, max |dF|), and the
RSS slope after the first minute (least squares, MB/min). Prints a table; ``--json`` writes it.
"""
import argparse
import json
import os
import re
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]


def _rss_kb(pid: int):
    try:
        for line in open(f"/proc/{pid}/status"):
            if line.startswith("VmRSS:"):
                return int(line.split()[1])
    except OSError:
        return None
    return None


def _find_recorder(out: str):
    for d in os.listdir("/proc"):
        if not d.isdigit():
            continue
        try:
            cmd = open(f"/proc/{d}/cmdline", "rb").read().split(b"\0")
        except OSError:
            continue
        text = b" ".join(cmd).decode(errors="replace")
        if "deform_sim_ros.nodes.recorder" in text and out in text:
            return int(d)
    return None


def strict_order(mcap_path: Path) -> dict:
    """Messages, chunks and the order problems of one MCAP file (mcap's stream reader, CRCs on)."""
    from mcap.reader import breakup_chunk
    from mcap.records import Chunk, Message
    from mcap.stream_reader import StreamReader

    problems, n, prev, prev_end, chunks = 0, 0, None, None, 0
    with open(mcap_path, "rb") as f:
        for rec in StreamReader(f, emit_chunks=True, validate_crcs=True).records:
            if isinstance(rec, Chunk):
                chunks += 1
                if prev_end is not None and rec.message_start_time < prev_end:
                    problems += 1
                prev_end = rec.message_end_time
                inner = [r for r in breakup_chunk(rec, validate_crc=True) if isinstance(r, Message)]
            elif isinstance(rec, Message):
                inner = [rec]
            else:
                continue
            for m in inner:
                n += 1
                if isinstance(rec, Chunk) and not rec.message_start_time <= m.log_time <= rec.message_end_time:
                    problems += 1
                if prev is not None and m.log_time < prev:
                    problems += 1
                prev = m.log_time
    return {"messages": n, "chunks": chunks, "order_problems": problems}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="soak_session.py", description=__doc__.split("\n\n")[0])
    ap.add_argument("--seconds", type=float, default=600.0)
    ap.add_argument("--busy", type=int, default=2, help="CPU-bound neighbours (yes > /dev/null)")
    ap.add_argument("--scene", default="sphere_fem")
    ap.add_argument("--operator", default="virtual_device")
    ap.add_argument("--domain", type=int, default=174)
    ap.add_argument("--rss-period", type=float, default=5.0)
    ap.add_argument("--out", default=None, help="bag directory (default: a temporary one, removed)")
    ap.add_argument("--json", default=None)
    a = ap.parse_args(argv)
    tmp = tempfile.TemporaryDirectory(prefix="soak_")
    out = a.out or str(Path(tmp.name) / "soak")
    logs = Path(tmp.name) / "logs"
    logs.mkdir()
    env = dict(os.environ, ROS_DOMAIN_ID=str(a.domain), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST",
               PYTHONPATH=str(REPO))
    busy = [subprocess.Popen(["yes"], stdout=subprocess.DEVNULL) for _ in range(a.busy)]
    demo = None
    samples = []
    try:
        demo = subprocess.Popen([sys.executable, "-m", "deform_sim_ros.demo", "--scene", a.scene,
                                 "--operator", a.operator, "--seconds", str(a.seconds), "--out", out,
                                 "--log-dir", str(logs)], env=env, cwd=REPO, stdout=subprocess.PIPE,
                                stderr=subprocess.STDOUT, text=True)
        pid, t0 = None, time.monotonic()
        while demo.poll() is None:
            if pid is None:
                pid = _find_recorder(out)
            elif (kb := _rss_kb(pid)) is not None:
                samples.append((time.monotonic() - t0, kb / 1024.0))
            time.sleep(a.rss_period if pid else 0.5)
        demo_out = demo.stdout.read()
    finally:
        for p in busy:
            p.send_signal(signal.SIGTERM)
            p.wait(10)
        if demo is not None and demo.poll() is None:
            demo.send_signal(signal.SIGINT)
            demo.wait(60)
    rec_log = (logs / "recorder.log").read_text(errors="replace") if (logs / "recorder.log").exists() else ""
    summary = next((ln for ln in rec_log.splitlines() if ln.startswith("recorder: wrote")), "")
    m = re.search(r"(\d+) out of order", summary)
    lost = re.search(r"lost before taken \(sequence gaps\): ([^;]*)", summary)
    order = {"messages": 0, "chunks": 0, "order_problems": None}
    for f in sorted(Path(out).glob("*.mcap")):
        order = strict_order(f)
    res = subprocess.run([sys.executable, "-m", "deform_sim_ros.bag.cli", "resim", out], env=env, cwd=REPO,
                         capture_output=True, text=True, timeout=3600)
    rm = re.search(r"(\d+) wrenches compared, (\d+) missing", res.stdout)
    dF = re.search(r"max \|dF\| = (\S+) N", res.stdout)
    t = np.array([s[0] for s in samples])
    rss = np.array([s[1] for s in samples])
    after = t >= 60.0
    slope = float(np.polyfit(t[after] / 60.0, rss[after], 1)[0]) if after.sum() >= 3 else float("nan")
    result = {
        "seconds": a.seconds, "busy_neighbours": a.busy, "scene": a.scene, "operator": a.operator,
        "recorder_out_of_order": int(m.group(1)) if m else None,
        "recorder_lost": lost.group(1) if lost else None,
        "file_messages": order["messages"], "file_chunks": order["chunks"],
        "strict_order_problems": order["order_problems"],
        "resim_rc": res.returncode, "wrenches_compared": int(rm.group(1)) if rm else None,
        "wrenches_missing": int(rm.group(2)) if rm else None, "max_dF_N": float(dF.group(1)) if dF else None,
        "rss_first_mb": float(rss[0]) if len(rss) else None, "rss_last_mb": float(rss[-1]) if len(rss) else None,
        "rss_slope_mb_per_min_after_1min": slope, "rss_samples": len(rss),
    }
    for k, v in result.items():
        print(f"{k:<34}{v}")
    print("\nrecorder:", summary)
    print("resim:", res.stdout.strip().replace("\n", "\n       "), res.stderr.strip())
    if result["recorder_out_of_order"] is None:
        print("demo_session output:\n" + demo_out[-3000:])
    if a.json:
        Path(a.json).write_text(json.dumps(result, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
