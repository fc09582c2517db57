"""The paper's fiber-length statistics and sampling lengths that follow them.

EBStore's supplementary table (step s̄ = 0.014) gives the share of fibers at each
length level 1…11 and ≥12. :func:`length_quantile` is the inverse CDF of a
continuous distribution with exactly those shares: level ``l`` is spread uniformly
over ``[(l-½)s̄, (l+½)s̄)`` (level 1 over ``[½s̄, 1½s̄)``, level ≥12 over
``[11½s̄, 16s̄)``), so that :func:`~ems_lightning.geometry.fibers.length_levels`
(round to nearest step) recovers the table.
"""

from __future__ import annotations

import numpy as np

from ..geometry.fibers import STEP_LENGTH

PAPER_LEVEL_COUNTS = np.array(
    [881, 4921, 39884, 143449, 68229, 50680, 37236, 22976, 11159, 5035, 2341, 2656], dtype=np.float64
)
"""Fibers per length level 1…11, ≥12 over EBStore's 400 models (389,447 in all).

The shares come from these counts. The percentages the paper prints beside them disagree in the
second decimal in a few levels (e.g. 0.72 % where 2,656 / 389,447 is 0.68 % for level ≥12); the counts
are the more precise of the two and reproduce the paper's 973.6 fibers per model."""

PAPER_LEVEL_SHARES = PAPER_LEVEL_COUNTS / PAPER_LEVEL_COUNTS.sum()
PAPER_MEAN_LENGTH = 0.0714
PAPER_FIBERS_PER_MODEL = PAPER_LEVEL_COUNTS.sum() / 400.0  # 973.6

_EDGES = np.concatenate([[0.5], np.arange(1.5, 12.5, 1.0), [16.0]]) * STEP_LENGTH  # 13 edges
_CDF = np.concatenate([[0.0], np.cumsum(PAPER_LEVEL_SHARES)])


def length_quantile(u: np.ndarray) -> np.ndarray:
    """Inverse CDF: uniform ``u`` ∈ [0, 1) → fiber length following the paper's table."""
    return np.interp(np.clip(u, 0.0, 1.0 - 1e-12), _CDF, _EDGES)


def level_histogram(levels: np.ndarray) -> np.ndarray:
    """Shares of levels 1…11 and ≥12 (12 bins) of integer ``levels``."""
    levels = np.clip(np.asarray(levels, dtype=np.int64), 1, 12)
    counts = np.bincount(levels - 1, minlength=12).astype(np.float64)
    return counts / max(counts.sum(), 1.0)


def total_variation(shares_a: np.ndarray, shares_b: np.ndarray = PAPER_LEVEL_SHARES) -> float:
    """Total-variation distance ½·Σ|a − b| between two level histograms."""
    return 0.5 * float(np.abs(np.asarray(shares_a) - np.asarray(shares_b)).sum())
