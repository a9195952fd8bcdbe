#!/usr/bin/env python3
"""The closed haptic loop through an emulated network: what the hand feels, per controller.

    .venv/bin/python scripts/bench_teleop.py --delay-ms D [--jitter 0.2] [--loss 0.01] \\
        [--controller mmt|tdpa_er|tdpa|none] [--no-passivity] [--scene sphere_fem|flag] \\
        [--motion press|stroke|push_flag] [--seconds 8] [--network-at device|sim] --json FILE
    .venv/bin/python scripts/bench_teleop.py --delay-ms 0,10,50,100,200 --plot PNG --json FILE   # sweep, on and off
    .venv/bin/python scripts/bench_teleop.py --zwidth --json FILE --plot PNG          # Z-width (ROS-free loop)

``--controller`` (default ``mmt``, the shipped configuration, on closed bodies; ``tdpa_er`` on a
flag, whose contact has no surface or depth to model; docs/teleop.md compares them):
``mmt`` puts probe_node beside the device with the mediated local model (``local_model_type:
mediated``) and the network towards sim_node, the device's controller ``tdpa_er``; ``tdpa_er``
and ``tdpa`` keep the network between the device and probe_node (tracking local model beside
sim_node) with that controller at the device; ``none`` (= ``--no-passivity``): the same without
a controller (the observer still runs).

``--network-at sim`` puts the network between probe_node — beside the device, rendering the local
model at every device pose — and sim_node (three lines: probe/pose out, probe/wrench and
probe/local_model back) instead of between the device and probe_node.

Starts sim_node, probe_node, one ``channel`` (two lines: the device's ``dev/operator/pose`` →
``operator/pose`` and ``operator/force_feedback`` → ``dev/operator/force_feedback``, each with a
one-way delay D, a jitter of ``jitter``·D (standard deviation) and ``loss``) and the closed-loop
``virtual_device`` (its topics remapped to the ``dev/`` side, passivity controller on unless
``--no-passivity``). This process records the device's poses as they leave it.

Written to ``--json``:
- ``delay_ms``, ``controller``, ``passivity``, ``network_at``;
- the feel, from the device's own trace against the body's quasi-static force computed from the
  core once per run (deform_sim_ros.bench.feel: its docstring defines each): ``ripple_rel``,
  ``max_step_n``, ``transparency_rel``, ``pop_through_s``, ``energy_min_j`` (the observer's
  minimum over the trace);
- ``poses_sent`` (the device's ticks), ``poses_relayed`` (poses the channel released on the pose
  line, from its counters: the device's, or probe_node's with the network at the sim),
  ``poses_lost`` (the difference: DDS, the start and the channel's loss), ``start_lost_s``
  (stamp of the first relayed pose this process saw minus the first sent one);
  ``valid``: the start was not lost (``start_lost_s`` ≤ the delay + 3 jitter + ``START_SLACK_S``)
  and no more was lost than the channel's ``loss`` + ``LOSS_SLACK``; an invalid run is never stable;
- ``vel_rms_mps``: RMS of the device velocity minus its 100 ms moving average over the last 2 s
  (the scripted motion is smooth and slow; what remains is oscillation), from virtual_device's
  own trace (``trace_file``: every 1 kHz tick, none lost on the way; ``velocity_from`` says so);
- ``stable``: valid, and feel.stable (bounded energy injection, ripple, force steps), and
  vel_rms_mps below ``STABLE_VEL_RMS`` (2 cm/s: a hand feels a 0.3 mm tremor at ~10 Hz as a
  buzz; the unstable loops measured here shake it at ~1 m/s);
- ``peak_force_n``: the largest feedback the device received.

Every process runs with ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST and one ROS_DOMAIN_ID (the
caller's, else 150–199 by pid).
"""
from __future__ import annotations

