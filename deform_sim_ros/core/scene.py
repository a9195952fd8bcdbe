"""Scenes: a YAML file (or dict) naming the body, the model and only the components it needs.

Validated into frozen dataclasses; any unknown key, missing value or value outside its physical
range raises :class:`SceneError` naming the dotted key, the value and the allowed range. Shipped
scenes live in ``config/`` and can be named without a path (``load_scene("sphere")``).

Schema (SI units; frame ``world``, z up, REP 103)::

    name: sphere
    body:                                   # exactly one shape
      shape: icosphere                      # icosphere | grid | mesh
      level: 4                              # icosphere: 0..7
      radius: 0.1                           # m
      center: [0, 0, 0]                     # m
      # grid: rows, cols (≥2), spacing (m), origin [x,y,z] (row 0 on top, flag in the x–z plane)
      # mesh: path (relative to the scene file), scale, translate
    model:
      type: navier_fd                       # navier_fd | linear_fem | corotational_fem | mass_spring
      young: 5.0e5                          # Pa (or lame_lambda + lame_mu)
      poisson: 0.3                          # −1 < ν < 0.5
      density: 1000.0                       # kg/m³
      thickness: 0.002                      # m, open bodies only (volume = area × thickness)
      damping: 2.0                          # c, 1/s: viscous −c·m·v (both models)
      # mass_spring: particle_mass (kg) or areal_density (kg/m²), stiffness (N/m), shear_stiffness (N/m),
      #   spring_damping β (N·s/m), bending_stiffness B (N·m, core/bending.py), compression: linear | buckling
      # linear_fem / corotational_fem (closed bodies): young, poisson, density, damping, layers
      #   (icosphere: tetrahedral shells, ≥ level + 1; see core/tetmesh.py); corotational_fem:
      #   rotation polar (exact polar decomposition) | qr (Gram–Schmidt, SOFA's "large", cheaper)
      reduction: {type: modal, modes: 100}  # optional, navier_fd / linear_fem only (core/reduced.py):
      #   the lowest `modes` modes, or `tolerance: ε` (modes with ω < 2π·bandwidth_hz/√ε; bandwidth_hz
      #   default 10, max_modes default 400), exact per-mode integration, static correction at the
      #   probe; closed body, pins only, no gravity/drag/colliders/initial offset
    forces:                                 # only what the scene needs
      - gravity                             # or {gravity: {g: [0, 0, -9.81]}}
      - drag: {coefficient: 0.01, wind: [6, 0, 0]}   # C_a (kg/m), wind velocity (m/s)
      - aero: {wind: [6, 0, 0], density: 1.2, normal_coefficient: 1.2, friction_coefficient: 0.02,
               gust: {intensity: 0.15, time_scale: 0.5, seed: 0}}   # per-face wind load (core/aero.py)
    constraints:
      - pin: {below_z: -0.08}               # or indices: [..], grid: [[r, c], ..], above_z
      - pole: {radius: 0.01, restitution: 0.5, static_friction: 0.5, kinetic_friction: 0.4,
               bounce_threshold: 0.01, axis_xy: [0, 0], edges: false}   # e on impacts only; Coulomb μ_s ≥ μ_k;
               # edges: true — a mass-spring body's springs collide with the pole too (a cloth wraps it)
               # response: paper — eqs. 12–14 as printed, v ← k v_n + β v_t (normal_factor k ∈ [−1, 0],
               #   tangent_factor β ∈ [0, 1]) instead of restitution and Coulomb friction
      - floor: {z: -0.5, restitution: 0.2, static_friction: 0.5, kinetic_friction: 0.5}
        # (friction: μ, the key of older scenes, sets μ_s = μ_k = μ)
    contact: {probe_radius: 0.01}           # m; proxy contact (see core/contact.py); optional:
                                            #   stiffness (N/m, the tool's own; rigid if omitted),
                                            #   max_speed (m/s), reacquire_time (s), max_depth (m)
    integrator: {method: symplectic_euler, dt: 1.0e-3, substeps: 1, on_unstable: substep,
                 max_substeps: 1000, energy_guard: true}
    initial: {vertex: top, radial_offset: 0.01}       # optional perturbation (paper Fig. 3)
"""
from __future__ import annotations

