"""Constraints and colliders: pinned vertices, the paper's pole, a floor plane.

- Pins: a pinned vertex has inverse mass 0 (Ten Minute Physics style), so no force moves it;
  selected by index, by grid (row, col), or by a height cut (``below_z`` anchors a cap).
- Pole (paper eqs. 12–14): the pole is a vertical axis (world z, REP 103; the paper's Y). For a
  particle at distance d < ε from the axis, n = its horizontal offset / d,
  v_n = n (n·v), v_t = v − v_n, and when approaching (n·v < 0)  v ← k v_n + β v_t  with
  k = −restitution (the normal part reflects) and β the tangential coefficient (friction).
  The paper does not move the particle back out, which lets it stay inside the tolerance and be
  reflected again every step; we also project it back onto d = ε.
- Floor: z < z₀ is projected to z₀; an approaching particle's normal velocity is scaled by
  −restitution and its tangential velocity by (1 − friction).

The compiled loop is :func:`.kernels.apply_colliders`, run after every substep.
"""
from __future__ import annotations

import numpy as np

from .errors import SceneError


def select_pins(scene, rest: np.ndarray) -> np.ndarray:
    """Boolean mask (N,) of the vertices the scene pins."""
    n = len(rest)
    pinned = np.zeros(n, bool)
    for k, p in enumerate(scene.pins):
        where = f"constraints.pin[{k}]"
        for i in p.indices:
            if i >= n:
                raise SceneError(f"{where}.indices", i, f"a vertex index below {n}")
            pinned[i] = True
        for r, c in p.grid:
            if scene.body.shape != "grid":
                raise SceneError(f"{where}.grid", [r, c], "grid pins only on a grid body")
            R, C = scene.body.rows, scene.body.cols
            if not (-R <= r < R and -C <= c < C):
                raise SceneError(f"{where}.grid", [r, c], f"row in [-{R}, {R - 1}], col in [-{C}, {C - 1}]")
            pinned[(r % R) * C + (c % C)] = True
        if p.below_z is not None:
            pinned |= rest[:, 2] < p.below_z
        if p.above_z is not None:
            pinned |= rest[:, 2] > p.above_z
    return pinned
