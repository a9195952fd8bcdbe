# The flag of flag.yaml (same fabric, bending and buckling: see there) in a gusty wind along +x
# (away from the pole), loading each face (core/aero.py): pressure ½ρC_n A (r·n)|r·n| along the
# normal (C_n = 1.2, a flat plate, Hoerner 1965) and friction ½ρC_t A |r_t| r_t along the face,
# r the wind relative to the face. C_t = 0.1: a flag's measured drag coefficient, 0.05–0.15 for
# cloth flags of this aspect ratio (Hoerner, Fluid-Dynamic Drag, 1965, ch. 3 "flags"), which
# includes the form drag of its flutter that a quasi-steady face load cannot produce by itself.
# Gusts: 15 % turbulence intensity on each component (open terrain near the ground), time scale
# 0.5 s (Ornstein–Uhlenbeck), seeded.
name: flag_wind
body: {shape: grid, rows: 8, cols: 10, spacing: 0.05, origin: [0.015, 0.005, 1.0]}
model: {type: mass_spring, particle_mass: 3.0e-4, stiffness: 5.0e3, shear_stiffness: 56.0,
        spring_damping: 0.02, damping: 0.2, bending_stiffness: 1.0e-5, compression: buckling}
forces:
  - gravity
  - aero: {wind: [6.0, 0.0, 0.0], density: 1.2, normal_coefficient: 1.2, friction_coefficient: 0.1,
           gust: {intensity: 0.15, time_scale: 0.5, seed: 1}}
constraints:
  - pin: {grid: [[0, 0], [-1, 0]]}
  - pole: {radius: 0.01, restitution: 0.3, static_friction: 0.5, kinetic_friction: 0.4, edges: true}
contact: {probe_radius: 0.02}                 # proxy contact, rigid tool (core/contact.py)
integrator: {method: symplectic_euler, dt: 1.0e-3}
