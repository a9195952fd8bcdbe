"""The package is a correct ament_python package: colcon builds it into a ROS-style install.

`ros2 run deform_sim_ros <exe>` looks for executables in <prefix>/lib/deform_sim_ros, finds the
package through the ament index marker, and config files in share/deform_sim_ros/config.
"""
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
EXECUTABLES = {"sim_node", "probe_node", "operator_demo", "virtual_device", "recorder", "player", "deform-sim",
               "demo_session", "channel"}


def test_package_xml_is_format_3_with_its_runtime_dependencies():
    from catkin_pkg.package import parse_package
    pkg = parse_package(str(ROOT / "package.xml"))
    assert pkg.name == "deform_sim_ros" and pkg.package_format == 3
    deps = {d.name for d in pkg.exec_depends}
    assert {"rclpy", "geometry_msgs", "visualization_msgs", "diagnostic_msgs", "std_srvs", "python3-numpy", "python3-scipy"} <= deps
    assert pkg.get_build_type() == "ament_python"


@pytest.mark.timeout(300)
def test_colcon_build_installs_executables_where_ros2_run_looks(tmp_path):
    colcon = shutil.which("colcon", path=str(Path(sys.executable).parent)) or shutil.which("colcon")
    assert colcon, "colcon is installed by scripts/bootstrap.sh (requirements.txt)"
    src = tmp_path / "src" / "deform_sim_ros"
    files = subprocess.run(["git", "ls-files", "-co", "--exclude-standard"], cwd=ROOT, capture_output=True, text=True, check=True).stdout.split()
    for f in files:
        if (ROOT / f).is_file():
            (src / f).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(ROOT / f, src / f)
    env = {k: v for k, v in os.environ.items() if not k.startswith("COLCON")}
    r = subprocess.run([colcon, "build", "--base-paths", "src", "--packages-select", "deform_sim_ros"],
                       cwd=tmp_path, capture_output=True, text=True, timeout=280, env=env)
    assert r.returncode == 0, r.stdout + r.stderr
    prefix = tmp_path / "install" / "deform_sim_ros"
    exes = {p.name for p in (prefix / "lib" / "deform_sim_ros").iterdir()}
    assert EXECUTABLES <= exes
    assert (prefix / "share" / "ament_index" / "resource_index" / "packages" / "deform_sim_ros").is_file()
    assert {"sphere.yaml", "flag.yaml", "flag_wind.yaml", "virtual_device.yaml"} <= {p.name for p in (prefix / "share" / "deform_sim_ros" / "config").iterdir()}
    assert (prefix / "share" / "deform_sim_ros" / "package.xml").is_file()
    assert (prefix / "share" / "deform_sim_ros" / "launch" / "teleop.launch.py").is_file()


# ---------------------------------------------------------------- launch/teleop.launch.py
# `launch` / `launch_ros` have no PyPI wheels, so here the launch file is checked without
# importing them: its syntax, the arguments it declares, the executables it starts (all console
# scripts of setup.py) and the config files it names; setup.py installs it to
# share/deform_sim_ros/launch (the colcon test above checks the installed file). Where launch_ros
# is importable (a ROS install), the last test builds the description and lists its arguments.
import ast  # noqa: E402

LAUNCH_FILE = ROOT / "launch" / "teleop.launch.py"
LAUNCH_ARGUMENTS = {"scene", "namespace", "record", "params_file", "use_sim_time"}
SESSION_EXECUTABLES = {"sim_node", "probe_node", "virtual_device", "operator_demo", "recorder"}


def _console_scripts() -> set[str]:
    tree = ast.parse((ROOT / "setup.py").read_text())
    for node in ast.walk(tree):
        if isinstance(node, ast.Dict):
            for k, v in zip(node.keys, node.values):
                if isinstance(k, ast.Constant) and k.value == "console_scripts":
                    return {ast.literal_eval(e).split("=")[0].strip() for e in v.elts}
    raise AssertionError("setup.py has no console_scripts")


def _calls(tree, name: str):
    for node in ast.walk(tree):
        if isinstance(node, ast.Call):
            f = node.func
            if (isinstance(f, ast.Name) and f.id == name) or (isinstance(f, ast.Attribute) and f.attr == name):
                yield node


def test_the_launch_file_declares_the_session_arguments_and_starts_console_scripts():
    source = LAUNCH_FILE.read_text()
    tree = ast.parse(source, str(LAUNCH_FILE))
    compile(tree, str(LAUNCH_FILE), "exec")
    assert any(isinstance(n, ast.FunctionDef) and n.name == "generate_launch_description" for n in tree.body)
    declared = {ast.literal_eval(c.args[0]) for c in _calls(tree, "DeclareLaunchArgument")}
    assert LAUNCH_ARGUMENTS <= declared, declared
    used = {ast.literal_eval(n) for c in _calls(tree, "LaunchConfiguration") for n in c.args}
    assert used == declared                                         # none used undeclared, none unused
    started = {ast.literal_eval(k.value) for c in _calls(tree, "Node") for k in c.keywords
               if k.arg == "executable" and isinstance(k.value, ast.Constant)}
    started |= {ast.literal_eval(c.args[0]) for c in _calls(tree, "node")}     # the file's Node helper
    assert started == SESSION_EXECUTABLES, started
    assert started <= _console_scripts()
    named = {ast.literal_eval(c.args[1]) for c in _calls(tree, "node")}          # each node's own file
    assert named and all((ROOT / "config" / f).is_file() for f in named), named
    for c in _calls(tree, "Node"):
        kw = {k.arg for k in c.keywords}
        assert {"package", "namespace", "parameters"} <= kw, kw
    # the shipped parameter files apply under any namespace
    for f in named:
        assert (ROOT / "config" / f).read_text().count("/**/") >= 1, f


def test_setup_py_installs_the_launch_file_to_share_launch(monkeypatch):
    import setuptools

    captured = {}
    monkeypatch.setattr(setuptools, "setup", lambda **kw: captured.update(kw))
    monkeypatch.chdir(ROOT)
    exec(compile((ROOT / "setup.py").read_text(), "setup.py", "exec"), {"__name__": "__main__"})
    data = dict(captured["data_files"])
    assert "launch/teleop.launch.py" in data["share/deform_sim_ros/launch"]
    assert "config/sim_node.yaml" in data["share/deform_sim_ros/config"]


def test_the_launch_description_builds_where_launch_ros_is_installed():
    pytest.importorskip("launch_ros")
    import importlib.util

    spec = importlib.util.spec_from_file_location("teleop_launch", LAUNCH_FILE)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    ld = mod.generate_launch_description()
    assert LAUNCH_ARGUMENTS <= {a.name for a in ld.get_launch_arguments()}
