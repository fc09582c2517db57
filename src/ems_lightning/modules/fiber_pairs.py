"""FiberEnder training data: {stop, continue} pairs, fibers at their length levels, stop decisions, images.

Helpers of :mod:`ems_lightning.modules.fiberender` (kept apart so the module file holds the network
and its training loop). Conventions: fibers ``(n, T, 3)`` root first, ``counts (n,)`` points per
fiber, a fiber of length level ``l`` has ``l + 1`` points (``l`` growing steps of ≈ s̄).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F

from ..geometry.camera import nearest_pixels, project
from ..geometry.fibers import STEP_LENGTH, fiber_lengths, length_levels, resample_arclength


# ------------------------------------------------------------------------------------------ data
@dataclass
class FiberPairs:
    """Pairs of one view: ``fiber (P,)`` index, prefix ``length (P,)`` in points, ``label (P,)``.

    ``label`` is 1.0 for "continue" (a proper prefix) and 0.0 for "stop" (the full sequence).
    """

    fiber: torch.Tensor
    length: torch.Tensor
    label: torch.Tensor

    def __len__(self) -> int:
        return int(self.fiber.shape[0])


def make_pairs(counts: torch.Tensor, generator: torch.Generator | None = None) -> FiberPairs:
    """The paper's ``{S⁻, S⁺}`` pair of every fiber.

    Args:
        counts: ``(n,)`` points per fiber (root included, ≥ 1), i.e. level + 1.
        generator: CPU generator for the prefixes (default: the global RNG).

    Returns:
        :class:`FiberPairs` on ``counts``' device: first the ``n`` negatives (``length = counts``, label 0),
        then one positive per fiber with ``counts ≥ 2`` (``length`` uniform in ``[1, counts − 1]``, label 1).
    """
    c = counts.detach().to("cpu", torch.long)
    n = c.shape[0]
    if n and int(c.min()) < 1:
        raise ValueError("make_pairs: every fiber needs at least one point")
    u = torch.rand(n, generator=generator, dtype=torch.float64)
    prefix = 1 + (u * (c - 1).to(torch.float64)).floor().long().clamp_max((c - 2).clamp_min(0))
    has_pos = c >= 2
    idx = torch.arange(n)
    fiber = torch.cat([idx, idx[has_pos]])
    length = torch.cat([c, prefix[has_pos]])
    label = torch.cat([torch.zeros(n), torch.ones(int(has_pos.sum()))])
    dev = counts.device
    return FiberPairs(fiber.to(dev), length.to(dev), label.to(dev))


def fibers_at_levels(
    fibers: torch.Tensor, counts: torch.Tensor | None = None, step: float = STEP_LENGTH
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Resample each fiber to ``level + 1`` points equally spaced in arc length (≈ ``step`` apart).

    Args:
        fibers: ``(n, T, 3)`` fibers, root first (e.g. the 20-point ground truth).
        counts: ``(n,)`` valid points (default all ``T``).
        step: the growing step s̄.

    Returns:
        ``points (n, K + 1, 3)`` (zero-padded, ``K = max level``), ``counts (n,) = levels + 1`` and
        ``levels (n,)`` (``length_levels``: ≥ 1; a zero-length fiber becomes two copies of its root).
    """
    n = fibers.shape[0]
    levels = length_levels(fiber_lengths(fibers, counts), step) if n else torch.zeros(0, dtype=torch.long)
    levels = levels.to(fibers.device)
    k_max = int(levels.max()) if n else 0
    out = fibers.new_zeros(n, k_max + 1, 3)
    for k in torch.unique(levels).tolist():
        sel = (levels == k).nonzero(as_tuple=True)[0]
        sub_counts = None if counts is None else counts[sel]
        out[sel, : k + 1] = resample_arclength(fibers[sel], sub_counts, num=k + 1)
    return out, levels + 1, levels


def extend_straight(
    points: torch.Tensor, counts: torch.Tensor, extra: int, step: float = STEP_LENGTH
) -> tuple[torch.Tensor, torch.Tensor]:
    """Append ``extra`` points to every fiber, ``step`` apart along its last segment's direction.

    Args:
        points: ``(n, L, 3)`` padded fibers; counts: ``(n,)`` valid points (≥ 1).

    Returns:
        ``(n, max(counts) + extra, 3)`` points and ``counts + extra``. A fiber with one point (or a
        zero-length last segment) repeats its tip.
    """
    n = points.shape[0]
    if extra <= 0 or n == 0:
        return points, counts
    rows = torch.arange(n, device=points.device)
    tip = points[rows, counts - 1]
    prev = points[rows, (counts - 2).clamp_min(0)]
    d = F.normalize(tip - prev, dim=-1, eps=1e-12)
    length = int(counts.max()) + extra
    out = points.new_zeros(n, length, 3)
    out[:, : points.shape[1]] = points
    t = torch.arange(length, device=points.device)
    past = (t[None, :] - (counts[:, None] - 1)).clamp_min(0).to(points.dtype)  # steps past the tip
    valid_ext = (t[None, :] >= counts[:, None]) & (t[None, :] < counts[:, None] + extra)
    ext = tip[:, None] + step * past[..., None] * d[:, None]
    out = torch.where(valid_ext[..., None], ext, out)
    return out, counts + extra


def first_stop(prob: torch.Tensor, counts: torch.Tensor, threshold: float = 0.5) -> torch.Tensor:
    """Predicted level per fiber: the first step ``j < counts`` with ``prob[:, j] < threshold``, else ``counts − 1``.

    Args:
        prob: ``(n, L)`` probability of continuing after the prefix ``p_0 … p_j``; counts: ``(n,)``.
    """
    L = prob.shape[1]
    t = torch.arange(L, device=prob.device)[None]
    stop = (prob < threshold) & (t < counts[:, None])
    first = torch.where(stop, t, torch.full_like(t, L)).min(1).values
    return torch.minimum(first, counts - 1)


def _error_colour(err: torch.Tensor, saturate: float = 4.0) -> torch.Tensor:
    """Length error in steps ``(n,)`` → RGB ``(n, 3)``: green exact, red too long, blue too short."""
    e = (err.to(torch.float32) / saturate).clamp(-1, 1)
    return torch.stack([e.clamp_min(0), 1 - e.abs(), (-e).clamp_min(0)], -1)


def length_error_image(
    points: torch.Tensor,
    counts: torch.Tensor,
    err: torch.Tensor,
    P: torch.Tensor,
    height: int,
    width: int,
    samples: int = 4,
) -> torch.Tensor:
    """Fibers ``(n, L, 3)`` drawn on a black ``(3, H, W)`` image, coloured by length error ``err (n,)`` in steps."""
    n, L, _ = points.shape
    img = points.new_zeros(3, height * width)
    if n == 0 or L < 2:
        return img.view(3, height, width)
    a, b = points[:, :-1], points[:, 1:]
    seg_ok = torch.arange(1, L, device=points.device)[None] < counts[:, None]  # (n, L-1)
    f = torch.linspace(0, 1, samples, device=points.device)[:, None]
    dense = a[:, :, None] + f * (b - a)[:, :, None]  # (n, L-1, samples, 3)
    keep = seg_ok[:, :, None].expand(-1, -1, samples)
    colour = _error_colour(err)[:, None, None].expand(-1, L - 1, samples, 3)
    pts, col = dense[keep], colour[keep]
    uv, depth = project(pts, P.to(pts.dtype))
    front = depth > 0
    idx, inside = nearest_pixels(uv[front], width, height)
    img[:, idx] = col[front][inside].T.to(img.dtype)
    return img.view(3, height, width)
