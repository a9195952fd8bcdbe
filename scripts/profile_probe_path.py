#!/usr/bin/env python3
"""Where probe_node's latency goes: the cost of its callbacks beside a bare echo's, in one process.

    .venv/bin/python scripts/profile_probe_path.py [--poses 20000] [--profile]

Builds a real ProbeNode (rclpy, default parameters, its publishers without subscribers) and
feeds its callbacks directly — no DDS, no scheduler — so the figures are the CPU each message
costs on the executor thread, the part of the pose → feedback latency that probe_node adds to
any round trip: per pose the operator-pose callback (decode, guard, mapping, re-acquisition,
local-model render, shaping, encode, the feedback publish and the probe/pose publish), per
physics tick the local-model and wrench callbacks (each delays a pose that arrives during it).
Beside each pose, interleaved, the echo of scripts/bench_ros.py (decode, encode, one publish):
the floor. Prints medians and p99 (µs) and the ratio; ``--profile`` adds cProfile's top rows.
A local model in contact (2 mm deep, 0.5 N) is kept fresh, so the render path runs on every pose.
"""
from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--poses", type=int, default=20000)
    ap.add_argument("--profile", action="store_true")
    a = ap.parse_args(argv)
    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    import rclpy
    from geometry_msgs.msg import WrenchStamped
    from rclpy.serialization import serialize_message
    from std_msgs.msg import Float64MultiArray, MultiArrayDimension

    rclpy.init()
    from deform_sim_ros.nodes.probe_node import ProbeNode
    from deform_sim_ros.ros import cdr, qos
    from deform_sim_ros.ros.local_model import LOCAL_MODEL_FIELDS

    node = ProbeNode()
    enc = cdr.pose_stamped_encoder("device")
    lm = Float64MultiArray()
    lm.layout.dim = [MultiArrayDimension(label=",".join(LOCAL_MODEL_FIELDS), size=14, stride=14)]
    lm.data = [0.0, 0.0, 1.0, 0.0, 0.0, 0.108, 0.0, 0.0, 0.5, 0.0, 0.0, 1.0, 0.002, 0.5]
    lm_buf = cdr.Float64ArrayEncoder(",".join(LOCAL_MODEL_FIELDS), 14).encode(lm.data)
    w = WrenchStamped()
    w.header.frame_id = "world"
    w.wrench.force.z = 0.5
    w_buf = serialize_message(w)
    echo_pub = node.create_publisher(WrenchStamped, "/bench/profile_echo_out", qos.HAPTIC_PUB)
    echo_enc = cdr.wrench_stamped_encoder("device")

    def echo(buf):
        sec, nsec, _fid, v = cdr.decode_stamped_vector(buf, 7)
        echo_pub.publish(echo_enc.encode((sec, nsec), (v[0], v[1], v[2], 0.0, 0.0, 0.0)))

    t0 = time.time_ns()
    bufs = [enc.encode(divmod(t0 + k * 1_000_000, 1_000_000_000), (0.0, 0.0, 0.108 - 1e-7 * (k % 100), 0.0, 0.0, 0.0,
                                                                     1.0)) for k in range(a.poses)]
    costs = {"pose": [], "echo": [], "local_model": [], "wrench": []}
    pc = time.perf_counter
    for k, b in enumerate(bufs):
        t = pc()
        node._on_local_model(lm_buf)          # the model stays fresh: the render path runs
        t1 = pc()
        node._on_wrench(w_buf)
        t2 = pc()
        if k % 2:
            node._on_operator_pose(b)
            t3 = pc()
            echo(b)
            t4 = pc()
            costs["pose"].append(t3 - t2)
            costs["echo"].append(t4 - t3)
        else:
            echo(b)
            t3 = pc()
            node._on_operator_pose(b)
            t4 = pc()
            costs["echo"].append(t3 - t2)
            costs["pose"].append(t4 - t3)
        costs["local_model"].append(t1 - t)
        costs["wrench"].append(t2 - t1)
    skip = a.poses // 10                       # warm-up
    print(f"probe_node callbacks beside a bare echo, {a.poses - skip} poses, load average "
          f"{' '.join(f'{x:.2f}' for x in os.getloadavg())} ({os.cpu_count()} CPUs); µs per message")
    print(f"{'callback':<26}{'p50':>8}{'p99':>9}")
    med = {}
    for name, label in (("pose", "operator pose (feedback)"), ("echo", "bare echo"),
                        ("local_model", "probe/local_model"), ("wrench", "probe/wrench")):
        c = np.array(costs[name][skip:]) * 1e6
        med[name] = float(np.median(c))
        print(f"{label:<26}{med[name]:>8.1f}{np.percentile(c, 99):>9.1f}")
    print(f"pose / echo at p50: {med['pose'] / med['echo']:.2f}; per physics tick (model + wrench): "
          f"{med['local_model'] + med['wrench']:.1f} µs")
    if a.profile:
        import cProfile
        import pstats

        def run():
            for b in bufs:
                node._on_local_model(lm_buf)
                node._on_operator_pose(b)
        prof = cProfile.Profile()
        prof.runcall(run)
        pstats.Stats(prof).sort_stats("tottime").print_stats(15)
    node.destroy_node()
    rclpy.try_shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main())
