"""Fiber-level L2 distance of 3D orientation (FDO), EMS §6.2.

The paper: "For the FDO' from S' to S*, we first find the nearest fiber S* ∈ S* for each fiber S ∈ S' according
to the distance of their roots, then compute"

    FDO' = 1/|S'| Σ_{S∈S'} Σ_{p∈S, q∈S*} ‖D(p_i) − D(q_i)‖₂,

"where D(p_i) and D(q_i) are the unit growing directions of the i-th points p_i and q_i along S and S*,
respectively. We use the bi-directional error FDO = (FDO' + FDO*)/2 as the metric."

Implemented as follows (the paper is silent on the points marked *):

* Nearest fiber: the target fiber whose root (first point) is nearest in Euclidean distance to the source
  fiber's root (one :class:`scipy.spatial.cKDTree` on the target roots; on ties, the one scipy returns).
* Growing direction of point ``i`` (*): the unit forward difference ``(p_{i+1} − p_i)/‖p_{i+1} − p_i‖``, i.e. the
  direction ``d_{i}`` the synthesis used to grow from ``p_i`` (:mod:`ems_lightning.synthesis`). A fiber with
  ``c`` points has ``c − 1`` growing directions; its tip has none. A zero-length segment has direction 0.
* Different point counts (*): points are paired by index ``i``; only the first
  ``K = min(c − 1, c* − 1)`` directions (the directions both fibers have) are compared. A fiber with one point
  (``K = 0``) contributes 0 but still counts in ``|S'|``. Resample both sets first (e.g.
  :func:`~ems_lightning.geometry.fibers.resample_arclength`) to compare at equal arc-length fractions instead.
* Per fiber the paper *sums* over the paired points (``reduction="sum"``, the default). ``reduction="mean"``
  divides each fiber's sum by its ``K`` (a per-point average; ``K = 0`` gives 0) — beyond the paper's formula,
  offered because the paper's reported magnitudes (0.23–0.98) look like per-point averages.
* ``FDO*`` is the same from ``S*`` to ``S'``; ``FDO = (FDO' + FDO*)/2``.

Inputs are fibers as padded arrays (the :class:`~ems_lightning.geometry.fibers.PaddedFibers` layout): an object
with ``points (n, T, 3)`` and ``counts (n,)`` attributes, or a ``points`` array plus an optional ``counts``
argument (all ``T`` points valid when omitted). numpy, torch (any device/dtype, detached) or nested sequences;
everything runs in float64 numpy. Entries past ``counts[i]`` are padding and never read (they may be NaN).

Edge cases: an empty ``pred``/``gt`` (``source``/``target``) set raises :class:`ValueError` naming it (the
averages over ``|S'|``/``|S*|`` are undefined). Wrong shapes, counts outside ``[1, T]`` and non-finite valid
points also raise :class:`ValueError` naming the argument.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from scipy.spatial import cKDTree

from ..geometry.fibers import as_fiber_arrays

__all__ = ["directed_fdo", "fdo", "fiber_directions"]

_REDUCTIONS = ("sum", "mean")


def fiber_directions(points: np.ndarray, counts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Unit growing directions of padded fibers.

    Args:
        points: ``(n, T, 3)`` float64 fibers (root first).
        counts: ``(n,)`` valid points per fiber (``1 ≤ counts ≤ T``).

    Returns:
        ``(dirs, valid)``: ``dirs (n, T − 1, 3)`` with ``dirs[i, k] = (p_{k+1} − p_k)/‖p_{k+1} − p_k‖`` (0 for a
        zero-length segment and for padding), and ``valid (n, T − 1)`` bool, ``k < counts[i] − 1``.
    """
    seg = points[:, 1:] - points[:, :-1]
    valid = np.arange(points.shape[1] - 1)[None, :] < (counts - 1)[:, None]
    seg = np.where(valid[..., None], seg, 0.0)
    norm = np.linalg.norm(seg, axis=-1, keepdims=True)
    dirs = np.divide(seg, norm, out=np.zeros_like(seg), where=norm > 0)
    return dirs, valid


