"""Where the Hydra configs live.

A wheel install carries them as ``ems_lightning/conf`` (see ``pyproject.toml``,
hatch ``force-include``); a checkout or editable install reads the repository's
top-level ``conf/``. ``EMS_LIGHTNING_CONFIG_DIR`` overrides both.
"""

from __future__ import annotations

import os
from collections.abc import Iterable
from pathlib import Path

_PACKAGE_DIR = Path(__file__).resolve().parent


def config_dir() -> Path:
    """Absolute path of the directory holding ``train.yaml`` and the config groups."""
    env = os.environ.get("EMS_LIGHTNING_CONFIG_DIR")
    if env:  # asked for another tree: a wrong one is an error, not a silent fall back to the bundled configs
        if not (Path(env) / "train.yaml").is_file():
            from .errors import ConfigError

            raise ConfigError(f"EMS_LIGHTNING_CONFIG_DIR={env}: no train.yaml there (a copy of ems_lightning's conf/)")
        return Path(env).resolve()
    candidates = [_PACKAGE_DIR / "conf", _PACKAGE_DIR.parent.parent / "conf"]
    for cand in candidates:
        if (cand / "train.yaml").is_file():
            return cand.resolve()
    raise FileNotFoundError(
        "ems_lightning configs not found (looked in " + ", ".join(str(c) for c in candidates) + ")"
    )


def load_config(name: str, overrides: Iterable[str] = ()):
    """The config ``name`` (``train``, ``evaluate``, ``reconstruct``, …) with Hydra ``overrides`` applied,
    outside a Hydra run (the scripts under ``tools/``, notebooks), with the project's resolvers
    (``${ems_weights:…}`` etc.) registered. Returns the composed ``DictConfig``."""
    from hydra import compose, initialize_config_dir

    from .utils.resolvers import register_resolvers

    register_resolvers()
    with initialize_config_dir(config_dir=str(config_dir()), version_base=None):
        return compose(name, overrides=list(overrides))
