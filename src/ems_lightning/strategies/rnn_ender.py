"""The ``rnn`` ender: FiberEnder (paper §5.4) as the ending function ``L(S)`` of the synthesis.

``RNNEnder`` wraps any FiberEnder variant (``fiberender``, ``fiberender_nope``, ``fiberender_norecurrent``).
:meth:`RNNEnder.start` encodes ``context["orientation"]`` once and resets every fiber's GRU state to ``h_0``;
:meth:`RNNEnder.should_stop` at step ``j`` feeds ``G(p_j)`` of the *active* fibers through **one** GRU step
(O(1) work per fiber and step, not a re-run over the prefix), keeps the state of all ``n`` fibers aligned to
the original order (only active rows are updated) and stops where ``p(continue) < threshold``. At step 0 the
sequence is the root alone. The decisions and probabilities equal those of a full run of the module over
each prefix ``p_0 … p_j`` (:meth:`~ems_lightning.nets.fiberender.FiberEnder.fiber_logits`).

Context keys read: ``orientation (3, H, W)`` (tensor or array, [mask, cos 2θ, sin 2θ]) and ``camera``
(a :class:`~ems_lightning.geometry.camera.Camera`, whose ``P`` projects onto that map).
"""

from __future__ import annotations

import math
import warnings
from pathlib import Path
from typing import Any

import numpy as np
import torch

from ..errors import ConfigError
from ..geometry.fibers import STEP_LENGTH
from ..modules import fiberender as _fiberender  # noqa: F401  (registers modules: fiberender, *_nope, *_norecurrent)
from ..modules.checkpoints import load_module_checkpoint
from ..modules.fiberender import FIBERENDER_TYPES, FiberEnderModule
from ..registry import ENDERS
from ..utils.checks import config_float
from .enders import Ender

__all__ = ["RNNEnder", "load_fiberender"]


def load_fiberender(path: str | Path) -> FiberEnderModule:
    """Load a checkpoint of any FiberEnder variant (weights only; its type key decides the class)."""
    return load_module_checkpoint(path, FIBERENDER_TYPES)


