"""Argument checks and normalisation helpers shared by the networks in :mod:`ems_lightning.nets`."""

from __future__ import annotations

import operator

from ..errors import ConfigError


def group_count(channels: int, max_groups: int) -> int:
    """The largest group count ≤ ``max_groups`` that divides ``channels`` (for ``nn.GroupNorm``)."""
    for g in range(min(max_groups, channels), 0, -1):
        if channels % g == 0:
            return g
    return 1


def positive_int(value: object, key: str) -> int:
    """``value`` as an ``int`` ≥ 1 (any integer type, not bool), else a :class:`ConfigError` naming ``key``."""
    try:
        number = operator.index(value)  # type: ignore[arg-type]
    except TypeError:
        number = None
    if isinstance(value, bool) or number is None or number < 1:
        raise ConfigError(f"{key} must be an integer >= 1, got {value!r}")
    return number


def one_of(value: str, allowed: tuple[str, ...], key: str) -> str:
    """``value`` if it is in ``allowed``, else a :class:`ConfigError` naming ``key`` and the options."""
    if value not in allowed:
        raise ConfigError(f"{key} must be one of {', '.join(allowed)}, got {value!r}")
    return value
