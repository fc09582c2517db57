"""Root-localisation metrics of the EMS paper: nearest density error (NDE) and density-aware chamfer distance (DCD).

Definitions (EMS, Li et al. 2023), for predicted roots ``R'`` and ground-truth roots ``R*``:

* ``den(x, R)`` — the number of *other* roots of ``R`` within distance ``φ`` of ``x`` (inclusive,
  ``‖x − y‖₂ ≤ φ``). A root does not count itself, so an isolated root (or a one-root set) has density 0;
  coincident duplicates count as neighbours of each other.
* ``NDE' = 1/|R'| Σ_{x∈R'} |den(x, R') − den(x*, R*)|`` with ``x* ∈ R*`` the nearest root of ``x``.
* ``DCD' = 1/|R'| Σ_{x∈R'} |den(x, R') − den(x*, R*) + 1| · ‖x − x*‖₂`` — implemented verbatim, i.e. the
  ``+ 1`` sits *inside* the absolute value (a density difference of −1 gives weight 0).
* ``NDE*``/``DCD*`` are the same from ``R*`` to ``R'``; ``NDE = (NDE' + NDE*)/2`` and ``DCD = (DCD' + DCD*)/2``.

Whether a root counts itself does not change NDE or DCD (both densities shift by one and only their difference
enters), so the self-exclusion convention only matters for :func:`neighbour_density` itself.

Radii are in world units (face width 2, see :mod:`ems_lightning.geometry`); the paper reports
φ ∈ {0.04, 0.02, 0.01}. Inputs may be numpy arrays, torch tensors (any device/dtype, detached) or nested
sequences; everything is computed in float64 numpy with :class:`scipy.spatial.cKDTree`.

Edge cases: an empty ``pred`` or ``gt`` (``source``/``target``) set raises :class:`ValueError` naming it —
the averages over ``|R'|``/``|R*|`` are undefined; one-root sets work normally. Wrong shapes, non-numeric or
non-finite coordinates and non-positive or non-finite radii also raise :class:`ValueError` naming the argument.
"""

from __future__ import annotations

import sys
from collections.abc import Iterable
from typing import Any

import numpy as np
from scipy.spatial import cKDTree

from ..utils.checks import positive_finite

__all__ = ["DEFAULT_RADII", "directed_nde_dcd", "neighbour_density", "nde_dcd", "root_metrics"]

DEFAULT_RADII: tuple[float, ...] = (0.04, 0.02, 0.01)


def _as_points(points: Any, name: str, *, allow_empty: bool = False) -> np.ndarray:
    """Validate and convert ``points`` to a C-contiguous float64 ``(N, 3)`` array; errors name ``name``."""
    torch = sys.modules.get("torch")  # a tensor can only exist if torch is already imported
    if torch is not None and isinstance(points, torch.Tensor):
        points = points.detach().to(device="cpu", dtype=torch.float64).numpy()
    try:
        arr = np.ascontiguousarray(points, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name} must be a numeric (N, 3) array of root positions: {exc}") from None
    if arr.size == 0 and arr.ndim in (1, 2):  # [] or (0, k): an empty set of roots
        arr = arr.reshape(0, 3)
    if arr.ndim != 2 or arr.shape[1] != 3:
        raise ValueError(f"{name} must have shape (N, 3), got {tuple(arr.shape)}")
    if len(arr) == 0 and not allow_empty:
        raise ValueError(f"{name} is empty: NDE/DCD average over the roots of both sets and need at least one each")
    if not np.isfinite(arr).all():
        raise ValueError(f"{name} contains non-finite (NaN or inf) coordinates")
    return arr


def _check_tree(tree: cKDTree | None, points: np.ndarray, name: str) -> cKDTree:
    if tree is None:
        return cKDTree(points)
    if tree.n != len(points) or tree.m != 3:
        raise ValueError(f"{name} was built on {tree.n} points of dim {tree.m}, expected {len(points)} points of dim 3")
    return tree


