"""A plain U-Net (Ronneberger et al. 2015) for dense regression, e.g. root density maps.

Encoder: ``depth`` levels of double 3×3 conv blocks (conv → norm → ReLU, twice), each
followed by a 2×2 max-pool; a bottleneck block; decoder: upsample (bilinear or a 2×2
transposed conv), concatenate the skip of the same level, double conv block; a 1×1
head. Convolutions are zero-padded ("same"), so spatial sizes only change at the
pools. Any ``H, W`` is accepted: the input is padded at the bottom/right to a
multiple of ``2**depth`` (reflect, or replicate where the image is too small to
reflect) and the output is cropped back.

This module is a plain :class:`torch.nn.Module`: it reads no config and knows
nothing about Lightning.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from ..utils.checks import config_int
from .common import group_count, one_of, positive_int

NORMS = ("batch", "group", "none")
UPSAMPLES = ("bilinear", "transpose")
FINAL_ACTIVATIONS = ("none", "relu", "softplus")
PADDING_MODES = ("reflect", "replicate")


def _norm(kind: str, channels: int) -> nn.Module:
    if kind == "batch":
        return nn.BatchNorm2d(channels)
    if kind == "group":
        return nn.GroupNorm(group_count(channels, 8), channels)
    return nn.Identity()


class DoubleConv(nn.Sequential):
    """(conv 3×3 → norm → ReLU) × 2: ``(B, C_in, H, W) -> (B, C_out, H, W)``."""

    def __init__(self, in_channels: int, out_channels: int, norm: str = "batch") -> None:
        bias = norm == "none"  # a following norm makes the conv bias redundant
        super().__init__(
            nn.Conv2d(in_channels, out_channels, 3, padding=1, bias=bias),
            _norm(norm, out_channels),
            nn.ReLU(inplace=True),
            nn.Conv2d(out_channels, out_channels, 3, padding=1, bias=bias),
            _norm(norm, out_channels),
            nn.ReLU(inplace=True),
        )


class Up(nn.Module):
    """Upsample ×2, concatenate the skip, double conv.

    ``x (B, C_in, h, w), skip (B, C_skip, 2h, 2w) -> (B, C_out, 2h, 2w)``.
    """

    def __init__(self, in_channels: int, skip_channels: int, out_channels: int, norm: str, upsample: str) -> None:
        super().__init__()
        self.upsample = upsample
        if upsample == "transpose":
            self.up = nn.ConvTranspose2d(in_channels, in_channels // 2, kernel_size=2, stride=2)
            up_channels = in_channels // 2
        else:
            self.up = None
            up_channels = in_channels
        self.conv = DoubleConv(up_channels + skip_channels, out_channels, norm)

    def forward(self, x: torch.Tensor, skip: torch.Tensor) -> torch.Tensor:
        if self.up is not None:
            x = self.up(x)
        else:
            x = F.interpolate(x, size=skip.shape[-2:], mode="bilinear", align_corners=False)
        return self.conv(torch.cat([skip, x], dim=1))


class UNet(nn.Module):
    """U-Net for dense per-pixel regression: ``(B, C_in, H, W) -> (B, C_out, H, W)``.

    Args:
        in_channels: input channels ``C_in``.
        out_channels: output channels ``C_out`` (1 for a density map).
        base_channels: channels of the first level; level ``i`` has ``base_channels · 2**i``.
        depth: number of 2×2 max-pools (levels below the input resolution); ≥ 0.
        norm: ``"batch"`` (BatchNorm2d), ``"group"`` (GroupNorm, ≤ 8 groups) or ``"none"``.
        final_activation: ``"none"``, ``"relu"`` or ``"softplus"`` on the 1×1 head's output.
        upsample: ``"bilinear"`` (interpolate, then the block's conv mixes channels) or
            ``"transpose"`` (2×2 stride-2 transposed conv halving the channels).
        padding_mode: how ``H, W`` are padded to a multiple of ``2**depth`` inside
            :meth:`forward`: ``"reflect"`` (falls back to replicate when a side is too
            short to reflect) or ``"replicate"``.

    Example:
        >>> net = UNet(in_channels=4, out_channels=1, base_channels=4, depth=2).eval()
        >>> net(torch.zeros(2, 4, 37, 53)).shape
        torch.Size([2, 1, 37, 53])
    """

    def __init__(
        self,
        in_channels: int = 4,
        out_channels: int = 1,
        base_channels: int = 32,
        depth: int = 4,
        norm: str = "batch",
        final_activation: str = "none",
        upsample: str = "bilinear",
        padding_mode: str = "reflect",
    ) -> None:
        super().__init__()
        in_channels, out_channels = positive_int(in_channels, "in_channels"), positive_int(out_channels, "out_channels")
        base_channels, depth = positive_int(base_channels, "base_channels"), config_int(depth, "depth", minimum=0)
        self.norm = one_of(norm, NORMS, "norm")
        self.final_activation = one_of(final_activation, FINAL_ACTIVATIONS, "final_activation")
        self.upsample = one_of(upsample, UPSAMPLES, "upsample")
        self.padding_mode = one_of(padding_mode, PADDING_MODES, "padding_mode")
        self.in_channels, self.out_channels = in_channels, out_channels
        self.depth = depth
        widths = [base_channels * 2**i for i in range(self.depth + 1)]
        self.widths = widths

        self.inc = DoubleConv(self.in_channels, widths[0], norm)
        self.downs = nn.ModuleList(DoubleConv(widths[i], widths[i + 1], norm) for i in range(self.depth))
        self.ups = nn.ModuleList(
            Up(widths[i + 1], widths[i], widths[i], norm, upsample) for i in reversed(range(self.depth))
        )
        self.head = nn.Conv2d(widths[0], self.out_channels, kernel_size=1)

    @property
    def multiple(self) -> int:
        """Spatial sizes are padded to a multiple of this (``2**depth``) inside :meth:`forward`."""
        return 2**self.depth

    def _pad(self, x: torch.Tensor) -> torch.Tensor:
        h, w = x.shape[-2:]
        m = self.multiple
        ph, pw = (-h) % m, (-w) % m
        if ph == 0 and pw == 0:
            return x
        mode = self.padding_mode
        if mode == "reflect" and (ph >= h or pw >= w):
            mode = "replicate"  # reflect needs the pad to be shorter than the side
        return F.pad(x, (0, pw, 0, ph), mode=mode)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """``x (B, C_in, H, W) -> (B, C_out, H, W)`` for any ``H, W ≥ 1``."""
        if x.ndim != 4 or x.shape[1] != self.in_channels:
            raise ValueError(f"UNet expects (B, {self.in_channels}, H, W), got {tuple(x.shape)}")
        h, w = x.shape[-2:]
        y = self.inc(self._pad(x))
        skips = [y]
        for down in self.downs:
            y = down(F.max_pool2d(y, 2))
            skips.append(y)
        skips.pop()  # the bottleneck is ``y`` itself
        for up in self.ups:
            y = up(y, skips.pop())
        y = self.head(y)[..., :h, :w]
        if self.final_activation == "relu":
            y = F.relu(y)
        elif self.final_activation == "softplus":
            y = F.softplus(y)
        return y
