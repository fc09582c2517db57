"""A stacked Hourglass image encoder (Newell et al. 2016) with GroupNorm, as used by PIFu's ``HGFilter``.

Layout (``s = stem_stride``, ``C = width``):

* **Stem** — downsamples by ``s``. ``s = 4``: 7×7 stride-2 conv → norm → ReLU →
  residual (→ ``C/2``) → 2×2 avg-pool → residual → residual (→ ``C``), as in PIFu.
  ``s = 2``: the same without the pool. ``s = 1``: the same with a stride-1 7×7 conv.
* **Stacks** — ``num_stacks`` times: an hourglass of recursion depth ``depth``
  (``depth`` 2×2 max-pools, a residual block on every skip and pooled branch,
  ``nearest``/``bilinear`` upsampling, skip + upsampled sum), a residual block,
  1×1 conv → norm → ReLU, and a 1×1 head to ``out_channels``. The head's output is
  that stack's feature map. Between stacks the usual remap adds a 1×1 conv of the
  stack's features and a 1×1 conv of its head output back onto the stack's input.

Residual blocks are pre-activation bottlenecks (norm → ReLU → 1×1 conv to ``C/2``,
norm → ReLU → 3×3 conv, norm → ReLU → 1×1 conv back to ``C``) plus an identity skip
(a 1×1 conv where the channel count changes). Every norm is a GroupNorm.

Output size rule: the input ``(H, W)`` is padded at the bottom/right to a multiple
of :attr:`StackedHourglass.multiple` (``stem_stride · 2**depth``; reflect, or
replicate where a side is too short to reflect; an input that would pad to exactly
``multiple × multiple`` gets its width padded to ``2 · multiple`` so that the innermost
hourglass map is ``1 × 2`` rather than ``1 × 1``) and every feature map is cropped
back to ``(ceil(H / s), ceil(W / s))``. Feature cell ``(i, j)`` stands for input pixels
``[s·i, s·i + s) × [s·j, s·j + s)``, so a map spans ``s·ceil(H / s) ≥ H`` input rows and
``s·ceil(W / s) ≥ W`` columns: to sample it pixel-aligned at input pixel ``(x, y)`` with
``grid_sample(..., align_corners=False)``, normalize by that span, not by ``W, H``.

This module is a plain :class:`torch.nn.Module`: it reads no config and knows
nothing about Lightning.
"""

from __future__ import annotations

import operator

import torch
import torch.nn.functional as F
from torch import nn

from ..errors import ConfigError
from .common import group_count, positive_int

UPSAMPLES = ("nearest", "bilinear")
STEM_STRIDES = (1, 2, 4)
PADDING_MODES = ("reflect", "replicate")


def _norm(channels: int, num_groups: int) -> nn.GroupNorm:
    return nn.GroupNorm(group_count(channels, num_groups), channels)


