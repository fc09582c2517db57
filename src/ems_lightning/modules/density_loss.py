"""The RootFinder's training loss: pixel MSE (the paper's), optionally over coarser cells too.

``cell_count_mse(pred, target, cell_sizes)`` sums, over each cell size ``k``, the mean squared
error of the *counts* in ``k × k`` cells divided by ``k²``:

    L = Σ_k  (1 / k²) · mean_cells( (Σ_cell P − Σ_cell P*)² )

With ``cell_sizes = (1,)`` this is exactly ``F.mse_loss(pred, target)``, the paper's loss. On
``k``-px cells an error that is smooth at that scale costs ``k²`` times what it costs at ``k = 1``,
while zero-mean per-root detail that averages out inside a cell (the part of ``P*`` no network can
predict from the orientation map) costs about the same. So extra sizes weigh the layout of the
density at the scale of the root metrics' radii (φ = 0.04 is about 12 px at 384×160). This is
beyond the paper, in the spirit of the count losses of crowd counting; measured, it does not beat
the pixel MSE in a CPU run (README, RootFinder). Cells are aligned at the top-left corner; the maps
are zero-padded at the bottom and right to whole cells, which keeps every count exact.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
import torch.nn.functional as F

from ..errors import ConfigError


def check_cell_sizes(cell_sizes: Sequence[int], key: str = "module.params.loss_cell_sizes") -> tuple[int, ...]:
    """Validate the cell sizes: a non-empty list of distinct positive integers.

    Raises:
        ConfigError: naming ``key``.
    """
    try:
        sizes = tuple(cell_sizes)
    except TypeError:
        raise ConfigError(f"{key} must be a list of cell sizes in pixels, got {cell_sizes!r}") from None
    if not sizes:
        raise ConfigError(f"{key} must name at least one cell size (the paper's loss: [1])")
    for size in sizes:
        if isinstance(size, bool) or not isinstance(size, int) or size < 1:
            raise ConfigError(f"{key} must hold positive integers (pixels), got {size!r}")
    if len(set(sizes)) != len(sizes):
        raise ConfigError(f"{key} lists a cell size twice: {list(sizes)}")
    return sizes


def cell_counts(density: torch.Tensor, cell: int) -> torch.Tensor:
    """Sum of ``density (B, C, H, W)`` over ``cell × cell`` cells: ``(B, C, ⌈H/cell⌉, ⌈W/cell⌉)``."""
    if cell == 1:
        return density
    h, w = density.shape[-2:]
    padded = F.pad(density, (0, (-w) % cell, 0, (-h) % cell))
    return F.avg_pool2d(padded, cell, stride=cell) * (cell * cell)


def cell_count_mse(pred: torch.Tensor, target: torch.Tensor, cell_sizes: Sequence[int] = (1,)) -> torch.Tensor:
    """The loss above for ``pred``, ``target`` of shape ``(B, C, H, W)``; a scalar tensor."""
    if pred.shape != target.shape:
        raise ValueError(f"prediction {tuple(pred.shape)} and target {tuple(target.shape)} differ in shape")
    terms = [F.mse_loss(cell_counts(pred, k), cell_counts(target, k)) / (k * k) for k in cell_sizes]
    return torch.stack(terms).sum()
