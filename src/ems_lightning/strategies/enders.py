"""Ender strategies (registry ``enders``): per-step stop decisions during fiber synthesis.

Calling contract (used by :func:`ems_lightning.synthesis.grow`): ``ender = ENDERS.get(name)(**params)``;
the synthesis then calls

1. ``ender.start(roots, context)`` once, with ``roots (n, 3)`` and a ``context`` dict (camera, head, image,
   ``gt_steps``, ... — whatever the caller supplies; an ender reads only the keys it needs);
2. ``ender.should_stop(points, directions, step, active) -> (n,) bool`` once per step for all fibers, where
   ``points (n, 3)`` are the current tips, ``directions (n, 3)`` the unit direction of the step that led to
   each tip (all zeros at ``step = 0``, when the fiber is only its root), ``step`` the number of steps taken so
   far (``0, 1, 2, ...``) and ``active (n,)`` which fibers are still growing. ``True`` means "the fiber stops
   at its current tip". Entries of inactive fibers (both in the inputs and in the answer) are ignored.

Per-fiber state must stay aligned to the original ``n`` fibers (never compacted) and be updated only for
active entries. ``points`` and ``directions`` are the synthesis' working buffers, updated in place after the
call: clone what you keep. A fiber's decision may depend only on its own history (its root, the tips/directions passed
while it was active, and ``step``), so that the batched synthesis and the fiber-by-fiber reference
(:func:`ems_lightning.synthesis.grow_reference`) agree.

An optional ``max_steps`` attribute (``int`` or ``None``, read after ``start``) is an upper bound on the
steps any fiber can take; the synthesis caps its loop with it.

A fiber stopped at ``step = k`` has ``k + 1`` points (root included), length ``k·s̄`` and length level ``k``.

=========== ===========================================================================
name        stops a fiber when
=========== ===========================================================================
max_steps   ``step >= steps`` (the paper's "mean length" baseline with ``steps = 5``)
lengths     ``step >= steps[i]``, per fiber; ``steps`` from the constructor or the context key
            ``gt_steps`` (grow "ended at the ground-truth lengths")
=========== ===========================================================================
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from typing import Any

import numpy as np
import torch

from ..errors import ConfigError
from ..registry import ENDERS

__all__ = ["Ender", "FixedLengthEnder", "MaxStepsEnder"]


class Ender(ABC):
    """Stateful stop/continue oracle for the batched synthesis (see the module docstring for the contract)."""

    max_steps: int | None = None
    """Upper bound on the steps of any fiber (``None``: no bound); read by the synthesis after :meth:`start`."""

    needs_ground_truth: bool = False
    """Whether it reads the view's ground truth (evaluation only; ``reconstruct`` refuses such a stage)."""

    def start(self, roots: torch.Tensor, context: dict[str, Any]) -> None:  # noqa: B027  (optional hook)
        """Reset per-fiber state before growing ``roots (n, 3)``; ``context`` carries optional inputs."""

    @abstractmethod
    def should_stop(
        self, points: torch.Tensor, directions: torch.Tensor, step: int, active: torch.Tensor
    ) -> torch.Tensor:
        """``(n,)`` bool: which fibers stop at their current tip ``points (n, 3)`` after ``step`` steps.

        Args:
            points: ``(n, 3)`` current tips (the roots at ``step = 0``).
            directions: ``(n, 3)`` unit direction of the step just taken (zeros at ``step = 0``).
            step: number of steps taken so far (``≥ 0``).
            active: ``(n,)`` bool, fibers still growing; other entries are ignored.
        """


@ENDERS.register("max_steps")
class MaxStepsEnder(Ender):
    """Stop every fiber after ``steps`` steps: ``steps + 1`` points, length ``steps·s̄`` (length level ``steps``).

    Args:
        steps: number of steps (``≥ 1``); config key ``pipeline.ender.params.steps``.

    Raises:
        ConfigError: ``steps`` is not an integer ``≥ 1`` (message names ``pipeline.ender.params.steps``).
    """

    def __init__(self, steps: int = 5) -> None:
        if isinstance(steps, bool) or not isinstance(steps, (int, np.integer)) or steps < 1:
            raise ConfigError(f"pipeline.ender.params.steps must be an integer >= 1, got {steps!r}")
        self.steps = int(steps)
        self.max_steps = self.steps

    def should_stop(
        self, points: torch.Tensor, directions: torch.Tensor, step: int, active: torch.Tensor
    ) -> torch.Tensor:
        return torch.full(active.shape, step >= self.steps, dtype=torch.bool, device=active.device)


