"""Physics core: geometry (B-rep), force models, constraints and contact, integrators, scenes.

Plain numpy/scipy with numba for the hot kernels; nothing here imports ROS.
"""
from .errors import MeshError, SceneError, SimulationDiverged
from .scene import Scene, load_scene, scene_from_dict
from .simulation import Simulation, State

__all__ = ["MeshError", "SceneError", "SimulationDiverged", "Scene", "load_scene", "scene_from_dict", "Simulation", "State"]