def _density(tree: cKDTree, points: np.ndarray, radius: float, include_self: bool, workers: int) -> np.ndarray:
    counts = tree.query_ball_point(points, radius, return_length=True, workers=workers)
    counts = np.asarray(counts, dtype=np.int64)
    return counts if include_self else counts - 1


def _nearest(tree: cKDTree, query: np.ndarray, workers: int) -> tuple[np.ndarray, np.ndarray]:
    """Distance ``(M,)`` and index ``(M,)`` of the nearest tree point of each query point."""
    dist, idx = tree.query(query, k=1, workers=workers)
    return np.asarray(dist, dtype=np.float64), np.asarray(idx, dtype=np.int64)


def _directed(den_source: np.ndarray, den_target_at_nn: np.ndarray, nn_dist: np.ndarray) -> tuple[float, float]:
    diff = den_source - den_target_at_nn
    nde = float(np.mean(np.abs(diff)))
    dcd = float(np.mean(np.abs(diff + 1) * nn_dist))
    return nde, dcd


def neighbour_density(
    points: Any,
    radius: float,
    tree: cKDTree | None = None,
    include_self: bool = False,
    *,
    workers: int = 1,
) -> np.ndarray:
    """Density ``den(x, R)`` of every root of a cloud against the cloud itself.

    Args:
        points: ``(N, 3)`` root positions (numpy, torch or nested sequence). ``N = 0`` is allowed here and
            gives an empty result.
        radius: neighbourhood radius ``φ`` (> 0, world units); the ball is closed (distance ``≤ φ``).
        tree: optional :class:`scipy.spatial.cKDTree` already built on exactly ``points`` (reused, not rebuilt).
        include_self: count the root itself. Default ``False``: the number of *other* roots within ``φ``
            (an isolated root has density 0; coincident duplicates count each other).
        workers: threads for the scipy query (``-1`` = all cores).

    Returns:
        ``(N,)`` int64 neighbour counts.

    Raises:
        ValueError: bad shape, non-finite coordinates, bad radius, or a ``tree`` of another size.
    """
    pts = _as_points(points, "points", allow_empty=True)
    r = positive_finite(radius, "radius")
    if len(pts) == 0:
        return np.zeros(0, dtype=np.int64)
    tree = _check_tree(tree, pts, "tree")
    return _density(tree, pts, r, include_self, workers)


def directed_nde_dcd(
    source: Any,
    target: Any,
    radius: float,
    *,
    source_tree: cKDTree | None = None,
    target_tree: cKDTree | None = None,
    workers: int = 1,
) -> tuple[float, float]:
    """One direction of the metrics: ``(NDE, DCD)`` from ``source`` roots to their nearest ``target`` roots.

    With ``source = pred`` and ``target = gt`` this is the paper's ``(NDE', DCD')``; swapped, ``(NDE*, DCD*)``.
    When several target roots are equally near, the one scipy returns is used.

    Args:
        source: ``(N, 3)`` roots averaged over (``N ≥ 1``).
        target: ``(M, 3)`` roots searched for nearest neighbours (``M ≥ 1``).
        radius: density radius ``φ`` (> 0, world units, closed ball).
        source_tree: optional ``cKDTree`` built on exactly ``source``.
        target_tree: optional ``cKDTree`` built on exactly ``target``.
        workers: threads for the scipy queries (``-1`` = all cores).

    Returns:
        ``(nde, dcd)`` as Python floats.

    Raises:
        ValueError: ``source`` or ``target`` empty, of wrong shape or non-finite; bad radius; mismatched trees.
    """
    src = _as_points(source, "source")
    tgt = _as_points(target, "target")
    r = positive_finite(radius, "radius")
    src_tree = _check_tree(source_tree, src, "source_tree")
    tgt_tree = _check_tree(target_tree, tgt, "target_tree")
    nn_dist, nn_idx = _nearest(tgt_tree, src, workers)
    den_src = _density(src_tree, src, r, False, workers)
    den_tgt = _density(tgt_tree, tgt, r, False, workers)
    return _directed(den_src, den_tgt[nn_idx], nn_dist)


