"""Recursively subdivided icosahedron (paper, Case I geometry).

Level 0 is the icosahedron; each level splits every triangle into four, the three new points
being edge midpoints pushed back onto the sphere. Level n has

    F = 20·4^n faces,   E = 30·4^n edges,   V = 10·4^n + 2 vertices

(the paper's "fifth iteration", 5120 triangles, is level 4: 2562 vertices, 7680 edges — the paper
prints 2560 points, the true count is 2562). The 12 original vertices keep 5 neighbours, all
others have 6. Faces are counter-clockwise seen from outside (outward normals).
"""
from __future__ import annotations

import numpy as np
from numpy.typing import NDArray
from .topology import unique_edges

MAX_LEVEL = 7


def icosahedron() -> tuple[NDArray[np.float64], NDArray[np.int32]]:
    """Unit icosahedron: 12 vertices on the unit sphere and 20 outward-facing triangles."""
    t = (1.0 + 5.0 ** 0.5) / 2.0
    v = np.array(
        [[-1, t, 0], [1, t, 0], [-1, -t, 0], [1, -t, 0],
         [0, -1, t], [0, 1, t], [0, -1, -t], [0, 1, -t],
         [t, 0, -1], [t, 0, 1], [-t, 0, -1], [-t, 0, 1]], dtype=np.float64)
    v /= np.linalg.norm(v, axis=1, keepdims=True)
    f = np.array(
        [[0, 11, 5], [0, 5, 1], [0, 1, 7], [0, 7, 10], [0, 10, 11],
         [1, 5, 9], [5, 11, 4], [11, 10, 2], [10, 7, 6], [7, 1, 8],
         [3, 9, 4], [3, 4, 2], [3, 2, 6], [3, 6, 8], [3, 8, 9],
         [4, 9, 5], [2, 4, 11], [6, 2, 10], [8, 6, 7], [9, 8, 1]], dtype=np.int32)
    return v, f


def subdivide(vertices: NDArray[np.float64], faces: NDArray[np.int32]):
    """One 1→4 subdivision; new points are edge midpoints normalised onto the unit sphere."""
    edges = np.sort(np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]]), axis=1)
    unique, inverse = unique_edges(edges)
    mids = vertices[unique[:, 0]] + vertices[unique[:, 1]]
    mids /= np.linalg.norm(mids, axis=1, keepdims=True)
    n_v, n_f = len(vertices), len(faces)
    m = inverse + n_v                      # index of each face edge's midpoint
    m01, m12, m20 = m[:n_f], m[n_f:2 * n_f], m[2 * n_f:]
    a, b, c = faces[:, 0], faces[:, 1], faces[:, 2]
    new_faces = np.concatenate([
        np.stack([a, m01, m20], axis=1), np.stack([b, m12, m01], axis=1),
        np.stack([c, m20, m12], axis=1), np.stack([m01, m12, m20], axis=1)]).astype(np.int32)
    return np.concatenate([vertices, mids]), new_faces


def icosphere(level: int, radius: float = 1.0, center=(0.0, 0.0, 0.0)):
    """Icosphere of ``level`` (0–7) and ``radius`` (m) centred at ``center`` (m).

    Returns ``(vertices (V,3) float64, faces (F,3) int32)``.
    """
    if not isinstance(level, (int, np.integer)) or isinstance(level, bool) or not 0 <= level <= MAX_LEVEL:
        from .errors import SceneError
        raise SceneError("body.level", level, f"an integer from 0 to {MAX_LEVEL}")
    v, f = icosahedron()
    for _ in range(int(level)):
        v, f = subdivide(v, f)
    return v * float(radius) + np.asarray(center, dtype=np.float64), f