import math
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from .errors import SceneError
from .icosphere import MAX_LEVEL

class _Loader(yaml.SafeLoader):
    """SafeLoader that also reads ``1e7`` / ``2.0e7`` as floats (YAML 1.2 style; PyYAML's 1.1
    resolver needs ``2.0e+7`` and would hand back a string)."""


_Loader.add_implicit_resolver(
    "tag:yaml.org,2002:float",
    re.compile(r"""^(?:[-+]?(?:[0-9][0-9_]*)\.[0-9_]*(?:[eE][-+]?[0-9]+)?
    |[-+]?(?:[0-9][0-9_]*)(?:[eE][-+]?[0-9]+)
    |\.[0-9_]+(?:[eE][-+]?[0-9]+)?
    |[-+]?\.(?:inf|Inf|INF)
    |\.(?:nan|NaN|NAN))$""", re.X),
    list("-+0123456789."))


def yaml_load(text: str):
    """Parse YAML text with :class:`_Loader`."""
    return yaml.load(text, Loader=_Loader)


CONFIG_DIR = Path(__file__).resolve().parents[2] / "config"
MODEL_TYPES = ("navier_fd", "linear_fem", "corotational_fem", "mass_spring")
METHODS = ("forward_euler", "symplectic_euler", "rk4", "implicit_euler")
ON_UNSTABLE = ("substep", "refuse", "ignore")


@dataclass(frozen=True)
class Body:
    shape: str
    level: int = 4
    radius: float = 0.1
    center: tuple = (0.0, 0.0, 0.0)
    rows: int = 8
    cols: int = 10
    spacing: float = 0.05
    origin: tuple = (0.0, 0.0, 0.0)
    mesh: str | None = None
    scale: float = 1.0
    translate: tuple = (0.0, 0.0, 0.0)


@dataclass(frozen=True)
class Model:
    type: str
    lam: float = 0.0             # Pa
    mu: float = 0.0              # Pa
    density: float = 1000.0      # kg/m³
    thickness: float = 0.002     # m
    damping: float = 0.0         # 1/s
    particle_mass: float = 0.01  # kg
    stiffness: float = 100.0     # N/m
    shear_stiffness: float = 100.0
    spring_damping: float = 0.0  # N·s/m
    layers: int | None = None    # FEM on an icosphere: tetrahedral shells (None: tetmesh's default)
    rotation: str = "polar"      # corotational_fem: element rotation, polar (exact) or qr (SOFA "large")
    reduction: "Reduction | None" = None   # navier_fd / linear_fem: reduced (modal) model (core/reduced.py)
    bending_stiffness: float = 0.0   # mass_spring: B, N·m (flexural rigidity per width; core/bending.py)
    compression: str = "linear"      # mass_spring: linear (eqs. 4–5) | buckling (Choi & Ko 2002 plateau)
    areal_density: float | None = None   # mass_spring: ρ_A kg/m² (lumped by vertex area) instead of particle_mass


@dataclass(frozen=True)
class Reduction:
    """``model.reduction``: the lowest ``modes`` vibration modes of the anchored body, or as many
    as ``tolerance`` asks for (modes with ω < 2π·bandwidth_hz/√tolerance: the omitted ones answer
    a load of bandwidth f quasi-statically within (2πf/ω)² ≤ tolerance), plus a static correction
    at the probe (:mod:`.reduced`)."""

    type: str = "modal"
    modes: int | None = None
    tolerance: float | None = None
    bandwidth_hz: float = 10.0
    max_modes: int = 400


REDUCED_MODELS = ("navier_fd", "linear_fem")


