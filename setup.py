"""ament_python package definition for deform_sim_ros.

Console scripts land in lib/deform_sim_ros (setup.cfg), where `ros2 run` looks; inside the
project's own virtual environment (editable install) they are on .venv/bin as well.
"""
import os
from glob import glob

from setuptools import find_packages, setup

PACKAGE = "deform_sim_ros"


def tree(folder):
    """data_files entries installing every file under ``folder`` to share/<pkg>/<folder>/..."""
    out = {}
    for root, _, files in os.walk(folder):
        for f in files:
            out.setdefault(os.path.join("share", PACKAGE, root), []).append(os.path.join(root, f))
    return sorted(out.items())


setup(
    name=PACKAGE,
    version="0.1.0",
    packages=find_packages(exclude=["test", "test.*"]),
    data_files=[
        ("share/ament_index/resource_index/packages", [f"resource/{PACKAGE}"]),
        (f"share/{PACKAGE}", ["package.xml"]),
        (f"share/{PACKAGE}/config", sorted(glob("config/*.yaml"))),
        (f"share/{PACKAGE}/launch", sorted(glob("launch/*.launch.py"))),
    ] + tree("bags"),
    install_requires=["setuptools", "numpy", "scipy", "pyyaml", "trimesh", "mcap", "numba"],
    zip_safe=True,
    maintainer="deform_sim_ros developers",
    maintainer_email="dev@deform-sim.invalid",
    description="Elastic 3D bodies for teleoperation with force feedback (ROS 2 Jazzy).",
    license="Apache-2.0",
    tests_require=["pytest"],
    entry_points={
        "console_scripts": [
            "deform-sim = deform_sim_ros.cli:main",
            "sim_node = deform_sim_ros.nodes.sim_node:main",
            "probe_node = deform_sim_ros.nodes.probe_node:main",
            "operator_demo = deform_sim_ros.nodes.operator_demo:main",
            "virtual_device = deform_sim_ros.nodes.virtual_device:main",
            "recorder = deform_sim_ros.nodes.recorder:main",
            "player = deform_sim_ros.nodes.player:main",
            "demo_session = deform_sim_ros.demo:main",
            "channel = deform_sim_ros.nodes.channel:main",
        ],
    },
)
