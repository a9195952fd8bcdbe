"""The teleoperation session graph: sim_node, probe_node, the operator and, optionally, the recorder.

    ros2 launch deform_sim_ros teleop.launch.py
    ros2 launch deform_sim_ros teleop.launch.py scene:=flag operator:=operator_demo record:=true
    ros2 launch deform_sim_ros teleop.launch.py namespace:=/robot1 params_file:=/path/session.yaml

Arguments (``ros2 launch deform_sim_ros teleop.launch.py --show-args``):

- ``scene``        the body, for sim_node and for the operator's motion (default sphere_fem)
- ``namespace``    pushes the whole graph, e.g. /robot1 (topics are relative; /diagnostics and
                   /clock stay global)
- ``record``       true: the recorder too, started first, bag in ``bag`` (default false)
- ``params_file``  a parameters file for sim_node, probe_node and the operator (``/**/node_name:``
                   blocks, a ``/**:`` block for all), applied after each node's own
                   config/<node>.yaml (default: none)
- ``use_sim_time`` true: every node runs on /clock, which sim_node then publishes (its simulated
                   time, from 0) (default false)
- ``operator``     virtual_device (closed loop, default), operator_demo (open loop), or none (a
                   real device drives the probe: see ``device``)
- ``device``       probe_node's ``device_profile``: generic (operator/pose, default),
                   geomagic_touch or force_dimension — the real driver's topics (docs/devices.md)
- ``motion``       the operator's script: auto, press, stroke, push_flag, hold (default auto)
- ``bag``          the recorder's output directory (default: bags/session_<UTC time>)

The session starts in order: the recorder, sim_node, probe_node once sim_node has logged "ready"
(kernels compiled, scene loaded: up to two minutes on a cold, busy machine), the operator once
probe_node has; the operator then moves only once its loop is closed (a first feedback: see
deform_sim_ros/ros/loop_gate.py, ``start_timeout_s``).

On a machine without ``ros2 launch`` the same graph is ``demo_session`` (deform_sim_ros/demo.py),
which takes the same options (``--scene --namespace --record/--no-record --params-file
--use-sim-time --operator --motion --out``) and also waits until the recorder's subscriptions are
matched before it starts the operator, so that its bag re-simulates exactly.
"""
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, RegisterEventHandler
from launch.event_handlers import OnProcessIO
from launch.conditions import IfCondition
from launch.substitutions import EqualsSubstitution, IfElseSubstitution, LaunchConfiguration, PathJoinSubstitution
from launch_ros.actions import Node
from launch_ros.substitutions import FindPackageShare

PACKAGE = "deform_sim_ros"
OPERATORS = ("virtual_device", "operator_demo", "none")
DEVICES = ("generic", "geomagic_touch", "force_dimension")      # deform_sim_ros.ros.device_io.PROFILES


def generate_launch_description():
    scene = LaunchConfiguration("scene")
    namespace = LaunchConfiguration("namespace")
    record = LaunchConfiguration("record")
    params_file = LaunchConfiguration("params_file")
    use_sim_time = LaunchConfiguration("use_sim_time")
    operator = LaunchConfiguration("operator")
    motion = LaunchConfiguration("motion")
    bag = LaunchConfiguration("bag")
    device = LaunchConfiguration("device")
    config = PathJoinSubstitution([FindPackageShare(PACKAGE), "config"])

    def parameters(own, **values):
        """The node's own file, then params_file (the own file again when none is given: loading
        a file twice changes nothing), then the launch's values."""
        own_file = PathJoinSubstitution([config, own])
        session_file = IfElseSubstitution(EqualsSubstitution(params_file, ""),
                                          if_value=own_file, else_value=params_file)
        return [own_file, session_file, dict(values, use_sim_time=use_sim_time)]

    def node(executable, own, condition=None, **values):
        return Node(package=PACKAGE, executable=executable, namespace=namespace, output="screen",
                    parameters=parameters(own, **values), condition=condition)

    def after_ready(target, actions):
        """Start ``actions`` once ``target`` has logged its "ready: ..." line (once)."""
        started = []

        def on_io(event):
            if not started and b"ready: " in event.text:     # the node's "ready: ..." log line
                started.append(True)
                return actions
            return None
        return RegisterEventHandler(OnProcessIO(target_action=target, on_stdout=on_io, on_stderr=on_io))

    sim = node("sim_node", "sim_node.yaml", scene=scene, publish_clock=use_sim_time)
    probe = node("probe_node", "probe.yaml", device_profile=device)
    operators = [
        node("virtual_device", "virtual_device.yaml", IfCondition(EqualsSubstitution(operator, "virtual_device")),
             scene=scene, motion=motion),
        node("operator_demo", "operator_demo.yaml", IfCondition(EqualsSubstitution(operator, "operator_demo")),
             scene=scene, motion=motion),
    ]

    return LaunchDescription([
        DeclareLaunchArgument("scene", default_value="sphere_fem",
                              description="scene: a shipped name (config/<name>.yaml) or a scene file"),
        DeclareLaunchArgument("namespace", default_value="",
                              description="namespace of the whole graph, e.g. /robot1"),
        DeclareLaunchArgument("record", default_value="false", choices=["true", "false"],
                              description="start the recorder (first) as well"),
        DeclareLaunchArgument("params_file", default_value="",
                              description="parameters file for the nodes (/**/node_name: blocks), "
                                          "applied after each node's own config/<node>.yaml"),
        DeclareLaunchArgument("use_sim_time", default_value="false", choices=["true", "false"],
                              description="every node on /clock, published by sim_node (simulated time)"),
        DeclareLaunchArgument("operator", default_value="virtual_device", choices=list(OPERATORS),
                              description="virtual_device (closed loop), operator_demo (open loop), or none "
                                          "(a real device: see device)"),
        DeclareLaunchArgument("device", default_value="generic", choices=list(DEVICES),
                              description="probe_node's device_profile: the real driver whose topics it speaks"),
        DeclareLaunchArgument("motion", default_value="auto",
                              description="operator motion: auto, press, stroke, push_flag, hold"),
        DeclareLaunchArgument("bag", default_value="",
                              description="recorder output directory (empty: bags/session_<UTC time>)"),
        # the recorder first: it subscribes to each topic as its publisher appears
        Node(package=PACKAGE, executable="recorder", namespace=namespace, output="screen",
             condition=IfCondition(record),
             parameters=[{"output": bag, "use_sim_time": use_sim_time,
                          "custom_data": [["scene=", scene], "source=teleop.launch.py"]}]),
        # then in order: sim_node; probe_node once sim_node is ready (its kernels compiled, its scene
        # loaded); the operator once probe_node is ready — and the operator itself moves only once
        # its loop is closed (deform_sim_ros/ros/loop_gate.py)
        sim,
        after_ready(sim, [probe]),
        after_ready(probe, operators),
    ])
