"""A scene's memory and per-step cost, estimated before it is built; bodies that do not fit refused.

The estimate is linear in the body's vertex count N (surface vertices; FEM adds interior nodes,
about 0.75 N for the icosphere's shells and up to 1 N for a meshed file), with per-vertex
coefficients measured here on this code (peak RSS growth and one step's CPU time between two
sizes of each model, rounded up):

    model              bytes per node     µs per node per substep
    navier_fd               6 000               0.05
    linear/corot FEM       28 000               0.30          (per node, nodes ≈ 1.75 N)
    mass_spring            13 000               0.06
    + modal reduction  R·48 + 5 000 per vertex  (the modes, the LU the residual columns come from)
    + a mesh file        1 000 per face         (parsing and checking it)

(navier level 4 → 5: +41 MB for +7 680 vertices; corotational level 3 → 4: +91 MB for +3 528
nodes; an 100×100 cloth +110 MB for +9 100 vertices.) The issue's figures: a level-7 FEM sphere
(163 842 surface vertices) estimates 8.0 GB (5.5 GB measured), a 964k-face STL under navier_fd
3.9 GB (4.8 GB measured with trimesh's processing).

:func:`check` refuses a scene whose estimate exceeds ``max_memory_mb`` (default: half of this
machine's memory, ``DEFORM_SIM_MAX_MEMORY_MB`` overrides it) with one line naming the estimate.
:func:`check_manifold` refuses a mesh file that a volumetric model cannot fill or stencil.
"""
from __future__ import annotations

import os
from dataclasses import dataclass

import numpy as np

from .errors import SceneError

BYTES_PER_NODE = {"navier_fd": 6000.0, "linear_fem": 28000.0, "corotational_fem": 28000.0, "mass_spring": 13000.0}
US_PER_NODE = {"navier_fd": 0.05, "linear_fem": 0.30, "corotational_fem": 0.30, "mass_spring": 0.06}
FEM_NODES = 1.75            # FEM nodes per surface vertex (icosphere shells: 4387 / 2562 at level 4)
BYTES_PER_MESH_FACE = 1000.0
BYTES_REDUCED_VERTEX = 5000.0
BASE_MB = 250.0             # the interpreter, numpy/scipy/numba and the compiled kernels


@dataclass(frozen=True)
class Footprint:
    vertices: int          # surface vertices
    nodes: int             # simulated nodes
    memory_mb: float
    step_us: float         # per substep

    def line(self) -> str:
        return (f"{self.vertices} surface vertices, {self.nodes} nodes: about {self.memory_mb:,.0f} MB "
                f"and {self.step_us:,.0f} µs per substep")


def machine_memory_mb() -> float:
    try:
        return os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES") / 2 ** 20
    except (ValueError, OSError, AttributeError):
        return 8192.0


def default_max_memory_mb() -> float:
    env = os.environ.get("DEFORM_SIM_MAX_MEMORY_MB")
    if env:
        try:
            v = float(env)
            if v > 0:
                return v
        except ValueError:
            pass
        raise SceneError("DEFORM_SIM_MAX_MEMORY_MB", env, "a number of megabytes > 0")
    return 0.5 * machine_memory_mb()


def surface_counts(scene) -> tuple[int, int] | None:
    """(vertices, faces) of the body without building it; None for a mesh file (read it first)."""
    b = scene.body
    if b.shape == "icosphere":
        return 10 * 4 ** b.level + 2, 20 * 4 ** b.level
    if b.shape == "grid":
        return b.rows * b.cols, 2 * (b.rows - 1) * (b.cols - 1)
    return None


def estimate(scene, vertices: int, faces: int) -> Footprint:
    m = scene.model
    per = BYTES_PER_NODE.get(m.type, 28000.0)
    nodes = int(round(vertices * (FEM_NODES if m.type.endswith("_fem") else 1.0)))
    byt = per * nodes
    if m.reduction is not None:
        modes = getattr(m.reduction, "modes", None) or 100
        byt += vertices * (48.0 * modes + BYTES_REDUCED_VERTEX)
    if scene.body.shape == "mesh":
        byt += BYTES_PER_MESH_FACE * faces
    us = US_PER_NODE.get(m.type, 0.3) * nodes
    return Footprint(vertices, nodes, BASE_MB + byt / 2 ** 20, us)


def check(scene, vertices: int, faces: int, max_memory_mb: float | None = None) -> Footprint:
    """The footprint, or SceneError (one line with the estimate) when it exceeds the limit."""
    fp = estimate(scene, vertices, faces)
    limit = default_max_memory_mb() if max_memory_mb is None else float(max_memory_mb)
    if fp.memory_mb > limit:
        raise SceneError("body", f"{scene.body.shape} body of {vertices} vertices and {faces} faces "
                                 f"under {scene.model.type}",
                         f"a body that fits max_memory_mb = {limit:,.0f} MB: this one would take {fp.line()} "
                         f"(coarsen it, or raise max_memory_mb / DEFORM_SIM_MAX_MEMORY_MB)")
    return fp


VOLUMETRIC = ("linear_fem", "corotational_fem")


def check_manifold(vertices, faces, model_type: str, field: str = "body.path") -> None:
    """Refuse a mesh a volumetric model cannot use, naming the defect.

    FEM fills the closed surface with tetrahedra: every edge must bound exactly two faces, wound
    consistently (a watertight, oriented 2-manifold). navier_fd's stencil needs a 2-manifold
    (no edge on three or more faces); an open boundary makes it an open body."""
    f = np.asarray(faces, dtype=np.int64)
    e = np.sort(np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]]), axis=1)
    _, count = np.unique(e, axis=0, return_counts=True)
    over = int(np.sum(count > 2))
    if over and model_type in VOLUMETRIC + ("navier_fd",):
        raise SceneError(field, f"a non-manifold mesh ({over} edges shared by three or more faces)",
                         f"a 2-manifold surface for {model_type} (each edge on at most two faces)")
    if model_type in VOLUMETRIC:
        open_edges = int(np.sum(count == 1))
        if open_edges:
            raise SceneError(field, f"an open mesh ({open_edges} boundary edges)",
                             f"a closed (watertight) surface for {model_type}: it is filled with tetrahedra")
        d = np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]])
        _, cd = np.unique(d, axis=0, return_counts=True)
        if np.any(cd > 1):
            raise SceneError(field, f"inconsistently wound faces ({int(np.sum(cd > 1))} edges traversed twice the same way)",
                             f"consistently oriented faces for {model_type} (its volume is inside out in places)")
