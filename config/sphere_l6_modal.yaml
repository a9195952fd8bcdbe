# The reduced level-6 sphere: the paper's Navier FD model on a level-6 icosphere (40 962 vertices,
# 81 920 triangles), same material and anchoring as `sphere`, reduced to its lowest 50 modes with
# exact per-mode integration (unconditionally stable at dt = 1 ms: the full model needs 4 substeps)
# and a static correction at the probe so the contact force stays the full model's (core/reduced.py;
# README, "Reduced models"). The modes are computed once (16–25 s here; 100 modes: 50 s of CPU) and cached on disk
# ($DEFORM_SIM_CACHE or ~/.cache/deform_sim_ros); the residual columns for each vertex the probe
# reaches are computed ahead of its touch by sim_node's prefetch thread (column_prefetch), or on
# first touch, and cached too. In sim_node the mesh (81 920 triangles) is published from a child
# process (mesh_publisher: auto), since a publish of its 9.8 MB marker holds the GIL for ~5-12 ms.
# Frame: world (REP 103), z up; the sphere is centred at the origin.
name: sphere_l6_modal
body: {shape: icosphere, level: 6, radius: 0.1, center: [0.0, 0.0, 0.0]}
model: {type: navier_fd, young: 4.0e4, poisson: 0.3, density: 1000.0, damping: 5.0,
        reduction: {type: modal, modes: 50}}
forces: []
constraints:
  - pin: {below_z: -0.08}                   # anchored bottom cap
contact: {probe_radius: 0.01}                 # proxy contact, rigid tool (core/contact.py)
integrator: {method: symplectic_euler, dt: 1.0e-3, substeps: 1}   # method/substeps unused: exact modal steps
