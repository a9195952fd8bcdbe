"""Probe contact: a spherical tool (the remote manipulator's tip) against the body's faces.

The paper names manipulator–body collision and the interaction force as future work; this is
the model we use. For every face within reach of the tool centre c (radius r, m), q is the
closest point of the face to c (Ericson, Real-Time Collision Detection §5.1.5), δ = |q − c|:

- open body (flag), or tool centre in front of the face:  depth = r − δ,  p = (q − c)/δ
- closed body with the centre behind the face (pressed through):  depth = r + δ,  p = −n_f

Each face in contact (δ < r) carries a pressure penalty  F_f = k_c · depth · A_f · p  (N), k_c in
N/m³ (pressure per metre of penetration), A_f the face's current area. F_f is applied to the
face's vertices with the barycentric weights of q, and the body pushes on the tool with
−Σ_f F_f: that is the wrench sent back to the operator. Every term is a continuous function of
the tool position, so the force is continuous as the tool slides across vertices and edges; it
is zero when nothing is within r and grows with depth. A face-area weighting makes the force
independent of the mesh resolution (it approximates ∫ k_c·depth dA over the contact patch).

The compiled loop is :func:`.kernels.contact_forces` (with a vertex-reach broad phase); the
function below evaluates it on given positions without stepping.
"""
from __future__ import annotations

import numpy as np

from . import kernels as kn
from .topology import longest_edge


def probe_force(positions, faces, center, radius: float, stiffness: float, closed: bool):
    """Force (3,) N the body exerts on a tool at ``center`` (m), and the per-vertex reaction (N,3)."""
    x = np.ascontiguousarray(positions, dtype=np.float64)
    prm = np.zeros(kn.P_SIZE)
    prm[kn.P_PROBE:kn.P_PROBE + 3] = center
    prm[kn.P_PR] = radius
    prm[kn.P_KC] = stiffness
    f = np.zeros_like(x)
    prm[kn.P_LREST] = longest_edge(x, np.asarray(faces))
    out = np.zeros(3)
    kn.contact_forces(x, f, np.ascontiguousarray(faces, dtype=np.int32), prm, bool(closed), out, np.zeros((0, 3, 3)))
    return out, f
