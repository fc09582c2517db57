"""Where the Hydra configs live.

A wheel install carries them as ``ems_lightning/conf`` (see ``pyproject.toml``,
hatch ``force-include``); a checkout or editable install reads the repository's
top-level ``conf/``. ``EMS_LIGHTNING_CONFIG_DIR`` overrides both.
"""

from __future__ import annotations

import os
from pathlib import Path

_PACKAGE_DIR = Path(__file__).resolve().parent


def config_dir() -> Path:
    """Absolute path of the directory holding ``train.yaml`` and the config groups."""
    env = os.environ.get("EMS_LIGHTNING_CONFIG_DIR")
    candidates = [Path(env)] if env else []
    candidates += [_PACKAGE_DIR / "conf", _PACKAGE_DIR.parent.parent / "conf"]
    for cand in candidates:
        if (cand / "train.yaml").is_file():
            return cand.resolve()
    raise FileNotFoundError(
        "ems_lightning configs not found (looked in " + ", ".join(str(c) for c in candidates) + ")"
    )
