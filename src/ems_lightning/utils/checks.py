"""Argument checks shared by the geometry and the metrics (one message format everywhere)."""

from __future__ import annotations

import math
from typing import Any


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
