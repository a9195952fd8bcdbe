"""Mass-spring model (paper eqs. 4–14): a spring's period, energy per integrator, damping, the flag."""
import math

import numpy as np
import pytest

from deform_sim_ros.core import SceneError, Simulation, load_scene, scene_from_dict
from deform_sim_ros.core.simulation import State

K, M, L = 10.0, 0.1, 0.1          # N/m, kg, m  → ω = 10 rad/s


def one_spring(method="symplectic_euler", dt=1e-3, beta=0.0, amplitude=0.01, energy_guard=True):
    """One free particle on a spring to a pinned one, stretched by ``amplitude`` along x."""
    return Simulation(scene_from_dict({
        "body": {"shape": "grid", "rows": 1, "cols": 2, "spacing": L},
        "model": {"type": "mass_spring", "particle_mass": M, "stiffness": K, "spring_damping": beta},
        "constraints": [{"pin": {"indices": [0]}}],
        "initial": {"vertex": 1, "radial_offset": amplitude},
        "integrator": {"method": method, "dt": dt, "on_unstable": "ignore", "energy_guard": energy_guard}}))


def trace(sim, seconds):
    n = int(round(seconds / sim.dt))
    u, e = np.empty(n + 1), np.empty(n + 1)
    u[0], e[0] = sim.positions[1, 0] - L, sim.energy()
    for k in range(1, n + 1):
        sim.step(1)
        u[k], e[k] = sim.positions[1, 0] - L, sim.energy()
    return np.arange(n + 1) * sim.dt, u, e


def test_a_single_spring_oscillates_at_sqrt_k_over_m():
    t, u, _ = trace(one_spring(dt=1e-4), 5.0)
    up = np.flatnonzero((u[:-1] < 0) & (u[1:] >= 0))          # upward zero crossings
    tc = t[up] - u[up] * (t[up + 1] - t[up]) / (u[up + 1] - u[up])
    period = np.mean(np.diff(tc))
    assert period == pytest.approx(2 * math.pi / math.sqrt(K / M), rel=1e-3)


def test_energy_stays_bounded_under_symplectic_euler_and_grows_under_forward_euler():
    _, _, e_sym = trace(one_spring("symplectic_euler", dt=5e-3), 20.0)
    _, _, e_fwd = trace(one_spring("forward_euler", dt=5e-3, energy_guard=False), 20.0)
    assert np.max(np.abs(e_sym / e_sym[0] - 1)) < 0.03          # bounded oscillation ~ ωdt/2
    assert e_fwd[-1] / e_fwd[0] > 5.0                             # (1 + ω²dt²)^n growth
    assert np.all(np.diff(e_fwd[::200]) > 0)


def test_forward_euler_energy_growth_is_stopped_by_the_energy_guard():
    from deform_sim_ros.core import SimulationDiverged
    sim = one_spring("forward_euler", dt=5e-3)
    with pytest.raises(SimulationDiverged, match="energy grew"):
        sim.step(4000)
    assert sim.energy() < 20 * 0.5 * K * 0.01 ** 2          # restored to a good state


def test_forward_euler_on_an_undamped_body_warns_that_no_step_is_stable():
    sim = one_spring("forward_euler")
    sc = sim.scene.with_integrator(on_unstable="substep")
    assert any("no stable step" in w for w in Simulation(sc).warnings)


def test_a_damped_spring_decays_at_the_analytic_rate():
    beta = 0.2                                                    # N·s/m → decay rate β/(2m) = 1 /s
    t, u, _ = trace(one_spring("rk4", dt=1e-3, beta=beta), 4.0)
    peaks = np.flatnonzero((u[1:-1] > u[:-2]) & (u[1:-1] >= u[2:])) + 1
    rate = -np.polyfit(t[peaks], np.log(u[peaks]), 1)[0]
    assert rate == pytest.approx(beta / (2 * M), rel=0.01)


