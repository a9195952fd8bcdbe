"""Cloth bending (core/bending.py) and the buckling springs: closed forms, Peirce's cantilever,
the implicit path and the stability bound."""
import math

import numpy as np
import pytest
from scipy.integrate import solve_bvp

from deform_sim_ros.core import SceneError, Simulation, scene_from_dict
from deform_sim_ros.core.bending import bending_length, build_bending
from deform_sim_ros.core.grid import grid_faces, grid_faces_other, grid_positions
from deform_sim_ros.core.integrators import ImplicitEulerReference
from deform_sim_ros.core.mass_spring import buckling_load

RHO_A, K_S, G_S = 0.12, 5.0e3, 56.0          # the flag's fabric (config/flag.yaml)
B_FLAG = 1.0e-5                              # N·m (config/flag.yaml)
W = RHO_A * 9.81                             # N/m²


def _roll(X, R):
    """The x–z sheet rolled isometrically onto a cylinder of radius R (axis along z)."""
    x = X.copy()
    x[:, 0] = R * np.sin(X[:, 0] / R)
    x[:, 1] = R * (1.0 - np.cos(X[:, 0] / R))
    return x


@pytest.mark.parametrize("R", [0.1, 0.4])
def test_a_sheet_rolled_onto_a_cylinder_stores_half_B_kappa_squared_per_area(R):
    """E = ½ B κ² A (κ = 1/R) for the interior of the sheet: on a grid (both diagonal
    triangulations) and on a jittered Delaunay mesh; the border row of cells has no stencil."""
    from scipy.spatial import Delaunay
    n, s, B = 41, 0.1 / 40, 2.0
    X = grid_positions(n, n, s)
    bs = build_bending(X, [grid_faces(n, n), grid_faces_other(n, n)], B)
    A = (s * (n - 1)) ** 2
    assert bs.energy(_roll(X, R)) / (0.5 * B * A / R ** 2) == pytest.approx((n - 2) / (n - 1), rel=1e-3)
    rng = np.random.default_rng(1)
    inner = (np.abs(X[:, 0] - 0.05) < 0.049) & (np.abs(X[:, 2] + 0.05) < 0.049)
    Xj = X.copy()
    Xj[np.ix_(inner, [0, 2])] += rng.uniform(-0.25 * s, 0.25 * s, (int(inner.sum()), 2))
    F = Delaunay(Xj[:, [0, 2]]).simplices
    a = 0.5 * np.linalg.norm(np.cross(Xj[F[:, 1]] - Xj[F[:, 0]], Xj[F[:, 2]] - Xj[F[:, 0]]), axis=1)
    F = F[a > 0.1 * s * s].astype(np.int32)          # drop the hull's slivers
    Aj = float(a[a > 0.1 * s * s].sum())
    ratio = build_bending(Xj, F, B).energy(_roll(Xj, R)) / (0.5 * B * Aj / R ** 2)
    assert ratio == pytest.approx(1.0, abs=0.04)       # (n−2)/(n−1) = 0.975 at the border


def test_bending_forces_are_minus_the_energy_gradient_and_the_stiffness_is_constant():
    X = grid_positions(4, 5, 0.05)
    bs = build_bending(X, [grid_faces(4, 5), grid_faces_other(4, 5)], 1e-3)
    rng = np.random.default_rng(0)
    x = X + rng.standard_normal(X.shape) * 0.01
    f = np.zeros_like(x)
    from deform_sim_ros.core.bending import bending_add
    bending_add(x, f, bs.pairs, bs.vals, 1.0)
    g = np.zeros_like(x)
    eps = 1e-6
    for i in range(len(x)):
        for k in range(3):
            xp, xm = x.copy(), x.copy()
            xp[i, k] += eps
            xm[i, k] -= eps
            g[i, k] = (bs.energy(xp) - bs.energy(xm)) / (2 * eps)
    np.testing.assert_allclose(f, -g, atol=1e-9 * np.abs(g).max() + 1e-12)
    np.testing.assert_allclose((bs.stiffness(len(x)) @ x.reshape(-1)).reshape(-1, 3), f, rtol=1e-10, atol=1e-15)
    assert bs.energy(X) < 1e-20 and bs.energy(X @ _rot()) < 1e-20   # flat, and flat rotated: no energy


def _rot():
    c, s = math.cos(0.7), math.sin(0.7)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]]) @ np.array([[1, 0, 0], [0, c, -s], [0, s, c]])


def heavy_elastica_chord_angle(ratio: float) -> float:
    """Chord angle (deg) below the horizontal of a heavy elastica clamped horizontally, overhang
    L = ratio·c, c = (B/w)^(1/3): B θ'' = −w (L − s) cos θ, θ(0) = 0, θ'(L) = 0 (solve_bvp,
    continued in the load from a small one)."""
    s = np.linspace(0.0, 1.0, 201)
    y = np.zeros((4, s.size))
    y[2] = s
    for a in np.linspace(0.0, ratio ** 3, 8)[1:]:
        sol = solve_bvp(lambda t, u, a=a: np.vstack([u[1], -a * (1 - t) * np.cos(u[0]), np.cos(u[0]), np.sin(u[0])]),
                        lambda ua, ub: np.array([ua[0], ub[1], ua[2], ua[3]]), s, y, tol=1e-8, max_nodes=100000)
        assert sol.success
        y = sol.sol(s)
    return math.degrees(math.atan2(y[3, -1], y[2, -1]))


