"""Bodies that fit the machine (issue 17 part 4): estimated before they are built, refused by name."""
from __future__ import annotations

import time

import numpy as np
import pytest
import yaml

from deform_sim_ros.bench import scenes
from deform_sim_ros.core import SceneError, Simulation, load_scene, scene_from_dict
from deform_sim_ros.core import footprint as fp


def test_a_level7_fem_sphere_is_refused_before_it_is_built_with_its_estimate_in_one_line():
    d = scenes.sphere(7)
    d["model"]["type"] = "corotational_fem"
    t0 = time.process_time()
    with pytest.raises(SceneError) as e:
        Simulation(scene_from_dict(d), max_memory_mb=4000)
    assert time.process_time() - t0 < 5.0                   # refused from the counts, not after building
    msg = str(e.value)
    assert "\n" not in msg and e.value.field == "body"
    assert "163842 surface vertices" in msg and "max_memory_mb = 4,000 MB" in msg
    est = fp.estimate(scene_from_dict(d), 163842, 327680)
    assert 5500 <= est.memory_mb <= 2 * 5500                 # the issue measured 5.5 GB for it
    assert f"{est.memory_mb:,.0f} MB" in msg


def test_the_default_limit_is_half_the_machine_and_the_environment_overrides_it(monkeypatch):
    monkeypatch.delenv("DEFORM_SIM_MAX_MEMORY_MB", raising=False)
    assert fp.default_max_memory_mb() == pytest.approx(0.5 * fp.machine_memory_mb())
    monkeypatch.setenv("DEFORM_SIM_MAX_MEMORY_MB", "100")
    with pytest.raises(SceneError, match="max_memory_mb = 100 MB"):
        Simulation(load_scene("sphere"))
    monkeypatch.setenv("DEFORM_SIM_MAX_MEMORY_MB", "lots")
    with pytest.raises(SceneError, match="DEFORM_SIM_MAX_MEMORY_MB"):
        Simulation(load_scene("sphere"))


def test_a_964k_face_mesh_is_estimated_in_gigabytes_and_a_shipped_scene_fits():
    d = {"name": "big", "body": {"shape": "mesh", "path": "x.stl"}, "model": {"type": "navier_fd", "young": 4e4,
         "poisson": 0.3, "density": 1000.0}, "constraints": [{"pin": {"below_z": 0.0}}]}
    est = fp.estimate(scene_from_dict(d), 482_000, 964_000)
    assert 3000 <= est.memory_mb <= 2 * 4800                 # measured 4.8 GB
    sim = Simulation(load_scene("sphere_fem"))
    assert sim.footprint.memory_mb < 1024 and not any("large body" in w for w in sim.warnings)


def _scene(tmp_path, verts, faces, model="corotational_fem"):
    import trimesh

    trimesh.Trimesh(verts, faces, process=False).export(tmp_path / "body.stl")
    path = tmp_path / "s.yaml"
    path.write_text(yaml.safe_dump({"body": {"shape": "mesh", "path": "body.stl"},
                                    "model": {"type": model, "young": 4e4, "poisson": 0.3, "density": 1000.0},
                                    "constraints": [{"pin": {"below_z": 0.01}}]}))
    return load_scene(str(path))


TET_V = np.array([[0, 0, 0], [0.1, 0, 0], [0, 0.1, 0], [0, 0, 0.1], [0.1, 0.1, 0.1]], float)
TET_F = np.array([[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]])


def test_non_manifold_and_open_meshes_are_refused_for_volumetric_models_with_the_reason(tmp_path):
    fin = np.vstack([TET_F, [[1, 2, 4]]])                    # a fin on edge 1–2: three faces share it
    with pytest.raises(SceneError, match=r"non-manifold mesh \(1 edges shared by three or more faces\)"):
        Simulation(_scene(tmp_path, TET_V, fin))
    with pytest.raises(SceneError, match="non-manifold"):
        Simulation(_scene(tmp_path, TET_V, fin, "navier_fd"))
    with pytest.raises(SceneError, match=r"open mesh \(3 boundary edges\).*watertight"):
        Simulation(_scene(tmp_path, TET_V[:4], TET_F[:3]))
    flipped = TET_F.copy()
    flipped[3] = flipped[3, ::-1]
    with pytest.raises(SceneError, match="inconsistently wound"):
        Simulation(_scene(tmp_path, TET_V[:4], flipped))
