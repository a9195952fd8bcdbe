"""launch/teleop.launch.py run through the real `ros2 launch` machinery, where it is installed.

A PyPI-only install has no launch_ros (docs/ros_tools.md says what is missing and how a ROS
install provides it): the test then skips, naming the missing module. Where launch_ros and
ros2launch import, it builds an install prefix the way colcon lays it out (the ament index marker,
share/deform_sim_ros/{launch,config}, console scripts in lib/deform_sim_ros), finds the launch file
as `ros2 launch deform_sim_ros teleop.launch.py` does (ros2launch's own package lookup) and runs it
with ros2launch's own entry (`launch_a_launch_file`, what the `ros2 launch` verb calls), with
`device:=force_dimension operator:=none`: the test plays the Force Dimension node, presses into
the sphere and expects the contact force back on `robot/command/force`; then SIGINT ends the
launch and every node it started.
"""
import os
import re
import shutil
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
NODES = ("sim_node", "probe_node", "virtual_device", "operator_demo", "recorder")

_RUN = textwrap.dedent("""
    import sys
    from ros2launch.api import get_share_file_path_from_package, launch_a_launch_file
    path = get_share_file_path_from_package(package_name="deform_sim_ros", file_name="teleop.launch.py")
    print("launch file:", path, flush=True)
    sys.exit(launch_a_launch_file(launch_file_path=path, launch_file_arguments=sys.argv[1:],
                                  noninteractive=True))
""")


def _prefix(root: Path) -> Path:
    """An install prefix as colcon lays one out for this package (test_ament_layout.py checks
    colcon's own), pointing at this checkout."""
    prefix = root / "install"
    (prefix / "share" / "ament_index" / "resource_index" / "packages").mkdir(parents=True)
    (prefix / "share" / "ament_index" / "resource_index" / "packages" / "deform_sim_ros").write_text("")
    share = prefix / "share" / "deform_sim_ros"
    share.mkdir()
    for d in ("launch", "config"):                  # copies: ros2launch's lookup does not follow links
        shutil.copytree(REPO / d, share / d)
    shutil.copy2(REPO / "package.xml", share / "package.xml")
    lib = prefix / "lib" / "deform_sim_ros"
    lib.mkdir(parents=True)
    for name in NODES:
        exe = lib / name
        exe.write_text(f"#!{sys.executable}\nfrom deform_sim_ros.nodes.{name} import main\nmain()\n")
        exe.chmod(0o755)
    return prefix


@pytest.mark.timeout(420)
def test_ros2_launch_runs_the_session_with_a_force_dimension_device(ros_env, graph, tmp_path):
    pytest.importorskip("launch_ros")            # a PyPI-only install: skipped, naming what is missing
    pytest.importorskip("ros2launch")
    from geometry_msgs.msg import Point, Vector3, WrenchStamped

    from conftest import wait_until

    prefix = _prefix(tmp_path)
    env = dict(ros_env)
    env["AMENT_PREFIX_PATH"] = os.pathsep.join(filter(None, [str(prefix), env.get("AMENT_PREFIX_PATH", ""),
                                                             sys.prefix]))
    log = open(tmp_path / "launch.log", "w")
    proc = subprocess.Popen([sys.executable, "-c", _RUN, "scene:=sphere", "device:=force_dimension",
                             "operator:=none"], stdout=log, stderr=subprocess.STDOUT, env=env, cwd=tmp_path,
                            start_new_session=True)
    text = lambda: (tmp_path / "launch.log").read_text(errors="replace")  # noqa: E731
    try:
        pos = graph.publisher("/robot/feedback/position", Point)
        cmd = graph.collect("/robot/command/force", Vector3)
        wrench = graph.collect("/probe/wrench", WrenchStamped)
        wait_until(lambda: len(wrench) > 10 or proc.poll() is not None, 300, what="sim_node's wrenches")
        assert proc.poll() is None, text()[-4000:]
        assert f"launch file: {prefix}/share/deform_sim_ros/launch/teleop.launch.py" in text()
        wait_until(lambda: pos.get_subscription_count() > 0, 60, what="probe_node on robot/feedback/position")
        # the device: 2 cm above the top of the sphere (r = 0.1 m), down at 5 cm/s to 1 cm deep, hold
        t0 = time.monotonic()
        z = 0.12
        while time.monotonic() - t0 < 3.0:
            z = max(0.09, 0.12 - 0.05 * (time.monotonic() - t0))
            pos.publish(Point(x=0.0, y=0.0, z=z))
            time.sleep(0.002)
        forces = [v.z for _, v in graph.snapshot(cmd)]
        assert forces and max(forces) > 0.1, (forces[-20:], text()[-3000:])   # pushed back up, out of the body
        assert "operator_demo" not in text() and "virtual_device" not in text()  # operator:=none
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGINT)
        try:
            rc = proc.wait(timeout=60)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
            rc = proc.wait(timeout=10)
        log.close()
    assert rc == 0, text()[-3000:]
    out = text()
    for node in ("sim_node", "probe_node"):
        assert re.search(rf"\[{node}-\d+\]: process has finished cleanly", out), out[-3000:]
    assert "process has died" not in out, out[-3000:]
