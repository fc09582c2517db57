# The paper's "Cut by ground-truth mesh": stop a fiber when its next point (tip + s̄ · last direction)
# leaves the Zhu-Bridson surface of the ground-truth fibers (mesh: gt), or of a watertight mesh file.
name: mesh_cut
params:
  mesh: gt                # gt | path to a watertight mesh file
  grid_spacing: 0.004     # particles every grid_spacing/2 along the fibers (as for the IoU)
  kernel_radius: 0.01     # Zhu-Bridson kernel support R
  particle_radius: 0.004  # particle radius r
  step_length: ${oc.select:synthesis.step_length,0.014}
  max_steps: 64
  remove_outside_roots: false  # true: fibers rooted outside the mesh are cut away entirely (scalp-hair convention)
