"""A per-point MLP: the pixel-aligned implicit decoder (PIFu's ``SurfaceClassifier``).

Points are laid out channels-first, ``(B, C, N)``, and every layer is a kernel-1
:class:`torch.nn.Conv1d`, i.e. the same linear map applied to each of the ``N``
points independently. Hidden layers are conv → norm → activation; the last layer is
a bare conv followed by ``final_activation``.

With ``refeed_input`` (PIFu/HairStep style) the original input feature is
concatenated to the input of every layer after the first, the output layer
included: layer ``i > 0`` maps ``channels[i] + channels[0]`` to ``channels[i + 1]``.

This module is a plain :class:`torch.nn.Module`: it reads no config and knows
nothing about Lightning.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
import torch.nn.functional as F
from torch import nn

from ..errors import ConfigError
from .common import group_count, positive_int

ACTIVATIONS = ("leaky_relu", "relu")
NORMS = ("none", "group")
FINAL_ACTIVATIONS = ("none", "sigmoid", "tanh", "normalize")
LEAKY_SLOPE = 0.01  # PIFu's F.leaky_relu default


def _norm(kind: str, channels: int, num_groups: int) -> nn.Module:
    if kind == "group":
        return nn.GroupNorm(group_count(channels, num_groups), channels)
    return nn.Identity()


def _channels(channels: object) -> list[int]:
    """``channels`` as a list of at least 2 ``int`` s ≥ 1, else a :class:`ConfigError` naming ``channels``."""
    if isinstance(channels, (str, bytes)) or not isinstance(channels, Sequence):
        raise ConfigError(f"channels must be a sequence of integers, got {channels!r}")
    if len(channels) < 2:
        raise ConfigError(f"channels must have at least 2 entries (input and output dims), got {list(channels)!r}")
    return [positive_int(c, f"channels[{i}]") for i, c in enumerate(channels)]


class PointMLP(nn.Module):
    """Per-point MLP decoder: ``(B, channels[0], N) -> (B, channels[-1], N)``.

    Args:
        channels: layer sizes, input dim first and output dim last, e.g. the paper's
            ``[277, 1024, 512, 256, 128, 3]`` (256 image + 21 positional-encoding channels).
        refeed_input: concatenate the input feature to the input of every layer after
            the first (layer ``i > 0`` takes ``channels[i] + channels[0]`` channels).
        activation: hidden activation, ``"leaky_relu"`` (slope 0.01) or ``"relu"``.
        norm: hidden-layer norm, ``"none"`` or ``"group"`` (GroupNorm on ``(B, C, N)``: its
            statistics pool a group's channels over all ``N`` points of a sample, so a
            point's output then depends on the other points in its sample; with
            ``"none"`` every point is decoded independently).
        num_groups: GroupNorm group count for ``norm="group"``; where it does not divide a
            layer's channels the largest divisor ≤ ``num_groups`` is used.
        final_activation: on the output: ``None``/``"none"``, ``"sigmoid"``, ``"tanh"`` or
            ``"normalize"`` (unit vectors along the channel dim, ``y / max(‖y‖, eps)``).
        eps: the ``"normalize"`` floor on the norm; > 0.

    Example:
        >>> mlp = PointMLP([8, 16, 3], final_activation="normalize")
        >>> mlp(torch.randn(2, 8, 100)).norm(dim=1).allclose(torch.ones(2, 100))
        True
    """

    def __init__(
        self,
        channels: Sequence[int],
        refeed_input: bool = False,
        activation: str = "leaky_relu",
        norm: str = "none",
        num_groups: int = 32,
        final_activation: str | None = None,
        eps: float = 1e-8,
    ) -> None:
        super().__init__()
        self.channels = _channels(channels)
        if activation not in ACTIVATIONS:
            raise ConfigError(f"activation must be one of {', '.join(ACTIVATIONS)}, got {activation!r}")
        if norm not in NORMS:
            raise ConfigError(f"norm must be one of {', '.join(NORMS)}, got {norm!r}")
        final = "none" if final_activation is None else final_activation
        if final not in FINAL_ACTIVATIONS:
            raise ConfigError(
                f"final_activation must be None or one of {', '.join(FINAL_ACTIVATIONS)}, got {final_activation!r}"
            )
        num_groups = positive_int(num_groups, "num_groups")
        if isinstance(eps, bool) or not isinstance(eps, (int, float)) or not eps > 0:
            raise ConfigError(f"eps must be a number > 0, got {eps!r}")
        if not isinstance(refeed_input, bool):  # bool("no") is True
            raise ConfigError(f"refeed_input must be true or false, got {refeed_input!r}")
        self.refeed_input = refeed_input
        self.activation, self.norm, self.final_activation, self.eps = activation, norm, final, float(eps)

        c = self.channels
        extra = c[0] if self.refeed_input else 0
        self.layers = nn.ModuleList(
            nn.Conv1d(c[i] + (extra if i > 0 else 0), c[i + 1], kernel_size=1) for i in range(len(c) - 1)
        )
        self.norms = nn.ModuleList(_norm(norm, c[i + 1], num_groups) for i in range(len(c) - 2))

    @property
    def in_channels(self) -> int:
        return self.channels[0]

    @property
    def out_channels(self) -> int:
        return self.channels[-1]

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """``x (B, channels[0], N) -> (B, channels[-1], N)``."""
        if x.ndim != 3 or x.shape[1] != self.in_channels:
            raise ValueError(f"PointMLP expects (B, {self.in_channels}, N), got {tuple(x.shape)}")
        y = x
        last = len(self.layers) - 1
        for i, layer in enumerate(self.layers):
            y = layer(y if i == 0 or not self.refeed_input else torch.cat([y, x], dim=1))
            if i < last:
                y = self.norms[i](y)
                y = F.leaky_relu(y, LEAKY_SLOPE) if self.activation == "leaky_relu" else F.relu(y)
        if self.final_activation == "sigmoid":
            y = torch.sigmoid(y)
        elif self.final_activation == "tanh":
            y = torch.tanh(y)
        elif self.final_activation == "normalize":
            y = F.normalize(y, dim=1, eps=self.eps)
        return y
