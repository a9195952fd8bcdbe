"""Frames for the mesh thread (Simulation.frame / frame_positions): taken in the physics thread,
turned into positions in another, equal to the positions of the instant they were taken."""
from __future__ import annotations

import threading

import numpy as np
import pytest

from deform_sim_ros.bench import scenes
from deform_sim_ros.core import Simulation, load_scene, scene_from_dict


@pytest.fixture(autouse=True)
def _tmp_cache(tmp_path, monkeypatch):
    monkeypatch.setenv("DEFORM_SIM_CACHE", str(tmp_path / "cache"))


def _reduced(level=3, modes=20):
    d = scenes.sphere(level, damping=5.0)
    d["model"]["reduction"] = {"type": "modal", "modes": modes}
    return scene_from_dict(d)


@pytest.mark.parametrize("make", [lambda: load_scene("sphere"), lambda: load_scene("flag"), _reduced],
                         ids=["sphere", "flag", "sphere_l3_modal"])
def test_a_frame_gives_the_positions_of_its_instant_while_the_body_goes_on(make):
    sim = Simulation(make())
    if sim.has_contact:
        top = float(np.max(np.asarray(sim.rest_positions)[:, 2]))
        sim.set_probe((0.0, 0.0, top + sim.scene.contact.probe_radius - 0.004))
    sim.step(40)
    want = np.array(sim.positions)
    frame = sim.frame()
    sim.step(40)                                    # the body moves on after the frame was taken
    assert not np.allclose(np.asarray(sim.positions), want, rtol=0, atol=1e-9)
    out = np.empty_like(want)
    done = []
    t = threading.Thread(target=lambda: done.append(sim.frame_positions(frame, out)))   # another thread
    t.start()
    t.join(30)
    assert done and done[0] is out
    np.testing.assert_allclose(out, want, rtol=0, atol=1e-14)


def test_a_reduced_frame_includes_the_static_correction_of_the_patch():
    sim = Simulation(_reduced())
    sim.set_probe((0.0, 0.0, 0.1 + sim.scene.contact.probe_radius - 0.004))
    sim.step(60)
    assert sim.get_state().patch is not None and sim.residual_columns > 0
    frame = sim.frame()
    out = sim.frame_positions(frame, np.empty_like(np.asarray(sim.positions)))
    modes_only = np.asarray(sim.rest_positions) + (sim._U3.reshape(-1, sim.n_modes) @ frame[0]).reshape(-1, 3)
    np.testing.assert_allclose(out, np.asarray(sim.positions), rtol=0, atol=1e-14)
    assert np.abs(out - modes_only).max() > 1e-5     # the residual moves the patch by more than 10 µm
