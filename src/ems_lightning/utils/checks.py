"""Argument checks shared by the geometry, the metrics and the config validators (one message format)."""

from __future__ import annotations

import math
import numbers
import operator
import os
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


def check_output_folder(path: Any, key: str) -> Path:
    """``path`` as a :class:`~pathlib.Path` a task can build a folder at: not an existing file, and under a
    writable folder (the nearest existing ancestor; outputs are built beside ``path`` and moved into place).

    Raises:
        ConfigError: ``"<key>=<path> is a file, not a folder"``, ``"<key>=<path>: <ancestor> is a file, not a
            folder"`` or ``"<key>=<path>: <ancestor> is not writable"``.
    """
    path = Path(str(path))
    if path.exists() and not path.is_dir():
        raise ConfigError(f"{key}={path} is a file, not a folder")
    ancestor = path.absolute().parent
    while not ancestor.exists() and ancestor != ancestor.parent:
        ancestor = ancestor.parent
    if not ancestor.is_dir():
        raise ConfigError(f"{key}={path}: {ancestor} is a file, not a folder")
    if not os.access(ancestor, os.W_OK | os.X_OK):
        raise ConfigError(f"{key}={path}: {ancestor} is not writable")
    return path
