#!/usr/bin/env python3
"""Benchmark the recorder: CPU share and messages in vs written while recording a session's load.

    .venv/bin/python scripts/bench_recorder.py [--seconds 60] [--keep DIR]

A publisher process sends /probe/pose (PoseStamped) and /probe/wrench (WrenchStamped) at
--rate-hz (1000) and /deformable/mesh (visualization_msgs/Marker TRIANGLE_LIST, --mesh-points
15360 = a level-4 icosphere's 5120 triangles) at --mesh-hz (30), for --seconds. Messages are
serialized once and re-stamped per send (so the publisher itself stays cheap) and each carries a
distinct stamp (pose position.x and wrench force.x carry the send count). The recorder
(`python -m deform_sim_ros.nodes.recorder`) records them; its CPU
share is (utime + stime) from /proc/<pid>/stat over the wall time of the publishing window, in %
of one core. After the publisher is done the recorder is stopped with SIGINT and the bag's
counts are compared with what was sent. Loopback DDS only, in its own domain (--domain).

--pub-depth (default 5000, 5 s at 1 kHz) is the publishers' reliable keep_last depth: when the
recorder process gets no CPU for longer than depth/rate (other work on a small box), the
publisher overwrites samples it has not had acknowledged and they are lost before reaching the
recorder; a small depth measures the machine's scheduling as much as the recorder.
"""
import argparse
import json
import os
import signal
import subprocess
import sys
import tempfile
import textwrap
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
TOPICS = ["/probe/pose", "/probe/wrench", "/deformable/mesh"]

PUBLISHER = textwrap.dedent('''
    import json, struct, sys, time
    import rclpy
    from rclpy.node import Node
    from rclpy.qos import QoSProfile
    from rclpy.serialization import serialize_message
    from geometry_msgs.msg import Point, PoseStamped, WrenchStamped
    from visualization_msgs.msg import Marker
    a = json.loads(sys.argv[1])
    rclpy.init()
    node = Node("bench_publisher")
    q = QoSProfile(depth=a["pub_depth"])
    pubs = {"/probe/pose": node.create_publisher(PoseStamped, "/probe/pose", q),
            "/probe/wrench": node.create_publisher(WrenchStamped, "/probe/wrench", q),
            "/deformable/mesh": node.create_publisher(Marker, "/deformable/mesh",
                                                      QoSProfile(depth=min(a["pub_depth"], 100)))}
    pose, wrench = PoseStamped(), WrenchStamped()
    pose.header.frame_id = wrench.header.frame_id = "world"
    mesh = Marker()
    mesh.header.frame_id, mesh.type, mesh.ns = "world", Marker.TRIANGLE_LIST, "body"
    mesh.scale.x = mesh.scale.y = mesh.scale.z = 1.0
    mesh.color.a = mesh.color.g = 1.0
    mesh.points = [Point(x=i * 1e-4, y=(i % 97) * 1e-3, z=(i % 13) * 1e-2) for i in range(a["mesh_points"])]
    raw = {t: bytearray(serialize_message(m)) for t, m in
           (("/probe/pose", pose), ("/probe/wrench", wrench), ("/deformable/mesh", mesh))}
    deadline = time.time() + 60
    while time.time() < deadline and not all(p.get_subscription_count() for p in pubs.values()):
        time.sleep(0.05)
    time.sleep(1.0)
    sent = {t: 0 for t in pubs}
    stamp, counter = struct.Struct("<iI"), struct.Struct("<d")
    def send(topic, now_ns):
        buf = raw[topic]
        stamp.pack_into(buf, 4, *divmod(now_ns, 1_000_000_000))
        if topic != "/deformable/mesh":  # position.x / force.x = running count
            counter.pack_into(buf, 28, float(sent[topic]))
        pubs[topic].publish(bytes(buf))
        sent[topic] += 1
    print("start", flush=True)
    t0 = time.monotonic()
    period, mesh_period = 1.0 / a["rate_hz"], 1.0 / a["mesh_hz"]
    i = k = 0
    while True:
        now = time.monotonic()
        if now - t0 >= a["seconds"]:
            break
        while t0 + i * period <= now:
            ns = time.time_ns()
            send("/probe/pose", ns)
            send("/probe/wrench", ns)
            i += 1
        while t0 + k * mesh_period <= now:
            send("/deformable/mesh", time.time_ns())
            k += 1
        time.sleep(max(0.0, min(t0 + i * period, t0 + k * mesh_period) - time.monotonic()))
    print("done " + json.dumps({"sent": sent, "wall_s": time.monotonic() - t0}), flush=True)
    time.sleep(2.0)
''')