import argparse
import json
import os
import re
import signal
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
STABLE_VEL_RMS = 0.02       # m/s
START_SLACK_S = 0.05        # s: the first relayed pose may come this much after the first sent (+ the delay)
LOSS_SLACK = 0.05           # poses lost beyond the channel's loss probability: the run is invalid
CONTROLLERS = ("mmt", "tdpa_er", "tdpa", "none")
_CURVES: dict = {}


def curves_for(scene: str):
    """The scene's quasi-static force curves (deform_sim_ros.bench.feel.sphere_curves), computed
    from the core once per process and scene."""
    if scene not in _CURVES:
        from deform_sim_ros.bench.feel import sphere_curves
        _CURVES[scene] = sphere_curves(scene)
    return _CURVES[scene]


def _env():
    env = dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST", PYTHONUNBUFFERED="1",
               PYTHONPATH=str(REPO))
    env.setdefault("ROS_DOMAIN_ID", str(150 + os.getpid() % 50))
    env.pop("ROS_STATIC_PEERS", None)
    os.environ.update(ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST", ROS_DOMAIN_ID=env["ROS_DOMAIN_ID"])
    return env


def _start(name, args, env, log_dir):
    out = open(log_dir / f"{name}.log", "w")
    return subprocess.Popen([sys.executable, "-m", f"deform_sim_ros.nodes.{name}", "--ros-args", *args],
                            stdout=out, stderr=subprocess.STDOUT, env=env, start_new_session=True)


def _stop(p, timeout=10.0):
    if p.poll() is None:
        os.killpg(p.pid, signal.SIGINT)
        try:
            p.wait(timeout)
        except subprocess.TimeoutExpired:
            os.killpg(p.pid, signal.SIGKILL)
            p.wait()


def run(delay_ms: float, passivity: bool, jitter: float, loss: float, scene: str, motion: str,
        seconds: float, trace: Path | None = None, network_at: str | None = None, controller: str | None = None) -> dict:
    """One session; ``controller`` one of :data:`CONTROLLERS` (None: ``tdpa_er`` with
    ``passivity``, else ``none``; ``network_at`` None: where ``controller`` puts it)."""
    import rclpy
    from geometry_msgs.msg import PoseStamped, WrenchStamped
    from rclpy.qos import QoSProfile

    if controller is None:
        controller = "tdpa_er" if passivity else "none"
    if controller not in CONTROLLERS:
        raise ValueError(f"controller: got {controller!r}; allowed: one of {', '.join(CONTROLLERS)}")
    mediated = controller == "mmt"
    network_at = network_at or ("sim" if mediated else "device")
    dev_controller = "tdpa_er" if mediated else controller
    passivity = dev_controller != "none"
    env = _env()
    log_dir = Path(tempfile.mkdtemp(prefix="bench_teleop_"))
    trace = trace or log_dir / "trace.npz"     # the device's own samples: the velocity comes from them
    rclpy.init()
    node = rclpy.create_node("bench_teleop")
    poses, forces, relayed, lock = [], [], [], threading.Lock()

    def stamp_of(m):
        return m.header.stamp.sec + 1e-9 * m.header.stamp.nanosec

    def on_pose(m):
        with lock:
            poses.append((stamp_of(m), m.pose.position.x, m.pose.position.y, m.pose.position.z))

    def on_relayed(m):
        with lock:
            relayed.append(stamp_of(m))

    def on_force(m):
        with lock:
            forces.append(float(np.linalg.norm([m.wrench.force.x, m.wrench.force.y, m.wrench.force.z])))
    dev_ns = "dev/" if network_at == "device" else ""
    node.create_subscription(PoseStamped, f"{dev_ns}operator/pose", on_pose, QoSProfile(depth=1000))
    node.create_subscription(PoseStamped, "operator/pose" if network_at == "device" else "probe/pose", on_relayed,
                             QoSProfile(depth=1000))
    node.create_subscription(WrenchStamped, f"{dev_ns}operator/force_feedback", on_force, QoSProfile(depth=1000))
    spin = threading.Thread(target=rclpy.spin, args=(node,), daemon=True)
    spin.start()
    curves = curves_for(scene) if not scene.startswith("flag") else None   # computed while the nodes start
    procs = []
    try:
        procs.append(_start("sim_node", ["--params-file", str(REPO / "config/sim_node.yaml"), "-p", f"scene:={scene}",
                                         "-p", "mesh_rate_hz:=0.0"], env, log_dir))
        d = float(delay_ms)
        if network_at == "device":              # device | network | probe_node, sim_node
            procs.append(_start("probe_node", ["--params-file", str(REPO / "config/probe.yaml"),
                                               "-p", "local_model_type:=tracking"], env, log_dir))
            lines = ["-p", "inputs:=[dev/operator/pose,operator/force_feedback]",
                     "-p", "outputs:=[operator/pose,dev/operator/force_feedback]",
                     "-p", "types:=[geometry_msgs/msg/PoseStamped,geometry_msgs/msg/WrenchStamped]"]
        else:                                    # device, probe_node (local model) | network | sim_node
            procs.append(_start("probe_node", ["--params-file", str(REPO / "config/probe.yaml"),
                                               "-p", f"local_model_type:={'mediated' if mediated else 'tracking'}",
                                               "-r", "probe/pose:=op/probe/pose", "-r", "probe/wrench:=op/probe/wrench",
                                               "-r", "probe/local_model:=op/probe/local_model"], env, log_dir))
            lines = ["-p", "inputs:=[op/probe/pose,probe/wrench,probe/local_model]",
                     "-p", "outputs:=[probe/pose,op/probe/wrench,op/probe/local_model]",
                     "-p", "types:=[geometry_msgs/msg/PoseStamped,geometry_msgs/msg/WrenchStamped,"
                           "std_msgs/msg/Float64MultiArray]"]
        procs.append(_start("channel", [*lines, "-p", f"delay_ms:={d}", "-p", f"jitter_ms:={jitter * d}",
                                        "-p", f"loss:={loss}", "-p", "report_s:=0.5"], env, log_dir))
        t_end = time.monotonic() + 120           # sim_node loads its scene and compiles; discovery
        while time.monotonic() < t_end and not (node.count_publishers("probe/wrench") >= 1
                                                and node.count_publishers("probe/local_model") >= 1
                                                and node.count_publishers(f"{dev_ns}operator/force_feedback") >= 1):
            time.sleep(0.1)
        time.sleep(1.0)
        dev = _start("virtual_device", [
            "--params-file", str(REPO / "config/virtual_device.yaml"), "-p", f"scene:={scene}",
            "-p", f"motion:={motion}", "-p", "period:=4.0", "-p", f"duration_s:={seconds}",
            "-p", f"passivity:={'true' if passivity else 'false'}",
            *(["-p", f"controller:={dev_controller}"] if passivity else []),
            "-p", f"trace_file:={trace}",
            *(["-r", "operator/pose:=dev/operator/pose", "-r", "operator/force_feedback:=dev/operator/force_feedback"]
              if network_at == "device" else [])],
            env, log_dir)
        procs.append(dev)
        dev.wait(timeout=seconds + 120)
        time.sleep(2 * d * 1e-3 + 1.2)         # the last poses still on the line; the channel's last report
    finally:
        for p in reversed(procs):
            _stop(p)
        node.destroy_node()
        rclpy.try_shutdown()
    with lock:
        arr = np.array(poses)
        peak = max(forces) if forces else 0.0
        rel = np.array(relayed)
    vel_rms = float("nan")
    source = "poses received here"
    tr = None
    cols = None
    if trace is not None and Path(trace).is_file():      # the device's own samples: none lost
        z = np.load(trace)
        cols = list(z["columns"])
        tr = z["trace"]
        tr = tr[np.all(np.isfinite(tr), axis=1)]
        arr = np.c_[tr[:, cols.index("t")], tr[:, [cols.index(c) for c in ("x", "y", "z")]]]
        source = "the device's trace"
    if len(arr) > 3000:
        t, x = arr[:, 0], arr[:, 1:]
        # device samples are 1 ms apart at the source: velocity by sample index, not receive time
        v = np.diff(x, axis=0) * 1000.0
        k = 100
        kern = np.ones(k) / k
        smooth = np.stack([np.convolve(v[:, i], kern, mode="same") for i in range(3)], axis=1)
        tail = slice(max(len(v) - 2000, k), len(v) - k)
        vel_rms = float(np.sqrt(np.mean(np.sum((v[tail] - smooth[tail]) ** 2, axis=1))))
    sent = int(len(tr)) if tr is not None else int(len(poses))
    with lock:
        sent_stamps = np.array([p[0] for p in poses])
    start_lost = (float(rel.min() - sent_stamps.min()) if len(rel) and len(sent_stamps) else float("inf"))
    # relayed: the channel's own count for the pose line (this process's subscriptions drop
    # messages when the machine is overloaded; the channel's counters do not)
    pose_line = "dev/operator/pose" if network_at == "device" else "op/probe/pose"
    reports = re.findall(re.escape(pose_line) + r": offered (\d+), lost (\d+), released (\d+)",
                         (log_dir / "channel.log").read_text())
    n_relayed = int(reports[-1][2]) if reports else int(len(rel))
    lost = sent - n_relayed
    # (< 0: this process missed the device's first poses; the loss count below still judges)
    valid = bool(max(start_lost, 0.0) <= d * 1e-3 * (1 + 3 * jitter) + START_SLACK_S and sent > 0
                 and lost <= (loss + LOSS_SLACK) * sent)
    out = {"delay_ms": delay_ms, "controller": controller, "passivity": passivity, "network_at": network_at,
           "jitter": jitter, "loss": loss, "scene": scene, "motion": motion}
    if tr is not None and curves is not None:
        from deform_sim_ros.bench.feel import stable as feel_stable
        from deform_sim_ros.bench.feel import trace_feel
        from deform_sim_ros.core import load_scene
        body = load_scene(scene).body
        fe = trace_feel(tr, cols, tuple(body.center), float(body.radius) * float(getattr(body, "scale", 1.0) or 1.0),
                        float(load_scene(scene).contact.probe_radius), curves, f_max=3.3)
        out.update(fe.as_dict())
        feel_ok = feel_stable(fe, valid)
    else:
        e = tr[:, cols.index("energy_j")] if tr is not None else np.array([np.nan])
        out["energy_min_j"] = float(min(np.nanmin(e), 0.0)) if np.isfinite(e).any() else None
        feel_ok = valid
    out.update({"poses_sent": sent, "poses_relayed": n_relayed, "poses_lost": lost,
                "start_lost_s": start_lost if np.isfinite(start_lost) else None, "valid": valid,
                "vel_rms_mps": vel_rms, "stable": bool(feel_ok and vel_rms < STABLE_VEL_RMS), "peak_force_n": peak,
                "poses": int(len(arr)), "velocity_from": source, "logs": str(log_dir),
                "trace": str(trace) if trace else None})
    return out


ZW_YOUNG = (4.0e3, 4.0e4, 4.0e5, 4.0e6)      # Pa: sphere_fem's Young's modulus, 4 kPa – 4 MPa
ZW_DAMPING = (0.05, 5.0)                     # N·s/m: the device's viscous damping (0.05: virtual_device's)
ZW_DELAYS = (0.0, 10.0, 100.0)               # ms one way


def _zwidth_point(args):
    """One Z-width point (ROS-free loop, deform_sim_ros.bench.teleop_loop): a 1.8 s press (the
    1.2 s descent and 0.6 s of hold at a 4 s period) on sphere_fem with Young's modulus E, the device's
    damping b, one-way delay D, controller on (tdpa_er) or off; the shipped layout (mediated
    model beside the device). Stable: feel.stable (energy, ripple, steps) and the velocity RMS
    about its 100 ms mean below STABLE_VEL_RMS over the hold."""
    young, damping, delay, on, seconds = args
    from dataclasses import replace

    from deform_sim_ros.bench.feel import measure, sphere_depth, stable
    from deform_sim_ros.bench.teleop_loop import LoopConfig, run_loop
    from deform_sim_ros.core.haptic_device import DeviceParams
    from deform_sim_ros.core.scene import resolve_scene_path, scene_from_dict, yaml_load
    from deform_sim_ros.core.simulation import Simulation

    d = yaml_load(resolve_scene_path("sphere_fem").read_text())
    d["model"]["young"] = float(young)
    sim = _zwidth_point.sims.get(young) if hasattr(_zwidth_point, "sims") else None
    if sim is None:
        _zwidth_point.sims = {young: Simulation(scene_from_dict(d))}
        sim = _zwidth_point.sims[young]
    cfg = LoopConfig(scene=sim.scene, motion="press", seconds=seconds, delay_ms=delay,
                     controller="tdpa_er" if on else "none", network_at="sim",
                     device=replace(DeviceParams(), viscous_n_s_per_m=float(damping)))
    out = run_loop(cfg, sim=sim)
    tr, m = out["trace"], out["motion"]
    depth = sphere_depth(tr[:, 4:7], m.center, m.radius, m.probe_radius)
    fe = measure(tr[:, 0], tr[:, 13:16], depth, sphere_depth(tr[:, 1:4], m.center, m.radius, m.probe_radius),
                 np.zeros(len(tr)), tr[:, 16], f_max=3.3)
    hold = (tr[:, 0] > 1.3) & (tr[:, 0] < seconds)
    v = np.diff(tr[:, 4:7], axis=0) * 1000.0
    k = 100
    sm = np.stack([np.convolve(v[:, i], np.ones(k) / k, mode="same") for i in range(3)], axis=1)
    hv = hold[1:] & (np.arange(len(v)) < len(v) - k)
    vel_rms = float(np.sqrt(np.mean(np.sum((v[hv] - sm[hv]) ** 2, axis=1))))
    f_hold = float(np.mean(np.linalg.norm(tr[hold, 13:16], axis=1)))
    d_hold = float(np.mean(depth[hold]))
    return {"young_pa": young, "device_damping_n_s_per_m": damping, "delay_ms": delay, "controller": on,
            "stable": bool(stable(fe) and vel_rms < STABLE_VEL_RMS), "ripple_rel": fe.ripple_rel,
            "max_step_n": fe.max_step_n, "energy_min_j": fe.energy_min_j, "vel_rms_mps": vel_rms,
            "hold_force_n": f_hold, "hold_depth_m": d_hold,
            # F ∝ δ^1.5 (Hertz; sphere_fem's curve): dF/dδ = 1.5 F/δ at the hold
            "stiffness_n_per_mm": 1.5 * f_hold / d_hold * 1e-3 if d_hold > 0 else None}


def zwidth(json_out: Path | None, plot_out: Path | None, young=ZW_YOUNG, damping=ZW_DAMPING, delays=ZW_DELAYS,
           seconds=1.8, workers: int = 2) -> list:
    """The Z-width sweep (Colgate & Brown 1994): every (E, b, D, on/off), ``workers`` processes,
    one per Young's modulus at a time (each builds its simulation once)."""
    import multiprocessing as mp
    pts = [(e, b, d, on, seconds) for e in sorted(young, reverse=True) for b in damping for d in delays
           for on in (True, False)]                 # the stiffest (slowest: substeps) first
    with mp.get_context("fork").Pool(workers, maxtasksperchild=None) as pool:
        res = []
        for r in pool.imap(_zwidth_point, pts, chunksize=len(damping) * len(delays) * 2):
            res.append(r)
            print(json.dumps(r), flush=True)
    if json_out:
        Path(json_out).write_text(json.dumps(res, indent=1) + "\n")
    if plot_out:
        zwidth_plot(res, Path(plot_out))
    return res


def zwidth_plot(res: list, out: Path) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    delays = sorted({r["delay_ms"] for r in res})
    damp = sorted({r["device_damping_n_s_per_m"] for r in res})
    young = sorted({r["young_pa"] for r in res})
    kk = {}                                   # rendered stiffness per E: from its stable runs at 0 ms
    for e in young:
        ks = [r["stiffness_n_per_mm"] for r in res if r["young_pa"] == e and r["stable"] and r["delay_ms"] == 0
              and r["stiffness_n_per_mm"]]
        kk[e] = float(np.median(ks)) if ks else None
    fig, axes = plt.subplots(1, len(delays), figsize=(4.4 * len(delays), 3.8), sharey=True, squeeze=False)
    yb = {b: i for i, b in enumerate(damp)}
    for j, d in enumerate(delays):
        ax = axes[0, j]
        for on, dx, col in ((True, -0.1, "C0"), (False, 0.1, "C3")):
            for r in res:
                if r["delay_ms"] != d or r["controller"] != on:
                    continue
                x = young.index(r["young_pa"]) + dx
                y = yb[r["device_damping_n_s_per_m"]]
                ax.scatter([x], [y], marker="o" if r["stable"] else "x", s=60, color=col,
                           facecolors=col if r["stable"] else None)
        ax.set_xticks(range(len(young)))
        ax.set_xticklabels([f"{e / 1e3:g} kPa\n{kk[e]:.2g} N/mm" if kk[e] else f"{e / 1e3:g} kPa" for e in young],
                           fontsize=7)
        ax.set_yticks(range(len(damp)))
        ax.set_yticklabels([f"{b:g}" for b in damp])
        ax.set_title(f"one-way delay {d:g} ms", fontsize=9)
        ax.set_xlabel("Young's modulus / rendered stiffness at the hold")
        ax.grid(alpha=0.3)
    axes[0, 0].set_ylabel("device damping b (N·s/m)")
    axes[0, 0].scatter([], [], marker="o", color="C0", label="tdpa_er on: stable")
    axes[0, 0].scatter([], [], marker="x", color="C0", label="tdpa_er on: unstable")
    axes[0, 0].scatter([], [], marker="o", color="C3", label="off: stable")
    axes[0, 0].scatter([], [], marker="x", color="C3", label="off: unstable")
    h, l = axes[0, 0].get_legend_handles_labels()
    fig.legend(h, l, fontsize=7, loc="lower center", ncol=4)
    fig.suptitle("Z-width, sphere_fem pressed by the hand model (k_h 200 N/m, b_h 4 N·s/m), mediated model "
                 "beside the device (ROS-free loop)", fontsize=9)
    fig.tight_layout(rect=(0, 0.07, 1, 1))
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=90)
    print(f"wrote {out}")


