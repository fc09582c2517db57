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
"""s̄, the paper's fixed growing step and the width of one length level (face width = 2).

The paper derives it ("we take the longest fiber as a reference, calculate the growing step
s̄ = 0.014") from EBStore, which is not public. We take its value as given: the length levels, the
MLE and the generator's length distribution (``data.lengths``) are all in units of it, so the
paper's tables stay comparable. The procedural data's own longest fiber is not used to re-derive it."""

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
        """Fibers ``points (n, T, 3)`` (array or tensor) with all ``T`` points valid (``counts = T``)."""
        pts, _ = _as_tensor(points)
        return cls(pts, torch.full((pts.shape[0],), pts.shape[1], dtype=torch.long))

    @property
    def valid(self) -> torch.Tensor:
        """(n, T) bool mask of valid points."""
        return _valid_mask(self.points.shape[1], self.counts)

    def lengths(self) -> torch.Tensor:
        """(n,) polyline length of each fiber over its valid points (world units)."""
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
        counts: (n,) valid points per fiber; all ``T`` when omitted. The padding after them is ignored
            whatever it holds (NaN included).

    Returns:
        (n,) lengths, same array type as ``points``.
    """
    pts, to_np = _as_tensor(points)
    seg = (pts[:, 1:] - pts[:, :-1]).norm(dim=-1)
    if counts is not None:
        cnt, _ = _as_tensor(counts)
        seg = torch.where(_valid_mask(pts.shape[1], cnt.to(pts.device))[:, 1:], seg, torch.zeros_like(seg))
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
        seg = torch.where(_valid_mask(t, cnt)[:, 1:], seg, torch.zeros_like(seg))  # padding may be NaN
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
        p1 = torch.where((idx + 1 < cnt[:, None])[..., None], p1, p0)  # a one-point fiber's p1 is padding
        out = p0 + frac * (p1 - p0)
    out = out.to(pts.dtype)
    return out.numpy() if to_np else out


def to_numpy(x):
    """A torch tensor (any device/dtype) becomes a numpy array (floats as float64); anything else is returned."""
    if isinstance(x, torch.Tensor):
        x = x.detach().cpu()
        return (x.to(torch.float64) if x.dtype.is_floating_point else x).numpy()
    return x


def as_fiber_arrays(fibers, counts=None, name: str = "fibers", allow_empty: bool = True):
    """Validate fibers to ``points (n, T, 3)`` float64 and ``counts (n,)`` int64 numpy arrays.

    ``fibers`` is a :class:`PaddedFibers`-like object (``points`` + ``counts`` attributes; then
    ``counts`` must be None) or a ``(n, T, 3)`` array/tensor/sequence with optional ``counts`` (all
    ``T`` points valid when omitted). Only valid points are checked for finiteness (padding may be NaN).
    ``allow_empty=False`` rejects ``n = 0``. Every error is a :class:`ValueError` naming ``name``.
    """
    if hasattr(fibers, "points") and hasattr(fibers, "counts"):
        if counts is not None:
            raise ValueError(f"{name} already carries counts; do not pass {name}_counts as well")
        fibers, counts = fibers.points, fibers.counts
    try:
        pts = np.asarray(to_numpy(fibers), dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name} must be a numeric (n, T, 3) array of fibers: {exc}") from None
    if pts.size == 0 and pts.ndim in (1, 2, 3):
        pts = pts.reshape(0, max(pts.shape[1], 1) if pts.ndim == 3 else 1, 3)
    if pts.ndim != 3 or pts.shape[2] != 3 or pts.shape[1] == 0:
        raise ValueError(f"{name} must have shape (n, T, 3) with T >= 1, got {tuple(pts.shape)}")
    n, t, _ = pts.shape
    if n == 0 and not allow_empty:
        raise ValueError(f"{name} is empty: the metric averages over the fibers of both sets and needs at least one")
    if counts is None:
        cnt = np.full(n, t, dtype=np.int64)
    else:
        raw = np.asarray(to_numpy(counts))
        if raw.shape != (n,) or not (np.issubdtype(raw.dtype, np.integer) or np.issubdtype(raw.dtype, np.floating)):
            raise ValueError(f"{name} counts must be a numeric ({n},) array, got shape {raw.shape}")
        cnt = raw.astype(np.int64)
        if not np.array_equal(cnt, raw):
            raise ValueError(f"{name} counts must be integers")
        if n and (cnt.min() < 1 or cnt.max() > t):
            raise ValueError(f"{name} counts must lie in [1, T={t}], got [{cnt.min()}, {cnt.max()}]")
    valid = np.arange(t)[None, :] < cnt[:, None]
    if not np.isfinite(pts[valid]).all():
        raise ValueError(f"{name} contains non-finite (NaN or inf) coordinates in valid points")
    return pts, cnt