def _prepare(fibers: tuple[np.ndarray, np.ndarray]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(roots (n, 3), counts (n,), dirs (n, T − 1, 3))`` of validated fibers."""
    pts, cnt = fibers
    dirs, _ = fiber_directions(pts, cnt)
    return pts[:, 0], cnt, dirs


def _directed(src: tuple, tgt: tuple, reduction: str, workers: int) -> float:
    """FDO from prepared ``src`` to prepared ``tgt`` (see :func:`_prepare`); vectorised over fibers."""
    (s_root, s_cnt, s_dir), (t_root, t_cnt, t_dir) = src, tgt
    _, nn = cKDTree(t_root).query(s_root, k=1, workers=workers)
    nn = np.asarray(nn, dtype=np.int64)
    width = max(s_dir.shape[1], t_dir.shape[1])
    sd = np.pad(s_dir, ((0, 0), (0, width - s_dir.shape[1]), (0, 0)))
    td = np.pad(t_dir, ((0, 0), (0, width - t_dir.shape[1]), (0, 0)))[nn]
    k = np.minimum(s_cnt - 1, t_cnt[nn] - 1)  # (n,) directions compared per fiber
    mask = np.arange(width)[None, :] < k[:, None]
    per_fiber = (np.linalg.norm(sd - td, axis=-1) * mask).sum(1)
    if reduction == "mean":
        per_fiber = np.divide(per_fiber, k, out=np.zeros_like(per_fiber), where=k > 0)
    return float(per_fiber.mean())


def _check_reduction(reduction: str) -> str:
    if reduction not in _REDUCTIONS:
        raise ValueError(f"reduction must be one of {_REDUCTIONS}, got {reduction!r}")
    return reduction


def directed_fdo(
    source: Any,
    target: Any,
    *,
    source_counts: Any = None,
    target_counts: Any = None,
    reduction: str = "sum",
    workers: int = 1,
) -> float:
    """One direction of FDO: from every ``source`` fiber to the ``target`` fiber with the nearest root.

    With ``source = pred`` and ``target = gt`` this is the paper's ``FDO'``; swapped, ``FDO*``.

    Args:
        source: ``(n, T, 3)`` fibers averaged over (or an object with ``points``/``counts``; ``n ≥ 1``).
        target: ``(m, T', 3)`` fibers searched by root (or an object with ``points``/``counts``; ``m ≥ 1``).
        source_counts: ``(n,)`` valid points per source fiber (default: all ``T``).
        target_counts: ``(m,)`` valid points per target fiber (default: all ``T'``).
        reduction: ``"sum"`` (the paper's formula) or ``"mean"`` over each fiber's compared directions.
        workers: threads for the scipy query (``-1`` = all cores).

    Returns:
        ``FDO`` of this direction as a Python float.

    Raises:
        ValueError: an empty, badly shaped or non-finite input (names ``source``/``target``), bad counts or
            reduction.
    """
    src = _prepare(as_fiber_arrays(source, source_counts, "source", allow_empty=False))
    tgt = _prepare(as_fiber_arrays(target, target_counts, "target", allow_empty=False))
    return _directed(src, tgt, _check_reduction(reduction), workers)


def fdo(
    pred: Any,
    gt: Any,
    *,
    pred_counts: Any = None,
    gt_counts: Any = None,
    reduction: str = "sum",
    workers: int = 1,
) -> dict[str, float]:
    """Bidirectional FDO ``(FDO' + FDO*)/2`` between predicted fibers ``S'`` and ground-truth fibers ``S*``.

    Args:
        pred: ``(n, T, 3)`` predicted fibers (or :class:`PaddedFibers`-like with ``points``/``counts``; ``n ≥ 1``).
        gt: ``(m, T', 3)`` ground-truth fibers (same forms; ``m ≥ 1``). ``T`` and ``T'`` may differ.
        pred_counts: ``(n,)`` valid points per predicted fiber (default: all ``T``).
        gt_counts: ``(m,)`` valid points per ground-truth fiber (default: all ``T'``).
        reduction: ``"sum"`` (the paper's formula, default) or ``"mean"`` per fiber (see the module docstring).
        workers: threads for the scipy queries (``-1`` = all cores).

    Returns:
        ``{"fdo", "fdo_pred_to_gt", "fdo_gt_to_pred"}`` as floats; ``fdo`` is the mean of the two directed values.
        Swapping ``pred`` and ``gt`` swaps the directed values and leaves ``fdo`` unchanged.

    Raises:
        ValueError: ``pred`` or ``gt`` empty, badly shaped or non-finite (names the argument); bad counts or
            reduction.
    """
    p = _prepare(as_fiber_arrays(pred, pred_counts, "pred", allow_empty=False))
    g = _prepare(as_fiber_arrays(gt, gt_counts, "gt", allow_empty=False))
    red = _check_reduction(reduction)
    p2g = _directed(p, g, red, workers)
    g2p = _directed(g, p, red, workers)
    return {"fdo": 0.5 * (p2g + g2p), "fdo_pred_to_gt": p2g, "fdo_gt_to_pred": g2p}