def plot(results: list, out: Path) -> None:
    """Force at the device and the observer's energy over time, with and without the controller,
    one column per delay (from the runs' traces)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    delays = sorted({r["delay_ms"] for r in results})
    fig, axes = plt.subplots(2, len(delays), figsize=(4.2 * len(delays), 5.6), sharex=True, squeeze=False)
    for j, d in enumerate(delays):
        for r in results:
            if r["delay_ms"] != d or not r.get("trace"):
                continue
            z = np.load(r["trace"])
            cols = list(z["columns"])
            tr = z["trace"]
            t = tr[:, cols.index("t")]
            f = np.linalg.norm(tr[:, [cols.index(c) for c in ("fb_x", "fb_y", "fb_z")]], axis=1)
            e = tr[:, cols.index("energy_j")]
            lab = ("passivity on" if r["passivity"] else "off") + (" (stable)" if r["stable"] else " (UNSTABLE)")
            style = dict(lw=0.8, color="C0" if r["passivity"] else "C3")
            axes[0, j].plot(t, f, label=lab, **style)
            axes[1, j].plot(t, e, **style)
        axes[0, j].set_title(f"one-way delay {d:g} ms")
        axes[0, j].legend(fontsize=7, loc="upper right")
        axes[1, j].set_xlabel("t (s)")
    axes[0, 0].set_ylabel("|feedback| at the device (N)")
    axes[1, 0].set_ylabel("observer energy E (J)")
    fig.suptitle(f"closed loop through the channel (network at the {results[0]['network_at']} side of probe_node): "
                 f"{results[0]['scene']}, {results[0]['motion']}, "
                 f"jitter {results[0]['jitter']:.0%} of the delay, loss {results[0]['loss']:.0%}", fontsize=9)
    fig.tight_layout()
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=90)
    print(f"wrote {out}")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--zwidth", action="store_true",
                    help="the Z-width sweep (ROS-free loop): Young's modulus × device damping × 0/10/100 ms, "
                         "controller on and off; --json and --plot")
    ap.add_argument("--workers", type=int, default=2, help="--zwidth: processes")
    ap.add_argument("--delay-ms", default=None,
                    help="one-way delay of each line, ms (comma-separated for a sweep, with --plot)")
    ap.add_argument("--jitter", type=float, default=0.2, help="jitter standard deviation / delay (default 0.2)")
    ap.add_argument("--loss", type=float, default=0.01, help="loss probability per message (default 0.01)")
    ap.add_argument("--no-passivity", action="store_true", help="= --controller none")
    ap.add_argument("--controller", default=None, choices=CONTROLLERS,
                    help="mmt (default: the mediated model beside the device, network towards sim_node, tdpa_er "
                         "at the device), tdpa_er, tdpa, none (network between the device and probe_node)")
    ap.add_argument("--scene", default="sphere_fem")
    ap.add_argument("--motion", default=None, choices=("press", "stroke", "push_flag"),
                    help="default: press on a sphere, push_flag on a flag")
    ap.add_argument("--seconds", type=float, default=8.0)
    ap.add_argument("--network-at", default=None, choices=("device", "sim"),
                    help="where the network sits: between the device and probe_node (default), or between "
                         "probe_node, beside the device with its local model, and sim_node")
    ap.add_argument("--json", default=None, help="write the result here (a list with --plot)")
    ap.add_argument("--plot", type=Path, default=None,
                    help="run every delay with and without the controller, keep the traces and plot force "
                         "and energy to this PNG")
    a = ap.parse_args(argv)
    if a.zwidth:
        zwidth(a.json, a.plot, workers=a.workers)
        return
    if a.delay_ms is None:
        ap.error("--delay-ms is required (or --zwidth)")
    motion = a.motion or ("push_flag" if a.scene.startswith("flag") else "press")
    # the mediated model is a closed body's (a surface and a depth); a cloth has neither
    default_ctl = "tdpa_er" if a.scene.startswith("flag") else "mmt"
    delays = [float(x) for x in str(a.delay_ms).split(",")]
    if a.plot is None:
        if len(delays) != 1:
            ap.error("--delay-ms: one value without --plot")
        ctl = "none" if a.no_passivity else (a.controller or default_ctl)
        r = run(delays[0], ctl != "none", a.jitter, a.loss, a.scene, motion, a.seconds,
                network_at=a.network_at, controller=ctl)
        print(json.dumps(r, indent=1))
        if a.json:
            Path(a.json).write_text(json.dumps(r, indent=1) + "\n")
        return
    trace_dir = Path(tempfile.mkdtemp(prefix="bench_teleop_traces_"))
    results = []
    for d in delays:
        for on in (True, False):
            ctl = (a.controller or default_ctl) if on else "none"
            r = run(d, on, a.jitter, a.loss, a.scene, motion, a.seconds,
                    trace=trace_dir / f"{a.scene}_{d:g}ms_{'on' if on else 'off'}.npz", network_at=a.network_at,
                    controller=ctl)
            print(json.dumps({k: v for k, v in r.items() if k not in ("logs",)}), flush=True)
            results.append(r)
    plot(results, a.plot)
    if a.json:
        Path(a.json).write_text(json.dumps(results, indent=1) + "\n")


if __name__ == "__main__":
    main()
