"""Mean Length Error (MLE) of fiber lengths, EMS §6.2 ("Fiber length determination metrics").

The paper, for ``k`` eyebrows with ``n_i`` fibers each::

    MLE = Σ_{i=1..k} Σ_{j=1..n_i} s̄·|l_{i,j} − l*_{i,j}|  /  Σ_{i=1..k} n_i,

"where l_{i,j} represents the predicted length labels for its j-th fiber, and l*_{i,j} stands for its
corresponding ground-truth label. s̄ is the pre-determined fixed step" (0.014, face width 2).

Implemented as follows:

* Labels are length levels, i.e. numbers of steps: a grown fiber with ``c`` points has ``c − 1`` steps
  (:func:`steps_from_counts`); a ground-truth fiber's level is its length in steps of ``s̄``, rounded, at least 1
  (:func:`~ems_lightning.geometry.fibers.length_levels`, the supplementary's convention).
* Pairing: fiber ``j`` of the prediction ↔ fiber ``j`` of the ground truth. The length experiment (§6.3) grows the
  predicted fibers from the ground-truth roots along one orientation field, so both arrays have one entry per
  ground-truth fiber, in the same order (no nearest-neighbour matching). Arrays of different lengths raise.
* Several eyebrows: concatenate their fibers — the paper's formula is the pooled mean over all fibers (not the
  mean of per-eyebrow means).
* Units: :func:`mle` returns world units. The paper's table reports "MLE (×10⁻²)", i.e. tables print ``100·mle``
  (the mean-length baseline is 2.9926 there, i.e. ``mle ≈ 0.0299``).
* A fiber with one point (0 steps, the root only) is a valid prediction with label 0.

Inputs are 1D arrays (numpy, torch, sequences) of non-negative integer step counts. Empty, non-integer, negative,
non-finite or mismatched inputs raise :class:`ValueError` naming the argument.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from ..geometry.fibers import STEP_LENGTH, to_numpy
from ..utils.checks import positive_finite

__all__ = ["length_errors", "mle", "steps_from_counts"]


def _as_int_array(values: Any, name: str, minimum: int) -> np.ndarray:
    try:
        a = np.asarray(to_numpy(values))
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name} must be a 1D array of integers: {exc}") from None
    if a.ndim != 1:
        raise ValueError(f"{name} must be a 1D (n,) array, got shape {a.shape}")
    if a.dtype == bool or not (np.issubdtype(a.dtype, np.integer) or np.issubdtype(a.dtype, np.floating)):
        raise ValueError(f"{name} must hold integers, got dtype {a.dtype}")
    if np.issubdtype(a.dtype, np.floating):
        if not np.isfinite(a).all() or not (a == np.round(a)).all():
            raise ValueError(f"{name} must hold finite integer values")
    a = a.astype(np.int64)
    if len(a) and int(a.min()) < minimum:
        raise ValueError(f"{name} must be >= {minimum}, got min {int(a.min())}")
    return a


def steps_from_counts(counts: Any) -> np.ndarray:
    """Length levels (steps) of grown fibers from their point counts: ``counts − 1`` (root included in counts).

    Args:
        counts: ``(n,)`` points per fiber (integers ≥ 1), e.g. ``PaddedFibers.counts``.

    Returns:
        ``(n,)`` int64 steps (``≥ 0``).

    Raises:
        ValueError: not a 1D integer array, or a count below 1 (message names ``counts``).
    """
    return _as_int_array(counts, "counts", 1) - 1


def length_errors(pred_steps: Any, gt_steps: Any, step_length: float = STEP_LENGTH) -> np.ndarray:
    """Per-fiber length error ``s̄·|l_j − l*_j|`` (world units), fiber ``j`` ↔ fiber ``j``.

    Args:
        pred_steps: ``(n,)`` predicted length levels (integers ≥ 0).
        gt_steps: ``(n,)`` ground-truth length levels (integers ≥ 0).
        step_length: ``s̄`` (> 0; default 0.014).

    Returns:
        ``(n,)`` float64 errors (``n = 0`` allowed here: an empty array).

    Raises:
        ValueError: malformed or mismatched inputs (naming ``pred_steps``/``gt_steps``), or a bad ``step_length``.
    """
    s = positive_finite(step_length, "step_length")
    pred = _as_int_array(pred_steps, "pred_steps", 0)
    gt = _as_int_array(gt_steps, "gt_steps", 0)
    if len(pred) != len(gt):
        raise ValueError(
            f"pred_steps has {len(pred)} fibers but gt_steps has {len(gt)}: MLE pairs fiber i with fiber i "
            "(predicted fibers grown from the ground-truth roots)"
        )
    return s * np.abs(pred - gt).astype(np.float64)


def mle(pred_steps: Any, gt_steps: Any, step_length: float = STEP_LENGTH) -> float:
    """Mean Length Error ``mean_j s̄·|l_j − l*_j|`` in world units (tables print ``100·mle``, "×10⁻²").

    Args:
        pred_steps: ``(n,)`` predicted length levels (integers ≥ 0; :func:`steps_from_counts` of grown fibers).
        gt_steps: ``(n,)`` ground-truth length levels (integers ≥ 0), same fibers in the same order.
        step_length: ``s̄`` (> 0; default 0.014).

    Returns:
        The MLE as a Python float.

    Raises:
        ValueError: empty inputs (the mean is undefined), malformed or mismatched inputs, or a bad ``step_length``.

    Example:
        >>> round(mle([5, 5, 5], [4, 5, 8]), 6)  # 0.014 * (1 + 0 + 3) / 3
        0.018667
    """
    err = length_errors(pred_steps, gt_steps, step_length)
    if len(err) == 0:
        raise ValueError("pred_steps and gt_steps are empty: MLE averages over fibers and needs at least one")
    return float(err.mean())
