# Paper Fig. 3: one vertex of the sphere starts slightly outside the surface; the deformation
# spreads to its neighbours and dies out (viscous damping supplies the attenuation).
name: sphere_fig3
body: {shape: icosphere, level: 4, radius: 0.1}
model: {type: navier_fd, young: 4.0e4, poisson: 0.3, density: 1000.0, damping: 5.0}
constraints:
  - pin: {below_z: -0.08}
initial: {vertex: top, radial_offset: 0.01}
integrator: {method: symplectic_euler, dt: 1.0e-3}
