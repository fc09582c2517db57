"""OmegaConf resolvers used by the configs."""

from __future__ import annotations

import os

from omegaconf import OmegaConf


def _default_weight(name: str) -> str | None:
    """The bundled weights of ``name``; None when no weights are bundled (a ``ckpt.*`` must then be given)."""
    from ..weights import default_weight, weights_dir

    if not (weights_dir() / "manifest.json").is_file():
        return None
    return default_weight(name)


def register_resolvers() -> None:
    """Register ``${ems_pid:}`` (the process id, for collision-free run dirs) and ``${ems_weights:NAME}``
    (the bundled default weights of a network, :func:`ems_lightning.weights.default_weight`)."""
    if not OmegaConf.has_resolver("ems_pid"):
        OmegaConf.register_new_resolver("ems_pid", lambda: str(os.getpid()))
    if not OmegaConf.has_resolver("ems_weights"):
        OmegaConf.register_new_resolver("ems_weights", _default_weight)
