"""B-rep topology: unique edges and per-vertex neighbour lists from a triangle mesh.

The paper's data products for the sphere are a triangle soup, the unique points, the faces as
index triples and each vertex's neighbour list; :func:`export_brep` writes all four.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
from numpy.typing import NDArray


def edges_from_faces(faces: NDArray[np.int32]) -> NDArray[np.int32]:
    """Unique undirected edges (E,2), each sorted (i < j), in lexicographic order."""
    e = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    e = np.sort(e, axis=1)
    return unique_edges(e)[0].astype(np.int32)


def unique_edges(e: NDArray) -> tuple[NDArray, NDArray]:
    """``np.unique(e, axis=0, return_inverse=True)`` for (M,2) non-negative integer rows, by a 1-D
    unique of the keys i·n + j (same lexicographic order, several times faster on large meshes)."""
    e = np.asarray(e, dtype=np.int64)
    if len(e) == 0:
        return e.reshape(0, 2), np.zeros(0, dtype=np.int64)
    n = int(e.max()) + 1
    keys, inverse = np.unique(e[:, 0] * n + e[:, 1], return_inverse=True)
    return np.stack([keys // n, keys % n], axis=1), inverse.reshape(-1)


def longest_edge(x: NDArray[np.float64], faces: NDArray[np.int32]) -> float:
    """Longest edge (m) of any face at positions ``x``; 0 for no faces."""
    if len(faces) == 0:
        return 0.0
    return float(max(np.max(np.linalg.norm(x[faces[:, a]] - x[faces[:, b]], axis=1)) for a, b in ((0, 1), (1, 2), (2, 0))))


def neighbour_csr(n_vertices: int, edges: NDArray[np.int32]):
    """Neighbour lists as CSR arrays ``(indptr (N+1,), indices (2E,))``, sorted per vertex."""
    src = np.concatenate([edges[:, 0], edges[:, 1]])
    dst = np.concatenate([edges[:, 1], edges[:, 0]])
    order = np.lexsort((dst, src))
    src, dst = src[order], dst[order]
    indptr = np.zeros(n_vertices + 1, dtype=np.int64)
    np.add.at(indptr, src + 1, 1)
    return np.cumsum(indptr), dst.astype(np.int32)


def neighbour_lists(n_vertices: int, edges: NDArray[np.int32]) -> list[list[int]]:
    """Each vertex's neighbour indices as Python lists (for export and inspection)."""
    indptr, indices = neighbour_csr(n_vertices, edges)
    return [indices[indptr[i]:indptr[i + 1]].tolist() for i in range(n_vertices)]


def export_brep(vertices, faces, out_dir) -> list[Path]:
    """Write the paper's four text files into ``out_dir``.

    ``triangle_soup.txt`` (3F rows x y z, three per face), ``points.txt`` (V rows x y z),
    ``faces.txt`` (F rows i j k, 0-based) and ``neighbours.txt`` (V rows: the vertex index, then
    its neighbours).
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    edges = edges_from_faces(faces)
    paths = [out / n for n in ("triangle_soup.txt", "points.txt", "faces.txt", "neighbours.txt")]
    np.savetxt(paths[0], vertices[faces.reshape(-1)], fmt="%.9f")
    np.savetxt(paths[1], vertices, fmt="%.9f")
    np.savetxt(paths[2], faces, fmt="%d")
    with open(paths[3], "w") as fh:
        for i, nb in enumerate(neighbour_lists(len(vertices), edges)):
            fh.write(" ".join(map(str, [i] + nb)) + "\n")
    return paths