def cpu_ticks(pid: int) -> int:
    """utime + stime of a process, clock ticks (/proc/<pid>/stat fields 14 and 15)."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return int(fields[11]) + int(fields[12])


def wait_for(path: Path, text: str, proc, timeout: float) -> str:
    deadline = time.time() + timeout
    while time.time() < deadline:
        content = path.read_text()
        for line in content.splitlines():
            if text in line:
                return line
        if proc.poll() is not None:
            break
        time.sleep(0.05)
    raise SystemExit(f"bench: no {text!r} from {path.name} within {timeout} s:\n{path.read_text()}")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seconds", type=float, default=60.0, help="publishing window, s (default 60)")
    ap.add_argument("--rate-hz", type=float, default=1000.0, help="pose and wrench rate, Hz")
    ap.add_argument("--mesh-hz", type=float, default=30.0, help="mesh rate, Hz")
    ap.add_argument("--mesh-points", type=int, default=15360, help="Marker points per mesh")
    ap.add_argument("--pub-depth", type=int, default=5000,
                    help="publisher history depth (keep_last) of pose and wrench (mesh: at most 100)")
    ap.add_argument("--queue-depth", type=int, default=None,
                    help="recorder queue_depth parameter (default: the recorder's default)")
    ap.add_argument("--domain", type=int, default=197, help="ROS_DOMAIN_ID (< 230)")
    ap.add_argument("--keep", default=None, help="keep the bag in this directory")
    a = ap.parse_args(argv)
    if not 0 <= a.domain < 230:
        ap.error(f"--domain {a.domain}: must be in 0..229")
    work = Path(tempfile.mkdtemp(prefix="bench_recorder_"))
    bag = Path(a.keep) if a.keep else work / "bench_bag"
    env = dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST", ROS_DOMAIN_ID=str(a.domain),
               PYTHONPATH=str(REPO), PYTHONUNBUFFERED="1")
    rec_log, pub_log = work / "recorder.log", work / "publisher.log"
    (work / "pub.py").write_text(PUBLISHER)
    topics = "[" + ", ".join(f"'{t}'" for t in TOPICS) + "]"
    procs = []
    try:
        rec = subprocess.Popen([sys.executable, "-m", "deform_sim_ros.nodes.recorder", "--ros-args",
                                "-p", f"output:={bag}", "-p", f"topics:={topics}"]
                               + (["-p", f"queue_depth:={a.queue_depth}"] if a.queue_depth else []),
                               stdout=open(rec_log, "w"), stderr=subprocess.STDOUT, env=env,
                               start_new_session=True)
        procs.append(rec)
        wait_for(rec_log, "recording to", rec, 60)
        spec = {"seconds": a.seconds, "rate_hz": a.rate_hz, "mesh_hz": a.mesh_hz,
                "mesh_points": a.mesh_points, "pub_depth": a.pub_depth}
        pub = subprocess.Popen([sys.executable, str(work / "pub.py"), json.dumps(spec)],
                               stdout=open(pub_log, "w"), stderr=subprocess.STDOUT, env=env,
                               start_new_session=True)
        procs.append(pub)
        wait_for(pub_log, "start", pub, 90)
        c0, p0, w0 = cpu_ticks(rec.pid), cpu_ticks(pub.pid), time.monotonic()
        done = wait_for(pub_log, "done ", pub, a.seconds + 60)
        c1, p1, w1 = cpu_ticks(rec.pid), cpu_ticks(pub.pid), time.monotonic()
        result = json.loads(done.split("done ", 1)[1])
        time.sleep(1.5)  # let the last messages arrive
        os.killpg(rec.pid, signal.SIGINT)
        rc = rec.wait(timeout=60)
        if rc != 0:
            raise SystemExit(f"bench: recorder exited {rc}:\n{rec_log.read_text()}")
    finally:
        for p in procs:
            if p.poll() is None:
                os.killpg(p.pid, signal.SIGKILL)
                p.wait()

    sys.path.insert(0, str(REPO))
    from deform_sim_ros.bag import BagReader

    reader = BagReader(bag)
    md = reader.metadata
    hz = os.sysconf("SC_CLK_TCK")
    wall = w1 - w0
    written = {t.name: t.message_count for t in md.topics}
    print(f"recorder benchmark: {a.seconds:.0f} s at {a.rate_hz:.0f} Hz pose+wrench, "
          f"{a.mesh_hz:.0f} Hz mesh of {a.mesh_points} points ({os.cpu_count()} CPUs)")
    print(f"{'topic':<20}{'published':>12}{'written':>12}{'dropped':>10}")
    for t in TOPICS:
        s, w = result["sent"][t], written.get(t, 0)
        print(f"{t:<20}{s:>12}{w:>12}{s - w:>10}")
    total_s, total_w = sum(result["sent"].values()), sum(written.values())
    print(f"{'total':<20}{total_s:>12}{total_w:>12}{total_s - total_w:>10}")
    print(f"recorder CPU: {100.0 * (c1 - c0) / hz / wall:.1f} % of one core over {wall:.1f} s "
          f"(publisher: {100.0 * (p1 - p0) / hz / wall:.1f} %)")
    size = md.bag_size
    print(f"bag: {size / 2**20:.1f} MiB in {len(reader.files)} file(s), "
          f"{md.duration_ns / 1e9:.1f} s, {bag}{'' if a.keep else ' (deleted)'}")
    if not a.keep:
        import shutil

        shutil.rmtree(work, ignore_errors=True)
    return 0 if total_s == total_w else 1


if __name__ == "__main__":
    sys.exit(main())
