# Where runs and caches go. Relative paths are relative to the working directory.
log_dir: outputs
# Generated datasets are cached here: $EMS_LIGHTNING_CACHE, or $HOME/.cache/ems_lightning when it is unset or empty.
cache_dir: ${ems_cache_dir:}
