"""The simulation: an immutable model built once from a scene, a small mutable state, a step.

MuJoCo's model/data split: topology, masses, rest shape, stencils and parameters are built once
by :class:`Simulation` from a :class:`~.scene.Scene`; the state is two flat arrays (positions,
velocities) plus the step count, so copying, rewinding and comparing runs cost nothing extra.
Only the components a scene lists are built; the compiled step skips the rest.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from . import kernels as kn
from .constraints import select_pins
from .errors import SceneError, SimulationDiverged
from .contact import C_ACTIVE, C_FRESH, C_IN_R, C_DEPTH, C_FOOT, C_LAST, C_LIST_N, C_NORMAL, C_SIZE, PATCH_EDGES, quadrature, vertex_normals_curvature
from .grid import grid_faces, grid_positions, grid_springs
from .icosphere import icosphere
from .integrators import EXPLICIT, ImplicitEuler
from .model import BodyGeometry, build_elastic_model
from .scene import Scene, load_scene
from .footprint import check as check_footprint, check_manifold, surface_counts
from .guard import EnergyBudget
from .stability import dt_max, omega_max
from .topology import edges_from_faces, longest_edge

FOOTPRINT_WARN_MB = 1024.0  # a body estimated above this is named in Simulation.warnings
SNAPSHOT_EVERY = 64     # steps between verified snapshots (core/guard.py: one energy evaluation each, ≈ 1–2 % of a step)
ADAPT_WORK = 320        # substeps of work per re-estimate (4 iterations ≈ 4 force passes: ≈ 1.25 %)
ADAPT_EVERY = (8, 128)  # steps between re-estimates: ADAPT_WORK / substeps, clamped to this range
ADAPT_ITERS = 4         # warm-started power iterations per re-estimate
ADAPT_WARMUP = 300      # power iterations at rest (builds the warm start)
ADAPT_RECOVER_ITERS = 50  # power iterations on the restored state after a blow-up
ADAPT_RAISE = 0.9       # raise substeps when h > ADAPT_RAISE · dt_max(ω_current)
ADAPT_TARGET = 0.8      # ... to h ≤ ADAPT_TARGET · dt_max
ADAPT_LOWER = 0.7       # lower them only while h ≤ ADAPT_LOWER · dt_max still holds


@dataclass
class State:
    """Everything that changes while simulating."""

    x: np.ndarray      # (N,3) m
    v: np.ndarray      # (N,3) m/s
    steps: int         # steps taken since rest
    probe: np.ndarray  # (3,) N, last probe force
    contact: np.ndarray = None   # (C_SIZE,) the probe proxy's state (core/contact.py)
    modal: np.ndarray = None     # reduced models: (2,R) modal coordinates z, ż (core/reduced.py)
    patch: object = None         # reduced models: the last step's patch load (immutable), or None

    def __post_init__(self):
        if self.contact is None:
            self.contact = np.zeros(C_SIZE)
            self.contact[C_LIST_N] = -1.0
            self.contact[C_LAST] = np.nan
            self.contact[C_IN_R] = -1.0
            self.contact[C_FRESH] = 1.0

    def copy(self) -> "State":
        return State(self.x.copy(), self.v.copy(), self.steps, self.probe.copy(), self.contact.copy(),
                     None if self.modal is None else self.modal.copy(), self.patch)

    @staticmethod
    def packed(x, v, probe_out) -> "State":
        """A state whose x, v live in one (2,N,3) buffer (``state.xv``) for the step kernel."""
        xv = np.empty((2,) + x.shape)
        xv[0], xv[1] = x, v
        st = State(xv[0], xv[1], 0, probe_out)
        st.xv = xv
        return st

    def load(self, other: "State") -> None:
        """Copy ``other`` into this state's own arrays (they stay the same objects)."""
        np.copyto(self.x, other.x)
        np.copyto(self.v, other.v)
        np.copyto(self.probe, other.probe)
        np.copyto(self.contact, other.contact)
        if self.modal is not None and other.modal is not None:
            np.copyto(self.modal, other.modal)
        self.patch = other.patch
        self.steps = other.steps


def _vertex_areas(x, faces, n=None):
    a, b, c = x[faces[:, 0]], x[faces[:, 1]], x[faces[:, 2]]
    af = 0.5 * np.linalg.norm(np.cross(b - a, c - a), axis=1)
    out = np.zeros(len(x) if n is None else n)
    for k in range(3):
        np.add.at(out, faces[:, k], af / 3.0)
    return out


