# The paper's flag, its equations 4–14 as printed (see ../docs/cloth.md): structural and shear
# springs that resist compression as tension (eqs. 4–5), no bending, quadratic drag per particle on
# the velocity relative to the air (eq. 8 with wind), symplectic Euler (eqs. 9–11) and the pole
# (eqs. 12–14 as printed: v_n = n(n·v), v_t = v − v_n, v ← k v_n + β v_t with k = −0.3, β = 0.9,
# while approaching, then projected back onto the surface as the paper-notes require). It is the
# model of flag_wind before the cloth components (bending, buckling, aero) of flag / flag_wind,
# kept to compare with the paper's Fig. 4 and as the cost baseline (scripts/bench_cloth.py).
# The fabric of flag.yaml (see there) in a steady wind along +x (away from the pole):
# quadratic drag on the velocity relative to the air, F = −C_a |v − w| (v − w) (paper eq. 8 with
# wind). C_a = ½ ρ_air C_d A = ½ · 1.2 kg/m³ · 1.0 · 0.05² m² = 1.5e-3 kg/m per particle: the drag
# of its patch of cloth facing the flow (C_d ≈ 1, a flat plate; an upper value for a flag flying
# edge-on, which the isotropic model of eq. 8 cannot tell apart).
name: flag_paper
body: {shape: grid, rows: 8, cols: 10, spacing: 0.05, origin: [0.015, 0.0, 1.0]}
model: {type: mass_spring, particle_mass: 3.0e-4, stiffness: 5.0e3, shear_stiffness: 56.0,
        spring_damping: 0.02, damping: 0.2}
forces:
  - gravity
  - drag: {coefficient: 1.5e-3, wind: [6.0, 1.0, 0.0]}
constraints:
  - pin: {grid: [[0, 0], [-1, 0]]}
  - pole: {radius: 0.01, response: paper, normal_factor: -0.3, tangent_factor: 0.9}
contact: {probe_radius: 0.02}                 # proxy contact, rigid tool (core/contact.py)
integrator: {method: symplectic_euler, dt: 1.0e-3}
