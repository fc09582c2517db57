# List registry entries. Example: python -m ems_lightning plugins format=json
defaults:
  - _self_
  - hydra: quiet

task_name: plugins
format: text   # text | json
plugins: []