def test_rk4_and_implicit_euler_follow_the_spring():
    for method, tol in (("rk4", 1e-6), ("implicit_euler", 0.1)):
        t, u, _ = trace(one_spring(method, dt=1e-3), 1.0)
        exact = 0.01 * np.cos(10.0 * t)
        assert np.max(np.abs(u - exact)) < tol * 0.01 + 1e-9, method


def paper_flag(wind: bool = False):
    """The paper's flag (config/flag_paper.yaml: eqs. 4–14, no bending, no buckling, drag per
    particle); without ``wind`` its drag is left out (the still-air flag of the paper's Fig. 4)."""
    from deform_sim_ros.core.scene import CONFIG_DIR, yaml_load
    d = yaml_load((CONFIG_DIR / "flag_paper.yaml").read_text())
    if not wind:
        d["forces"] = ["gravity"]
    return scene_from_dict(d)


def test_the_flag_hangs_below_its_pins_and_settles():
    sim = Simulation(paper_flag())
    top = sim.rest_positions[sim.pinned, 2].max()
    sim.step(8000)
    ke = sim.kinetic_energy()
    sim.step(2000)
    x = sim.positions
    free = ~sim.pinned
    assert np.all(x[free, 2] < top + 1e-3)
    sag = sim.rest_positions[free, 2].mean() - x[free, 2].mean()
    assert 1e-4 < sag < 0.02              # it sagged, by millimetres: a fabric flag hangs taut
    assert sim.kinetic_energy() < 1e-7 and ke < 1e-6                       # and came to rest


def test_with_wind_the_flag_streams_downwind():
    still, windy = Simulation(paper_flag()), Simulation(paper_flag(wind=True))
    still.step(4000)
    windy.step(4000)
    wind = np.array(windy.scene.forces.wind)
    free = ~windy.pinned
    d_still = (still.positions[free] - still.rest_positions[free]) @ wind / np.linalg.norm(wind)
    d_wind = (windy.positions[free] - windy.rest_positions[free]) @ wind / np.linalg.norm(wind)
    assert d_wind.mean() > d_still.mean() + 0.005
    far = np.arange(windy.scene.body.cols - 1, len(free), windy.scene.body.cols)   # the free edge
    along = lambda sim: (sim.positions[far] - sim.rest_positions[far]) @ wind / np.linalg.norm(wind)
    assert np.all(along(windy) > 0.005) and np.all(np.abs(along(still)) < 1e-3)   # 5 mm+ vs < 1 mm


def test_zero_relative_velocity_gives_zero_drag_not_nan():
    sc = scene_from_dict({"body": {"shape": "grid", "rows": 2, "cols": 2, "spacing": 0.1},
                          "model": {"type": "mass_spring", "particle_mass": 0.01, "stiffness": 10.0},
                          "forces": [{"drag": {"coefficient": 0.1, "wind": [0.0, 0.0, 0.0]}}]})
    sim = Simulation(sc)
    sim.step(10)
    assert np.all(np.isfinite(sim.positions)) and sim.kinetic_energy() == 0.0


def test_no_particle_ends_inside_the_pole_tolerance():
    sim = Simulation("flag")
    eps = sim.scene.pole.radius
    free = ~sim.pinned
    closest = np.inf
    for _ in range(3000):
        sim.step(1)
        d = np.hypot(sim.positions[free, 0], sim.positions[free, 1])
        closest = min(closest, d.min())
    assert closest >= eps - 1e-12
    assert closest < eps + 0.01     # the flag did come to the pole: the collider was exercised


def _on_the_pole(g, dt=1e-3, e=0.5, mus=0.6, muk=0.4, x=None, pole=True, method="symplectic_euler"):
    """Two particles of 10 g, one above the other on the pole surface (x = ε = 1 cm), joined by
    one very soft spring at rest length (they move together, so it never pulls): a particle
    on the pole under the uniform load m g."""
    eps = 0.01
    d = {"body": {"shape": "grid", "rows": 2, "cols": 1, "spacing": 0.05, "origin": [eps if x is None else x, 0.0, 1.0]},
         "model": {"type": "mass_spring", "particle_mass": 0.01, "stiffness": 1e-6},
         "forces": [{"gravity": {"g": list(g)}}],
         "constraints": [{"pole": {"radius": eps, "restitution": e, "static_friction": mus, "kinetic_friction": muk}}] if pole else [],
         "integrator": {"method": method, "dt": dt}}
    return Simulation(scene_from_dict(d))


