"""Thin ROS-side helpers shared by the executables in :mod:`deform_sim_ros.nodes`.

- :mod:`.cdr`        CDR (XCDR1, little endian) encoders written from numpy: the 5120-triangle
  Marker in ~0.2 ms instead of ~30 ms through Python message objects.
- :mod:`.mesh_marker` the body's surface as a TRIANGLE_LIST Marker coloured by displacement.
- :mod:`.params`     declare + validate node parameters from a spec table.
- :mod:`.rate`       a thread that runs a callback on an absolute schedule (1 kHz loops).
- :mod:`.executor`   executor choice (EventsExecutor, fallback SingleThreadedExecutor) and the
  common ``main()`` wrapper: clean exit on SIGINT, exit code 2 on a bad parameter.
- :mod:`.qos`        the QoS profiles of the session's topics.
- :mod:`.teleop`     device→world pose mapping with workspace box and clutch (REP 103 frames).
- :mod:`.feedback`   world wrench → device force: scale, saturation, rate limit.
- :mod:`.pose_guard` rejection of non-finite poses and of jumps faster than a speed limit.
- :mod:`.reacquire`  the probe's critically damped approach to the device (first pose, gap,
  jump, mapping change): never a step.
- :mod:`.loop_gate`  operators move only once their loop is closed (matched, a first feedback).
- :mod:`.trajectories` scripted operator motions (press, stroke, push_flag).
- :mod:`.stats`      running percentiles for diagnostics.

Only :mod:`.executor`, :mod:`.params`, :mod:`.qos` and :mod:`.loop_gate` (at a timeout) import rclpy; the rest is plain numpy so it
is unit-tested without a ROS graph.
"""
