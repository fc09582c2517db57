# A LightningModule from the `modules` registry by name, e.g. a plugin's variant:
#   python -m ems_lightning train module=custom module.name=my_variant plugins=[my_pkg.brows]
name: ???
params: {}
monitor: val/loss
monitor_mode: min
