"""Fibers as padded tensors, arc-length resampling and length levels.

A set of ``n`` fibers is stored as ``points (n, T, 3)`` with ``counts (n,)`` valid
points per fiber (root first); entries past ``counts[i]`` are padding and never
read. Ground-truth fibers have ``T = 20`` and every count equal to 20.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import torch

from ..errors import ConfigError

STEP_LENGTH = 0.014
"""s̄, the paper's fixed growing step and the width of one length level (face width = 2)."""

NUM_FIBER_POINTS = 20
"""Points per ground-truth fiber (EBStore convention)."""


def _as_tensor(x) -> tuple[torch.Tensor, bool]:
    if isinstance(x, torch.Tensor):
        return x, False
    return torch.as_tensor(np.asarray(x)), True


def _valid_mask(num_points: int, counts: torch.Tensor) -> torch.Tensor:
    return torch.arange(num_points, device=counts.device)[None, :] < counts[:, None]


@dataclass
class PaddedFibers:
    """``points (n, T, 3)`` float tensor and ``counts (n,)`` long tensor of valid points.

    ``meta`` carries per-set or per-fiber extras of whoever made the fibers (e.g. the synthesis flags
    fibers stopped by a non-finite direction); per-fiber entries are ``(n, ...)`` tensors.
    """

    points: torch.Tensor
    counts: torch.Tensor
    meta: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        if self.points.ndim != 3 or self.points.shape[-1] != 3:
            raise ValueError(f"PaddedFibers.points must be (n, T, 3), got {tuple(self.points.shape)}")
        if self.counts.shape != self.points.shape[:1]:
            raise ValueError("PaddedFibers.counts must be (n,)")

    @classmethod
    def full(cls, points) -> PaddedFibers:
        pts, _ = _as_tensor(points)
        return cls(pts, torch.full((pts.shape[0],), pts.shape[1], dtype=torch.long))

    @property
    def valid(self) -> torch.Tensor:
        """(n, T) bool mask of valid points."""
        return _valid_mask(self.points.shape[1], self.counts)

    def lengths(self) -> torch.Tensor:
        return fiber_lengths(self.points, self.counts)

    def tips(self) -> torch.Tensor:
        """(n, 3) last valid point of each fiber."""
        idx = (self.counts - 1).clamp(min=0)
        return self.points[torch.arange(len(idx)), idx]

    def __len__(self) -> int:
        return int(self.points.shape[0])


def fiber_lengths(points, counts=None):
    """Polyline length of each fiber.

    Args:
        points: (n, T, 3) fibers (numpy or torch).
        counts: (n,) valid points per fiber; all ``T`` when omitted.

    Returns:
        (n,) lengths, same array type as ``points``.
    """
    pts, to_np = _as_tensor(points)
    seg = (pts[:, 1:] - pts[:, :-1]).norm(dim=-1)
    if counts is not None:
        cnt, _ = _as_tensor(counts)
        seg = seg * _valid_mask(pts.shape[1], cnt.to(pts.device))[:, 1:]
    out = seg.sum(-1)
    return out.numpy() if to_np else out


def length_levels(lengths, step: float = STEP_LENGTH):
    """Length level of each fiber: its length in steps of ``step``, rounded, at least 1.

    This is the paper's supplementary convention: a fiber grown for ``k`` steps has
    length ``k·s̄`` and level ``k``; the mean EBStore length 0.0714 is level 5.

    Example:
        >>> length_levels(np.array([0.0, 0.014, 0.0714, 0.2])).tolist()
        [1, 1, 5, 14]
    """
    if not step > 0:
        raise ConfigError(f"step must be > 0, got {step!r}")
    if isinstance(lengths, torch.Tensor):
        return torch.clamp(torch.round(lengths / step), min=1).long()
    return np.maximum(np.rint(np.asarray(lengths) / step), 1).astype(np.int64)


def resample_arclength(points, counts=None, num: int = NUM_FIBER_POINTS):
    """Resample every fiber to ``num`` points equally spaced in arc length (root and tip kept).

    Args:
        points: (n, T, 3) fibers (numpy or torch).
        counts: (n,) valid points per fiber (≥ 1); all ``T`` when omitted.
        num: output points per fiber.

    Returns:
        (n, num, 3) resampled fibers, same array type and dtype as ``points``.
        A fiber with zero length (or a single point) becomes ``num`` copies of its root.
    """
    pts, to_np = _as_tensor(points)
    work = pts.to(torch.float64)
    n, t, _ = work.shape
    seg = (work[:, 1:] - work[:, :-1]).norm(dim=-1)  # (n, T-1)
    if counts is not None:
        cnt, _ = _as_tensor(counts)
        cnt = cnt.to(work.device).long()
        seg = seg * _valid_mask(t, cnt)[:, 1:]
    else:
        cnt = torch.full((n,), t, dtype=torch.long, device=work.device)
    cum = torch.cat([seg.new_zeros(n, 1), seg.cumsum(-1)], dim=1)  # (n, T)
    total = cum[:, -1:]
    targets = torch.linspace(0.0, 1.0, num, dtype=work.dtype, device=work.device)[None] * total
    # index of the segment that contains each target arc length
    idx = torch.searchsorted(cum.contiguous(), targets.contiguous(), right=True) - 1
    idx = torch.minimum(idx.clamp(min=0), (cnt - 2).clamp(min=0)[:, None])  # stay on valid segments
    if t == 1:
        out = work.expand(n, num, 3).clone()
    else:
        s0 = torch.gather(cum, 1, idx)
        seg_len = torch.gather(seg, 1, idx)
        frac = torch.where(seg_len > 0, (targets - s0) / seg_len.clamp(min=1e-30), torch.zeros_like(s0))
        frac = frac.clamp(0.0, 1.0)[..., None]
        p0 = torch.gather(work, 1, idx[..., None].expand(-1, -1, 3))
        p1 = torch.gather(work, 1, (idx + 1)[..., None].expand(-1, -1, 3))
        out = p0 + frac * (p1 - p0)
    out = out.to(pts.dtype)
    return out.numpy() if to_np else out