@ENDERS.register("rnn")
class RNNEnder(Ender):
    """Stop a fiber where FiberEnder's ``p(continue)`` falls below ``threshold``.

    Args:
        checkpoint: a FiberEnder checkpoint (``ckpt.fiberender``; any of the three variants).
        threshold: stop where ``p(continue) < threshold``; ``None`` = the checkpoint's validation-calibrated
            threshold (``module.calibrated_threshold``, the ``val/mle_best`` one of its last validation; see
            :mod:`ems_lightning.modules.fiberender`), or 0.5 for a module that was never validated.
        max_steps: upper bound on the steps of any fiber (the synthesis caps its loop with it).
        device: where the network runs (default: where the module is, i.e. CPU after loading).
        module: an in-memory FiberEnder module instead of a checkpoint (validation, tests).
        module_type: accept only this variant (``fiberender``, ``fiberender_nope`` or
            ``fiberender_norecurrent``); ``None`` = any (the table rows name theirs).
        step_length: the growing step of the synthesis this ender runs in (``synthesis.step_length``); a
            ``RuntimeWarning`` when it differs from the step s̄ the FiberEnder was trained with
            (``module.params.step_length``), whose stop decisions assume that step. ``None`` = no check.

    Attributes:
        probabilities: ``(n,)`` the latest ``p(continue)`` of every fiber (NaN before its first question).
    """

    checkpoint_modules = FIBERENDER_TYPES

    def __init__(self, checkpoint: str | None = None, threshold: float | None = None, max_steps: int = 64,
                 device: str | None = None, module: FiberEnderModule | None = None,
                 module_type: str | None = None, step_length: float | None = None) -> None:
        if module_type is not None and module_type not in FIBERENDER_TYPES:
            raise ConfigError(
                f"pipeline.ender.params.module_type must be one of {list(FIBERENDER_TYPES)}, got {module_type!r}"
            )
        if module is None:
            if not checkpoint:
                raise ConfigError("pipeline.ender.params.checkpoint (ckpt.fiberender) is required for the rnn ender")
            module = load_fiberender(checkpoint)
        if module_type is not None and module.MODULE_TYPE != module_type:
            raise ConfigError(
                f"pipeline.ender.params.module_type={module_type} but the FiberEnder is a {module.MODULE_TYPE}"
            )
        if not isinstance(module, FiberEnderModule):
            raise ConfigError(f"the rnn ender needs a FiberEnder module, got {type(module).__name__}")
        if threshold is None:
            calibrated = float(getattr(module, "calibrated_threshold", float("nan")))
            threshold = calibrated if math.isfinite(calibrated) else 0.5
        if isinstance(threshold, bool) or not 0.0 < float(threshold) < 1.0:
            raise ConfigError(f"pipeline.ender.params.threshold must lie in (0, 1), got {threshold!r}")
        if isinstance(max_steps, bool) or not isinstance(max_steps, (int, np.integer)) or max_steps < 0:
            raise ConfigError(f"pipeline.ender.params.max_steps must be an integer >= 0, got {max_steps!r}")
        if step_length is not None:
            step_length = config_float(step_length, "pipeline.ender.params.step_length", positive=True)
            trained = float(module.hparams.get("step_length", STEP_LENGTH))
            if not math.isclose(step_length, trained, rel_tol=1e-6):
                warnings.warn(
                    f"pipeline.ender.params.step_length={step_length:g} (synthesis.step_length) differs from the step "
                    f"{trained:g} this FiberEnder was trained with (module.params.step_length): its stop decisions "
                    "assume that step", RuntimeWarning, stacklevel=2,
                )
        if device is not None:
            module = module.to(device)
        self.module = module.eval()
        self.threshold, self.max_steps = float(threshold), int(max_steps)
        self.features: torch.Tensor | None = None
        self.P: torch.Tensor | None = None
        self.image_size: tuple[int, int] = (0, 0)
        self.state: torch.Tensor | None = None
        self.probabilities: torch.Tensor | None = None

    @property
    def device(self) -> torch.device:
        return next(self.module.parameters()).device

    @torch.no_grad()
    def start(self, roots: torch.Tensor, context: dict[str, Any]) -> None:
        if context.get("orientation") is None or context.get("camera") is None:
            raise ValueError("the rnn ender needs context['orientation'] (3, H, W) and context['camera']")
        dev = self.device
        orientation = context["orientation"]
        if not isinstance(orientation, torch.Tensor):
            orientation = torch.as_tensor(np.asarray(orientation))
        if orientation.ndim != 3 or orientation.shape[0] != 3:
            raise ValueError(f"context['orientation'] must be (3, H, W), got {tuple(orientation.shape)}")
        image = orientation.to(device=dev, dtype=torch.float32)[None]
        self.image_size = tuple(image.shape[-2:])
        self.features = self.module.net.encode(image)
        self.P = torch.as_tensor(np.asarray(context["camera"].P), dtype=torch.float32, device=dev)[None]
        n = roots.shape[0]
        self.state = self.module.net.initial_state(n, dev)
        self.probabilities = torch.full((n,), float("nan"), device=roots.device)

    @torch.no_grad()
    def should_stop(
        self, points: torch.Tensor, directions: torch.Tensor, step: int, active: torch.Tensor
    ) -> torch.Tensor:
        if self.features is None:
            raise RuntimeError("RNNEnder.should_stop called before start()")
        stop = torch.zeros(active.shape, dtype=torch.bool, device=active.device)
        idx = active.nonzero(as_tuple=True)[0]
        if idx.numel() == 0:
            return stop
        dev = self.device
        idx_d = idx.to(dev)
        tips = points[idx].to(device=dev, dtype=torch.float32)
        state = None if self.state is None else self.state[:, idx_d]
        logits, new_state = self.module.net.step(self.features, self.P, tips, state, self.image_size)
        if new_state is not None:
            self.state[:, idx_d] = new_state
        prob = torch.sigmoid(logits).to(self.probabilities.device)
        self.probabilities[idx] = prob
        stop[idx] = (prob < self.threshold).to(stop.device)
        return stop
