"""Optimiser settings and learning-rate schedules shared by the LightningModules."""

from __future__ import annotations

from ..errors import ConfigError
from ..utils.checks import config_float


def check_optimizer_settings(hp, decay_key: str) -> None:
    """``lr > 0``, ``weight_decay >= 0`` and the decay factor ``hp[decay_key]`` (``lr_decay`` of the
    exponential schedule, ``lr_gamma`` of MultiStepLR) in ``(0, 1]``.

    Raises:
        ConfigError: naming the key, e.g. ``"module.params.lr must be a finite number > 0, got 'abc'"``.
    """
    config_float(hp.lr, "module.params.lr", positive=True)
    config_float(hp.weight_decay, "module.params.weight_decay", minimum=0.0)
    factor = config_float(hp[decay_key], f"module.params.{decay_key}", positive=True)
    if factor > 1:
        raise ConfigError(f"module.params.{decay_key} must lie in (0, 1] (a decay), got {factor!r}")


def multistep_milestones(hp) -> list[int]:
    """Epochs at which MultiStepLR multiplies the learning rate by ``lr_gamma``.

    ``hp`` holds ``lr_milestones`` (epochs; the paper's presets) or ``lr_milestone_fractions`` (of
    ``max_epochs``, rounded, at least epoch 1; the CPU presets) — exactly one of them may be set.

    Raises:
        ConfigError: both are set, fractions without a positive ``max_epochs``, or a fraction outside (0, 1].
    """
    if hp.lr_milestones is not None and hp.lr_milestone_fractions is not None:
        raise ConfigError(
            "module.params: set only one of lr_milestones (epochs) and lr_milestone_fractions (of max_epochs)"
        )
    if hp.lr_milestones is not None:
        return sorted(int(m) for m in hp.lr_milestones)
    fractions = list(hp.lr_milestone_fractions or [])
    if fractions and (not isinstance(hp.max_epochs, int) or hp.max_epochs < 1):
        raise ConfigError(f"module.params.lr_milestone_fractions need a positive max_epochs, got {hp.max_epochs!r}")
    if any(not 0 < float(f) <= 1 for f in fractions):
        raise ConfigError(f"module.params.lr_milestone_fractions must lie in (0, 1], got {fractions}")
    return sorted(max(1, round(float(f) * hp.max_epochs)) for f in fractions)
