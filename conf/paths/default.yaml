# Where runs and caches go. Relative paths are relative to the working directory.
log_dir: outputs
# Generated datasets are cached here (override with EMS_LIGHTNING_CACHE).
cache_dir: ${oc.env:EMS_LIGHTNING_CACHE,${oc.env:HOME,.}/.cache/ems_lightning}
