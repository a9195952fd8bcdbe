"""The elastic model as a unit: what every model type builds, and the registry that finds it.

Each model type lives in its own module (:mod:`.mass_spring`, :mod:`.navier`, :mod:`.fem`)
whose ``build_model(body, model)`` returns an immutable :class:`ElasticModel`: its rest
vertices (the body's surface first; a volumetric model adds interior nodes after them), lumped
masses, the kernel code and the two arrays its compiled kernel reads, and its linear stiffness
and energy. :class:`~.simulation.Simulation` dispatches on the registry; the compiled step
dispatches on ``code`` (:func:`.kernels.elastic_forces`). A new model type is one module and
one line in ``MODEL_TYPES``.
"""
from __future__ import annotations

import importlib
from dataclasses import dataclass, field
from typing import Any, Callable

import numpy as np
import scipy.sparse as sp
from numpy.typing import NDArray


@dataclass(frozen=True)
class BodyGeometry:
    """The body's rest surface as the scene describes it (before any model adds nodes)."""

    vertices: NDArray[np.float64]     # (Ns,3) m
    faces: NDArray[np.int32]          # (F,3), outward for closed bodies
    edges: NDArray[np.int32]          # (E,2) unique, i < j
    closed: bool
    vertex_area: NDArray[np.float64]  # (Ns,) m², a third of each adjacent face's area
    springs_kind: Any = None          # grid bodies: 0 structural, 1 shear, per edge
    shape: str = "mesh"
    level: int | None = None          # icosphere level, when the body is one
    radius: float | None = None
    center: tuple = (0.0, 0.0, 0.0)


@dataclass(frozen=True)
class ElasticModel:
    """Everything about the elastic model that does not change while simulating."""

    type: str
    code: int                          # kernels.MODEL_*
    vertices: NDArray[np.float64]      # (N,3) rest positions, m (surface vertices first)
    mass: NDArray[np.float64]          # (N,) kg, lumped
    idx: NDArray[np.int32]             # kernel index array (2-D)
    par: NDArray[np.float64]           # kernel parameter array (2-D)
    mu: float = 0.0                    # Pa (continuum models)
    lam: float = 0.0                   # Pa
    stiffness: Callable[[], sp.spmatrix] = field(repr=False, default=None)   # K = ∂f/∂x at rest
    energy: Callable[[NDArray], float] = field(repr=False, default=None)      # J at positions x
    springs: Any = None                # the SpringSet of a mass-spring model (implicit Euler)
    symmetric: bool = True             # whether K is symmetric (the paper's stencil is not)
    extra: dict = field(default_factory=dict)


def lazy(build: Callable[[], Any]) -> Callable[[], Any]:
    """``build()`` on the first call, the same object after (for :attr:`ElasticModel.stiffness`)."""
    box = []

    def get():
        if not box:
            box.append(build())
        return box[0]

    return get


# model type → module (each with build_model(body, model) -> ElasticModel)
MODEL_TYPES = {
    "mass_spring": "mass_spring",
    "navier_fd": "navier",
    "linear_fem": "fem",
    "corotational_fem": "fem",
}


def build_elastic_model(body: BodyGeometry, model) -> ElasticModel:
    """The :class:`ElasticModel` of ``model.type`` for ``body``."""
    mod = importlib.import_module(f".{MODEL_TYPES[model.type]}", __package__)
    return mod.build_model(body, model)