class Residual(nn.Module):
    """Pre-activation bottleneck residual block: ``(B, C_in, H, W) -> (B, C_out, H, W)``."""

    def __init__(self, in_channels: int, out_channels: int, num_groups: int) -> None:
        super().__init__()
        mid = max(out_channels // 2, 1)
        self.body = nn.Sequential(
            _norm(in_channels, num_groups),
            nn.ReLU(inplace=True),
            nn.Conv2d(in_channels, mid, 1, bias=False),
            _norm(mid, num_groups),
            nn.ReLU(inplace=True),
            nn.Conv2d(mid, mid, 3, padding=1, bias=False),
            _norm(mid, num_groups),
            nn.ReLU(inplace=True),
            nn.Conv2d(mid, out_channels, 1),
        )
        self.skip = nn.Identity() if in_channels == out_channels else nn.Conv2d(in_channels, out_channels, 1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.skip(x) + self.body(x)


class Hourglass(nn.Module):
    """One recursive hourglass: ``(B, C, H, W) -> (B, C, H, W)``, ``H, W`` divisible by ``2**depth``."""

    def __init__(self, depth: int, channels: int, num_groups: int, upsample: str = "nearest") -> None:
        super().__init__()
        self.upsample = upsample
        self.up1 = Residual(channels, channels, num_groups)
        self.low1 = Residual(channels, channels, num_groups)
        self.low2: nn.Module = (
            Hourglass(depth - 1, channels, num_groups, upsample)
            if depth > 1
            else Residual(channels, channels, num_groups)
        )
        self.low3 = Residual(channels, channels, num_groups)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        up1 = self.up1(x)
        low = self.low3(self.low2(self.low1(F.max_pool2d(x, 2))))
        if self.upsample == "bilinear":
            up2 = F.interpolate(low, size=up1.shape[-2:], mode="bilinear", align_corners=False)
        else:
            up2 = F.interpolate(low, size=up1.shape[-2:], mode="nearest")
        return up1 + up2


class StackedHourglass(nn.Module):
    """Stacked Hourglass encoder: ``(B, C_in, H, W) -> [(B, C_out, ceil(H/s), ceil(W/s))] * num_stacks``.

    Args:
        in_channels: input channels ``C_in`` (e.g. 3 for an orientation map rendered as RGB).
        num_stacks: number of stacked hourglasses (the paper uses 4); one feature map per
            stack is returned, for intermediate supervision.
        depth: recursion depth of each hourglass (number of 2×2 max-pools inside it); ≥ 1.
        width: internal channels ``C`` of the stacks (the stem goes ``C/4 → C/2 → C``).
        out_channels: channels ``C_out`` of each stack's feature map.
        num_groups: GroupNorm group count; where it does not divide a layer's channels the
            largest divisor ≤ ``num_groups`` is used.
        stem_stride: the stem's downsampling ``s``: 1, 2 or 4 (PIFu's 4).
        upsample: ``"nearest"`` (Newell et al.) or ``"bilinear"`` inside the hourglasses.
        padding_mode: how ``H, W`` are padded to a multiple of :attr:`multiple`:
            ``"reflect"`` (replicate where a side is too short) or ``"replicate"``.

    Example:
        >>> net = StackedHourglass(num_stacks=2, depth=2, width=16, out_channels=8).eval()
        >>> [f.shape for f in net(torch.zeros(1, 3, 37, 53))]
        [torch.Size([1, 8, 10, 14]), torch.Size([1, 8, 10, 14])]
    """

    def __init__(
        self,
        in_channels: int = 3,
        num_stacks: int = 4,
        depth: int = 4,
        width: int = 256,
        out_channels: int = 256,
        num_groups: int = 32,
        stem_stride: int = 4,
        upsample: str = "nearest",
        padding_mode: str = "reflect",
    ) -> None:
        super().__init__()
        self.in_channels = positive_int(in_channels, "in_channels")
        self.num_stacks = positive_int(num_stacks, "num_stacks")
        self.depth = positive_int(depth, "depth")
        self.width = positive_int(width, "width")
        self.out_channels = positive_int(out_channels, "out_channels")
        self.num_groups = positive_int(num_groups, "num_groups")
        if positive_int(stem_stride, "stem_stride") not in STEM_STRIDES:
            raise ConfigError(f"stem_stride must be one of 1, 2, 4, got {stem_stride!r}")
        self.stem_stride = operator.index(stem_stride)
        if upsample not in UPSAMPLES:
            raise ConfigError(f"upsample must be one of {', '.join(UPSAMPLES)}, got {upsample!r}")
        if padding_mode not in PADDING_MODES:
            raise ConfigError(f"padding_mode must be one of {', '.join(PADDING_MODES)}, got {padding_mode!r}")
        self.upsample, self.padding_mode = upsample, padding_mode

        c, g = self.width, self.num_groups
        c4, c2 = max(c // 4, 1), max(c // 2, 1)
        stem: list[nn.Module] = [
            nn.Conv2d(self.in_channels, c4, 7, stride=1 if self.stem_stride == 1 else 2, padding=3, bias=False),
            _norm(c4, g),
            nn.ReLU(inplace=True),
            Residual(c4, c2, g),
        ]
        if self.stem_stride == 4:
            stem.append(nn.AvgPool2d(2))
        stem += [Residual(c2, c2, g), Residual(c2, c, g)]
        self.stem = nn.Sequential(*stem)

        self.hourglasses = nn.ModuleList(Hourglass(self.depth, c, g, upsample) for _ in range(self.num_stacks))
        self.features = nn.ModuleList(
            nn.Sequential(Residual(c, c, g), nn.Conv2d(c, c, 1, bias=False), _norm(c, g), nn.ReLU(inplace=True))
            for _ in range(self.num_stacks)
        )
        self.heads = nn.ModuleList(nn.Conv2d(c, self.out_channels, 1) for _ in range(self.num_stacks))
        # remaps back onto the next stack's input (none after the last stack)
        self.remap_features = nn.ModuleList(nn.Conv2d(c, c, 1) for _ in range(self.num_stacks - 1))
        self.remap_heads = nn.ModuleList(nn.Conv2d(self.out_channels, c, 1) for _ in range(self.num_stacks - 1))

    @property
    def stride(self) -> int:
        """Input pixels per feature cell along each axis (``stem_stride``)."""
        return self.stem_stride

    @property
    def multiple(self) -> int:
        """Spatial sizes are padded to a multiple of this (``stem_stride · 2**depth``) inside :meth:`forward`."""
        return self.stem_stride * 2**self.depth

    def output_size(self, h: int, w: int) -> tuple[int, int]:
        """The feature-map size for an ``h × w`` input: ``(ceil(h / stride), ceil(w / stride))``."""
        s = self.stem_stride
        return -(-h // s), -(-w // s)

    def _pad(self, x: torch.Tensor) -> torch.Tensor:
        h, w = x.shape[-2:]
        m = self.multiple
        ph, pw = (-h) % m, (-w) % m
        if h + ph == m and w + pw == m:
            pw += m  # keep the innermost map above 1×1, where a one-channel GroupNorm group cannot normalize
        if ph == 0 and pw == 0:
            return x
        mode = self.padding_mode
        if mode == "reflect" and (ph >= h or pw >= w):
            mode = "replicate"  # reflect needs the pad to be shorter than the side
        return F.pad(x, (0, pw, 0, ph), mode=mode)

    def forward(self, x: torch.Tensor) -> list[torch.Tensor]:
        """``x (B, C_in, H, W) -> [(B, C_out, ceil(H/s), ceil(W/s))] * num_stacks`` for any ``H, W ≥ 1``."""
        if x.ndim != 4 or x.shape[1] != self.in_channels:
            raise ValueError(f"StackedHourglass expects (B, {self.in_channels}, H, W), got {tuple(x.shape)}")
        oh, ow = self.output_size(*x.shape[-2:])
        y = self.stem(self._pad(x))
        outputs = []
        for i in range(self.num_stacks):
            feat = self.features[i](self.hourglasses[i](y))
            out = self.heads[i](feat)
            outputs.append(out[..., :oh, :ow])
            if i < self.num_stacks - 1:
                y = y + self.remap_features[i](feat) + self.remap_heads[i](out)
        return outputs