@dataclass(frozen=True)
class Aero:
    """``forces: [{aero: {...}}]``: the wind's load on each face (core/aero.py)."""

    wind: tuple = (0.0, 0.0, 0.0)       # mean wind, m/s
    density: float = 1.2                # ρ_air, kg/m³
    normal_coefficient: float = 1.2     # C_n (pressure, along the normal)
    friction_coefficient: float = 0.02  # C_t (skin friction, along the face; both sides)
    gust_intensity: tuple = (0.0, 0.0, 0.0)   # σ_k / |wind| per component
    gust_time_scale: float = 0.5        # T, s (OU autocorrelation exp(−|τ|/T))
    gust_seed: int = 0


@dataclass(frozen=True)
class Forces:
    gravity: tuple | None = None      # m/s²
    drag: float | None = None         # C_a, kg/m
    wind: tuple = (0.0, 0.0, 0.0)     # m/s
    aero: Aero | None = None


@dataclass(frozen=True)
class Pin:
    indices: tuple = ()
    grid: tuple = ()
    below_z: float | None = None
    above_z: float | None = None


@dataclass(frozen=True)
class Pole:
    radius: float = 0.01              # contact tolerance ε from the axis, m
    restitution: float = 0.5          # e: rebound speed / impact speed (impacts only)
    static_friction: float = 0.5      # μ_s (Coulomb)
    kinetic_friction: float = 0.4     # μ_k ≤ μ_s
    axis_xy: tuple = (0.0, 0.0)       # m
    bounce_threshold: float = 0.01    # m/s: slower arrivals stop without rebound
    edges: bool = False               # springs (cloth edges) collide too, not only particles
    response: str = "coulomb"         # coulomb (restitution + Coulomb friction) | paper (eqs. 12–14)
    normal_factor: float = -0.3       # paper: k of v ← k v_n + β v_t (k < 0 reflects)
    tangent_factor: float = 0.9       # paper: β


@dataclass(frozen=True)
class Floor:
    z: float = 0.0
    restitution: float = 0.2
    static_friction: float = 0.5
    kinetic_friction: float = 0.5
    bounce_threshold: float = 0.01


@dataclass(frozen=True)
class Contact:
    probe_radius: float = 0.01   # m
    stiffness: float | None = None   # N/m: the tool's own normal stiffness (None: rigid tool)
    max_speed: float = 0.5       # m/s: the proxy's speed limit (depth and sliding)
    reacquire_time: float = 0.05  # s: time constant 1/ω of the re-acquisition after a jump
    max_depth: float | None = None   # m: deepest proxy press (None: the probe radius)


@dataclass(frozen=True)
class Integrator:
    method: str = "symplectic_euler"
    dt: float = 1.0e-3
    substeps: int = 1
    on_unstable: str = "substep"
    max_substeps: int = 1000
    energy_guard: bool = True    # stop when energy grows with nothing feeding it in


@dataclass(frozen=True)
class Initial:
    vertex: Any = "top"
    radial_offset: float = 0.0


@dataclass(frozen=True)
class Scene:
    name: str
    body: Body
    model: Model
    forces: Forces = field(default_factory=Forces)
    pins: tuple = ()
    pole: Pole | None = None
    floor: Floor | None = None
    contact: Contact | None = None
    integrator: Integrator = field(default_factory=Integrator)
    initial: Initial | None = None
    source: str | None = None

    def with_integrator(self, **changes) -> "Scene":
        """A copy with integrator fields replaced (validated)."""
        d = {k: getattr(self.integrator, k) for k in Integrator.__dataclass_fields__}
        d.update({k: v for k, v in changes.items() if v is not None})
        from dataclasses import replace
        return replace(self, integrator=_integrator(d, "integrator"))


# ---------------------------------------------------------------------------------------------
# validation helpers

def _mapping(d, where: str) -> dict:
    if d is None:
        return {}
    if not isinstance(d, dict):
        raise SceneError(where, d, "a mapping of keys to values")
    return d


def _keys(d: dict, where: str, allowed) -> None:
    for k in d:
        if k not in allowed:
            raise SceneError(f"{where}.{k}" if where else str(k), d[k], f"a known key: one of {sorted(allowed)}")


