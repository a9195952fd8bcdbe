"""``deform-sim``: the shipped scenes without a ROS graph.

    deform-sim run SCENE [--seconds S] [--dt DT] [--integrator NAME] [--out FILE.npz] [--png DIR] [--profile]
    deform-sim export-brep --level N DIR
    deform-sim fuzz-contact --scene S --paths N --seed K [--max-leg-s T] [--kinds push,graze,...]
    deform-sim bench ...                 (speed/accuracy study, see ``deform-sim bench -h``)
    deform-sim bag info|repair|resim BAG (rosbag2 bags, see ``deform-sim bag -h``)
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np


def _cmd_run(args) -> int:
    from .core import Simulation, SimulationDiverged, load_scene
    from .core.scene import METHODS

    scene = load_scene(args.scene)
    if args.dt is not None or args.integrator is not None:
        scene = scene.with_integrator(dt=args.dt, method=args.integrator)
    sim = Simulation(scene)
    for w in sim.warnings:
        print(f"warning: {w}", file=sys.stderr)
    n_steps = int(round(args.seconds / sim.dt))
    every = max(1, int(round(1.0 / (args.fps * sim.dt))))
    n_png = 5
    png_steps = set(np.linspace(0, n_steps, n_png).round().astype(int).tolist()) if args.png else set()
    t_frames, pos, energy = [], [], []
    snaps, snap_t = [], []
    step_us = []
    status = "ok"

    def record(k):
        if k % every == 0 or k == n_steps:
            t_frames.append(sim.time)
            pos.append(np.array(sim.positions, dtype=np.float32 if args.float32 else np.float64))
            energy.append(sim.energy())
        if k in png_steps:
            snaps.append(np.array(sim.positions))
            snap_t.append(sim.time)

    record(0)
    try:
        for k in range(1, n_steps + 1):
            if args.profile:
                t0 = time.perf_counter_ns()
                sim.step(1)
                step_us.append((time.perf_counter_ns() - t0) / 1e3)
            else:
                sim.step(1)
            record(k)
    except SimulationDiverged as exc:
        status = str(exc)
        print(f"error: {exc}", file=sys.stderr)
    print(f"scene={scene.name} integrator={sim.method} dt={sim.dt:g}s substeps={sim.substeps} steps={sim.steps} "
          f"t={sim.time:.4f}s vertices={len(sim.positions)} faces={len(sim.faces)} energy={sim.energy():.6g}J "
          f"max_displacement={sim.max_displacement():.6g}m stability_margin={sim.stability_margin():.3f}")
    if args.out:
        out = Path(args.out)
        out.parent.mkdir(parents=True, exist_ok=True)
        np.savez_compressed(out, t=np.array(t_frames), positions=np.stack(pos), energy=np.array(energy),
                            faces=np.array(sim.faces), rest=np.array(sim.rest_positions), pinned=sim.pinned,
                            dt=sim.dt, method=sim.method, scene=scene.name)
        print(f"wrote {out} ({len(t_frames)} frames)")
    if args.png and snaps:
        from .viz import snapshot_strip
        lines = None
        if scene.pole is not None:
            z = sim.rest_positions[:, 2]
            lines = [[[*scene.pole.axis_xy, z.min() - 0.2], [*scene.pole.axis_xy, z.max() + 0.05]]]
        path = snapshot_strip(snaps, np.asarray(sim.faces), snap_t, np.asarray(sim.rest_positions),
                              f"{scene.name}: {sim.method}, dt={sim.dt:g} s", Path(args.png) / f"{scene.name}.png",
                              pinned=sim.pinned, colour_by_displacement=scene.body.shape != "grid",
                              view=(15, -75) if scene.body.shape == "grid" else (35, -60), extra_lines=lines)
        print(f"wrote {path}")
    if args.profile and step_us:
        print(f"step_us_median={float(np.median(step_us)):.3f}")
    return 0 if status == "ok" else 3


def _cmd_export_brep(args) -> int:
    from .core.icosphere import icosphere
    from .core.topology import export_brep

    v, f = icosphere(args.level, args.radius)
    for p in export_brep(v, f, args.dir):
        print(f"wrote {p}")
    return 0


def _cmd_fuzz_contact(args) -> int:
    """Seeded tool paths against a body (bench/fuzz_contact.py); prints one line per path and
    the counts. Exit status 1 when any path broke the property (0 SimulationDiverged, force
    ≤ 1.5× the full press, closed bodies back within 1 mm of rest 3 s after)."""
    import math

    from .bench import fuzz_contact as fc
    from .core import load_scene

    kinds = tuple(k.strip() for k in args.kinds.split(",")) if args.kinds else fc.KINDS
    bad = [k for k in kinds if k not in fc.KINDS]
    if bad:
        print(f"error: --kinds: got {bad[0]!r}; allowed: {', '.join(fc.KINDS)}", file=sys.stderr)
        return 2
    if args.paths < 1:
        print(f"error: --paths: got {args.paths}; allowed: an integer ≥ 1", file=sys.stderr)
        return 2
    scene = load_scene(args.scene)

    def line(i, r):
        print(f"path {i:4d} {r.kind:9s} v={r.speed:8.4f} m/s diverged={r.diverged} recoveries={r.recoveries} "
              f"F_max={r.force_max:8.3f} N F/F_qs={r.force_ratio:6.3f} rest_err={r.rest_error * 1e3:8.4f} mm", flush=True)

    t0 = time.process_time()
    _, s = fc.fuzz(scene, args.paths, args.seed, max_leg_s=args.max_leg_s or math.inf, kinds=kinds,
                   progress=None if args.quiet else line)
    print(" ".join(f"{k}={v:.4g}" if isinstance(v, float) else f"{k}={v}" for k, v in s.items())
          + f" cpu_s={time.process_time() - t0:.1f}")
    # a flag on a vertical pole rests at any turn and swings for long: its rest error is printed only
    broke = s["diverged"] or s["force_over_1.5x"] or (s["not_at_rest"] and scene.pole is None)
    return 1 if broke else 0


def _cmd_warm(a) -> int:
    import time

    from .core.warm import warm

    t0 = time.perf_counter()
    done = warm(a.scenes or None, include_slow=a.all)
    print(f"warm: {len(done)} scenes in {time.perf_counter() - t0:.1f} s")
    return 0


def build_parser() -> argparse.ArgumentParser:
    from .core.scene import METHODS

    ap = argparse.ArgumentParser(prog="deform-sim", description="Elastic bodies of deform_sim_ros without a ROS graph.")
    sub = ap.add_subparsers(dest="cmd", required=True)
    r = sub.add_parser("run", help="simulate a scene and write its trajectory")
    r.add_argument("scene", help="scene YAML path or shipped name (sphere, sphere_fig3, flag, flag_wind)")
    r.add_argument("--seconds", type=float, default=1.0, help="simulated time, s (default 1)")
    r.add_argument("--dt", type=float, help="override integrator.dt, s")
    r.add_argument("--integrator", choices=METHODS, help="override integrator.method")
    r.add_argument("--out", help="write t, positions, energy, faces to this .npz")
    r.add_argument("--fps", type=float, default=100.0, help="frames per simulated second in --out (default 100)")
    r.add_argument("--float32", action="store_true", help="store positions as float32")
    r.add_argument("--png", help="write five snapshots (paper Figs. 3/4 style) into this directory")
    r.add_argument("--profile", action="store_true", help="time every step; print step_us_median=<µs> last")
    r.set_defaults(func=_cmd_run)
    w = sub.add_parser("warm", help="compile the kernels of the shipped scenes into numba's on-disk cache "
                       "(scripts/bootstrap.sh runs it; after a colcon build: ros2 run deform_sim_ros deform-sim warm)")
    w.add_argument("scenes", nargs="*", help="scene names or paths (default: every shipped scene)")
    w.add_argument("--all", action="store_true", help="also the scenes with a long set-up (sphere_l6_modal)")
    w.set_defaults(func=_cmd_warm)
    e = sub.add_parser("export-brep", help="write the paper's four B-rep text files for an icosphere")
    e.add_argument("--level", type=int, default=4)
    e.add_argument("--radius", type=float, default=1.0)
    e.add_argument("dir")
    e.set_defaults(func=_cmd_export_brep)
    z = sub.add_parser("fuzz-contact", help="seeded tool paths against a body: prints the divergence, force and rest counts")
    z.add_argument("--scene", required=True, help="scene YAML path or shipped name")
    z.add_argument("--paths", type=int, default=50, help="number of paths (default 50)")
    z.add_argument("--seed", type=int, default=0, help="generator seed (default 0)")
    z.add_argument("--max-leg-s", type=float, default=None, help="cut each leg to this many seconds (default: none)")
    z.add_argument("--kinds", help="comma-separated path kinds (default: push,graze,circle,teleport,inside)")
    z.add_argument("--quiet", action="store_true", help="only the summary line")
    z.set_defaults(func=_cmd_fuzz_contact)
    for modname, name in (("deform_sim_ros.bench.cli", "bench"), ("deform_sim_ros.bag.cli", "bag")):
        try:
            mod = __import__(modname, fromlist=["register"])
        except ImportError as exc:
            p = sub.add_parser(name, help=f"(unavailable: {exc})")
            p.set_defaults(func=lambda a, _e=exc: (print(f"error: {_e}", file=sys.stderr), 2)[1])
            continue
        mod.register(sub)
    return ap


def main(argv=None) -> int:
    from .core.errors import SceneError

    ap = build_parser()
    args = ap.parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except SceneError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
