"""Volumetric IoU of two fiber-level eyebrows (EMS §6.2, "3D fiber-level eyebrow reconstruction metrics").

The paper: "we use the IoU of meshes converted from reconstructed eyebrows S' and ground-truth eyebrows S* via the
method in Zhu & Bridson 2005". Implemented as::

    IoU = |O' ∩ O*| / |O' ∪ O*|,   O = {grid points g : φ(g) < 0},

with ``φ`` the Zhu–Bridson implicit function of each eyebrow's fiber particles
(:mod:`ems_lightning.geometry.brow_mesh`) sampled on ONE shared voxel grid: lattice-aligned (grid points at integer
multiples of ``grid_spacing``) and covering the particles of both eyebrows plus a margin of
``kernel_radius + 2·grid_spacing``. Counting inside grid points is the voxelisation of the two watertight meshes
that :func:`~ems_lightning.geometry.brow_mesh.brow_mesh` would build on that grid (marching cubes of the same
``φ``), so it is the mesh IoU up to the grid resolution — and deterministic (no random sampling), symmetric in
its two arguments, and 1 for identical inputs.

Defaults (world units, face width 2; the paper gives none): ``grid_spacing = 0.004``, ``kernel_radius = 0.01``,
``particle_radius = 0.004``, particles every ``grid_spacing / 2`` along the fibers (see
:mod:`~ems_lightning.geometry.brow_mesh` for why).

Edge cases:

* exactly one eyebrow without fibers: IoU = 0 (nothing of the other is recovered), whatever the other's occupancy;
* both without fibers: IoU = 1.0 — two identical (empty) sets; chosen over NaN so that a set of views can be
  averaged, and consistent with ``IoU(S, S) = 1``. The same 0/0 := 1 applies if both occupancies are empty for
  other reasons (e.g. a ``particle_radius`` far below the grid spacing);
* a fiber of a single point is a single particle (a ball of radius ``particle_radius``).

Inputs are fibers as padded arrays (:class:`~ems_lightning.geometry.fibers.PaddedFibers` or an object with
``points (n, T, 3)`` and ``counts (n,)``), or a ``points`` array plus an optional ``*_counts`` argument (all ``T``
points valid when omitted); numpy, torch or nested sequences. Bad input raises :class:`ValueError` naming the
argument.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from ..geometry.brow_mesh import (
    DEFAULT_GRID_SPACING,
    DEFAULT_KERNEL_RADIUS,
    DEFAULT_PARTICLE_RADIUS,
    fibers_to_particles,
    implicit_field,
    shared_grid,
)
from ..geometry.fibers import as_fiber_arrays
from ..utils.checks import positive_finite

__all__ = ["eyebrow_iou"]


def eyebrow_iou(
    pred_fibers: Any,
    gt_fibers: Any,
    pred_counts: Any = None,
    gt_counts: Any = None,
    *,
    grid_spacing: float = DEFAULT_GRID_SPACING,
    kernel_radius: float = DEFAULT_KERNEL_RADIUS,
    particle_radius: float = DEFAULT_PARTICLE_RADIUS,
    particle_spacing: float | None = None,
) -> float:
    """IoU of the occupancies ``φ < 0`` of two eyebrows on one shared grid (see the module docstring).

    Args:
        pred_fibers: predicted fibers ``S'`` (``points (n, T, 3)`` + ``counts``, or an array).
        gt_fibers: ground-truth fibers ``S*`` (same forms).
        pred_counts: ``(n,)`` valid points per predicted fiber when ``pred_fibers`` is a bare array.
        gt_counts: ``(m,)`` valid points per ground-truth fiber when ``gt_fibers`` is a bare array.
        grid_spacing: voxel size ``h`` (> 0).
        kernel_radius: Zhu–Bridson kernel support ``R`` (> 0).
        particle_radius: particle radius ``r`` (> 0).
        particle_spacing: particle spacing along the fibers (> 0; default ``h / 2``).

    Returns:
        The IoU in ``[0, 1]`` as a Python float.

    Raises:
        ValueError: malformed fibers or counts (naming ``pred_fibers``/``gt_fibers``), or a non-positive parameter.
    """
    h = positive_finite(grid_spacing, "grid_spacing")
    R = positive_finite(kernel_radius, "kernel_radius")
    r = positive_finite(particle_radius, "particle_radius")
    spacing = h / 2 if particle_spacing is None else positive_finite(particle_spacing, "particle_spacing")
    pred = as_fiber_arrays(pred_fibers, pred_counts, "pred_fibers")
    gt = as_fiber_arrays(gt_fibers, gt_counts, "gt_fibers")
    n_pred, n_gt = len(pred[0]), len(gt[0])
    if n_pred == 0 and n_gt == 0:
        return 1.0
    if n_pred == 0 or n_gt == 0:
        return 0.0
    p_pred = fibers_to_particles(pred[0], spacing, pred[1])
    p_gt = fibers_to_particles(gt[0], spacing, gt[1])
    grid = shared_grid(p_pred, p_gt, spacing=h, kernel_radius=R)
    occ_pred = implicit_field(p_pred, grid, r, R) < 0
    occ_gt = implicit_field(p_gt, grid, r, R) < 0
    union = int(np.count_nonzero(occ_pred | occ_gt))
    if union == 0:
        return 1.0
    return int(np.count_nonzero(occ_pred & occ_gt)) / union