def test_the_heavy_elastica_gives_peirces_41_5_degrees_at_twice_the_bending_length():
    assert heavy_elastica_chord_angle(2.0) == pytest.approx(41.5, abs=0.05)


def peirce_strip(spacing, c, ratio):
    """A 2 × N strip of the flag's fabric (ρ_A, stiffness, shear) with B = w c³, its first two
    columns pinned, overhang L = ratio·c from the clamp line: the strip lies in x–z and gravity
    acts along −y (out of its plane). The discrete clamp line is half a spacing behind the last
    pinned column (that column's bending stencils stand for the cloth within ±s/2 of it; a
    discrete rod does the same), so N − 2 = L/s − ½ cells overhang. Settled by implicit Euler."""
    n = int(round(ratio * c / spacing - 0.5))
    assert n >= 2 and abs((n + 0.5) * spacing - ratio * c) < 1e-9 * c
    sim = Simulation(scene_from_dict({
        "body": {"shape": "grid", "rows": 2, "cols": n + 2, "spacing": spacing},
        "model": {"type": "mass_spring", "areal_density": RHO_A, "stiffness": K_S, "shear_stiffness": G_S,
                  "bending_stiffness": W * c ** 3, "damping": 20.0, "compression": "buckling"},
        "forces": [{"gravity": {"g": [0.0, -9.81, 0.0]}}],
        "constraints": [{"pin": {"grid": [[0, 0], [1, 0], [0, 1], [1, 1]]}}],
        "integrator": {"method": "implicit_euler", "dt": 1e-3}}))
    for _ in range(20):                                          # settle: at most 10 s
        sim.step(500)
        if float(np.max(np.abs(sim.velocities))) < 1e-5:
            break
    assert float(np.max(np.abs(sim.velocities))) < 1e-5          # at rest
    x = np.asarray(sim.positions).reshape(2, n + 2, 3)
    root = 0.5 * (x[:, 0].mean(0) + x[:, 1].mean(0))
    tip = x[:, -1].mean(0)
    return math.degrees(math.atan2(root[1] - tip[1], tip[0] - root[0]))


C_FLAG = bending_length(B_FLAG, W)            # 2.04 cm
C_SHEET = 0.1125                             # m: a stiffer sheet, so that 5 cm spacing resolves 2c


@pytest.mark.parametrize("spacing,c", [(0.05, C_SHEET), (0.01, C_SHEET), (2 * C_FLAG / 4.5, C_FLAG)],
                         ids=["5cm", "1cm", "flag_fabric_0.9cm"])
@pytest.mark.parametrize("ratio", [2.0, 1.0, 3.0])
def test_a_peirce_cantilever_takes_the_heavy_elastica_chord_angle(spacing, c, ratio):
    n = int(round(ratio * c / spacing - 0.5))
    ratio = (n + 0.5) * spacing / c                 # the overhang the grid holds
    want = heavy_elastica_chord_angle(ratio)
    got = peirce_strip(spacing, c, ratio)
    assert got == pytest.approx(want, abs=2.0)
    if abs(ratio - 2.0) < 1e-9:
        assert got == pytest.approx(41.5, abs=2.0)


def test_without_bending_the_strip_hangs_straight_down():
    d = {"body": {"shape": "grid", "rows": 2, "cols": 8, "spacing": 0.01},
         "model": {"type": "mass_spring", "areal_density": RHO_A, "stiffness": K_S, "shear_stiffness": G_S, "damping": 20.0},
         "forces": [{"gravity": {"g": [0.0, -9.81, 0.0]}}],
         "constraints": [{"pin": {"grid": [[0, 0], [1, 0], [0, 1], [1, 1]]}}],
         "integrator": {"method": "implicit_euler", "dt": 1e-3}}
    sim = Simulation(scene_from_dict(d))
    sim.step(3000)
    x = np.asarray(sim.positions).reshape(2, 8, 3)
    assert x[:, -1, 1].mean() < -0.04                   # 6 cm of strip, nearly all of it below the ledge


def test_a_curved_rest_mesh_is_refused_with_the_field_named():
    with pytest.raises(SceneError, match="model.bending_stiffness"):
        Simulation(scene_from_dict({"body": {"shape": "icosphere", "level": 1},
                                    "model": {"type": "mass_spring", "particle_mass": 0.01, "stiffness": 10.0,
                                              "bending_stiffness": 1e-3}}))
    with pytest.raises(SceneError, match="model.compression"):
        scene_from_dict({"body": {"shape": "grid"}, "model": {"type": "mass_spring", "particle_mass": 0.01,
                                                              "stiffness": 10.0, "compression": "buckling"}})


