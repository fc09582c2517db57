"""Orientation-field error of OriPredictor (EMS §6.3, following NeuralHDHair / HairStep): the mean L2 error.

``L2 = 1/N Σ_k ‖d_k − d*_k‖₂`` over ``N`` query points, with ``d_k`` the predicted and ``d*_k`` the ground-truth
growing direction at point ``k`` (both unit vectors in the paper; the inputs are used as given, not
re-normalised). Identical unit vectors give 0, opposite ones 2. The paper reports 0.0951 for its OriPredictor.

:func:`reversed_fraction` is not in the paper: the share of points whose predicted direction points
backwards (``d_k · d*_k < 0``), i.e. the field would grow the fiber the wrong way along its line.

Inputs may be numpy arrays, torch tensors (any device/dtype; detached) or nested sequences; the mean is computed
in float64 numpy.
"""

from __future__ import annotations

import sys
from typing import Any

import numpy as np

__all__ = ["orientation_l2", "reversed_fraction"]


def _as_directions(x: Any, name: str) -> np.ndarray:
    torch = sys.modules.get("torch")
    if torch is not None and isinstance(x, torch.Tensor):
        x = x.detach().to(device="cpu", dtype=torch.float64).numpy()
    try:
        arr = np.asarray(x, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name} must be a numeric (N, 3) array of directions: {exc}") from None
    if arr.ndim != 2 or arr.shape[1] != 3:
        raise ValueError(f"{name} must have shape (N, 3), got {tuple(arr.shape)}")
    if len(arr) == 0:
        raise ValueError(f"{name} is empty: the orientation L2 error averages over at least one point")
    if not np.isfinite(arr).all():
        raise ValueError(f"{name} contains non-finite (NaN or inf) values")
    return arr


def orientation_l2(pred: Any, gt: Any) -> float:
    """Mean L2 distance ``1/N Σ_k ‖pred_k − gt_k‖₂`` between two aligned sets of directions.

    Args:
        pred: ``(N, 3)`` predicted directions ``d`` (``N ≥ 1``).
        gt: ``(N, 3)`` ground-truth directions ``d*`` at the same points, same order.

    Returns:
        The mean as a Python float.

    Raises:
        ValueError: ``pred`` or ``gt`` empty, not ``(N, 3)``, non-finite, or of different lengths (names the
            argument).
    """
    p, g = _aligned(pred, gt)
    return float(np.linalg.norm(p - g, axis=1).mean())


def reversed_fraction(pred: Any, gt: Any) -> float:
    """Share of points ``k`` with ``pred_k · gt_k < 0``: the predicted growing direction points backwards.

    Perpendicular directions (dot product exactly 0) do not count as reversed. Args, raises: as
    :func:`orientation_l2`.
    """
    p, g = _aligned(pred, gt)
    return float(np.mean((p * g).sum(1) < 0))


def _aligned(pred: Any, gt: Any) -> tuple[np.ndarray, np.ndarray]:
    p = _as_directions(pred, "pred")
    g = _as_directions(gt, "gt")
    if len(p) != len(g):
        raise ValueError(f"pred has {len(p)} directions but gt has {len(g)}; they must be aligned point by point")
    return p, g
