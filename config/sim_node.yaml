# sim_node parameters (ros2 run deform_sim_ros sim_node --ros-args --params-file config/sim_node.yaml)
/**/sim_node:                 # this node in any namespace (-r __ns:=/robot1 too)
  ros__parameters:
    scene: sphere                    # shipped scene name (config/<name>.yaml) or a path: sphere | flag | flag_wind
    physics_rate_hz: 1000.0          # Hz; must be 1/(n·dt) with the scene's dt (1 kHz for dt = 1 ms)
    mesh_rate_hz: 30.0               # Hz, /deformable/mesh (0: off)
    diagnostics_rate_hz: 1.0         # Hz
    max_memory_mb: 0.0               # MB; refuse a body estimated above this (0: half of this machine's memory)
    max_wrench_n: 50.0               # N, clamp of |force| on /probe/wrench
    probe_radius_m: 0.0              # m, 0: the scene's contact.probe_radius
    world_frame: world
    mesh_color_full_scale_m: 0.01    # m of displacement drawn full red; 0: no per-vertex colours
    publish_clock: false             # /clock with the simulated time (for replays with use_sim_time)
    spin_window_us: 200.0            # µs of yield-wait before each physics deadline (jitter vs CPU)
    realtime_priority: 0             # SCHED_FIFO priority of the physics thread (0: off; needs CAP_SYS_NICE)
    executor: events                 # events | single
    max_stamp_lag_ms: 4.0            # ms; stamps further behind ROS time re-anchor (honest time)
    keyframe_period_s: 1.0           # s between deformable/keyframe (whole state: any recording re-simulates from its first)
    publish_local_model: true        # probe/local_model after every tick (probe_node renders it per pose)
    mesh_publisher: auto             # thread | process (a child process encodes/publishes the mesh) | auto (process from 20 000 triangles)
    column_prefetch: true            # reduced models: residual columns around the probe computed ahead of its touch, in a thread of their own