def _num(d: dict, key: str, where: str, default=None, lo=None, hi=None, lo_open=False, hi_open=False, required=False):
    path = f"{where}.{key}"
    if key not in d:
        if required:
            raise SceneError(path, None, "a value (this key is required)")
        return default
    v = d[key]
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise SceneError(path, v, "a number")
    v = float(v)
    rng = ("(" if lo_open else "[") + ("-inf" if lo is None else f"{lo:g}") + ", " + ("inf" if hi is None else f"{hi:g}") + (")" if hi_open else "]")
    if not math.isfinite(v) or (lo is not None and (v < lo or (lo_open and v == lo))) or (hi is not None and (v > hi or (hi_open and v == hi))):
        raise SceneError(path, v, f"a finite number in {rng}")
    return v


def _int(d: dict, key: str, where: str, default, lo, hi):
    path = f"{where}.{key}"
    if key not in d:
        return default
    v = d[key]
    if isinstance(v, bool) or not isinstance(v, int) or not lo <= v <= hi:
        raise SceneError(path, v, f"an integer from {lo} to {hi}")
    return int(v)


def _vec(d: dict, key: str, where: str, default, n=3):
    path = f"{where}.{key}"
    if key not in d:
        return default
    v = d[key]
    if not isinstance(v, (list, tuple)) or len(v) != n or not all(
            isinstance(c, (int, float)) and not isinstance(c, bool) and math.isfinite(c) for c in v):
        raise SceneError(path, v, f"a list of {n} finite numbers")
    return tuple(float(c) for c in v)


def _choice(d: dict, key: str, where: str, default, choices, required=False):
    path = f"{where}.{key}"
    if key not in d:
        if required:
            raise SceneError(path, None, f"one of {list(choices)} (this key is required)")
        return default
    v = d[key]
    if v not in choices:
        raise SceneError(path, v, f"one of {list(choices)}")
    return v


# ---------------------------------------------------------------------------------------------

def _body(d, base: Path | None) -> Body:
    d = _mapping(d, "body")
    shape = _choice(d, "shape", "body", None, ("icosphere", "grid", "mesh"), required=True)
    if shape == "icosphere":
        _keys(d, "body", {"shape", "level", "radius", "center"})
        return Body(shape, level=_int(d, "level", "body", 4, 0, MAX_LEVEL),
                    radius=_num(d, "radius", "body", 0.1, lo=0, lo_open=True),
                    center=_vec(d, "center", "body", (0.0, 0.0, 0.0)))
    if shape == "grid":
        _keys(d, "body", {"shape", "rows", "cols", "spacing", "origin"})
        rows, cols = _int(d, "rows", "body", 8, 1, 2000), _int(d, "cols", "body", 10, 1, 2000)
        if rows * cols < 2:
            raise SceneError("body.rows", rows, "rows × cols ≥ 2 (at least one spring)")
        return Body(shape, rows=rows, cols=cols,
                    spacing=_num(d, "spacing", "body", 0.05, lo=0, lo_open=True),
                    origin=_vec(d, "origin", "body", (0.0, 0.0, 0.0)))
    _keys(d, "body", {"shape", "path", "scale", "translate"})
    p = d.get("path")
    if not isinstance(p, str) or not p:
        raise SceneError("body.path", p, "a mesh file path (STL, OBJ, PLY), relative to the scene file")
    path = Path(p)
    if not path.is_absolute() and base is not None:
        path = base / path
    return Body(shape, mesh=str(path), scale=_num(d, "scale", "body", 1.0, lo=0, lo_open=True),
                translate=_vec(d, "translate", "body", (0.0, 0.0, 0.0)))


