# Generate the procedural EBStore-like dataset. Example:
#   python -m ems_lightning synth out=data/brows data.num_identities=12 seed=1   (> val + test identities, 10)
defaults:
  - paths: default
  - hydra: quiet
  - data: synth
  - _self_            # last, so that data.seed below follows the top-level seed

task_name: synth
seed: 0
# Output folder; null = the cache folder that training uses for this config.
out: null
# Replace an existing finished dataset at `out`.
overwrite: false
# Write preview.png (one view of the first models) beside dataset.json.
preview: true
plugins: []

data:
  seed: ${seed}
