#!/usr/bin/env python3
"""Figures of issue 18 (docs/cloth.md): Fig. 4 (the flag, still air and wind), the Peirce
cantilever against the heavy elastica, and an animation of the wind flag.

    .venv/bin/python scripts/cloth_figures.py [--out docs/img] [--seconds 10]

Writes fig4_flag.png, fig4_flag_wind.png (five instants, as ``deform-sim run SCENE --png``),
peirce_cantilever.png and flag_wind.gif (matplotlib + pillow).
"""
from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from deform_sim_ros.core import Simulation, scene_from_dict  # noqa: E402
from deform_sim_ros.core.bending import bending_length  # noqa: E402


def run(name, seconds, every):
    sim = Simulation(name)
    frames, times = [np.array(sim.positions)], [0.0]
    for _ in range(int(round(seconds / (every * sim.dt)))):
        sim.step(every)
        frames.append(np.array(sim.positions))
        times.append(sim.time)
    return sim, frames, times


def fig4(out: Path, seconds: float):
    from deform_sim_ros.viz import snapshot_strip
    for name in ("flag", "flag_wind"):
        sim, frames, times = run(name, seconds, 50)
        pick = np.linspace(0, len(frames) - 1, 5).round().astype(int)
        z = np.asarray(sim.rest_positions)[:, 2]
        line = [[[0.0, 0.0, z.min() - 0.3], [0.0, 0.0, z.max() + 0.05]]]
        p = snapshot_strip([frames[i] for i in pick], np.asarray(sim.faces), [times[i] for i in pick],
                           np.asarray(sim.rest_positions), f"{name}: bending, buckling, aero (dt = 1 ms)",
                           out / f"fig4_{name}.png", pinned=sim.pinned, colour_by_displacement=False,
                           view=(15, -75), extra_lines=line)
        print(f"wrote {p}")


def peirce(out: Path):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    sys.path.insert(0, str(REPO / "test"))
    from test_core_bending import G_S, K_S, RHO_A, W, heavy_elastica_chord_angle  # noqa: E402
    from scipy.integrate import solve_bvp
    c = bending_length(1.0e-5, W)
    fig, ax = plt.subplots(figsize=(7.5, 4.2))
    for ratio, col in ((1.0, "C0"), (2.0, "C1"), (3.0, "C2")):
        for spacing, mk in ((2 * c / 4.5, "o"), (2 * c / 20.5, ".")):
            n = int(round(ratio * c / spacing - 0.5))
            L = (n + 0.5) * spacing
            sim = Simulation(scene_from_dict({
                "body": {"shape": "grid", "rows": 2, "cols": n + 2, "spacing": spacing},
                "model": {"type": "mass_spring", "areal_density": RHO_A, "stiffness": K_S, "shear_stiffness": G_S,
                          "bending_stiffness": 1.0e-5, "damping": 20.0, "compression": "buckling"},
                "forces": [{"gravity": {"g": [0.0, -9.81, 0.0]}}],
                "constraints": [{"pin": {"grid": [[0, 0], [1, 0], [0, 1], [1, 1]]}}],
                "integrator": {"method": "implicit_euler", "dt": 1e-3}}))
            sim.step(4000)
            x = np.asarray(sim.positions).reshape(2, n + 2, 3).mean(axis=0)
            x0 = 0.5 * (x[0] + x[1])
            ang = math.degrees(math.atan2(x0[1] - x[-1, 1], x[-1, 0] - x0[0]))
            ax.plot((x[1:, 0] - x0[0]) * 100, (x[1:, 1] - x0[1]) * 100, mk + "-", color=col, ms=4, lw=0.8,
                    label=f"L = {L / c:.2f} c, s = {spacing * 1000:.1f} mm: {ang:.1f}°")
        # the heavy elastica of the same overhang
        s = np.linspace(0, 1, 201)
        y = np.zeros((4, s.size))
        y[2] = s
        for a in np.linspace(0, (L / c) ** 3, 8)[1:]:
            sol = solve_bvp(lambda t, u, a=a: np.vstack([u[1], -a * (1 - t) * np.cos(u[0]), np.cos(u[0]), np.sin(u[0])]),
                            lambda ua, ub: np.array([ua[0], ub[1], ua[2], ua[3]]), s, y, tol=1e-8)
            y = sol.sol(s)
        ax.plot(y[2] * L * 100, -y[3] * L * 100, color=col, lw=2.5, alpha=0.35,
                label=f"heavy elastica: {heavy_elastica_chord_angle(L / c):.1f}°")
    ax.plot([-1.5, 0], [0, 0], "k", lw=4)
    ax.set_aspect("equal")
    ax.set_xlabel("x from the ledge (cm)")
    ax.set_ylabel("y (cm)")
    ax.set_title(f"Peirce cantilever of the flag's polyester (B = 1e-5 N·m, c = {c * 100:.2f} cm): chord angles")
    ax.legend(fontsize=6.5, ncol=2, loc="lower left")
    fig.tight_layout()
    p = out / "peirce_cantilever.png"
    fig.savefig(p, dpi=120)
    plt.close(fig)
    print(f"wrote {p}")


def gif(out: Path, seconds: float):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.animation import FuncAnimation, PillowWriter
    from mpl_toolkits.mplot3d.art3d import Poly3DCollection
    sim, frames, times = run("flag_wind", seconds, 40)
    faces = np.asarray(sim.faces)
    fig = plt.figure(figsize=(4.2, 4.0))
    ax = fig.add_subplot(111, projection="3d")

    def draw(k):
        ax.clear()
        x = frames[k]
        ax.add_collection3d(Poly3DCollection(x[faces], facecolors="#8fb3d9", edgecolors=(0, 0, 0, 0.2), linewidths=0.3))
        ax.plot([0, 0], [0, 0], [0.3, 1.05], "k", lw=2)
        ax.set_xlim(-0.05, 0.5)
        ax.set_ylim(-0.27, 0.27)
        ax.set_zlim(0.45, 1.0)
        ax.set_box_aspect((1, 1, 1))
        ax.view_init(18, -70)
        ax.set_xticks([]); ax.set_yticks([]); ax.set_zticks([])
        ax.set_title(f"flag_wind  t = {times[k]:.2f} s", fontsize=9)
    anim = FuncAnimation(fig, draw, frames=len(frames), interval=40)
    p = out / "flag_wind.gif"
    anim.save(p, writer=PillowWriter(fps=25))
    plt.close(fig)
    print(f"wrote {p}")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", type=Path, default=REPO / "docs" / "img")
    ap.add_argument("--seconds", type=float, default=10.0)
    ap.add_argument("--gif-seconds", type=float, default=4.0)
    a = ap.parse_args(argv)
    a.out.mkdir(parents=True, exist_ok=True)
    fig4(a.out, a.seconds)
    peirce(a.out)
    gif(a.out, a.gif_seconds)
    return 0


if __name__ == "__main__":
    sys.exit(main())