def _as_steps(steps: Any, name: str) -> torch.Tensor:
    try:
        t = steps.detach().cpu() if isinstance(steps, torch.Tensor) else torch.as_tensor(np.asarray(steps))
    except (TypeError, ValueError, RuntimeError) as exc:
        raise ValueError(f"{name} must be a 1D (n,) array of integer step counts: {exc}") from None
    if t.ndim != 1:
        raise ValueError(f"{name} must be a 1D (n,) array of step counts, got shape {tuple(t.shape)}")
    if t.dtype == torch.bool or t.dtype.is_complex:
        raise ValueError(f"{name} must hold integer step counts, got dtype {t.dtype}")
    if t.dtype.is_floating_point:
        if not bool(torch.isfinite(t).all()) or not bool((t == t.round()).all()):
            raise ValueError(f"{name} must hold integer step counts")
    t = t.long()
    if len(t) and int(t.min()) < 0:
        raise ValueError(f"{name} must be >= 0, got min {int(t.min())}")
    return t


@ENDERS.register("lengths")
class FixedLengthEnder(Ender):
    """Stop fiber ``i`` after exactly ``steps[i]`` steps (``steps[i] + 1`` points, length ``steps[i]·s̄``).

    Used to grow fibers "ended at the ground-truth lengths": pass the ground-truth length levels
    (:func:`ems_lightning.geometry.fibers.length_levels`) as ``steps`` or as ``context["gt_steps"]``.
    ``steps[i] = 0`` leaves fiber ``i`` as its root only.

    Args:
        steps: optional ``(n,)`` non-negative integer steps per fiber; when ``None`` each :meth:`start` reads
            ``context["gt_steps"]``. A constructor value takes precedence over the context.

    Raises:
        ValueError: (in the constructor or :meth:`start`) steps not a 1D non-negative integer array.
        ConfigError: (a ValueError, in :meth:`start`) steps of another length than the roots, or missing from
            both the constructor and ``context["gt_steps"]`` (e.g. ``reconstruct`` from a photo).
    """

    @property
    def needs_ground_truth(self) -> bool:
        """Without constructor ``steps`` it reads the ground-truth lengths (``context["gt_steps"]``)."""
        return self._fixed is None

    def __init__(self, steps: Any = None) -> None:
        self._fixed = None if steps is None else _as_steps(steps, "steps")
        self.steps: torch.Tensor | None = self._fixed
        self.max_steps = None if self._fixed is None else int(self._fixed.max()) if len(self._fixed) else 0

    def start(self, roots: torch.Tensor, context: dict[str, Any]) -> None:
        if self._fixed is not None:
            steps, name = self._fixed, "steps"
        elif context.get("gt_steps") is not None:
            steps, name = _as_steps(context["gt_steps"], "context['gt_steps']"), "context['gt_steps']"
        else:
            raise ConfigError("pipeline/ender=lengths needs the ground-truth lengths of the roots "
                              "(context['gt_steps']) or pipeline.ender.params.steps, and neither was given")
        if len(steps) != len(roots):
            raise ConfigError(f"pipeline/ender=lengths: {name} has {len(steps)} entries but there are "
                              f"{len(roots)} roots")
        self.steps = steps.to(roots.device)
        self.max_steps = int(steps.max()) if len(steps) else 0

    def should_stop(
        self, points: torch.Tensor, directions: torch.Tensor, step: int, active: torch.Tensor
    ) -> torch.Tensor:
        if self.steps is None:
            raise RuntimeError("FixedLengthEnder.should_stop called before start()")
        return self.steps <= step