@pytest.mark.parametrize("method", ["symplectic_euler", "forward_euler", "rk4", "implicit_euler"])
def test_a_particle_resting_on_the_pole_under_a_steady_normal_load_does_not_move(method):
    sim = _on_the_pole([-5.0, 0.0, 0.0], method=method)  # pressed onto the pole with 0.05 N
    sim.step(2000)
    assert np.max(np.abs(sim.velocities)) <= 1e-9
    assert np.max(np.abs(sim.positions - sim.rest_positions)) <= 1e-9


@pytest.mark.parametrize("method", ["symplectic_euler", "rk4"])
@pytest.mark.parametrize("dt", [5e-4, 1e-3])
def test_static_friction_holds_a_particle_below_mu_s_times_the_normal_load(dt, method):
    sim = _on_the_pole([-5.0, 0.0, -0.95 * 0.6 * 5.0], dt=dt, method=method)   # tangential 0.95 μ_s F_n
    sim.step(int(1.0 / dt))
    assert np.max(np.abs(sim.velocities)) <= 1e-9                  # no creep, no bounce
    assert np.max(np.abs(sim.positions - sim.rest_positions)) <= 1e-9


def test_a_tangential_load_above_mu_s_times_the_normal_load_makes_it_slide():
    sim = _on_the_pole([-5.0, 0.0, -1.05 * 0.6 * 5.0])
    sim.step(200)
    assert np.all(sim.velocities[:, 2] < -0.01)
    np.testing.assert_allclose(np.hypot(sim.positions[:, 0], sim.positions[:, 1]), 0.01, rtol=0, atol=1e-12)


def test_kinetic_friction_is_mu_k_times_the_normal_load_whatever_the_step():
    """Dragged down the pole by a tangential load 2 μ_s F_n: friction = load − m dv_t/dt."""
    m, a_n, a_t, muk = 0.01, 5.0, 6.0, 0.4
    forces = {}
    for dt in (5e-4, 1e-3):
        sim = _on_the_pole([-a_n, 0.0, -a_t], dt=dt, muk=muk)
        T = 0.3                                   # slides 0.18 m (the divergence bound is 0.5 m)
        sim.step(int(round(T / dt)))
        vt = -float(sim.velocities[0, 2])
        impulse = m * a_t * T - m * vt            # tangential impulse the pole applied, N·s
        forces[dt] = impulse / T
        assert np.max(np.abs(sim.velocities[:, :2])) <= 1e-9            # stays on the surface
    assert forces[5e-4] == pytest.approx(forces[1e-3], rel=0.02)
    for f in forces.values():
        assert f == pytest.approx(muk * m * a_n, rel=0.02)


def test_a_particle_bouncing_off_the_pole_rebounds_at_e_times_its_impact_speed():
    e = 0.5
    sim = _on_the_pole([0.0, 0.0, 0.0], e=e, x=0.03)
    x = np.array(sim.rest_positions)
    v = np.zeros_like(x)
    v[:, 0] = -1.0                                 # towards the pole at 1 m/s
    sim.set_state(State(x, v, 0, np.zeros(3)))
    sim.step(40)                                   # 2 cm at 1 m/s: it hits after ~20 steps
    np.testing.assert_allclose(sim.velocities[:, 0], e * 1.0, rtol=1e-12)
    assert np.all(np.hypot(sim.positions[:, 0], sim.positions[:, 1]) >= 0.01)


def test_a_slow_arrival_below_the_bounce_threshold_stops_without_rebound():
    sim = _on_the_pole([0.0, 0.0, 0.0], x=0.0105)
    x = np.array(sim.rest_positions)
    v = np.zeros_like(x)
    v[:, 0] = -0.005                                # 5 mm/s < 0.01 m/s
    sim.set_state(State(x, v, 0, np.zeros(3)))
    sim.step(200)                                   # 0.5 mm at 5 mm/s: arrives after 100 steps
    assert np.max(np.abs(sim.velocities)) <= 1e-12