def test_a_compressed_buckling_spring_pushes_with_its_euler_load_and_a_linear_one_with_k():
    def pair(comp):
        return Simulation(scene_from_dict({
            "body": {"shape": "grid", "rows": 1, "cols": 2, "spacing": 0.05},
            "model": {"type": "mass_spring", "particle_mass": 1e-3, "stiffness": K_S, "bending_stiffness": B_FLAG,
                      "compression": comp},
            "constraints": [{"pin": {"indices": [0]}}]}))
    P = float(buckling_load(0.05, B_FLAG))
    assert P == pytest.approx(math.pi ** 2 * B_FLAG / 0.05)
    for comp, want in (("buckling", P), ("linear", K_S * 0.01)):
        sim = pair(comp)
        x = np.array(sim.rest_positions)
        x[1, 0] -= 0.01                                     # 1 cm shorter
        f = sim.elastic_forces(x)
        assert f[1, 0] == pytest.approx(want, rel=1e-9)
        x[1, 0] += 0.02                                     # stretched: the same k either way
        assert sim.elastic_forces(x)[1, 0] == pytest.approx(-K_S * 0.01, rel=1e-9)


def _cloth(method, bending=True, n=6, on_unstable="ignore"):
    m = {"type": "mass_spring", "areal_density": RHO_A, "stiffness": K_S, "shear_stiffness": G_S,
         "spring_damping": 0.02, "damping": 0.2}
    if bending:
        m.update(bending_stiffness=B_FLAG * 100, compression="buckling")
    return scene_from_dict({"body": {"shape": "grid", "rows": n, "cols": n, "spacing": 0.02},
                            "model": m, "forces": [{"gravity": {"g": [0.0, -9.81, 0.0]}}],   # out of its plane
                            "constraints": [{"pin": {"grid": [[0, 0], [-1, 0]]}}],
                            "integrator": {"method": method, "dt": 1e-3, "on_unstable": on_unstable}})


def test_the_compiled_implicit_step_with_bending_agrees_with_the_python_reference():
    a, r = Simulation(_cloth("implicit_euler")), Simulation(_cloth("implicit_euler"))
    r._implicit = ImplicitEulerReference(r, r.h)
    a.step(80)
    r.step(80)
    disp = float(np.max(np.abs(r.positions - r.rest_positions)))
    assert disp > 1e-3
    assert float(np.max(np.abs(a.positions - r.positions))) < 1e-5 * disp


def test_the_stability_bound_at_rest_and_the_state_following_one_include_bending():
    stiff = _cloth("symplectic_euler", on_unstable="substep")
    plain = Simulation(_cloth("symplectic_euler", bending=False, on_unstable="substep"))
    sim = Simulation(stiff)
    assert sim.omega_max > plain.omega_max
    K = sim.linear_stiffness()
    from deform_sim_ros.core.stability import omega_max
    assert sim.omega_elastic_rest == pytest.approx(omega_max(K, sim.mass, ~sim.pinned), rel=1e-9)
    assert sim.adaptive_bound
    assert sim.omega_tangent == pytest.approx(sim.omega_elastic_rest, rel=1e-3)
    # bending alone (springs made negligible) is what the power iteration sees
    d = _cloth("symplectic_euler").model
    only = scene_from_dict({"body": {"shape": "grid", "rows": 6, "cols": 6, "spacing": 0.02},
                            "model": {"type": "mass_spring", "areal_density": RHO_A, "stiffness": 1e-9,
                                      "shear_stiffness": 0.0, "bending_stiffness": d.bending_stiffness},
                            "constraints": [{"pin": {"grid": [[0, 0], [-1, 0]]}}]})
    s2 = Simulation(only)
    assert s2.omega_tangent == pytest.approx(s2.omega_elastic_rest, rel=1e-3)
    assert s2.omega_elastic_rest > 10.0


def test_a_soft_cloths_bending_is_lagged_out_of_the_implicit_matrix_and_stays_close_to_the_full_solve():
    """(h ω_b)² ≤ 0.1: bending enters b and f₀ only (implicit_step.py); against the reference,
    which has it in A, the difference is of order (h ω_b)² of the bending part alone."""
    sc = _cloth("implicit_euler", n=8)
    from dataclasses import replace
    sc = replace(sc, model=replace(sc.model, bending_stiffness=B_FLAG))
    a, r = Simulation(sc), Simulation(sc)
    assert not a._implicit.bending_in_matrix and a._implicit.bending_a < 0.1
    r._implicit = ImplicitEulerReference(r, r.h)
    assert r._implicit._bending()[1] is False          # the reference follows the same rule ...
    r._implicit._Kb_in_A = True                        # ... here it solves with bending in A
    a.step(200)
    r.step(200)
    disp = float(np.max(np.abs(r.positions - r.rest_positions)))
    assert disp > 0.01
    assert float(np.max(np.abs(a.positions - r.positions))) < 1e-3 * disp
