"""Measured largest stable dt against the theoretical bound dt_max(method, ω_max, c).

The measurement is the bench's (deform_sim_ros.bench.stability): bisection on dt with
on_unstable='ignore' and one substep, from a seeded random perturbation that holds every mode,
2000 steps, unstable = SimulationDiverged or energy > 100× its start. The theory is the core's
ω_max (ARPACK on M⁻¹K over the free DOF) in the damped bound of core/stability.py.
"""
import math

import numpy as np
import pytest

from deform_sim_ros.bench import analytic, scenes, stability
from deform_sim_ros.core import Simulation, scene_from_dict
from deform_sim_ros.core.stability import dt_max


def _spectral_radius_symplectic(omega, c, h):
    # x'' = −ω²x − c x' with v ← v + h(−ω²x − c v), x ← x + h v
    A = np.array([[1.0 - h * h * omega * omega, h * (1.0 - c * h)], [-h * omega * omega, 1.0 - c * h]])
    return max(abs(np.linalg.eigvals(A)))


@pytest.mark.parametrize("c", [0.0, 5.0, 200.0, 2000.0])
def test_damped_symplectic_bound_is_where_the_step_matrix_leaves_the_unit_circle(c):
    omega = 1479.0
    h = dt_max("symplectic_euler", omega, c)
    assert h == pytest.approx((-c + math.sqrt(c * c + 4 * omega * omega)) / omega ** 2)
    assert _spectral_radius_symplectic(omega, c, h * (1 - 1e-6)) <= 1.0 + 1e-9
    assert _spectral_radius_symplectic(omega, c, h * (1 + 1e-4)) > 1.0
    if c == 0.0:
        assert h == pytest.approx(2.0 / omega)


def test_level4_sphere_symplectic_euler_measured_bound_within_1_percent():
    """The issue's acceptance: |measured/theory − 1| ≤ 1 % on the level-4 sphere (c = 5/s)."""
    r = stability.measure(scenes.sphere(4, damping=5.0), "symplectic_euler", h_min=1e-5, rtol=1e-4)
    assert r["mode_damping"] == 5.0
    assert abs(r["measured_dt"] / r["theory_dt"] - 1.0) <= 0.01, r
    # the measurement brackets the bound: stable just below, unstable just above
    assert r["measured_dt"] <= r["theory_dt"] * 1.001 and r["unstable_dt"] >= r["theory_dt"] * 0.999


def test_heavy_damping_shifts_the_bound_and_the_damped_formula_follows():
    """With c = 200/s on the level-3 sphere 2/ω is 12 % too large; (−c + √(c² + 4ω²))/ω² holds to 1 %."""
    r = stability.measure(scenes.sphere(3, damping=200.0), "symplectic_euler", h_min=1e-5, rtol=1e-4)
    assert abs(r["measured_dt"] / r["theory_dt"] - 1.0) <= 0.01, r
    assert r["measured_dt"] / r["two_over_omega"] < 0.95, r


def test_rk4_bound_on_one_spring():
    d = analytic.spring_dict(0.0)
    r = stability.measure(d, "rk4", h_min=1e-4, rtol=1e-4)
    assert r["omega_max"] == pytest.approx(100.0, rel=1e-9)
    assert r["theory_dt"] == pytest.approx(2.0 * math.sqrt(2.0) / 100.0, rel=1e-9)   # RK4 meets the imaginary axis at 2√2
    assert abs(r["measured_dt"] / r["theory_dt"] - 1.0) <= 0.01, r


def test_core_omega_max_agrees_with_independent_power_iteration():
    sim = Simulation(scene_from_dict(stability.linear_dict(scenes.sphere(3))))
    w = scenes.power_omega(sim.linear_stiffness(), sim.mass, ~sim.pinned, iters=4000)
    assert w == pytest.approx(sim.omega_elastic, rel=1e-3)


def test_forward_euler_without_damping_has_no_stable_step():
    r = stability.measure(analytic.spring_dict(0.0), "forward_euler", h_min=1e-7, rtol=1e-2, steps=2000)
    assert r["theory_dt"] == 0.0
    # a finite run cannot see an arbitrarily slow growth: the measured value is only a finite-horizon one,
    # and it is small (energy ×100 within 2000 steps ⇔ ω²h² ≳ ln(100)/2000)
    assert r["finite_horizon"] and r["measured_dt"] < 3e-3


def test_implicit_euler_is_stable_at_the_largest_dt_the_schema_allows():
    r = stability.measure(scenes.flag(8, 10, stiffness=1e5), "implicit_euler", steps=50)
    assert math.isinf(r["theory_dt"]) and r["censored"] and r["measured_dt"] == pytest.approx(0.1)
