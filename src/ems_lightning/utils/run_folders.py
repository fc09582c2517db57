"""What a Hydra run folder says about the run that made it."""

from __future__ import annotations

from pathlib import Path


def task_of_run_folder(folder: Path) -> str | None:
    """The ``task_name`` (``train``, ``evaluate``, ...) of the run whose Hydra config ``folder/.hydra/config.yaml``
    holds; None when there is no such file or it is not readable as one. Read as YAML, unresolved: nothing in
    it is interpolated or run."""
    from omegaconf import DictConfig, OmegaConf

    try:
        stored = OmegaConf.load(Path(folder) / ".hydra" / "config.yaml")
    except Exception:  # missing, unreadable, not YAML: nothing that can be told apart
        return None
    if not isinstance(stored, DictConfig):
        return None
    task = OmegaConf.to_container(stored, resolve=False).get("task_name")
    return task if isinstance(task, str) else None
