# operator_demo parameters: a scripted operator publishing /operator/pose at 1 kHz.
/**/operator_demo:                 # this node in any namespace (-r __ns:=/robot1 too)
  ros__parameters:
    scene: sphere                    # geometry source (shipped scene name or path)
    motion: auto                     # auto | press | stroke | push_flag | hold
    rate_hz: 1000.0                  # Hz
    duration_s: 0.0                  # s, 0 = forever
    depth: 0.01                      # m below the rest surface (flag: behind the cloth)
    clearance: 0.02                  # m above the surface at the start of a cycle
    period: 2.0                      # s per cycle
    stroke_angle: 0.5                # rad, half-arc of a stroke
    flag_point: [0.10, 0.0, 0.75]    # m, where push_flag pushes the hanging flag
    settle_s: 1.0                    # s before the first push (the flag falls and hangs)
    aim_at_particle: true            # push_flag: aim at the settled cloth particle nearest flag_point
    device_scale: 1.0                # probe_node's scale and offset, to aim in the world
    device_offset: [0.0, 0.0, 0.0]
    frame_id: device
    start_timeout_s: 180.0           # s: start only once the loop is closed (pose and feedback matched, a first feedback); fail after this (0: do not wait)
    executor: events
