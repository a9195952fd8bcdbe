"""Scenes: shipped files load, only listed components are built, bad values are refused by name."""
import copy

import pytest

from deform_sim_ros.core import SceneError, Simulation, kernels as kn, load_scene, scene_from_dict
from deform_sim_ros.core.scene import yaml_load

BASE = {"body": {"shape": "icosphere", "level": 2, "radius": 0.1},
        "model": {"type": "navier_fd", "young": 1e4, "poisson": 0.3, "density": 1000.0},
        "constraints": [{"pin": {"below_z": -0.08}}],
        "integrator": {"method": "symplectic_euler", "dt": 1e-3}}


def with_(path, value):
    d = copy.deepcopy(BASE)
    node = d
    keys = path.split(".")
    for k in keys[:-1]:
        node = node.setdefault(k, {})
    node[keys[-1]] = value
    return d


@pytest.mark.parametrize("name", ["sphere", "sphere_fig3", "flag", "flag_wind"])
def test_shipped_scenes_load_and_step(name):
    sim = Simulation(name)
    sim.step(20)
    assert sim.time == pytest.approx(20 * sim.dt)


def test_the_sphere_scene_is_the_papers_level_4_mesh_with_probe_contact():
    sim = Simulation("sphere")
    assert len(sim.positions) == 2562 and len(sim.faces) == 5120 and sim.has_contact


def test_only_what_a_scene_lists_is_built():
    still, windy, sphere = Simulation("flag"), Simulation("flag_wind"), Simulation("sphere")
    paper = Simulation("flag_paper")
    assert still._flg[kn.F_DRAG] == 0 and windy._flg[kn.F_DRAG] == 0 and paper._flg[kn.F_DRAG] == 1
    assert still._flg[kn.F_AERO] == 1 and windy._flg[kn.F_AERO] == 1 and paper._flg[kn.F_AERO] == 0
    assert len(still._b_idx) > 0 and len(paper._b_idx) == 0 and paper._model.par.shape[1] == 3
    assert sphere._flg[kn.F_AERO] == 0 and len(sphere._b_idx) == 0 and sphere._aero_table.shape == (2, 3)
    assert sphere._flg[kn.F_GRAVITY] == 0 and sphere._flg[kn.F_MODEL] == kn.MODEL_NAVIER and sphere._flg[kn.F_POLE] == 0
    assert sphere._springs is None and still._navier is None
    assert still._flg[kn.F_PROBE] == 0                     # no probe until one is placed


@pytest.mark.parametrize("path,value,field", [
    ("model.poisson", 0.5, "model.poisson"),
    ("model.poisson", 0.7, "model.poisson"),
    ("model.young", -1.0, "model.young"),
    ("model.density", 0.0, "model.density"),
    ("model.damping", -2.0, "model.damping"),
    ("integrator.dt", 0.0, "integrator.dt"),
    ("integrator.dt", -1e-3, "integrator.dt"),
    ("integrator.method", "verlet", "integrator.method"),
    ("integrator.substeps", 0, "integrator.substeps"),
    ("body.level", 8, "body.level"),
    ("body.radius", -0.1, "body.radius"),
    ("body.colour", "red", "body.colour"),
    ("contact.stiffness", -5.0, "contact.stiffness"),
    ("bogus", 1, "bogus"),
    ("model.young", "stiff", "model.young"),
    ("body.center", [0, 0], "body.center"),
])
def test_bad_values_are_refused_with_the_field_named(path, value, field):
    with pytest.raises(SceneError) as err:
        Simulation(scene_from_dict(with_(path, value)))
    assert err.value.field == field
    assert field in str(err.value) and "allowed" in str(err.value)


def test_negative_mass_or_stiffness_is_refused():
    d = {"body": {"shape": "grid", "rows": 2, "cols": 2}, "model": {"type": "mass_spring", "particle_mass": -1.0, "stiffness": 1.0}}
    with pytest.raises(SceneError, match="model.particle_mass"):
        scene_from_dict(d)
    d["model"] = {"type": "mass_spring", "particle_mass": 1.0, "stiffness": -1.0}
    with pytest.raises(SceneError, match="model.stiffness"):
        scene_from_dict(d)


def test_a_missing_value_is_refused():
    d = copy.deepcopy(BASE)
    del d["model"]["young"]
    with pytest.raises(SceneError, match="model.young"):
        scene_from_dict(d)
    with pytest.raises(SceneError, match="model"):
        scene_from_dict({"body": BASE["body"]})


def test_unknown_scene_names_list_the_shipped_ones():
    with pytest.raises(SceneError, match="sphere") as err:
        load_scene("no_such_scene")
    assert "probe" not in str(err.value)                 # node parameter files are not scenes
    with pytest.raises(SceneError, match="shipped scene name"):
        load_scene("probe")


def test_yaml_exponents_without_a_sign_are_numbers():
    assert yaml_load("a: 2.0e7\nb: 1e-3\nc: 5") == {"a": 2.0e7, "b": 1e-3, "c": 5}


def test_pins_by_grid_index_count_from_the_end():
    sim = Simulation("flag")
    assert sim.pinned.sum() == 2 and sim.pinned[0] and sim.pinned[70]
