"""OmegaConf resolvers used by the configs."""

from __future__ import annotations

import os

from omegaconf import OmegaConf


def register_resolvers() -> None:
    """Register ``${ems_pid:}`` (the process id, for collision-free run dirs)."""
    if not OmegaConf.has_resolver("ems_pid"):
        OmegaConf.register_new_resolver("ems_pid", lambda: str(os.getpid()))
