# probe_node parameters (ros2 run deform_sim_ros probe_node --ros-args --params-file config/probe.yaml)
# Device frame → world: p_w = clamp_box(offset + scale · R(rotation) · p_d). Units SI (REP 103).
/**/probe_node:                 # this node in any namespace (-r __ns:=/robot1 too)
  ros__parameters:
    scale: 1.0                       # world m per device m
    offset: [0.0, 0.0, 0.0]          # m, world position of the device origin
    rotation_rpy: [0.0, 0.0, 0.0]    # rad, device → world as fixed-axis roll, pitch, yaw ...
    rotation_xyzw: [0.0, 0.0, 0.0, 1.0]  # ... or as a quaternion (one of the two, the other identity)
    workspace_min: [-1.0, -1.0, -1.0]   # m, world workspace box
    workspace_max: [1.0, 1.0, 1.5]
    force_scale: 1.0                 # device N per world N (0.01-100; saturated at max_force_n after scaling)
    max_force_n: 3.3                 # N, saturation: the device's limit (Geomagic Touch peak), 0.01-20 N
    max_force_rate_n_per_s: 500.0    # N/s, limit of the change of the feedback force
    stale_timeout_s: 0.1             # s without operator pose or wrench → zero feedback, probe holds (0.01-0.5 s)
    max_speed_mps: 2.0               # m/s, faster device motion (by receive time) is rejected as a jump
    reacquire_hold_s: 0.1            # s, a device offset from the probe lasting this long is re-acquired
    reacquire_speed_mps: 0.1         # m/s, a re-acquiring probe closes its offset from the device at most this fast
    reacquire_time_s: 0.05           # s, time constant of that critically damped approach (first pose, gap, mapping change)
    reacquire_force_rate_n_per_s: 100.0  # N/s, soft start: force rate limit (per device tick) while re-acquiring
    world_frame: world
    device_frame: device
    wrench_command_topic: ""         # e.g. /phantom/force_feedback (geometry_msgs/Wrench); empty: off
    vector3_command_topic: ""        # e.g. /device/force_cmd (geometry_msgs/Vector3); empty: off
    device_profile: generic          # generic | geomagic_touch | force_dimension (docs/devices.md)
    device_namespace: ""             # the driver's namespace; "": the profile's (robot for force_dimension)
    local_model: true                # render the force per operator pose from probe/local_model
    local_model_exponent: 1.0        # F ∝ δ^p of the local model (1: measured best, ros/local_model.py)
    local_model_max_stiffness: 10000.0   # N/m, bound of its dF/dδ
    local_model_type: mediated       # mediated (shipped: the operator side's contact model, docs/teleop.md) | tracking
    mediated_prior_stiffness: 6000.0 # N/m^1.5, mediated model's K before the first contact (sphere_fem: 6.1e3)
    mediated_prior_geometry: true    # the body's rest surface from deformable/scene before the first contact
    watchdog_rate_hz: 200.0
    deadman: false                   # true (for a real device): zero force from a process of its own when probe_node stops (ros/deadman.py)
    diagnostics_rate_hz: 1.0
    executor: events                 # events | single