def _model(d) -> Model:
    d = _mapping(d, "model")
    kind = _choice(d, "type", "model", None, MODEL_TYPES, required=True)
    damping = _num(d, "damping", "model", 0.0, lo=0)
    if "reduction" in d and kind not in REDUCED_MODELS:
        why = (" (a co-rotational body's modes turn with its elements; modal warping, Choi & Ko 2005, would "
               "rotate them by a per-vertex rotation and lose the exact modal integration and the exact "
               "static correction at the probe: not provided, see README \"Reduced models\")"
               if kind == "corotational_fem" else " (a mass-spring body is not linear)")
        raise SceneError("model.reduction", d["reduction"], f"a reduction only for a linear model: one of {list(REDUCED_MODELS)}{why}")
    if kind == "mass_spring":
        _keys(d, "model", {"type", "particle_mass", "stiffness", "shear_stiffness", "spring_damping", "damping",
                           "bending_stiffness", "compression", "areal_density"})
        k = _num(d, "stiffness", "model", required=True, lo=0, lo_open=True)
        if ("particle_mass" in d) == ("areal_density" in d):
            raise SceneError("model.particle_mass", d.get("particle_mass"),
                             "exactly one of particle_mass (kg per particle) or areal_density (kg/m², lumped by vertex area)")
        bend = _num(d, "bending_stiffness", "model", 0.0, lo=0)
        comp = _choice(d, "compression", "model", "linear", ("linear", "buckling"))
        if comp == "buckling" and bend == 0.0:
            raise SceneError("model.compression", comp, "linear, or buckling with a bending_stiffness > 0 "
                             "(the buckling load π²B/l comes from it)")
        return Model(kind, damping=damping,
                     particle_mass=_num(d, "particle_mass", "model", 0.0, lo=0, lo_open=True),
                     areal_density=_num(d, "areal_density", "model", None, lo=0, lo_open=True),
                     stiffness=k, shear_stiffness=_num(d, "shear_stiffness", "model", k, lo=0),
                     spring_damping=_num(d, "spring_damping", "model", 0.0, lo=0),
                     bending_stiffness=bend, compression=comp)
    fem = kind in ("linear_fem", "corotational_fem")
    allowed = {"type", "young", "poisson", "lame_lambda", "lame_mu", "density", "damping", "reduction"}
    _keys(d, "model", allowed | ({"layers"} if fem else {"thickness"}) | ({"rotation"} if kind == "corotational_fem" else set()))
    if "young" in d or "poisson" in d:
        if "lame_lambda" in d or "lame_mu" in d:
            raise SceneError("model", "young/poisson and lame_lambda/lame_mu", "either young + poisson or lame_lambda + lame_mu, not both")
        from .navier import lame_from_young
        young = _num(d, "young", "model", required=True, lo=0, lo_open=True)
        nu = _num(d, "poisson", "model", required=True, lo=-1, hi=0.5, lo_open=True, hi_open=True)
        lam, mu = lame_from_young(young, nu)
    else:
        mu = _num(d, "lame_mu", "model", required=True, lo=0, lo_open=True)
        lam = _num(d, "lame_lambda", "model", required=True)
        if not lam > -2.0 * mu / 3.0:
            raise SceneError("model.lame_lambda", lam, f"> -2/3·lame_mu = {-2 * mu / 3:g} Pa (positive bulk modulus)")
    return Model(kind, lam=lam, mu=mu, damping=damping,
                 density=_num(d, "density", "model", 1000.0, lo=0, lo_open=True),
                 thickness=_num(d, "thickness", "model", 0.002, lo=0, lo_open=True),
                 layers=_int(d, "layers", "model", None, 1, 64) if fem else None,
                 rotation=_choice(d, "rotation", "model", "polar", ("polar", "qr")),
                 reduction=_reduction(d["reduction"]) if "reduction" in d else None)


def _reduction(d) -> Reduction:
    w = "model.reduction"
    if not isinstance(d, dict):
        raise SceneError(w, d, "a mapping such as {type: modal, modes: 100} or {type: modal, tolerance: 0.1}")
    _keys(d, w, {"type", "modes", "tolerance", "bandwidth_hz", "max_modes"})
    kind = _choice(d, "type", w, None, ("modal",), required=True)
    if ("modes" in d) == ("tolerance" in d):
        raise SceneError(w, d, "exactly one of modes (a count) or tolerance (the count chosen from it)")
    max_modes = _int(d, "max_modes", w, 400, 1, 5000)
    return Reduction(kind, modes=_int(d, "modes", w, None, 1, 5000),
                     tolerance=_num(d, "tolerance", w, None, lo=0, hi=1, lo_open=True, hi_open=True),
                     bandwidth_hz=_num(d, "bandwidth_hz", w, 10.0, lo=0, lo_open=True), max_modes=max_modes)


