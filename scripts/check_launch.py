"""Run launch/teleop.launch.py for a few seconds with the ROS 2 launch library and check the graph.

    python scripts/check_launch.py namespace:=/robot1 record:=true bag:=/tmp/launch_bag
    python scripts/check_launch.py operator:=operator_demo use_sim_time:=true --seconds 14

Needs ``launch`` and ``launch_ros`` importable and deform_sim_ros found through the ament index
(a ROS 2 Jazzy install with this package built: ``source install/setup.bash``); the project's
own venv has neither (no PyPI wheels), which is why this is a script and not a test. Use a
ROS_DOMAIN_ID of your own and ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST.

It runs ``launch.LaunchService`` on the installed teleop.launch.py with the given arguments,
then, ``--check-after`` s later, a checker process that prints (``CHECK`` lines) the nodes and
topics of the graph, the force feedback received in 3 s and the session nodes' parameters (over
their parameter services), and shuts the launch down at ``--seconds`` (launch sends SIGINT to
every node). Exit code: 0 when every node ended cleanly (exit 0) and force feedback flowed,
1 otherwise.
"""
from __future__ import annotations

import argparse
import os
import sys

CHECKER = r'''
import sys, time
import rclpy
from geometry_msgs.msg import WrenchStamped
from rcl_interfaces.srv import GetParameters
ns = sys.argv[1]
rclpy.init()
n = rclpy.create_node("launch_check")
got = []
n.create_subscription(WrenchStamped, ns + "/operator/force_feedback", got.append, 10)
t = time.monotonic()
while time.monotonic() - t < 3.0:
    rclpy.spin_once(n, timeout_sec=0.05)
print("CHECK nodes:", sorted(b.rstrip("/") + "/" + a for a, b in n.get_node_names_and_namespaces()))
print("CHECK topics:", sorted(t for t, _ in n.get_topic_names_and_types()))
print("CHECK force_feedback messages in 3 s:", len(got),
      "peak |f|:", max(((m.wrench.force.x ** 2 + m.wrench.force.y ** 2 + m.wrench.force.z ** 2) ** 0.5
                        for m in got), default=0.0))
names = {"sim_node": ["scene", "use_sim_time", "publish_clock", "mesh_rate_hz"],
         "probe_node": ["use_sim_time", "max_force_n"], "virtual_device": ["scene", "motion"],
         "operator_demo": ["scene", "motion"], "recorder": ["output", "custom_data"]}
for node, keys in names.items():
    c = n.create_client(GetParameters, f"{ns}/{node}/get_parameters")
    if not c.wait_for_service(timeout_sec=1.0):
        print("CHECK", f"{ns}/{node}", "absent")
        continue
    f = c.call_async(GetParameters.Request(names=keys))
    rclpy.spin_until_future_complete(n, f, timeout_sec=5.0)
    if f.result() is None:
        print("CHECK", f"{ns}/{node}", "no answer")
        continue
    get = {1: "bool_value", 2: "integer_value", 3: "double_value", 4: "string_value", 9: "string_array_value"}
    vals = [getattr(v, get[v.type]) if v.type in get else None for v in f.result().values]
    print("CHECK", f"{ns}/{node}", {k: (list(v) if not isinstance(v, (bool, int, float, str)) else v)
                                    for k, v in zip(keys, vals)})
sys.exit(0 if got else 1)
'''


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("launch_args", nargs="*", help="name:=value arguments of teleop.launch.py")
    ap.add_argument("--seconds", type=float, default=14.0, help="shut the launch down after this long")
    ap.add_argument("--check-after", type=float, default=6.0, help="start the checker after this long")
    a = ap.parse_args(argv)
    args = {}
    for item in a.launch_args:
        if ":=" not in item:
            ap.error(f"{item!r}: expected name:=value")
        k, v = item.split(":=", 1)
        args[k] = v

    from ament_index_python.packages import get_package_share_directory
    from launch import LaunchDescription, LaunchService
    from launch.actions import ExecuteProcess, IncludeLaunchDescription, RegisterEventHandler, Shutdown, TimerAction
    from launch.event_handlers import OnProcessExit
    from launch.launch_description_sources import PythonLaunchDescriptionSource

    path = os.path.join(get_package_share_directory("deform_sim_ros"), "launch", "teleop.launch.py")
    print(f"check_launch: {path} {args}", flush=True)
    codes: dict[str, int] = {}

    def on_exit(event, _context):
        codes[event.action.name] = event.returncode

    ls = LaunchService()
    ls.include_launch_description(LaunchDescription([
        RegisterEventHandler(OnProcessExit(on_exit=on_exit)),
        IncludeLaunchDescription(PythonLaunchDescriptionSource(path), launch_arguments=args.items()),
        TimerAction(period=a.check_after, actions=[
            ExecuteProcess(cmd=[sys.executable, "-c", CHECKER, args.get("namespace", "").rstrip("/")],
                           name="launch_check", output="screen")]),
        TimerAction(period=a.seconds, actions=[Shutdown(reason="check_launch: done")]),
    ]))
    rc = ls.run()
    print("check_launch: exit codes " + ", ".join(f"{k} {v}" for k, v in sorted(codes.items())), flush=True)
    ok = rc == 0 and all(v == 0 for v in codes.values()) and any(k.startswith("launch_check") for k in codes)
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
