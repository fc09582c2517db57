"""Loading module checkpoints safely (``weights_only``: no code from the file is ever run)."""

from __future__ import annotations

from pathlib import Path

import torch

from ..errors import DataError
from ..registry import MODULES

MODULE_TYPE_KEY = "ems_module_type"
"""Checkpoint key naming the ``modules`` registry entry that wrote it."""


def load_module_checkpoint(path: str | Path, expected: str):
    """Rebuild a registered module from a Lightning checkpoint written by this project.

    The file is read with ``torch.load(weights_only=True)`` (tensors and plain containers
    only; unpickling arbitrary objects is refused), the module type is checked against
    ``expected`` (a ``modules`` registry name), and the module is rebuilt from its saved
    hyper-parameters and weights.

    Raises:
        DataError: missing/unreadable file, or a checkpoint of another module type.
    """
    path = Path(path)
    if not path.is_file():
        raise DataError(f"{path}: checkpoint not found")
    try:
        ckpt = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as err:  # pickle errors, truncated files, refused globals
        raise DataError(f"{path}: cannot load checkpoint safely ({str(err).splitlines()[0]})") from None
    if not isinstance(ckpt, dict) or "state_dict" not in ckpt:
        raise DataError(f"{path}: not a Lightning checkpoint")
    hparams = dict(ckpt.get("hyper_parameters") or {})
    kind = ckpt.get(MODULE_TYPE_KEY)
    if kind != expected:
        raise DataError(f"{path}: is a {kind or 'unknown'} checkpoint, expected a {expected} checkpoint")
    module = MODULES.get(expected)(**hparams)
    module.load_state_dict(ckpt["state_dict"])
    module.eval()
    return module
