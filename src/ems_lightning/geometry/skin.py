"""Keeping fibers out of the head: the lift above the skin that the dataset generator applies to its
fibers, and :class:`AboveSkin`, the same lift as a growing constraint for :func:`~ems_lightning.synthesis.grow`."""

from __future__ import annotations

import numpy as np
import torch

from .head import Head, SurfaceSamples

EXACT_BAND = 4.0
"""Heights are computed exactly (closest face) only where the tangent-plane estimate is below this
multiple of the clearance. That estimate errs by up to 1.1e-3 on the default head (99th percentile
3.4e-4, :class:`~ems_lightning.geometry.head.SurfaceSamples`), so at the 0.0008 clearance (band 3.2e-3)
every point truly under the clearance gets its exact height; below a clearance of ~3.7e-4 a few may not."""


def lift_above_skin(
    points: np.ndarray, samples: SurfaceSamples, clearance: float, sample_faces: int | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Points lower than ``clearance`` above the skin, moved up to that height along the skin's normal.

    Args:
        points: ``(N, 3)`` world points (face width 2).
        samples: the head's dense surface samples (:meth:`Head.brow_samples`); heights are signed
            distances along their outward normals, exact near the skin unless ``sample_faces`` is set
            (:meth:`SurfaceSamples.closest`).
        clearance: the minimum height (world units).
        sample_faces: passed to :meth:`SurfaceSamples.closest` (only the dataset generator sets it).

    Returns:
        ``(lifted (N, 3) float64, low (N,) bool)``: a new array (``points`` is not modified) and which
        points were moved.
    """
    lifted = np.array(points, dtype=np.float64)
    _, normal, height = samples.closest(
        lifted, exact_below=EXACT_BAND * max(clearance, 1e-4), sample_faces=sample_faces
    )
    low = height < clearance
    lifted[low] += (clearance - height[low])[:, None] * normal[low]
    return lifted, low


class AboveSkin:
    """Moves a candidate fiber point that would end lower than ``clearance`` above the skin up to that height.

    Beyond the paper, whose ``Syn`` follows the predicted directions even into the head. Called as
    ``constrain(tips (m, 3), candidates (m, 3)) -> (m, 3)`` by :func:`~ems_lightning.synthesis.grow`, which
    re-normalises the step to ``s̄``; so a fiber pointed into the skin bends along it instead. A candidate
    already high enough is returned unchanged (the constraint is a no-op for fibers that stay outside).
    The lift is :func:`lift_above_skin` on the head's brow-region samples.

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
        lifted, low = lift_above_skin(candidates.detach().cpu().numpy(), self.samples, self.clearance)
        if not low.any():
            return candidates
        return torch.from_numpy(lifted).to(device=candidates.device, dtype=candidates.dtype)
