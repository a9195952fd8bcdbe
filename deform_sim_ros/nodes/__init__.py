"""Executables (console scripts in lib/deform_sim_ros, and .venv/bin here): thin ROS nodes.

``sim_node`` (simulation at haptic rate), ``probe_node`` (device → probe mapping, force
feedback), ``operator_demo`` (scripted operator), ``recorder`` and ``player`` (bags). Each module
has a ``main()`` and runs with ``python -m deform_sim_ros.nodes.<name>`` too.
"""
