"""The wind's load on a face (core/aero.py), its gusts, and the shipped cloth flags (config/flag.yaml,
flag_wind.yaml): a flag that hangs limp in still air, wraps its pole, and flaps in the wind."""
import math

import numpy as np
import pytest

from deform_sim_ros.core import Simulation, load_scene
from deform_sim_ros.core.aero import aero_forces, gust_at, gust_table

RHO, CN, CT = 1.2, 1.2, 0.1


def _triangle_force(normal_angle_deg, wind=6.0, v=(0.0, 0.0, 0.0)):
    """The aero force (N) on one right triangle (legs 0.1 m, area 5e-3 m², normal +y) in a wind
    along +y turned by ``normal_angle_deg`` about z towards +x; the face moving at ``v``."""
    x = np.array([[0.0, 0.0, 0.0], [0.0, 0.0, 0.1], [0.1, 0.0, 0.0]])   # (b − a) × (c − a) ∥ +y
    vel = np.tile(np.asarray(v, float), (3, 1))
    f = np.zeros((3, 3))
    a = math.radians(normal_angle_deg)
    w = wind * np.array([math.sin(a), math.cos(a), 0.0])
    aero_forces(x, vel, f, np.array([[0, 1, 2]], dtype=np.int32), np.zeros((2, 3)), 0.0, 0.01,
                w[0], w[1], w[2], 0.5 * RHO * CN, 0.5 * RHO * CT)
    return f.sum(axis=0), w


@pytest.mark.parametrize("angle", [0.0, 30.0, 60.0, 90.0])
def test_a_face_feels_pressure_along_its_normal_and_friction_along_itself(angle):
    A = 5e-3
    F, w = _triangle_force(angle)
    n = np.array([0.0, 1.0, 0.0])
    wn = w @ n
    wt = w - wn * n
    want = 0.5 * RHO * CN * A * wn * abs(wn) * n + 0.5 * RHO * CT * A * np.linalg.norm(wt) * wt
    np.testing.assert_allclose(F, want, rtol=1e-12, atol=1e-15)
    if angle == 0.0:
        assert F[1] == pytest.approx(0.5 * RHO * CN * A * 36.0)        # ½ρC_n A U², across the flow
    if angle == 90.0:
        assert abs(F[1]) < 1e-15 and F[0] == pytest.approx(0.5 * RHO * CT * A * 36.0)   # edge-on: friction only


def test_a_face_moving_with_the_wind_feels_nothing_and_one_moving_into_still_air_is_braked():
    F, w = _triangle_force(20.0)
    G, _ = _triangle_force(20.0, v=w)
    assert np.all(np.abs(G) < 1e-15) and np.linalg.norm(F) > 0
    H, _ = _triangle_force(0.0, wind=0.0, v=(0.0, 2.0, 0.0))         # moving along +n in still air
    assert H[1] == pytest.approx(-0.5 * RHO * CN * 5e-3 * 4.0)


def test_seeded_gusts_have_the_ou_statistics_and_repeat_with_their_seed():
    I, T, U = (0.15, 0.1, 0.0), 0.5, 6.0
    tab, dt = gust_table(I, T, U, seed=3)
    assert tab.shape[1] == 3 and np.array_equal(tab[0], tab[-1])        # periodic
    for k in range(3):
        assert tab[:-1, k].std() == pytest.approx(I[k] * U, rel=1e-9, abs=1e-12)
    u = tab[:-1, 0] - tab[:-1, 0].mean()
    lag = int(round(T / dt))
    r = float(np.mean(u * np.roll(u, -lag)) / np.mean(u * u))
    assert r == pytest.approx(math.exp(-1.0), abs=0.05)                 # autocorrelation e^(−τ/T)
    again, _ = gust_table(I, T, U, seed=3)
    other, _ = gust_table(I, T, U, seed=4)
    assert np.array_equal(tab, again) and not np.allclose(tab, other)
    assert np.allclose(gust_at(tab, dt, 1.234), gust_at(tab, dt, 1.234 + dt * (len(tab) - 1)))


def test_the_gusts_are_a_function_of_time_so_a_rewound_run_repeats_bit_for_bit():
    """(fixed substeps: the state-following bound's substep count is not part of the state)"""
    sim = Simulation(load_scene("flag_wind").with_integrator(substeps=6, on_unstable="ignore"))
    sim.step(300)
    st = sim.get_state()
    sim.step(200)
    a = np.array(sim.positions)
    sim.set_state(st)
    sim.step(200)
    assert np.array_equal(a, np.asarray(sim.positions))
    chunked = Simulation(load_scene("flag_wind").with_integrator(substeps=6, on_unstable="ignore"))
    for _ in range(500):
        chunked.step(1)
    assert np.array_equal(a, np.asarray(chunked.positions))


def _pole_clearances(x, edges, axis=(0.0, 0.0)):
    """Smallest horizontal distance (m) of any particle and of any edge to the pole axis."""
    p = x[:, :2] - np.asarray(axis)
    a, b = p[edges[:, 0]], p[edges[:, 1]]
    d = b - a
    t = np.clip(-(a * d).sum(1) / np.maximum((d * d).sum(1), 1e-30), 0.0, 1.0)
    q = a + t[:, None] * d
    return float(np.hypot(p[:, 0], p[:, 1]).min()), float(np.sqrt((q * q).sum(1)).min())