def _bidirectional(
    pred: np.ndarray, gt: np.ndarray, radii: Iterable[float], workers: int
) -> list[dict[str, float]]:
    """Core shared by :func:`nde_dcd` and :func:`root_metrics`: one tree per set, one nearest query per direction."""
    pred_tree, gt_tree = cKDTree(pred), cKDTree(gt)
    p2g_dist, p2g_idx = _nearest(gt_tree, pred, workers)  # radius-independent, so computed once
    g2p_dist, g2p_idx = _nearest(pred_tree, gt, workers)
    out = []
    for r in radii:
        den_pred = _density(pred_tree, pred, r, False, workers)
        den_gt = _density(gt_tree, gt, r, False, workers)
        nde_p2g, dcd_p2g = _directed(den_pred, den_gt[p2g_idx], p2g_dist)
        nde_g2p, dcd_g2p = _directed(den_gt, den_pred[g2p_idx], g2p_dist)
        out.append({
            "nde": 0.5 * (nde_p2g + nde_g2p),
            "dcd": 0.5 * (dcd_p2g + dcd_g2p),
            "nde_pred_to_gt": nde_p2g,
            "nde_gt_to_pred": nde_g2p,
            "dcd_pred_to_gt": dcd_p2g,
            "dcd_gt_to_pred": dcd_g2p,
        })
    return out


def nde_dcd(pred: Any, gt: Any, radius: float, *, workers: int = 1) -> dict[str, float]:
    """Bidirectional NDE and DCD at one radius, with both directed parts.

    Args:
        pred: ``(N, 3)`` predicted roots ``R'`` (``N ≥ 1``).
        gt: ``(M, 3)`` ground-truth roots ``R*`` (``M ≥ 1``).
        radius: density radius ``φ`` (> 0, world units, closed ball).
        workers: threads for the scipy queries (``-1`` = all cores).

    Returns:
        ``{"nde", "dcd", "nde_pred_to_gt", "nde_gt_to_pred", "dcd_pred_to_gt", "dcd_gt_to_pred"}`` (floats);
        ``nde``/``dcd`` are the means of the two directed values.

    Raises:
        ValueError: ``pred`` or ``gt`` empty, of wrong shape or non-finite; bad radius.
    """
    p = _as_points(pred, "pred")
    g = _as_points(gt, "gt")
    r = positive_finite(radius, "radius")
    return _bidirectional(p, g, [r], workers)[0]


def root_metrics(
    pred: Any, gt: Any, radii: Iterable[float] = DEFAULT_RADII, *, workers: int = 1
) -> dict[str, float]:
    """Bidirectional NDE and DCD at several radii (the paper's table), one k-d tree per set for all radii.

    Args:
        pred: ``(N, 3)`` predicted roots ``R'`` (``N ≥ 1``).
        gt: ``(M, 3)`` ground-truth roots ``R*`` (``M ≥ 1``).
        radii: density radii ``φ`` (> 0, world units); default ``(0.04, 0.02, 0.01)``.
        workers: threads for the scipy queries (``-1`` = all cores).

    Returns:
        ``{f"nde@{r:g}": ..., f"dcd@{r:g}": ...}`` for each radius in the given order, e.g.
        ``{"nde@0.04", "dcd@0.04", "nde@0.02", "dcd@0.02", "nde@0.01", "dcd@0.01"}``.

    Raises:
        ValueError: ``pred`` or ``gt`` empty, of wrong shape or non-finite; no radii, a bad radius, or two radii
            with the same ``:g`` key.
    """
    p = _as_points(pred, "pred")
    g = _as_points(gt, "gt")
    rs = [positive_finite(r, "radii") for r in radii]
    if not rs:
        raise ValueError("radii must contain at least one radius")
    keys = [f"{r:g}" for r in rs]
    if len(set(keys)) != len(keys):
        raise ValueError(f"radii give duplicate keys {keys}")
    out: dict[str, float] = {}
    for key, res in zip(keys, _bidirectional(p, g, rs, workers), strict=True):
        out[f"nde@{key}"] = res["nde"]
        out[f"dcd@{key}"] = res["dcd"]
    return out