def test_the_pole_friction_keys_are_validated_and_the_old_key_still_loads():
    base = {"body": {"shape": "grid", "rows": 2, "cols": 2, "spacing": 0.05},
            "model": {"type": "mass_spring", "particle_mass": 0.01, "stiffness": 10.0}}
    with pytest.raises(SceneError) as ei:
        scene_from_dict({**base, "constraints": [{"pole": {"static_friction": 0.3, "kinetic_friction": 0.5}}]})
    assert ei.value.field == "constraints[0].pole.kinetic_friction" and ei.value.value == 0.5 and "μ_k ≤ μ_s" in str(ei.value)
    with pytest.raises(SceneError) as ei:
        scene_from_dict({**base, "constraints": [{"pole": {"static_friction": -0.1}}]})
    assert ei.value.field == "constraints[0].pole.static_friction"
    with pytest.raises(SceneError) as ei:
        scene_from_dict({**base, "constraints": [{"pole": {"friction": 0.8, "static_friction": 0.5}}]})
    assert ei.value.field == "constraints[0].pole.friction"
    p = scene_from_dict({**base, "constraints": [{"pole": {"friction": 0.8}}]}).pole
    assert (p.static_friction, p.kinetic_friction) == (0.8, 0.8)


def test_a_particle_resting_on_the_floor_does_not_creep_either():
    d = {"body": {"shape": "grid", "rows": 1, "cols": 2, "spacing": 0.05, "origin": [0.0, 0.0, 0.0]},
         "model": {"type": "mass_spring", "particle_mass": 0.01, "stiffness": 1e-6},
         "forces": [{"gravity": {"g": [1.0, 0.0, -9.81]}}],         # pushed sideways with 0.1 g < μ_s g
         "constraints": [{"floor": {"z": 0.0, "static_friction": 0.5, "kinetic_friction": 0.3}}]}
    sim = Simulation(scene_from_dict(d))
    sim.step(1000)
    assert np.max(np.abs(sim.velocities)) <= 1e-9
    assert np.max(np.abs(sim.positions - sim.rest_positions)) <= 1e-9


def _strain_extremes(sim, seconds, every=10):
    """Largest and smallest spring strain L/l − 1 seen every ``every`` steps over ``seconds``."""
    idx, l = sim._springs.idx, sim._springs.par[:, 0]
    hi, lo = -np.inf, np.inf
    for _ in range(int(round(seconds / sim.dt)) // every):
        sim.step(every)
        x = np.asarray(sim.positions)
        s = np.linalg.norm(x[idx[:, 0]] - x[idx[:, 1]], axis=1) / l - 1.0
        hi, lo = max(hi, s.max()), min(lo, s.min())
    return hi, lo


def test_the_shipped_fabric_flag_hanging_under_gravity_stretches_no_spring_beyond_10_percent():
    """ρ_A = 0.12 kg/m², E₂D ≈ 5 kN/m, G₂D ≈ 56 N/m (config/flag.yaml): the paper's springs, which
    resist compression as tension, hold it taut (the cloth of flag.yaml buckles and hangs limp:
    test_cloth_flag.py)."""
    sim = Simulation(paper_flag())
    hi, lo = _strain_extremes(sim, 3.0)
    assert hi <= 0.10 and lo >= -0.10
    R, C = sim.scene.body.rows, sim.scene.body.cols
    drop = np.asarray(sim.rest_positions)[(R - 1) * C:, 2] - np.asarray(sim.positions)[(R - 1) * C:, 2]
    assert np.all(drop < 0.02)                      # the bottom edge stays within 2 cm of its rest height


def test_the_shipped_fabric_flag_in_the_wind_stays_bounded():
    sim = Simulation("flag_paper")
    hi, lo = _strain_extremes(sim, 3.0)
    assert hi <= 0.10 and lo >= -0.10
    assert sim.max_displacement() < 0.2
