"""Optimiser settings and learning-rate schedules shared by the LightningModules."""

from __future__ import annotations

import copy

import torch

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


def warn_unreached_milestones(milestones: list[int], max_epochs) -> list[int]:
    """Warn (once per run, rank zero) about milestones that a run of ``max_epochs`` epochs never reaches.

    MultiStepLR multiplies the learning rate by ``lr_gamma`` from epoch ``m`` (0-based) on, so a milestone
    ``m >= max_epochs`` never fires: e.g. the paper's ``lr_milestones: [60]`` in a 20-epoch run.

    Returns:
        The unreached milestones (empty when all fire, or when ``max_epochs`` is not a positive int).
    """
    from lightning.pytorch.utilities import rank_zero_warn

    if not isinstance(max_epochs, int) or max_epochs < 1:
        return []
    late = [m for m in milestones if m >= max_epochs]
    if late:
        rank_zero_warn(f"learning-rate milestones {late} (module.params.lr_milestones or lr_milestone_fractions) "
                       f"lie at or after trainer.max_epochs={max_epochs}: the learning rate is not decayed there")
    return late


class _FollowsTheRunOnResume:
    """Mixin for a torch epoch scheduler: on resume the schedule is the run's, not the checkpoint's.

    Lightning restores a scheduler by ``load_state_dict``, which would bring back the checkpoint's decay
    (``gamma``, the milestones, the base learning rates): a run resumed with another ``max_epochs`` (over
    which RootFinder spreads ``lr_decay``, and from which the CPU presets place their milestones) or another
    ``lr`` would keep the old schedule. When the restored settings differ from the ones this scheduler was
    built with, the built ones stay and the learning rate becomes theirs at the restored epoch (the closed
    form); when they agree, the restore is exact, so a resume with the same settings continues bit for bit.
    """

    SCHEDULE_KEYS: tuple[str, ...] = ()

    def load_state_dict(self, state_dict: dict) -> None:
        built = {key: copy.deepcopy(getattr(self, key)) for key in ("base_lrs", *self.SCHEDULE_KEYS)}
        super().load_state_dict(state_dict)
        if all(getattr(self, key) == value for key, value in built.items()):
            return
        self.__dict__.update(built)
        for group, base, lr in zip(self.optimizer.param_groups, self.base_lrs, self.lr_at_epoch(self.last_epoch),
                                   strict=True):
            group["initial_lr"], group["lr"] = base, lr
        self._last_lr = [group["lr"] for group in self.optimizer.param_groups]

    def lr_at_epoch(self, epoch: int) -> list[float]:
        """The learning rate of each parameter group at ``epoch`` (0-based), in closed form."""
        raise NotImplementedError


class RunExponentialLR(_FollowsTheRunOnResume, torch.optim.lr_scheduler.ExponentialLR):
    """``ExponentialLR`` whose ``gamma`` and base rates on resume are the run's (:class:`_FollowsTheRunOnResume`)."""

    SCHEDULE_KEYS = ("gamma",)

    def lr_at_epoch(self, epoch: int) -> list[float]:
        return [base * self.gamma ** epoch for base in self.base_lrs]


class RunMultiStepLR(_FollowsTheRunOnResume, torch.optim.lr_scheduler.MultiStepLR):
    """``MultiStepLR`` whose milestones, ``gamma`` and base rates on resume are the run's."""

    SCHEDULE_KEYS = ("milestones", "gamma")

    def lr_at_epoch(self, epoch: int) -> list[float]:
        passed = sum(count for milestone, count in self.milestones.items() if milestone <= epoch)
        return [base * self.gamma ** passed for base in self.base_lrs]
