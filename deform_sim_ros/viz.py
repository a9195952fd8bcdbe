"""Snapshot figures (paper Figs. 3 and 4) with matplotlib's Agg backend (headless)."""
from __future__ import annotations

from pathlib import Path

import numpy as np


def snapshot_strip(frames, faces, times, rest, title: str, path, pinned=None, view=(20, -60), colour_by_displacement=True,
                   extra_lines=None) -> Path:
    """One row of 3-D panels, one per instant; faces coloured by displacement |x − X| (mm)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from mpl_toolkits.mplot3d.art3d import Poly3DCollection

    n = len(frames)
    fig = plt.figure(figsize=(3.2 * n, 3.6))
    allpts = np.concatenate([rest] + list(frames))
    lo, hi = allpts.min(axis=0), allpts.max(axis=0)
    mid, half = (lo + hi) / 2, (hi - lo).max() / 2 * 1.05
    # each panel has its own colour scale, so a spreading, dying perturbation stays visible
    cmap = plt.get_cmap("viridis")
    for k, (x, t) in enumerate(zip(frames, times)):
        ax = fig.add_subplot(1, n, k + 1, projection="3d")
        tri = x[faces]
        dmax = max(1e-15, float(np.max(np.linalg.norm(x - rest, axis=1))))
        if colour_by_displacement:
            d = np.linalg.norm(x - rest, axis=1)[faces].mean(axis=1) / dmax
            colours = cmap(d)
        else:
            colours = "#8fb3d9"
        ax.add_collection3d(Poly3DCollection(tri, facecolors=colours, edgecolors=(0, 0, 0, 0.15), linewidths=0.2))
        if pinned is not None and np.any(pinned):
            p = x[pinned]
            ax.scatter(p[:, 0], p[:, 1], p[:, 2], c="red", s=6)
        if extra_lines:
            for line in extra_lines:
                ax.plot(*np.asarray(line).T, color="k", lw=2)
        ax.set_xlim(mid[0] - half, mid[0] + half)
        ax.set_ylim(mid[1] - half, mid[1] + half)
        ax.set_zlim(mid[2] - half, mid[2] + half)
        ax.set_box_aspect((1, 1, 1))
        ax.view_init(*view)
        ax.set_title(f"t = {t:.4f} s\nmax |x − X| = {dmax * 1e3:.3g} mm", fontsize=9)
        ax.set_xticks([]); ax.set_yticks([]); ax.set_zticks([])
    fig.suptitle(f"{title}  (colour: |x − X| per panel, yellow = panel max)" if colour_by_displacement else title, fontsize=10)
    fig.tight_layout(rect=(0, 0, 1, 0.93))
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out