def test_in_still_air_the_flag_hangs_limp_from_its_pins_and_wraps_the_pole():
    sim = Simulation("flag")
    eps = sim.scene.pole.radius
    free = ~sim.pinned
    worst_p = worst_e = np.inf
    for _ in range(500):                              # 5 s, checked every 10 ms
        sim.step(10)
        dp, de = _pole_clearances(np.asarray(sim.positions), sim.edges)
        worst_p, worst_e = min(worst_p, dp), min(worst_e, de)
    x = np.asarray(sim.positions)
    c = x[free].mean(axis=0)
    assert math.hypot(c[0], c[1]) < 0.10              # the free cloth's centroid within 10 cm of the pole
    assert worst_p >= eps - 1e-9 and worst_e >= eps - 1e-6     # never inside the pole: particles nor edges
    r = np.hypot(x[:, 0], x[:, 1])
    touch = free & (r < eps + 0.003)
    ang = np.degrees(np.arctan2(x[touch, 1], x[touch, 0]))
    assert touch.sum() >= 2 and np.ptp(ang) > 90.0    # it lies on the pole, around it
    top = sim.rest_positions[sim.pinned, 2].max()
    assert c[2] < top - 0.25 and np.ptp(x[:, 1]) > 0.02    # hanging down, and out of its plane (folds)


def _flap(sim, seconds=10.0, every=10):
    X = np.asarray(sim.rest_positions)
    cols = sim.scene.body.cols
    free = ~sim.pinned
    fly = np.arange(len(X)) % cols == cols - 1
    hoist = np.arange(len(X)) % cols == 0
    t, speed2, lateral, along = [], [], [], []
    w = np.asarray(sim.scene.forces.aero.wind)
    w = w / np.linalg.norm(w)
    for _ in range(int(round(seconds / (every * sim.dt)))):
        sim.step(every)
        x, v = np.asarray(sim.positions), np.asarray(sim.velocities)
        t.append(sim.time)
        speed2.append(float(np.mean(np.sum(v[free] ** 2, axis=1))))
        d = x[fly].mean(axis=0) - x[hoist].mean(axis=0)
        lateral.append(x[fly, 1].mean())
        along.append(d)
    return np.array(t), np.array(speed2), np.array(lateral), np.array(along), w


def test_in_the_wind_the_flag_flaps_with_a_dominant_frequency_and_its_fly_edge_points_downwind():
    sim = Simulation("flag_wind")
    t, s2, lat, d, w = _flap(sim)
    sel = (t >= 2.0) & (t <= 10.0)
    rms = math.sqrt(float(np.mean(s2[sel])))
    assert rms >= 0.1                                  # m/s: it moves (the paper's model froze: 7.5e-13)
    y = lat[sel] - lat[sel].mean()
    f = np.fft.rfftfreq(len(y), t[1] - t[0])
    p = np.abs(np.fft.rfft(y)) ** 2
    f_dom = float(f[1:][np.argmax(p[1:])])
    print(f"flag_wind: RMS speed {rms:.3f} m/s over 2–10 s, dominant frequency of the fly edge {f_dom:.2f} Hz")
    assert 0.1 <= f_dom <= 20.0
    h = d[sel][:, :2]
    mean = h.mean(axis=0)
    cos = float(mean @ w[:2] / np.linalg.norm(mean))
    assert cos > math.cos(math.radians(30.0)) and np.linalg.norm(mean) > 0.25   # fly edge downwind, flying
    assert np.all(h @ w[:2] > 0.0)                     # and never blown back past the pole


def test_flag_paper_keeps_the_papers_pole_response_v_becomes_k_vn_plus_beta_vt():
    """Paper eqs. 12–14: a particle arriving at the pole leaves with k v_n + β v_t."""
    from deform_sim_ros.core import scene_from_dict
    sc = load_scene("flag_paper")
    assert sc.pole.response == "paper" and sc.model.bending_stiffness == 0 and sc.forces.aero is None
    sim = Simulation(scene_from_dict({
        "body": {"shape": "grid", "rows": 1, "cols": 2, "spacing": 0.5, "origin": [0.0105, 0.0, 0.0]},
        "model": {"type": "mass_spring", "particle_mass": 0.01, "stiffness": 1e-6},
        "constraints": [{"pin": {"indices": [1]}},
                        {"pole": {"radius": 0.01, "response": "paper", "normal_factor": -0.3, "tangent_factor": 0.9}}],
        "integrator": {"method": "symplectic_euler", "dt": 1e-3, "on_unstable": "ignore", "energy_guard": False}}))
    st = sim.get_state()
    st.v[0] = [-1.0, 0.0, 0.5]                       # towards the axis (n = +x), sliding along it
    sim.set_state(st)
    sim.step(1)
    np.testing.assert_allclose(sim.velocities[0], [0.3, 0.0, 0.45], rtol=1e-6, atol=1e-12)
    assert math.hypot(*sim.positions[0, :2]) >= 0.01 - 1e-12        # projected back onto the surface