class Simulation:
    """A body from a scene, stepped with the scene's integrator. See docs/architecture.md."""

    _guard_at_init = True

    def __new__(cls, scene=None, *args, **kwargs):
        """A scene with ``model.reduction`` builds a :class:`.reduced.ReducedSimulation`."""
        if cls is Simulation and scene is not None and load_scene(scene).model.reduction is not None:
            from .reduced import ReducedSimulation
            cls = ReducedSimulation
        return super().__new__(cls)

    def __init__(self, scene, max_memory_mb: float | None = None):
        """``max_memory_mb``: refuse a body whose estimated footprint exceeds it (core/footprint.py;
        default half of this machine's memory, or ``DEFORM_SIM_MAX_MEMORY_MB``)."""
        scene = load_scene(scene)
        self.scene = scene
        self._max_memory_mb = max_memory_mb
        counts = surface_counts(scene)
        self.footprint = None if counts is None else check_footprint(scene, *counts, max_memory_mb)
        body = self._build_body(scene)
        self._build_model(scene, body)
        self._build_pins(scene)
        self._build_kernel_args(scene)
        self._configure_integrator(scene)
        fp = self.footprint
        if fp is not None and fp.memory_mb > FOOTPRINT_WARN_MB:
            self.warnings.append(f"a large body: {fp.line()} (estimated before it was built; core/footprint.py)")
        self._rest_state = self._initial_state(scene)
        # the live state's arrays are the ones the kernel steps, for good (see State.load)
        self._state = State.packed(self._rest_state.x, self._rest_state.v, self._prm[kn.P_FOUT:kn.P_FOUT + 3])
        self._good = self._state.copy()
        kn.check_state(self._state.x, self._X, self._prm[kn.P_DMAX], self._prm)
        self._since_snapshot = 0
        self._explicit_code = EXPLICIT.get(self.method, -1)
        self._update_kernel_tail()
        self._g = np.zeros(3) if scene.forces.gravity is None else np.asarray(scene.forces.gravity, dtype=np.float64)
        # the divergence guard (core/guard.py): a reduced model anchors it once its modes exist
        self._guard = EnergyBudget(self) if self._guard_at_init else None
        self._rest_bound = self._bound_state()

    def _update_kernel_tail(self):
        st, u = self._state, self._model
        self._kernel_tail = (self.substeps, self.h, st.xv, st.contact, self._X, self._mm, u.idx, u.par,
                             self._b_idx, self._b_w, self._aero_table, self._faces, self._ct_v, self._ct_q, self._flist, self._prm, self._flg, self._scratch)

    # ------------------------------------------------------------------ build
    def _build_body(self, s: Scene) -> BodyGeometry:
        b = s.body
        kind = None
        if b.shape == "icosphere":
            X, F = icosphere(b.level, b.radius, b.center)
            E = edges_from_faces(F)
            closed = True
        elif b.shape == "grid":
            X = grid_positions(b.rows, b.cols, b.spacing, b.origin)
            F = grid_faces(b.rows, b.cols)
            E, kind = grid_springs(b.rows, b.cols)
            closed = False
        else:
            from .mesh_io import load_mesh
            import trimesh
            X, F = load_mesh(b.mesh, b.scale, b.translate, field="body.path")
            check_manifold(X, F, s.model.type)
            self.footprint = check_footprint(s, len(X), len(F), self._max_memory_mb)
            E = edges_from_faces(F)
            closed = bool(trimesh.Trimesh(X, F, process=False).is_watertight)
        X = np.ascontiguousarray(X, dtype=np.float64)
        X.setflags(write=False)
        F = np.ascontiguousarray(F, dtype=np.int32)
        F.setflags(write=False)
        area = _vertex_areas(X, F)
        if s.contact is not None and np.any(area <= 0):
            i = int(np.argmin(area))
            raise SceneError("body", f"vertex {i} with zero area",
                             "a body whose every vertex touches a face of positive area (probe contact needs it)")
        self.closed = closed
        self.springs_kind = kind
        self._faces = F
        self.edges = np.ascontiguousarray(E, dtype=np.int32)
        bbox = np.ptp(X, axis=0)
        self.size = float(max(np.linalg.norm(bbox), 1e-3))
        return BodyGeometry(X, F, self.edges, closed, area, kind, b.shape,
                            b.level if b.shape == "icosphere" else None,
                            b.radius if b.shape == "icosphere" else None, tuple(b.center))

    def _build_model(self, s: Scene, body: BodyGeometry):
        """The scene's elastic model, built by its own module (:mod:`.model` registry)."""
        u = build_elastic_model(body, s.model)
        self._model = u
        self._X = np.ascontiguousarray(u.vertices, dtype=np.float64)
        self._X.setflags(write=False)
        self.n_surface = len(body.vertices)
        self.vertex_area = _vertex_areas(self._X, self._faces)
        self._mass = np.ascontiguousarray(u.mass, dtype=np.float64)
        self._mass.setflags(write=False)
        self._springs = u.springs
        self._navier = u.extra.get("stencil")
        bend = u.extra.get("bending")              # cloth bending (core/bending.py), or none
        self._b_idx = bend.pairs if bend is not None else np.zeros((0, 2), dtype=np.int32)
        self._b_w = bend.vals if bend is not None else np.zeros((0, 1))
        self._K_linear = None      # linear models build K on first use (ElasticModel.stiffness is memoised)

    def _build_pins(self, s: Scene):
        pinned = select_pins(s, self._X)
        if s.model.type != "mass_spring" and not pinned.any() and s.floor is None:
            raise SceneError("constraints", "no pin and no floor",
                             f"a pin or a floor for a {s.model.type} body (its elastic force is translation "
                             "invariant: an unsupported body drifts away when probed)")
        self.pinned = pinned
        self._inv_mass = np.where(pinned, 0.0, 1.0 / self._mass)

    def _build_kernel_args(self, s: Scene):
        prm = np.zeros(kn.P_SIZE)
        flg = np.zeros(kn.F_SIZE, dtype=np.int64)
        flg[kn.F_MODEL] = self._model.code
        flg[kn.F_ROTATION] = self._model.extra.get("rotation", 0)
        if s.forces.gravity is not None:
            flg[kn.F_GRAVITY] = 1
            prm[kn.P_G:kn.P_G + 3] = s.forces.gravity
        if s.forces.drag is not None:
            flg[kn.F_DRAG] = 1
            prm[kn.P_CA] = s.forces.drag
            prm[kn.P_WIND:kn.P_WIND + 3] = s.forces.wind
        self._aero_table = np.zeros((2, 3))
        if s.forces.aero is not None:              # per-face wind load (core/aero.py)
            from .aero import gust_table
            a = s.forces.aero
            flg[kn.F_AERO] = 1
            prm[kn.P_AERO_QN] = 0.5 * a.density * a.normal_coefficient
            prm[kn.P_AERO_QT] = 0.5 * a.density * a.friction_coefficient
            prm[kn.P_AERO_W:kn.P_AERO_W + 3] = a.wind
            self._aero_table, prm[kn.P_GUST_DT] = gust_table(a.gust_intensity, a.gust_time_scale,
                                                             float(np.linalg.norm(a.wind)), a.gust_seed)
        if s.model.damping > 0:
            flg[kn.F_DAMP] = 1
            prm[kn.P_C] = s.model.damping
        if s.pole is not None:
            flg[kn.F_POLE] = 1
            prm[kn.P_POLE_EPS] = s.pole.radius
            prm[kn.P_POLE_E] = s.pole.restitution
            prm[kn.P_POLE_MUS] = s.pole.static_friction
            prm[kn.P_POLE_MUK] = s.pole.kinetic_friction
            prm[kn.P_POLE_VTH] = s.pole.bounce_threshold
            prm[kn.P_POLE_X:kn.P_POLE_X + 2] = s.pole.axis_xy
            flg[kn.F_POLE_EDGES] = int(s.pole.edges)
            prm[kn.P_POLE_PAPER] = float(s.pole.response == "paper")
            prm[kn.P_POLE_K] = s.pole.normal_factor
            prm[kn.P_POLE_BETA] = s.pole.tangent_factor
        if s.floor is not None:
            flg[kn.F_FLOOR] = 1
            prm[kn.P_FLOOR_Z] = s.floor.z
            prm[kn.P_FLOOR_E] = s.floor.restitution
            prm[kn.P_FLOOR_MUS] = s.floor.static_friction
            prm[kn.P_FLOOR_MUK] = s.floor.kinetic_friction
            prm[kn.P_FLOOR_VTH] = s.floor.bounce_threshold
        Xs = self._X[:self.n_surface]
        prm[kn.P_LREST] = longest_edge(Xs, self._faces)
        if s.contact is not None:
            c = s.contact
            prm[kn.P_PR] = c.probe_radius
            prm[kn.P_KT] = 0.0 if c.stiffness is None else c.stiffness
            prm[kn.P_VMAX] = c.max_speed
            prm[kn.P_WACQ] = 1.0 / c.reacquire_time
            prm[kn.P_DEPTH_MAX] = c.probe_radius if c.max_depth is None else c.max_depth
            e = self.edges
            mean_edge = float(np.mean(np.linalg.norm(Xs[e[:, 0]] - Xs[e[:, 1]], axis=1))) if len(e) else 0.0
            prm[kn.P_AMIN] = PATCH_EDGES * mean_edge
        prm[kn.P_BBOX:kn.P_BBOX + 3] = Xs.min(axis=0)
        prm[kn.P_BBOX + 3:kn.P_BBOX + 6] = Xs.max(axis=0)
        flg[kn.F_CLOSED] = int(self.closed)
        prm[kn.P_DMAX] = 10.0 * self.size
        if self._model.code == kn.MODEL_NAVIER:
            prm[kn.P_MU] = self._model.mu
            prm[kn.P_LM] = self._model.lam + self._model.mu
        elif self._model.code in (kn.MODEL_LINEAR_FEM, kn.MODEL_COROT_FEM):
            prm[kn.P_MU] = self._model.mu
            prm[kn.P_LM] = self._model.lam + self._model.mu
        self._prm, self._flg = prm, flg
        n = len(self._X)
        ct_v = np.zeros((n, 6))
        ct_v[:self.n_surface] = vertex_normals_curvature(Xs, self._faces, self.edges)
        ct_v[self.pinned, 5] = 0.0               # the patch presses free vertices only
        self._ct_v = ct_v
        self._ct_q = quadrature(4)
        self._flist = np.zeros(len(self._faces), dtype=np.int32)
        self._scratch = np.zeros((8, n, 3))      # RK4 stages in rows 0–5, forces in row 6, slow forces in 7
        self._f = self._scratch[6]
        self._mm = np.stack([self._mass, self._inv_mass])

    def linear_stiffness(self):
        """K = ∂f/∂x at rest (3N×3N sparse, N/m) of the elastic model (pins not applied)."""
        return self._model.stiffness()

    def elastic_forces(self, x) -> np.ndarray:
        """The elastic model's internal force (N,3) in N at positions ``x`` (m): no damping,
        gravity, drag or contact."""
        x = np.ascontiguousarray(x, dtype=np.float64)
        if x.shape != self._X.shape or not np.all(np.isfinite(x)):
            raise ValueError(f"elastic_forces x: got shape {x.shape}; allowed: finite positions of shape {self._X.shape} (m)")
        f = np.zeros_like(x)
        if self._model.code == kn.MODEL_SPRINGS:
            kn.spring_forces(x, np.zeros_like(x), f, self._model.idx, self._model.par)
            kn.bending_add(x, f, self._b_idx, self._b_w, 1.0)
        else:
            kn.elastic_forces(x, f, self._X, self._model.idx, self._model.par, self._prm, self._flg)
        return f

    def _configure_integrator(self, s: Scene):
        it = s.integrator
        self.method = it.method
        self.omega_elastic = omega_max(self.linear_stiffness(), self._mass, ~self.pinned)
        # the probe is a constraint projected after each substep (core/contact.py): it adds no
        # stiffness to the explicit bound
        self.omega_contact = 0.0
        self.omega_max = self.omega_elastic
        # Damping rate of the fastest-damped mode, a conservative c for the bound (dt_max falls
        # with both ω and c): mass-proportional c, the springs' β (largest rate of M⁻¹D, D the
        # damping Jacobian at rest) and quadratic drag linearised at rest in the wind,
        # ∂F/∂v = −C_a(|r| I + r rᵀ/|r|) whose largest rate is 2 C_a |w| / m.
        free = ~self.pinned
        self.rate_spring_damping = 0.0
        if self._springs is not None and s.model.spring_damping > 0:
            _, D = self._springs.jacobians(np.asarray(self._X), len(self._X))
            self.rate_spring_damping = omega_max(D, self._mass, free) ** 2
        self.rate_drag = 0.0
        if s.forces.drag is not None and free.any():
            self.rate_drag = 2.0 * s.forces.drag * float(np.linalg.norm(s.forces.wind)) / float(np.min(self._mass[free]))
        if s.forces.aero is not None:
            from .aero import damping_rate
            self.rate_drag += damping_rate(s.forces.aero, self.vertex_area, self._mass, free)
        self.mode_damping = s.model.damping + self.rate_spring_damping + self.rate_drag
        damping_for_bound = self.mode_damping
        r_min = 0.0
        if it.method == "forward_euler":
            # Forward Euler's bound c_m/ω_m² *grows* with damping, so the largest rate is not
            # conservative. Per mode, c_m/ω_m² = c/ω_m² + xᵀDx/xᵀKx ≥ c/ω_max² + min_s β_s/k_s
            # (D = Σ β_s P_s, K = Σ k_s P_s at rest); contact stiffness has no β.
            if self._springs is not None and s.model.spring_damping > 0:
                k = self._springs.par[:, 1]
                r_min = float(np.min(self._springs.par[k > 0, 2] / k[k > 0])) if np.any(k > 0) else 0.0
            damping_for_bound = s.model.damping + r_min * self.omega_elastic ** 2
            bend = self._model.extra.get("bending")
            if bend is not None and r_min > 0:
                # bending has no β: xᵀDx/xᵀKx ≥ r_min (1 − ω_b²/ω_m²) with ω_b bending's own
                # stiffest mode, so h < min(c/ω_b², c/ω_max² + r_min (1 − ω_b²/ω_max²))
                wb2 = omega_max(bend.stiffness(len(self._X)), self._mass, free) ** 2
                r_min *= max(0.0, 1.0 - wb2 / max(self.omega_elastic ** 2, 1e-300))
                damping_for_bound = s.model.damping + r_min * self.omega_elastic ** 2
                if wb2 > 0:
                    damping_for_bound = min(damping_for_bound, s.model.damping * self.omega_elastic ** 2 / wb2)
        self._r_min = r_min if it.method == "forward_euler" else None
        self.omega_elastic_rest = self.omega_elastic
        self.dt_bound = dt_max(it.method, self.omega_max, damping_for_bound)
        self.warnings: list[str] = []
        n_sub = it.substeps
        h = it.dt / n_sub
        if it.method in EXPLICIT and h > self.dt_bound and it.on_unstable != "ignore":
            if self.dt_bound <= 0.0:
                msg = (f"{it.method} has no stable step for the undamped stiffest mode (ω_max = {self.omega_max:.4g} rad/s): "
                       "its energy grows every step; use symplectic_euler, rk4 or implicit_euler, or add model.damping")
                if it.on_unstable == "refuse":
                    raise SceneError("integrator.method", it.method, msg)
                self.warnings.append(msg)
            else:
                need = math.ceil(it.dt / (0.9 * self.dt_bound))
                if it.on_unstable == "refuse" or need > it.max_substeps:
                    raise SceneError("integrator.dt", it.dt,
                                     f"dt/substeps ≤ {self.dt_bound:.4g} s for {it.method} (stiffest mode ω_max = "
                                     f"{self.omega_max:.4g} rad/s, damping rate {self.mode_damping:.4g} /s); that needs "
                                     f"substeps ≥ {need}" + (f" > max_substeps {it.max_substeps}" if need > it.max_substeps else ""))
                n_sub = need
                self.warnings.append(f"dt={it.dt:g} s exceeds the {it.method} bound {self.dt_bound:.4g} s: "
                                     f"stepping with {n_sub} substeps")
        self.substeps = n_sub
        self.h = it.dt / n_sub
        self._implicit = ImplicitEuler(self, self.h) if it.method == "implicit_euler" else None
        self._configure_adaptive(s)
        self._configure_slow_forces(s)

    SLOW_MAX = 0.2   # dt·ω (and dt·rate) below which the cloth's slow forces are held over a step

    def _configure_slow_forces(self, s: Scene):
        """Multirate for the cloth components (:func:`.kernels.step_explicit`, ``F_SLOW``): with an
        explicit method, bending and the aero load are evaluated once per step and held over its
        substeps when dt·ω_b ≤ SLOW_MAX (ω_b bending's own stiffest mode, rad/s) and
        dt·rate_aero ≤ SLOW_MAX (its damping rate, 1/s): the substeps are there for the springs,
        and these forces change little within one dt. Otherwise they are evaluated every substep."""
        self.omega_bending = 0.0
        bend = self._model.extra.get("bending")
        if bend is not None and np.any(~self.pinned):
            self.omega_bending = omega_max(bend.stiffness(len(self._X)), self._mass, ~self.pinned)
        rate = 0.0
        if s.forces.aero is not None:
            from .aero import damping_rate
            rate = damping_rate(s.forces.aero, self.vertex_area, self._mass, ~self.pinned)
        slow = (self.method in EXPLICIT and (bend is not None or s.forces.aero is not None)
                and self.dt * self.omega_bending <= self.SLOW_MAX and self.dt * rate <= self.SLOW_MAX)
        self._flg[kn.F_SLOW] = int(slow)

    # ------------------------------------------------------------------ state-following bound
    def _bound_for(self, omega_elastic: float) -> float:
        """dt_max for the current elastic ω (rad/s), combined with the contact ω and the damping
        of :meth:`_configure_integrator` exactly as the bound at rest is (damping rates are kept
        at their rest values: they only enter through c·h, small next to ω·h near the bound)."""
        om = math.sqrt(omega_elastic ** 2 + self.omega_contact ** 2)
        c = self.mode_damping if self._r_min is None else self.scene.model.damping + self._r_min * omega_elastic ** 2
        bound = dt_max(self.method, om, c)
        if self.method == "forward_euler" and self._springs is not None:
            bound = min(bound, self._fe_geometric_bound())
        return bound

    def _fe_geometric_bound(self) -> float:
        """Forward Euler's bound for the modes no spring damping reaches (s).

        A stretched spring's geometric stiffness k(1 − l/L)₊ acts across it, where its damping
        β x̂x̂ᵀ does not: a cloth's out-of-plane modes are damped by the mass-proportional c
        alone, and forward Euler needs h < c/ω_g² for them (h < c_m/ω_m², see stability.py).
        ω_g² ≤ max_i 2 Σ_{s∋i} k_s (1 − l_s/L_s)₊ / m_i (Gershgorin on M⁻¹ of the geometric part).
        """
        x = np.asarray(self._state.x) if hasattr(self, "_state") else np.asarray(self._X)
        i, j = self._springs.idx[:, 0], self._springs.idx[:, 1]
        L = np.linalg.norm(x[i] - x[j], axis=1)
        l, k = self._springs.par[:, 0], self._springs.par[:, 1]
        kr = k * np.clip(1.0 - l / np.maximum(L, 1e-300), 0.0, None)
        row = np.bincount(i, kr, len(x)) + np.bincount(j, kr, len(x))
        free = ~self.pinned
        if not free.any():
            return math.inf
        w2 = float(np.max(2.0 * row[free] / self._mass[free]))
        if w2 <= 0.0:
            return math.inf
        c = self.scene.model.damping
        return c / w2 if c > 0 else 0.0

    def _configure_adaptive(self, s: Scene):
        """Set up the bound that follows the state (issue #8 part 4).

        A mass-spring body's tangent stiffness changes with its shape (springs rotate and
        stretch: K_s = k[x̂x̂ᵀ + (1 − l/L)₊(I − x̂x̂ᵀ)]), so ω_max computed at rest can be exceeded
        later. With an explicit method and ``on_unstable: substep``, every ``ADAPT_WORK / substeps``
        steps (clamped to ``ADAPT_EVERY``: one iteration costs about one force pass, so the
        overhead stays near ADAPT_ITERS / ADAPT_WORK), ``ADAPT_ITERS`` warm-started power iterations on M^-1/2 K_t(x) M^-1/2
        (:func:`.kernels.tangent_power_iteration`) give λ ≈ ω_el²; when h exceeds
        ``ADAPT_RAISE`` × dt_max(ω) the substep count rises to ⌈dt / (ADAPT_TARGET·dt_max)⌉,
        and it falls (never below ``integrator.substeps``) only when ⌈dt / (ADAPT_LOWER·dt_max)⌉
        is smaller (hysteresis). Needing more than ``max_substeps`` raises
        :class:`SimulationDiverged` naming the stiffest mode before the state goes non-finite.
        A blow-up or an energy-guard stop (state restored to the last good one) triggers a
        re-estimate with ``ADAPT_RECOVER_ITERS`` iterations; if that raises the substep count the
        lost steps are stepped again instead of raising (:meth:`_recover`).
        Navier FD is linear in d (K constant), so its rest bound stays exact and nothing runs.
        """
        it = s.integrator
        self.adaptive_bound = (self._springs is not None and it.method in EXPLICIT
                               and it.on_unstable == "substep" and self.dt_bound > 0.0 and bool(np.any(~self.pinned)))
        self._since_adapt = 0
        self._set_adapt_every()
        self.omega_tangent = None
        if not self.adaptive_bound:
            return
        n = len(self._X)
        self._sqrt_inv_mass = np.sqrt(self._inv_mass)
        self._pi_z = np.zeros((n, 3))
        self._pi_y = np.zeros((n, 3))
        self.omega_tangent = math.sqrt(max(kn.tangent_power_iteration(
            self._X, self._springs.idx, self._springs.par, self._b_idx, self._b_w, self._sqrt_inv_mass, self._pi_z,
            self._pi_y, ADAPT_WARMUP), 0.0))

    def _set_adapt_every(self):
        self.adapt_every = min(max(ADAPT_WORK // self.substeps, ADAPT_EVERY[0]), ADAPT_EVERY[1])

    def _bound_state(self):
        """What the state-following bound keeps between steps: substeps, h (s), dt_bound (s), the
        ω estimates (rad/s) and the power iteration's warm start (copied)."""
        z = self._pi_z.copy() if self.adaptive_bound else None
        return (self.substeps, self.h, self.dt_bound, self.omega_tangent, self.omega_elastic, self.omega_max, z)

    def _restore_rest_bound(self):
        """Back to the bound as it was built at rest (:meth:`reset`): the substep count a run from
        rest starts with, and the same warm start and re-estimate schedule, so that a reset
        simulation repeats a fresh one's trajectory bit for bit (a bound raised by an earlier run
        would otherwise change the substeps of the next one)."""
        n_sub, h, self.dt_bound, self.omega_tangent, self.omega_elastic, self.omega_max, z = self._rest_bound
        if z is not None:
            np.copyto(self._pi_z, z)
        self._since_adapt = 0
        if n_sub != self.substeps:
            self.substeps, self.h = n_sub, h
            self._kernel_tail = (self.substeps, self.h) + self._kernel_tail[2:]
            self._set_adapt_every()

    def _adapt_substeps(self, iters: int = ADAPT_ITERS):
        """Re-estimate ω_el on the current state and re-choose the substep count (see above)."""
        it = self.scene.integrator
        lam = kn.tangent_power_iteration(self._state.x, self._springs.idx, self._springs.par, self._b_idx, self._b_w,
                                         self._sqrt_inv_mass,
                                         self._pi_z, self._pi_y, iters)
        self.omega_tangent = math.sqrt(max(lam, 0.0))
        bound = self._bound_for(self.omega_tangent)
        h = it.dt / self.substeps
        n_sub = self.substeps
        if h > ADAPT_RAISE * bound:
            n_sub = math.ceil(it.dt / (ADAPT_TARGET * bound))
        else:
            lower = max(math.ceil(it.dt / (ADAPT_LOWER * bound)), it.substeps)
            if lower < n_sub:
                n_sub = lower
        if n_sub > it.max_substeps:
            self._snapshot()
            raise SimulationDiverged(
                f"stiffest mode rose to ω_max = {math.sqrt(self.omega_tangent ** 2 + self.omega_contact ** 2):.4g} rad/s "
                f"(at rest {self.omega_max:.4g}); {self.method} needs dt/substeps ≤ {bound:.4g} s, i.e. substeps ≥ {n_sub} "
                f"> max_substeps {it.max_substeps}"
                + ("; forward Euler's bound includes the out-of-plane modes that only c damps (h < c/ω_g²): "
                   "use symplectic_euler" if self.method == "forward_euler" else ""), self.time)
        self.omega_elastic = self.omega_tangent
        self.omega_max = math.sqrt(self.omega_tangent ** 2 + self.omega_contact ** 2)
        self.dt_bound = bound
        if n_sub != self.substeps:
            self.substeps = n_sub
            self.h = it.dt / n_sub
            self._kernel_tail = (self.substeps, self.h) + self._kernel_tail[2:]
            self._set_adapt_every()

    def _initial_state(self, s: Scene) -> State:
        x = np.array(self._X)
        if s.initial is not None and s.initial.radial_offset != 0.0:
            i = int(np.argmax(x[:, 2])) if s.initial.vertex == "top" else s.initial.vertex
            if i >= len(x):
                raise SceneError("initial.vertex", i, f"a vertex index below {len(x)}")
            c = x.mean(axis=0)
            r = x[i] - c
            x[i] += s.initial.radial_offset * r / np.linalg.norm(r)
        return State(x, np.zeros_like(x), 0, np.zeros(3))

    # ------------------------------------------------------------------ API
    @property
    def dt(self) -> float:
        return self.scene.integrator.dt

    @property
    def time(self) -> float:
        return self._state.steps * self.dt

    @property
    def steps(self) -> int:
        return self._state.steps

    @property
    def positions(self) -> np.ndarray:
        v = self._state.x.view()
        v.setflags(write=False)
        return v

    @property
    def velocities(self) -> np.ndarray:
        v = self._state.v.view()
        v.setflags(write=False)
        return v

    @property
    def rest_positions(self) -> np.ndarray:
        return self._X

    @property
    def faces(self) -> np.ndarray:
        return self._faces

    @property
    def mass(self) -> np.ndarray:
        return self._mass

    @property
    def probe_force(self) -> np.ndarray:
        return self._state.probe.copy()

    @property
    def has_contact(self) -> bool:
        return self.scene.contact is not None

    def set_probe(self, center, radius: float | None = None) -> None:
        """Place the spherical tool (centre in m, world frame) for the next steps; None removes it."""
        if center is None:
            self._flg[kn.F_PROBE] = 0
            return
        if self.scene.contact is None:
            raise SceneError("contact", None, "a contact section in the scene to use a probe")
        c = np.asarray(center, dtype=np.float64)
        if c.shape != (3,) or not np.all(np.isfinite(c)):
            raise ValueError(f"probe centre: got {center!r}; allowed: three finite numbers (m)")
        self._prm[kn.P_PROBE:kn.P_PROBE + 3] = c
        if radius is not None:
            if not (math.isfinite(radius) and radius > 0):
                raise ValueError(f"probe radius: got {radius!r}; allowed: a finite number > 0 (m)")
            self._prm[kn.P_PR] = radius
        self._flg[kn.F_PROBE] = 1

    @property
    def probe_center(self):
        return self._prm[kn.P_PROBE:kn.P_PROBE + 3].copy() if self._flg[kn.F_PROBE] else None

    def contact_info(self):
        """The probe contact after the last step, for a local model rendered at the device:
        ``(active, normal (3,), signed depth δ (m), force (3,) N)``.

        Closed bodies: n is the proxy's contact normal and δ > 0 its depth while in contact;
        out of contact, near the body (the kernel tracks the nearest rest-surface point, the
        foot s, while the tool is inside the body's box grown by its radius r), δ = r − (c − s)·n
        ≤ 0 is minus the tool's clearance from the tangent plane at s, so that a device can
        render the touch before the next update; far away, or before any step, n = 0 and δ = 0.
        Open bodies: n is the force's direction and δ is 0 (no depth is defined against a cloth)."""
        c = self._state.contact
        f = self._state.probe.copy()
        if not self.closed:
            if not c[C_ACTIVE]:
                return False, np.zeros(3), 0.0, f
            mag = float(np.linalg.norm(f))
            return True, (f / mag if mag > 0 else np.zeros(3)), 0.0, f
        n = c[C_NORMAL:C_NORMAL + 3].copy()
        if c[C_ACTIVE]:
            return True, n, float(c[C_DEPTH]), f
        centre = self.probe_center
        if centre is None or not float(n @ n) > 0.0:
            return False, np.zeros(3), 0.0, f
        gap = float((centre - c[C_FOOT:C_FOOT + 3]) @ n) - float(self._prm[kn.P_PR])
        return False, n, min(-gap, 0.0), f

    def step(self, n: int = 1) -> None:
        """Advance ``n`` steps of ``dt`` (each of ``substeps`` substeps).

        Every ``SNAPSHOT_EVERY`` steps the state is verified (:mod:`.guard`: finite, bounded, and
        its energy within what the work done on the body explains) and kept as the snapshot to
        return to. Raises :class:`SimulationDiverged` when positions become non-finite or leave
        ten body sizes, or a state fails that budget (a scene with no collider stepped by symplectic
        Euler with the probe off is checked at the end of each kernel call, i.e. up to
        ``SNAPSHOT_EVERY`` − 1 steps late, always before its snapshot, :func:`.kernels.step_explicit`;
        otherwise every step); the body has then been restored
        (:meth:`_restore`: the last verified snapshot, or rest after repeated divergences, the
        proxy letting go of its press over ``contact.reacquire_time``) and can be stepped on.
        With :attr:`adaptive_bound`, every :attr:`adapt_every` steps the stiffest mode is re-estimated
        on the current state and ``substeps``, ``h``, ``dt_bound`` and ``omega_max`` follow it
        (:meth:`_configure_adaptive`).
        """
        target = self._state.steps + n
        while self._state.steps < target:
            if self._since_snapshot >= SNAPSHOT_EVERY:
                self._snapshot()
            k = min(target - self._state.steps, SNAPSHOT_EVERY - self._since_snapshot)
            if self.adaptive_bound:
                k = min(k, self.adapt_every - self._since_adapt)
            try:
                self._advance(k)
            except SimulationDiverged as exc:
                if not self._recover(exc):
                    raise
                continue
            if self.adaptive_bound:
                self._since_adapt += k
                if self._since_adapt >= self.adapt_every:
                    self._since_adapt = 0
                    self._adapt_substeps()

    def _recover(self, exc: SimulationDiverged) -> bool:
        """After a blow-up (the state is already restored to the last good one): with
        :attr:`adaptive_bound`, re-estimate the stiffest mode on that state with
        ``ADAPT_RECOVER_ITERS`` iterations; when it asks for more substeps, take them and step
        the lost steps again (True). Otherwise (or past max_substeps) the caller re-raises."""
        if not self.adaptive_bound:
            return False
        before = self.substeps
        self._adapt_substeps(ADAPT_RECOVER_ITERS)
        if self.substeps <= before:
            return False
        self.warnings.append(f"t={exc.time:.4g} s: {exc.cause}; the stiffest mode had risen to "
                             f"ω_max = {self.omega_max:.4g} rad/s: stepping again from t={self.time:.4g} s "
                             f"with {self.substeps} substeps")
        return True

    def _advance(self, n):
        st = self._state
        self._prm[kn.P_STEP] = st.steps                  # the gusts' clock (core/aero.py, kernels.P_TIME)
        if self._implicit is None:
            status, done = kn.step_explicit(self._explicit_code, n, *self._kernel_tail)
        else:
            status, done = self._implicit.advance(n)
        if status != kn.S_OK:
            t = (st.steps + done + 1) * self.dt
            cause = "non-finite position (NaN/Inf)" if status == kn.S_NONFINITE else \
                f"displacement beyond {self._prm[kn.P_DMAX]:.3g} m (ten body sizes)"
            cause = f"{cause} with {self.method}, h={self.h:g} s"
            self._restore(cause, t)
            raise SimulationDiverged(cause, t)
        st.steps += n
        self._since_snapshot += n

    # ------------------------------------------------------------------ the guard (core/guard.py)
    def _is_good(self) -> bool:
        """Finite and bounded (the budget is :meth:`.guard.EnergyBudget.verify`)."""
        st = self._state
        return kn.check_state(st.x, self._X, self._prm[kn.P_DMAX], self._prm) == kn.S_OK and bool(np.all(np.isfinite(st.v)))

    def _snapshot(self):
        """Keep the current state as the one to return to, if it is verified; a state that
        fails the check is a divergence (restored, then SimulationDiverged)."""
        self._since_snapshot = 0
        why = None if self._is_good() else "non-finite or unbounded state"
        if why is None and self._guard is not None:
            why = self._guard.verify(self)
        if why is None:
            self._good.load(self._state)       # into its own arrays: no allocation per snapshot
            return
        t = self.time
        self._restore(why, t)
        raise SimulationDiverged(why, t)

    @property
    def recoveries(self) -> int:
        """Divergences recovered from since the simulation was built (each restored the body)."""
        return 0 if self._guard is None else self._guard.recoveries

    @property
    def last_recovery(self) -> str:
        return "" if self._guard is None else self._guard.last_recovery

    def _restore(self, cause: str = "divergence", t: float | None = None):
        """Back to the last verified snapshot, or to rest after repeated divergences; the proxy
        lets go of its press over its re-acquisition time (:meth:`.guard.EnergyBudget.recover`)."""
        steps = self._state.steps
        if self._guard is not None:
            where = self._guard.recover(self, cause, self.time if t is None else t, to_rest=not self.adaptive_bound)
            if where == "rest":
                self._state.steps = steps          # simulated time goes on from where it was
        else:
            self._state.load(self._good)
        if self._implicit is not None:
            self._implicit.reset()
        self._since_snapshot = 0
        if kn.check_state(self._state.x, self._X, self._prm[kn.P_DMAX], self._prm) != kn.S_OK:
            self._state.load(self._rest_state)      # never happens with a good snapshot; rest is good
            kn.check_state(self._state.x, self._X, self._prm[kn.P_DMAX], self._prm)

    def reset(self) -> None:
        """Back to the scene's initial state, probe removed, time 0; the state-following bound back
        to its rest substeps and warm start (:meth:`_restore_rest_bound`)."""
        self._state.load(self._rest_state)
        if getattr(self, "_rest_bound", None) is not None:
            self._restore_rest_bound()
        self._good = self._state.copy()
        kn.check_state(self._state.x, self._X, self._prm[kn.P_DMAX], self._prm)
        self._since_snapshot = 0
        self._flg[kn.F_PROBE] = 0
        if self._guard is not None:
            self._guard.anchor(self)
        if self._implicit is not None:
            self._implicit.reset()

    def get_state(self, positions: bool = True) -> State:
        """A copy of the state. ``positions=False`` lets a model whose x, v are derived (a reduced
        one) skip bringing them up to date: for a state that is only set into another simulation of
        the same scene."""
        return self._state.copy()

    # ------------------------------------------------------------------ frames (mesh publishing)
    def frame(self):
        """What :meth:`frame_positions` needs to give this instant's positions later, from another
        thread, without a lock on this simulation: here a copy of x (N,3) m, one memcpy. Cheap
        enough for the 1 kHz physics thread; the work of building the positions (a reduced model's
        reconstruction) is left to whoever calls :meth:`frame_positions`."""
        return self._state.x.copy()

    def frame_positions(self, frame, out: np.ndarray) -> np.ndarray:
        """Vertex positions (N,3) m of a :meth:`frame`, written into ``out`` and returned. Safe to
        call from another thread while this simulation steps."""
        np.copyto(out, frame)
        return out

    def set_state(self, state: State) -> None:
        if state.x.shape != self._X.shape or state.v.shape != self._X.shape:
            raise ValueError(f"state: got shapes {state.x.shape}, {state.v.shape}; allowed: {self._X.shape}")
        self._state.load(state)
        kn.check_state(self._state.x, self._X, self._prm[kn.P_DMAX], self._prm)
        if self._guard is not None:
            self._guard.anchor(self)              # a state given by the caller is the new reference
        self._snapshot()

    # ------------------------------------------------------------------ diagnostics
    def _kinetic_gravity(self) -> tuple[float, float]:
        """(kinetic energy, gravity's potential relative to rest), J, from one pass."""
        return kn.kinetic_gravity_energy(self._state.x, self._state.v, self._X, self._mass, self._g)

    def kinetic_energy(self) -> float:
        return self._kinetic_gravity()[0]

    def elastic_energy(self) -> float:
        """Elastic energy of the model at the current positions, J."""
        return float(self._model.energy(self._state.x))

    def energy(self) -> float:
        """Kinetic + elastic + gravitational potential (relative to rest), J (the kinetic and the
        gravitational parts from one pass: the guard evaluates this at every snapshot)."""
        ke, ug = self._kinetic_gravity()
        e = ke + self.elastic_energy()
        if self.scene.forces.gravity is not None:
            e += ug
        return e

    def stability_margin(self) -> float:
        """1 − h/h_max for the stiffest mode (1 for implicit Euler; ≤ 0 means unstable)."""
        if math.isinf(self.dt_bound):
            return 1.0
        if self.dt_bound <= 0:
            return -math.inf
        return 1.0 - self.h / self.dt_bound

    def max_displacement(self) -> float:
        return float(np.max(np.linalg.norm(self._state.x - self._X, axis=1)))
