"""OmegaConf resolvers used by the configs."""

from __future__ import annotations

import os

from omegaconf import OmegaConf


def _default_weight(name: str) -> str | None:
    """The bundled weights of ``name``; None when no weights are bundled (a ``ckpt.*`` must then be given)."""
    from ..weights import WEIGHTS_DIR_VARIABLE, default_weight, weights_dir

    # a folder asked for by the variable must hold weights (default_weight says so); the bundled may be absent
    if not (weights_dir() / "manifest.json").is_file() and not os.environ.get(WEIGHTS_DIR_VARIABLE):
        return None
    return default_weight(name)


def _cache_dir() -> str:
    """``$EMS_LIGHTNING_CACHE``, or ``$HOME/.cache/ems_lightning`` when it is unset or empty (an empty value
    would put the datasets at ``/datasets``)."""
    return os.environ.get("EMS_LIGHTNING_CACHE") or f"{os.environ.get('HOME') or '.'}/.cache/ems_lightning"


def _on_cuda(accelerator: str) -> bool:
    """Whether a Lightning ``accelerator`` setting runs on CUDA devices (``auto``: when CUDA is available)."""
    name = str(accelerator).lower()
    if name in ("gpu", "cuda"):
        return True
    if name == "auto":
        import torch

        return torch.cuda.is_available()
    return False


def register_resolvers() -> None:
    """Register ``${ems_pid:}`` (the process id, for collision-free run dirs), ``${ems_weights:NAME}``
    (the bundled default weights of a network, :func:`ems_lightning.weights.default_weight`) and
    ``${ems_cache_dir:}`` (where generated datasets are cached, :func:`_cache_dir`),
    ``${ems_on_cuda:ACCELERATOR}`` (true when the accelerator setting means CUDA devices; PyTorch's
    SyncBatchNorm, which ``trainer=ddp`` turns on, works only there)."""
    if not OmegaConf.has_resolver("ems_pid"):
        OmegaConf.register_new_resolver("ems_pid", lambda: str(os.getpid()))
    if not OmegaConf.has_resolver("ems_weights"):
        OmegaConf.register_new_resolver("ems_weights", _default_weight)
    if not OmegaConf.has_resolver("ems_cache_dir"):
        OmegaConf.register_new_resolver("ems_cache_dir", _cache_dir)
    if not OmegaConf.has_resolver("ems_on_cuda"):
        OmegaConf.register_new_resolver("ems_on_cuda", _on_cuda)
