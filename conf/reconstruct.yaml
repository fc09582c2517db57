# Reconstruct a 3D eyebrow from a portrait (or every image of a folder). Example:
#   python -m ems_lightning reconstruct input=photo.jpg out=DIR
# Writes DIR/eyebrow.{hair,ply,obj,npz,usd}, DIR/head.obj, DIR/preview.png, DIR/info.json and DIR/prepared/
# (crop, mask, orientation map, region). A folder input writes DIR/<image stem>/ per image
# (DIR/<stem>_<ext>/ for images that share a stem, e.g. a.jpg and a.png).
defaults:
  - paths: default
  - hydra: quiet
  - prepare: default
  - pipeline/roots: density_count
  - pipeline/orienter: learned
  - pipeline/ender: rnn
  - _self_

task_name: reconstruct
input: ???            # an image file or a folder of images
out: ???              # the output folder (must not exist unless overwrite=true)
overwrite: false
formats: auto         # auto (hair, ply, obj, npz, usd if pxr) | a list of hair, ply, obj, npz, usd, usda (text USD)
seed: 0
device: null            # where the networks run (null = CPU; e.g. cuda)
fiber_thickness: 0.0015   # world units (face width 2) in .hair/.usd
head_mesh: true         # also write head.obj: the template head the fibers are rooted on, same frame
# Default: the bundled weights (weights/manifest.json, SHA-256 checked); give a path to use your own.
ckpt:
  rootfinder: ${ems_weights:rootfinder}
  oripredictor: ${ems_weights:oripredictor_photo}   # trained on Gabor maps, like a photo's
  fiberender: ${ems_weights:fiberender_photo}       # pseudo-labels grown by oripredictor_photo on Gabor maps
  fiberender_nope: null          # pipeline/ender=rnn_nope (no bundled weights)
  fiberender_norecurrent: null   # pipeline/ender=rnn_norecurrent (no bundled weights)
synthesis:
  step_length: 0.014
  theta_deg: 30.0
  max_steps: 64
  skin_clearance: 0.0008   # beyond the paper: lift grown points under the skin to this height (null: the paper's Syn)
plugins: []