def _forces(items) -> Forces:
    if items is None:
        return Forces()
    if not isinstance(items, list):
        raise SceneError("forces", items, "a list of components: gravity, drag")
    g, ca, wind, aero = None, None, (0.0, 0.0, 0.0), None
    for k, it in enumerate(items):
        where = f"forces[{k}]"
        name, opts = (it, {}) if isinstance(it, str) else (next(iter(it)), _mapping(next(iter(it.values())), where)) \
            if isinstance(it, dict) and len(it) == 1 else (None, None)
        if name == "gravity":
            _keys(opts, f"{where}.gravity", {"g"})
            g = _vec(opts, "g", f"{where}.gravity", (0.0, 0.0, -9.81))
        elif name in ("drag", "wind"):
            _keys(opts, f"{where}.{name}", {"coefficient", "wind"})
            ca = _num(opts, "coefficient", f"{where}.{name}", 0.01, lo=0)
            wind = _vec(opts, "wind", f"{where}.{name}", (0.0, 0.0, 0.0))
        elif name == "aero":
            aero = _aero(opts, f"{where}.aero")
        else:
            raise SceneError(where, it, "a component: 'gravity', {drag: {coefficient, wind}} or {aero: {wind, ...}}")
    return Forces(gravity=g, drag=ca, wind=wind, aero=aero)


def _aero(opts: dict, w: str) -> Aero:
    _keys(opts, w, {"wind", "density", "normal_coefficient", "friction_coefficient", "gust"})
    gust = _mapping(opts.get("gust"), f"{w}.gust")
    _keys(gust, f"{w}.gust", {"intensity", "time_scale", "seed"})
    inten = gust.get("intensity", 0.0)
    if isinstance(inten, (int, float)) and not isinstance(inten, bool):
        inten = [inten] * 3
    inten = _vec({"intensity": inten}, "intensity", f"{w}.gust", (0.0, 0.0, 0.0))
    if any(c < 0 or c > 2 for c in inten):
        raise SceneError(f"{w}.gust.intensity", inten, "turbulence intensities σ/|U| in [0, 2] (one, or one per axis)")
    seed = gust.get("seed", 0)
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise SceneError(f"{w}.gust.seed", seed, "an integer ≥ 0")
    return Aero(wind=_vec(opts, "wind", w, (0.0, 0.0, 0.0)),
                density=_num(opts, "density", w, 1.2, lo=0, lo_open=True),
                normal_coefficient=_num(opts, "normal_coefficient", w, 1.2, lo=0, hi=10),
                friction_coefficient=_num(opts, "friction_coefficient", w, 0.02, lo=0, hi=10),
                gust_intensity=inten,
                gust_time_scale=_num(gust, "time_scale", f"{w}.gust", 0.5, lo=1e-3, hi=100.0),
                gust_seed=seed)


