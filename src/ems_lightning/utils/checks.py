"""Argument checks shared by the geometry, the metrics and the config validators (one message format)."""

from __future__ import annotations

import math
import numbers
import operator
import os
import tempfile
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from ..errors import ConfigError


def positive_finite(value: Any, name: str) -> float:
    """``float(value)`` if it is a positive finite number.

    Raises:
        ValueError: ``"<name> must be a positive finite number, got <value>"``.
    """
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a positive finite number, got {value!r}") from None
    if not (math.isfinite(v) and v > 0.0):
        raise ValueError(f"{name} must be a positive finite number, got {value!r}")
    return v


def config_mapping(value: Any, key: str) -> dict:
    """A config node of settings (an OmegaConf mapping, a dict, or None for none) as a plain dict.

    Raises:
        ConfigError: ``"<key> must be a mapping of settings (<key>.<name>=...), got 5"`` for a scalar or a
            list, e.g. the override ``synthesis=5``.
    """
    from collections.abc import Mapping

    from omegaconf import OmegaConf

    if value is None:
        return {}
    if OmegaConf.is_config(value):
        value = OmegaConf.to_container(value, resolve=True)
    if not isinstance(value, Mapping):
        raise ConfigError(f"{key} must be a mapping of settings ({key}.<name>=...), got {_shown(value)!r}")
    return dict(value)


def config_int(value: Any, key: str, minimum: int | None = None) -> int:
    """A config value as an ``int`` (any integer type, not bool), at least ``minimum`` when given.

    Raises:
        ConfigError: ``"<key> must be an integer >= <minimum>, got <value>"`` (names the config key).
    """
    bound = "" if minimum is None else f" >= {minimum}"
    try:
        number = operator.index(value)
    except TypeError:
        number = None
    if isinstance(value, bool) or number is None or (minimum is not None and number < minimum):
        raise ConfigError(f"{key} must be an integer{bound}, got {value!r}")
    return number


MAX_SEED = 2**32 - 1
"""The largest seed numpy's legacy ``RandomState``, scikit-learn's ``random_state`` and Lightning accept."""


def config_seed(value: Any, key: str = "seed") -> int:
    """A config value as a seed: an integer in ``[0, 2**32 - 1]`` (it reaches K-Means' ``random_state``).

    Raises:
        ConfigError: ``"seed must be an integer in [0, 4294967295], got -1"`` (names the config key).
    """
    bad = ConfigError(f"{key} must be an integer in [0, {MAX_SEED}], got {value!r}")
    try:
        seed = config_int(value, key, minimum=0)
    except ConfigError:
        raise bad from None
    if seed > MAX_SEED:
        raise bad
    return seed


def config_float(value: Any, key: str, minimum: float | None = None, positive: bool = False) -> float:
    """A config value as a finite ``float`` (ints and floats, not bool or strings).

    ``positive`` requires ``> 0``; ``minimum`` requires ``>= minimum``.

    Raises:
        ConfigError: ``"<key> must be a finite number > 0, got <value>"`` (names the config key).
    """
    bound = " > 0" if positive else ("" if minimum is None else f" >= {minimum:g}")
    ok = isinstance(value, numbers.Real) and not isinstance(value, bool) and math.isfinite(value)
    if not ok or (positive and value <= 0) or (minimum is not None and value < minimum):
        raise ConfigError(f"{key} must be a finite number{bound}, got {value!r}")
    return float(value)


def config_radii(radii: Any, key: str) -> list[float]:
    """The density radii φ of NDE/DCD: a non-empty list of positive finite numbers whose metric keys
    (``dcd@{φ:g}``, ...) are distinct.

    Raises:
        ConfigError: naming ``key``, e.g. ``"radii must be distinct (as printed in the keys dcd@…), got [...]"``.
    """
    if isinstance(radii, str) or not isinstance(radii, Sequence) or not radii:
        raise ConfigError(f"{key} must be a non-empty list of positive numbers, got {radii!r}")
    values = [config_float(radius, key, positive=True) for radius in radii]
    keys = [f"{value:g}" for value in values]
    if len(set(keys)) < len(keys):  # the metric keys (dcd@0.04, ...) would collide
        raise ConfigError(f"{key} must be distinct (as printed in the keys dcd@…), got {keys}")
    return values


def nearest_existing(path: Any) -> Path | None:
    """``path`` (made absolute) or its nearest ancestor that exists; None when none does."""
    path = Path(str(path)).absolute()
    return next((p for p in (path, *path.parents) if p.exists()), None)


