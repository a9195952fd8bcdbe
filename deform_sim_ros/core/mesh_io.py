"""Triangle meshes from files (STL, OBJ, PLY, ... through trimesh), validated and placed.

A file that is missing, empty, non-finite or degenerate is refused with :class:`MeshError`
naming the field and the file.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from .errors import MeshError


def load_mesh(path, scale: float = 1.0, translate=(0.0, 0.0, 0.0), field: str = "body.mesh"):
    """Load ``path`` and return ``(vertices (V,3) m, faces (F,3) int32)``.

    ``vertices = scale · file_vertices + translate``. Duplicate vertices are merged and
    zero-area faces dropped; what remains must be a non-empty, finite mesh with at least one
    face of positive area.
    """
    import trimesh

    p = Path(path)
    if not p.is_file():
        raise MeshError(field, str(path), "an existing mesh file (STL, OBJ, PLY, OFF, GLB)")
    if p.stat().st_size == 0:
        raise MeshError(field, str(path), "a non-empty mesh file")
    try:
        mesh = trimesh.load(str(p), force="mesh", process=False)
    except Exception as exc:  # trimesh raises many types for unreadable files
        raise MeshError(field, str(path), f"a mesh file trimesh can read ({type(exc).__name__}: {exc})") from None
    v = np.asarray(getattr(mesh, "vertices", np.zeros((0, 3))), dtype=np.float64)
    f = np.asarray(getattr(mesh, "faces", np.zeros((0, 3))), dtype=np.int64)
    if len(v) == 0 or len(f) == 0:
        raise MeshError(field, str(path), "a mesh with at least one triangle")
    if not np.all(np.isfinite(v)):
        raise MeshError(field, str(path), "finite vertex coordinates (the file has NaN or Inf)")
    if f.min() < 0 or f.max() >= len(v):
        raise MeshError(field, str(path), "face indices within the vertex list")
    mesh = trimesh.Trimesh(v, f, process=True)  # merge duplicates
    mesh.update_faces(mesh.nondegenerate_faces())
    mesh.remove_unreferenced_vertices()
    if len(mesh.faces) == 0 or mesh.area <= 0.0:
        raise MeshError(field, str(path), "a non-degenerate mesh (all faces have zero area)")
    v = np.asarray(mesh.vertices, dtype=np.float64) * float(scale) + np.asarray(translate, dtype=np.float64)
    return v, np.asarray(mesh.faces, dtype=np.int32)
