# virtual_device parameters: a simulated haptic device held by a modelled hand (closed loop).
# m·a = F_h + sat(F_fb) − b·v − F_c·v/|v|,  F_h = k_h·(x_t − x) + b_h·(v_t − v)   (docs/nodes.md)
/**/virtual_device:               # this node in any namespace (-r __ns:=/robot1 too)
  ros__parameters:
    scene: sphere                    # geometry source of the target motion (shipped scene name or path)
    motion: auto                     # auto | press | stroke | push_flag | hold
    depth: 0.01                      # m, target depth below the rest surface (flag: behind the cloth)
    clearance: 0.02                  # m above the surface at the start of a cycle
    period: 2.0                      # s per cycle
    stroke_angle: 0.5                # rad, half-arc of a stroke
    flag_point: [0.10, 0.0, 0.75]    # m, where push_flag pushes the hanging flag
    settle_s: 1.0                    # s before the first push
    aim_at_particle: true            # push_flag: aim at the settled cloth particle nearest flag_point
    device_scale: 1.0                # probe_node's scale and offset, to aim in the world
    device_offset: [0.0, 0.0, 0.0]
    rate_hz: 1000.0                  # Hz, integration step and operator/pose rate
    duration_s: 0.0                  # s, 0 = forever
    mass_kg: 0.045                   # kg, apparent mass of the handle
    viscous_n_s_per_m: 0.05          # N·s/m, device viscous friction b
    coulomb_n: 0.04                  # N, device Coulomb friction F_c
    max_force_n: 3.3                 # N, motor limit (Geomagic Touch peak)
    hand_stiffness_n_per_m: 200.0    # N/m, hand grip stiffness k_h
    hand_damping_n_s_per_m: 4.0      # N·s/m, hand grip damping b_h
    feedback_timeout_s: 0.1          # s, older (or no) feedback counts as zero
    passivity: true                  # passivity controller on the feedback (shipped: tdpa_er; false: observer only)
    controller: tdpa_er              # tdpa_er (no chatter) | tdpa (Hannaford & Ryu 2002); docs/teleop.md
    passivity_alpha_max: 0.0         # N·s/m, its damping limit (0: mass_kg · rate_hz)
    frame_id: device
    start_timeout_s: 180.0           # s: move only once the loop is closed (pose and feedback matched, a first feedback); fail after this (0: do not wait)
    trace_file: ""                   # .npz of the loop's trace, written at exit (empty: off)
    trace_max_s: 120.0               # s of trace kept
    executor: events                 # events | single