def folder_problem(path: Any) -> str | None:
    """Why no folder can be made (or used) at ``path``, or None: a name over 255 bytes, a file at ``path`` or
    at its nearest existing ancestor, or an ancestor in which no folder can be made. The last is tried with
    a probe folder, removed at once: ``os.access`` says yes to root even where ``mkdir`` fails (``/proc``).
    Used for every folder a task writes: ``out`` of ``synth`` / ``reconstruct``, the run folder Hydra makes,
    the folder of ``tables out=``."""
    path = Path(str(path)).absolute()
    too_long = [part for part in path.parts if len(os.fsencode(part)) > 255]
    if too_long:
        return f"the name {too_long[0][:40]}... is longer than 255 bytes"
    existing = nearest_existing(path)
    if existing is None:
        return None
    if not existing.is_dir():
        return f"{existing} is a file, not a folder"
    try:
        os.rmdir(tempfile.mkdtemp(prefix=".ems_lightning-probe-", dir=existing))
    except OSError as err:
        return f"{existing} is not writable ({err.strerror or err})"
    return None


def check_output_folder(path: Any, key: str) -> Path:
    """``path`` as a :class:`~pathlib.Path` a task can build a folder at (:func:`folder_problem`: not an
    existing file, under a writable folder; outputs are built beside ``path`` and moved into place).

    Raises:
        ConfigError: ``"<key> must be a path, got ['a']"`` (:func:`config_path`), ``"<key>=<path> is a file,
            not a folder"``, ``"<key>=<path> is the working folder ..."`` (the folder is replaced when the
            task ends, so it may not hold the working folder), ``"<key>=<path> is a symbolic link to <target>,
            which does not exist"``, ``"<key>=<path>: <ancestor> is a file, not a
            folder"`` or ``"<key>=<path>: <ancestor> is not writable (...)"``.
    """
    path = Path(config_path(path, key))
    resolved, cwd = path.resolve(), Path.cwd().resolve()
    if resolved == cwd or resolved in cwd.parents:
        raise ConfigError(f"{key}={path} is the working folder or holds it, and the task replaces that folder "
                          f"when it ends: give a folder inside it, e.g. {key}={Path(path, 'out')}")
    if path.is_symlink() and not path.exists():  # the output is moved into place by a rename over the link
        raise ConfigError(f"{key}={path} is a symbolic link to {os.readlink(path)}, which does not exist")
    if path.exists() and not path.is_dir():
        raise ConfigError(f"{key}={path} is a file, not a folder")
    problem = folder_problem(path.absolute().parent if path.is_dir() else path)
    if problem:
        raise ConfigError(f"{key}={path}: {problem}")
    return path


def config_path(value: Any, key: str, optional: bool = False) -> str | None:
    """A config value as a path string, for the file and folder keys (``ckpt.*``, ``input``, ``out``,
    ``data.root``...).

    Hydra parses ``key=123`` as an int, so an int is a path too (``"123"``: a file named 123 is found);
    a float, a bool, a list or a mapping is refused (a float's digits may not round-trip: quote the path).
    ``optional`` accepts null (and ``''``) and returns None.

    Usage (e.g. ``train``): ``root = config_path(cfg.data.get("root"), "data.root", optional=True)``.

    Raises:
        ConfigError: ``"<key> must be a path, got ['a']"`` (names the config key).
    """
    if value is None or (optional and value == ""):
        if optional:
            return None
        raise ConfigError(f"{key} must be a path, got null")
    if isinstance(value, os.PathLike):
        value = os.fspath(value)
    if isinstance(value, str) and value:
        return value
    if isinstance(value, int) and not isinstance(value, bool):
        return str(value)
    value = _shown(value)
    hint = f" (quote a path that looks like a number: {key}='{value}')" if isinstance(value, float) else ""
    raise ConfigError(f"{key} must be a path, got {value!r}{hint}")


def _shown(value: Any) -> Any:
    """A config value as the user wrote it (a DictConfig or ListConfig as a plain dict or list)."""
    from omegaconf import OmegaConf

    return OmegaConf.to_container(value, resolve=False) if OmegaConf.is_config(value) else value


def config_path_key(cfg: Any, key: str, optional: bool = False) -> str | None:
    """:func:`config_path` of the dotted ``key`` of ``cfg`` (a DictConfig), written back as a string when
    it was an int, so that whatever reads the key later gets the same path (``ckpt.rootfinder=123``)."""
    from omegaconf import OmegaConf

    value = OmegaConf.select(cfg, key, default=None)
    path = config_path(value, key, optional=optional)
    if path is not None and isinstance(value, int):
        OmegaConf.update(cfg, key, path, merge=False)
    return path


