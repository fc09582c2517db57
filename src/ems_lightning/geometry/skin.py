"""Keeping grown fibers out of the head: a growing constraint for :func:`~ems_lightning.synthesis.grow`."""

from __future__ import annotations

import numpy as np
import torch

from .head import Head

# Heights are computed exactly (closest face) below this multiple of the clearance, from the
# samples' tangent planes above it (see SurfaceSamples.closest).
_EXACT_BAND = 4.0


class AboveSkin:
    """Moves a candidate fiber point that would end lower than ``clearance`` above the skin up to that height.

    Beyond the paper, whose ``Syn`` follows the predicted directions even into the head. Called as
    ``constrain(tips (m, 3), candidates (m, 3)) -> (m, 3)`` by :func:`~ems_lightning.synthesis.grow`, which
    re-normalises the step to ``s̄``; so a fiber pointed into the skin bends along it instead. A candidate
    already high enough is returned unchanged (the constraint is a no-op for fibers that stay outside).
    Heights are signed distances along the outward normal of the head's dense brow-region samples
    (:meth:`Head.brow_samples`, exact near the skin), in world units (face width 2).

    Args:
        head: the head the eyebrow grows on.
        clearance: minimum height above the skin (>= 0); the dataset generator keeps 0.0008.
        samples: brow-region samples to use (default 50k, as the root lifting).
    """

    def __init__(self, head: Head, clearance: float, samples: int = 50_000) -> None:
        if not (np.isfinite(clearance) and clearance >= 0.0):
            raise ValueError(f"clearance must be a finite number >= 0, got {clearance!r}")
        self.clearance = float(clearance)
        self.samples = head.brow_samples(samples)

    def __call__(self, tips: torch.Tensor, candidates: torch.Tensor) -> torch.Tensor:
        query = candidates.detach().cpu().double().numpy().copy()  # never write into the caller's tensor
        _, normal, height = self.samples.closest(query, exact_below=_EXACT_BAND * max(self.clearance, 1e-4))
        low = height < self.clearance
        if not low.any():
            return candidates
        query[low] += (self.clearance - height[low])[:, None] * normal[low]
        return torch.from_numpy(query).to(device=candidates.device, dtype=candidates.dtype)
