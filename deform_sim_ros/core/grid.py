"""Flag grid: R×C particles joined by structural and shear springs (paper, Case II geometry).

Each particle links to its 8 neighbours by massless springs: structural (horizontal, vertical)
and shear (both diagonals); nothing sits where the diagonals cross. Interior particles have 8
springs, edge particles 5, corners 3. For R×C the count is

    R(C−1) + (R−1)C + 2(R−1)(C−1)          (8×10: 70 + 72 + 126 = 268)

Layout (ROS world, REP 103, z up): the flag lies in the x–z plane, row 0 on top; particle
(r, c) sits at ``origin + (c·spacing, 0, −r·spacing)``. Index = r·C + c.
"""
from __future__ import annotations

import numpy as np


def grid_positions(rows: int, cols: int, spacing: float, origin=(0.0, 0.0, 0.0)):
    """Rest positions (R·C, 3) in m."""
    r, c = np.meshgrid(np.arange(rows), np.arange(cols), indexing="ij")
    p = np.zeros((rows * cols, 3))
    p[:, 0] = c.reshape(-1) * spacing
    p[:, 2] = -r.reshape(-1) * spacing
    return p + np.asarray(origin, dtype=np.float64)


def grid_springs(rows: int, cols: int):
    """Springs (S,2) int32 and their kind (S,) int8: 0 structural, 1 shear."""
    idx = np.arange(rows * cols).reshape(rows, cols)
    structural = [np.stack([idx[:, :-1].ravel(), idx[:, 1:].ravel()], 1),
                  np.stack([idx[:-1, :].ravel(), idx[1:, :].ravel()], 1)]
    shear = [np.stack([idx[:-1, :-1].ravel(), idx[1:, 1:].ravel()], 1),
             np.stack([idx[:-1, 1:].ravel(), idx[1:, :-1].ravel()], 1)]
    s = np.concatenate(structural + shear).astype(np.int32)
    kind = np.concatenate([np.zeros(sum(len(a) for a in structural), np.int8),
                           np.ones(sum(len(a) for a in shear), np.int8)])
    return s, kind


def grid_faces(rows: int, cols: int):
    """Two triangles per grid cell (for drawing and probe contact), (2(R−1)(C−1), 3) int32."""
    idx = np.arange(rows * cols).reshape(rows, cols)
    a, b = idx[:-1, :-1].ravel(), idx[:-1, 1:].ravel()
    c, d = idx[1:, :-1].ravel(), idx[1:, 1:].ravel()
    return np.concatenate([np.stack([a, c, b], 1), np.stack([b, c, d], 1)]).astype(np.int32)


def expected_spring_count(rows: int, cols: int) -> int:
    """R(C−1) + (R−1)C + 2(R−1)(C−1)."""
    return rows * (cols - 1) + (rows - 1) * cols + 2 * (rows - 1) * (cols - 1)


def grid_faces_other(rows: int, cols: int):
    """The grid triangulated along its other diagonals ((r, c)–(r+1, c+1)), same order as
    :func:`grid_faces` (bending averages both, :func:`.bending.build_bending`)."""
    idx = np.arange(rows * cols).reshape(rows, cols)
    a, b = idx[:-1, :-1].ravel(), idx[:-1, 1:].ravel()
    c, d = idx[1:, :-1].ravel(), idx[1:, 1:].ravel()
    return np.concatenate([np.stack([a, c, d], 1), np.stack([a, d, b], 1)]).astype(np.int32)