def check_device(value: Any, key: str) -> Any:
    """A config value as a ``torch.device`` this machine can run on; null (CPU, where checkpoints load) is
    None. Strings as torch parses them (``cpu``, ``cuda``, ``cuda:1``, ``mps``); an int is an index of the
    machine's accelerator (as ``torch.device(0)``).

    Raises:
        ConfigError: ``"<key> must be a torch device such as cpu or cuda, got 'cudaa'"``, or
            ``"<key>=cuda: CUDA is not available on this machine"`` (also ``mps`` and other accelerators),
            or ``"<key>=cuda:3: this machine has 1 CUDA device(s)"``.
    """
    import torch

    if value is None:
        return None
    bad = ConfigError(f"{key} must be a torch device such as cpu or cuda, got {_shown(value)!r}")
    if isinstance(value, bool) or not isinstance(value, (str, int)):
        raise bad
    if isinstance(value, int):
        if value < 0:
            raise bad
        accel = getattr(torch, "accelerator", None)
        current = accel.current_accelerator() if accel is not None and accel.is_available() else None
        if current is None:
            raise ConfigError(f"{key}={value}: no accelerator (e.g. CUDA) is available on this machine")
        device = torch.device(current.type, value)
    else:
        try:
            device = torch.device(value)
        except (RuntimeError, ValueError, TypeError):
            raise bad from None
    if device.type == "cpu":
        return device
    count = _device_count(device.type)
    name = device.type.upper() if device.type in ("cuda", "mps", "xpu", "hpu") else device.type
    if count == 0:
        raise ConfigError(f"{key}={value}: {name} is not available on this machine")
    if device.index is not None and device.index >= count:
        raise ConfigError(f"{key}={value}: this machine has {count} {name} device(s)")
    return device


def _device_count(kind: str) -> int:
    """How many devices of torch device type ``kind`` this machine can run on (0: none, or unknown)."""
    import torch

    if kind == "mps":
        return int(torch.backends.mps.is_available())
    backend = getattr(torch, kind, None)
    available = getattr(backend, "is_available", None)
    if not callable(available) or not available():
        return 0
    counter = getattr(backend, "device_count", None)
    return int(counter()) if callable(counter) else 1


def check_pipeline_params(cfg: Any, stages: Any) -> None:
    """The ``checkpoint`` (a path or null, :func:`config_path_key`) and ``device`` (:func:`check_device`)
    parameters of each ``pipeline.<stage>.params`` of ``cfg`` in ``stages``, where a stage has them: they
    default to ``ckpt.*`` and the task's ``device`` but can be set directly."""
    from omegaconf import OmegaConf

    for stage in stages:
        params = OmegaConf.select(cfg, f"pipeline.{stage}.params", default=None)
        if not OmegaConf.is_dict(params):
            continue
        prefix = f"pipeline.{stage}.params"
        if "checkpoint" in params:
            config_path_key(cfg, f"{prefix}.checkpoint", optional=True)
        if "device" in params:
            check_device(OmegaConf.select(cfg, f"{prefix}.device", default=None), f"{prefix}.device")


def check_paths_and_devices(cfg: Any, paths: Any = (), optional_paths: Any = (), stages: Any = None) -> None:
    """The path keys and devices a task reads, checked before any folder is made and again when the task
    runs: a path Hydra parsed as an int (``ckpt.rootfinder=123``) is written back into ``cfg`` as a
    string, so the run reads the same path.

    Checks the dotted keys ``paths`` (a path) and ``optional_paths`` (a path or null) with
    :func:`config_path_key`, each ``ckpt.*`` key (the checkpoints ``evaluate`` and ``reconstruct`` name) as a
    path or null, and, given the pipeline ``stages`` the task builds, the task's ``device`` and each stage's
    ``checkpoint`` and ``device`` (:func:`check_pipeline_params`).

    Raises:
        ConfigError: e.g. ``"ckpt.rootfinder must be a path, got ['a']"``, ``"ckpt must be a mapping of
            checkpoint paths, got ..."``, ``"device must be a torch device such as cpu or cuda, got 'cudaa'"``
            or ``"device=cuda: CUDA is not available on this machine"``.
    """
    from omegaconf import OmegaConf

    for key in paths:
        config_path_key(cfg, key)
    for key in optional_paths:
        config_path_key(cfg, key, optional=True)
    ckpt = cfg.get("ckpt")
    if ckpt is not None and not OmegaConf.is_dict(ckpt):
        raise ConfigError(f"ckpt must be a mapping of checkpoint paths, got {ckpt!r}")
    for key in ckpt or ():
        config_path_key(cfg, f"ckpt.{key}", optional=True)
    if stages is not None:
        check_device(cfg.get("device"), "device")
        check_pipeline_params(cfg, stages)