def _constraints(items):
    if items is None:
        return (), None, None
    if not isinstance(items, list):
        raise SceneError("constraints", items, "a list of pin / pole / floor entries")
    pins, pole, floor = [], None, None
    for k, it in enumerate(items):
        where = f"constraints[{k}]"
        if not (isinstance(it, dict) and len(it) == 1):
            raise SceneError(where, it, "a one-key mapping: pin, pole or floor")
        name, opts = next(iter(it.items()))
        opts = _mapping(opts, f"{where}.{name}")
        w = f"{where}.{name}"
        if name in ("pin", "anchor"):
            _keys(opts, w, {"indices", "grid", "below_z", "above_z"})
            idx = opts.get("indices", [])
            if not isinstance(idx, list) or not all(isinstance(i, int) and not isinstance(i, bool) and i >= 0 for i in idx):
                raise SceneError(f"{w}.indices", idx, "a list of vertex indices (integers ≥ 0)")
            grid = opts.get("grid", [])
            if not isinstance(grid, list) or not all(isinstance(p, list) and len(p) == 2 and all(isinstance(c, int) for c in p) for p in grid):
                raise SceneError(f"{w}.grid", grid, "a list of [row, col] pairs (integers; negative counts from the end)")
            pins.append(Pin(tuple(idx), tuple(tuple(p) for p in grid), _num(opts, "below_z", w), _num(opts, "above_z", w)))
        elif name == "pole":
            _keys(opts, w, {"radius", "restitution", "friction", "static_friction", "kinetic_friction",
                            "bounce_threshold", "axis_xy", "edges", "response", "normal_factor",
                            "tangent_factor"})
            mus, muk = _coulomb(opts, w, Pole.static_friction, Pole.kinetic_friction)
            pole = Pole(_num(opts, "radius", w, 0.01, lo=0, lo_open=True),
                        _num(opts, "restitution", w, 0.5, lo=0, hi=1), mus, muk,
                        _vec(opts, "axis_xy", w, (0.0, 0.0), n=2),
                        _num(opts, "bounce_threshold", w, 0.01, lo=0),
                        _choice(opts, "edges", w, False, (True, False)),
                        _choice(opts, "response", w, "coulomb", ("coulomb", "paper")),
                        _num(opts, "normal_factor", w, -0.3, lo=-1, hi=0),
                        _num(opts, "tangent_factor", w, 0.9, lo=0, hi=1))
        elif name == "floor":
            _keys(opts, w, {"z", "restitution", "friction", "static_friction", "kinetic_friction", "bounce_threshold"})
            mus, muk = _coulomb(opts, w, Floor.static_friction, Floor.kinetic_friction)
            floor = Floor(_num(opts, "z", w, 0.0), _num(opts, "restitution", w, 0.2, lo=0, hi=1), mus, muk,
                          _num(opts, "bounce_threshold", w, 0.01, lo=0))
        else:
            raise SceneError(where, name, "pin (alias anchor), pole or floor")
    return tuple(pins), pole, floor


def _coulomb(opts: dict, w: str, mus_default: float, muk_default: float):
    """(μ_s, μ_k) of a collider. ``friction: μ`` (the key of older scenes) is read as one
    Coulomb coefficient for both and cannot be combined with the two new keys. μ_k ≤ μ_s."""
    if "friction" in opts:
        both = [k for k in ("static_friction", "kinetic_friction") if k in opts]
        if both:
            raise SceneError(f"{w}.friction", opts["friction"],
                             f"either friction (one Coulomb μ for both) or static_friction + kinetic_friction, not both (got {both})")
        mu = _num(opts, "friction", w, lo=0, hi=10)
        return mu, mu
    mus = _num(opts, "static_friction", w, mus_default, lo=0, hi=10)
    muk = _num(opts, "kinetic_friction", w, min(muk_default, mus), lo=0, hi=10)
    if muk > mus:
        raise SceneError(f"{w}.kinetic_friction", muk, f"a finite number in [0, static_friction = {mus:g}] (μ_k ≤ μ_s)")
    return mus, muk


def _integrator(d, where="integrator") -> Integrator:
    d = _mapping(d, where)
    _keys(d, where, {"method", "dt", "substeps", "on_unstable", "max_substeps", "energy_guard"})
    return Integrator(_choice(d, "method", where, "symplectic_euler", METHODS),
                      _num(d, "dt", where, 1e-3, lo=0, hi=0.1, lo_open=True),
                      _int(d, "substeps", where, 1, 1, 100000),
                      _choice(d, "on_unstable", where, "substep", ON_UNSTABLE),
                      _int(d, "max_substeps", where, 1000, 1, 1000000),
                      _choice(d, "energy_guard", where, True, (True, False)))


