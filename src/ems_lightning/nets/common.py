"""Argument checks and normalisation helpers shared by the networks in :mod:`ems_lightning.nets`."""

from __future__ import annotations

from ..errors import ConfigError
from ..utils.checks import config_int


def group_count(channels: int, max_groups: int) -> int:
    """The largest group count ≤ ``max_groups`` that divides ``channels`` (for ``nn.GroupNorm``)."""
    for g in range(min(max_groups, channels), 0, -1):
        if channels % g == 0:
            return g
    return 1


def positive_int(value: object, key: str) -> int:
    """``value`` as an ``int`` ≥ 1 (any integer type, not bool), else a :class:`ConfigError` naming ``key``."""
    return config_int(value, key, minimum=1)


def one_of(value: str, allowed: tuple[str, ...], key: str) -> str:
    """``value`` if it is in ``allowed``, else a :class:`ConfigError` naming ``key`` and the options."""
    if value not in allowed:
        raise ConfigError(f"{key} must be one of {', '.join(allowed)}, got {value!r}")
    return value
