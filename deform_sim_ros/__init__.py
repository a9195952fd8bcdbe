"""deform_sim_ros: elastic 3D bodies for virtual-world teleoperation with force feedback.

Layers: :mod:`deform_sim_ros.core` (physics, ROS-free), :mod:`deform_sim_ros.bag` (rosbag2/MCAP),
:mod:`deform_sim_ros.ros` (thin ROS helpers), :mod:`deform_sim_ros.nodes` (executables).
"""
__version__ = "0.1.0"
