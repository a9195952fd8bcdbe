# Case II of the paper: 8×10 mass-spring flag (268 structural + shear springs) on its pole, made a
# cloth: bending, buckling springs and the air's load on its faces (docs/cloth.md). The paper's
# pole is its Y axis (graphics axes); here the pole is the world z axis (REP 103, z up) and gravity
# points along −z. The first and last particle of the first column are pinned.
#
# Fabric (issue #8 part 6): a flag-weight polyester, with parameters of that order (not one
# measured sample): areal density ρ_A = 0.12 kg/m², 2-D tensile stiffness E₂D ≈ 5e3 N/m, in-plane
# shear stiffness G₂D ≈ 56 N/m (1 gf/cm/° in Kawabata KES-FB1 units: 1 gf/cm/° = 0.981 N/m per
# degree = 56.2 N/m per rad; woven fabrics measure G of order 0.5–3 gf/cm/°). Sources consulted:
# Kawabata Evaluation System parameter definitions (KES-FB1 tensile/shear, G in gf/cm·deg);
# Clyde, Teran & Tamstorf, "Modeling and data-driven parameter estimation for woven fabrics",
# SCA 2017 (measured woven-fabric stretch and shear). Lattice mapping (square cell of spacing s,
# structural k_s, both diagonals k_d; uniform strain energy): C11 = k_s + k_d, C12 = C66 = k_d, so
# shear_stiffness k_d = G₂D and stiffness k_s = E₂D − G₂D ≈ 5e3 N/m, independent of s;
# particle_mass = ρ_A s² = 0.12 · 0.05² = 3.0e-4 kg (total 24 g).
# Bending (issue 18): B = 1.0e-5 N·m = 0.10 gf·cm²/cm, the flexural rigidity per width that the
# Kawabata KES-FB2 pure-bending tester measures on light woven polyester (B of order
# 0.05–0.15 gf·cm²/cm; 1 gf·cm²/cm = 9.81e-5 N·m); with w = ρ_A g = 1.18 N/m² its Peirce bending
# length is c = (B/w)^(1/3) = 2.0 cm (ASTM D1388 cantilever: light fabrics 1.5–3 cm). Compression:
# buckling (each spring pushes back at most with its Euler load π²B/l, Choi & Ko 2002), so the
# cloth folds instead of holding its shape in compression.
# Air: the per-face aero load in still air (wind 0): pressure C_n = 1.2 on the faces' normal
# motion (a flat plate, Hoerner 1965) and skin friction C_t = 0.02 — the air that lets a falling
# cloth float and settles its swing. Damping: β = 0.02 N·s/m per spring, c = 0.2 /s.
# Pole: restitution on impact only (e = 0.3), Coulomb friction μ_s = 0.5, μ_k = 0.4 (fabric on a
# painted pole, chosen, not measured); edges: true — the springs collide too, so the 5 cm cloth
# cannot pass through the 2 cm pole between its particles and wraps it. The hoist is clipped 5 mm
# beside the pole's axis plane (origin y = 0.005), as a flag's rings hold it on the pole's side.
name: flag
body: {shape: grid, rows: 8, cols: 10, spacing: 0.05, origin: [0.015, 0.005, 1.0]}
model: {type: mass_spring, particle_mass: 3.0e-4, stiffness: 5.0e3, shear_stiffness: 56.0,
        spring_damping: 0.02, damping: 0.2, bending_stiffness: 1.0e-5, compression: buckling}
forces:
  - gravity
  - aero: {wind: [0.0, 0.0, 0.0], density: 1.2, normal_coefficient: 1.2, friction_coefficient: 0.02}
constraints:
  - pin: {grid: [[0, 0], [-1, 0]]}
  - pole: {radius: 0.01, restitution: 0.3, static_friction: 0.5, kinetic_friction: 0.4, edges: true}
contact: {probe_radius: 0.02}                 # proxy contact, rigid tool (core/contact.py)
integrator: {method: symplectic_euler, dt: 1.0e-3}