def scene_from_dict(d: dict, source: str | None = None, base: Path | None = None) -> Scene:
    """Validate a scene mapping (as loaded from YAML) into a :class:`Scene`."""
    d = _mapping(d, "scene")
    _keys(d, "", {"name", "frame", "body", "model", "forces", "constraints", "contact", "integrator", "initial"})
    if "body" not in d:
        raise SceneError("body", None, "a body mapping (this key is required)")
    if "model" not in d:
        raise SceneError("model", None, "a model mapping (this key is required)")
    if d.get("frame", "world") != "world":
        raise SceneError("frame", d.get("frame"), "'world' (REP 103: x forward, y left, z up)")
    pins, pole, floor = _constraints(d.get("constraints"))
    contact = None
    if d.get("contact") is not None:
        c = _mapping(d["contact"], "contact")
        _keys(c, "contact", {"probe_radius", "stiffness", "max_speed", "reacquire_time", "max_depth"})
        pr = _num(c, "probe_radius", "contact", 0.01, lo=0, lo_open=True)
        contact = Contact(pr, _num(c, "stiffness", "contact", None, lo=0, lo_open=True),
                          _num(c, "max_speed", "contact", 0.5, lo=0, lo_open=True),
                          _num(c, "reacquire_time", "contact", 0.05, lo=0, hi=10.0, lo_open=True),
                          _num(c, "max_depth", "contact", None, lo=0, hi=pr, lo_open=True))
    initial = None
    if d.get("initial") is not None:
        c = _mapping(d["initial"], "initial")
        _keys(c, "initial", {"vertex", "radial_offset"})
        vtx = c.get("vertex", "top")
        if not (vtx == "top" or (isinstance(vtx, int) and not isinstance(vtx, bool) and vtx >= 0)):
            raise SceneError("initial.vertex", vtx, "'top' (highest vertex) or a vertex index ≥ 0")
        initial = Initial(vtx, _num(c, "radial_offset", "initial", 0.0))
    name = d.get("name", Path(source).stem if source else "scene")
    return Scene(name=str(name), body=_body(d["body"], base), model=_model(d["model"]),
                 forces=_forces(d.get("forces")), pins=pins, pole=pole, floor=floor, contact=contact,
                 integrator=_integrator(d.get("integrator")), initial=initial, source=source)


def resolve_scene_path(name_or_path) -> Path:
    """A path as given, or the shipped ``config/<name>.yaml`` (source tree or ROS share)."""
    p = Path(name_or_path)
    if p.suffix in (".yaml", ".yml") and p.is_file():
        return p
    import sys
    installed = Path(sys.prefix) / "share" / "deform_sim_ros" / "config"   # pip install (data_files)
    candidates = [CONFIG_DIR / f"{p.name}.yaml", CONFIG_DIR / p.name, installed / f"{p.name}.yaml"]
    try:  # installed in a ROS 2 workspace: share/deform_sim_ros/config
        from ament_index_python.packages import get_package_share_directory
        share = Path(get_package_share_directory("deform_sim_ros")) / "config"
        candidates += [share / f"{p.name}.yaml", share / p.name]
    except Exception:
        pass
    for c in candidates:
        if c.is_file() and _is_scene_file(c):
            return c
    raise SceneError("scene", str(name_or_path), f"an existing YAML file or a shipped scene name {shipped_scenes()}")


def _is_scene_file(path: Path) -> bool:
    """A YAML file with a top-level ``body`` (node parameter files in config/ are not scenes)."""
    try:
        data = yaml_load(path.read_text())
    except (OSError, yaml.YAMLError):
        return False
    return isinstance(data, dict) and "body" in data


def shipped_scenes() -> list[str]:
    """Names of the scenes in config/."""
    return [f.stem for f in sorted(CONFIG_DIR.glob("*.yaml")) if _is_scene_file(f)] if CONFIG_DIR.is_dir() else []


def load_scene(name_or_path) -> Scene:
    """Load and validate a scene from a YAML path or a shipped scene name."""
    if isinstance(name_or_path, Scene):
        return name_or_path
    if isinstance(name_or_path, dict):
        return scene_from_dict(name_or_path)
    path = resolve_scene_path(name_or_path)
    try:
        data = yaml_load(path.read_text())
    except yaml.YAMLError as exc:
        raise SceneError("scene", str(path), f"valid YAML ({exc})") from None
    return scene_from_dict(data, source=str(path), base=path.parent)
