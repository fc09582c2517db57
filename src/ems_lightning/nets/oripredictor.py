"""The OriPredictor network (paper §5.3): a pixel-aligned implicit 3D orientation field ``D(F(π(p)), Φ(p)) = d``.

A plain ``nn.Module`` (no Lightning, no config): the LightningModule
:class:`~ems_lightning.modules.oripredictor.OriPredictorModule` builds its parts from ``module.params`` and
trains it; the ``learned`` orienter runs it.

* **Encoder** ``F`` — a :class:`~ems_lightning.nets.hourglass.StackedHourglass` on the orientation map
  ``orientation (B, 3, H, W)`` = [mask, cos 2θ, sin 2θ]; one feature map per stack,
  ``(B, C, ceil(H/s), ceil(W/s))``.
* **Query** — a 3D world point ``p`` is projected with the view's camera ``P (B, 3, 4)``
  (:func:`~ems_lightning.geometry.camera.project`, pixel units, so augmentation that composes ``P`` stays
  consistent) and a stack's map is sampled pixel-aligned at ``π(p)``
  (:func:`~ems_lightning.nets.pixel_aligned.sample_in_view`: a point behind the camera or projecting outside
  the image gets the all-zero image feature, never NaN); the positional encoding ``Φ(p)``
  (:func:`~ems_lightning.geometry.encoding.positional_encoding`, world units) is concatenated.
* **Decoder** — one :class:`~ems_lightning.nets.mlp.PointMLP` shared by all stacks (as PIFu's
  ``surface_classifier``), 3 outputs normalised to a unit direction.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import nn

from ..geometry.camera import project
from ..geometry.encoding import positional_encoding
from .hourglass import StackedHourglass
from .mlp import PointMLP
from .pixel_aligned import sample_in_view

__all__ = ["OriPredictor"]


class OriPredictor(nn.Module):
    """Pixel-aligned orientation field: image features + ``Φ(p)`` → unit growth direction.

    Args:
        encoder: the image encoder; ``encoder.stride`` is its output stride ``s``.
        decoder: the point decoder; its input size is ``C + positional_encoding_dim(num_freqs)`` and its
            output 3, normalised (``final_activation="normalize"``).
        num_freqs: octaves ``L`` of ``Φ(p)`` (3 → 21 dims).
    """

    def __init__(self, encoder: StackedHourglass, decoder: PointMLP, num_freqs: int) -> None:
        super().__init__()
        self.encoder, self.decoder, self.num_freqs = encoder, decoder, int(num_freqs)

    def encode(self, orientation: torch.Tensor) -> list[torch.Tensor]:
        """Image features, one ``(B, C, ceil(H/s), ceil(W/s))`` map per stack, of ``orientation (B, 3, H, W)``."""
        return self.encoder(orientation)

    def decode(
        self, features: Sequence[torch.Tensor], P: torch.Tensor, points: torch.Tensor, image_size: tuple[int, int]
    ) -> torch.Tensor:
        """Unit directions ``(S, B, M, 3)`` at ``points (B, M, 3)`` for each of the ``S`` given feature maps.

        Args:
            features: ``S`` maps ``(B, C, h, w)`` from :meth:`encode` (all stacks, or e.g. only the last).
            P: ``(B, 3, 4)`` projections of the views; image_size: ``(H, W)`` of the encoded image.
        """
        s, b, m = len(features), points.shape[0], points.shape[1]
        uv, depth = project(points, P.to(points.dtype))
        pe = positional_encoding(points, self.num_freqs).transpose(1, 2)  # (B, 21, M)
        stride = self.encoder.stride
        # points behind the camera or outside the image get the zero image feature (never NaN)
        joint = [torch.cat([sample_in_view(f, uv, depth, stride, image_size), pe], 1) for f in features]
        d = self.decoder(torch.cat(joint, 0))  # (S·B, 3, M): stacks along the batch, one MLP call
        return d.view(s, b, 3, m).transpose(2, 3)

    def forward(self, orientation: torch.Tensor, P: torch.Tensor, points: torch.Tensor) -> torch.Tensor:
        """Unit directions of every stack ``(S, B, M, 3)`` at ``points (B, M, 3)``."""
        return self.decode(self.encode(orientation), P, points, tuple(orientation.shape[-2:]))

    @torch.no_grad()
    def directions_at(
        self,
        features: Sequence[torch.Tensor],
        P: torch.Tensor,
        points: torch.Tensor,
        image_size: tuple[int, int],
        chunk: int = 65536,
    ) -> torch.Tensor:
        """Last-stack unit directions ``(M, 3)`` (float32, on ``points``' device) for one view.

        Args:
            features: feature maps of one view ``(1, C, h, w)`` (only the last is used).
            P: ``(1, 3, 4)`` or ``(3, 4)``; points: ``(M, 3)`` world points; chunk: points per MLP call.
        """
        dev = features[-1].device
        P = P.reshape(1, 3, 4).to(device=dev, dtype=torch.float32)
        pts = points.detach().to(device=dev, dtype=torch.float32)
        out = [
            self.decode(features[-1:], P, pts[i : i + chunk][None], image_size)[0, 0]
            for i in range(0, len(pts), chunk)
        ]
        res = torch.cat(out, 0) if out else pts.new_zeros(0, 3)
        return res.to(points.device)

    @torch.no_grad()
    def predict_directions(self, orientation: torch.Tensor, P: torch.Tensor, points: torch.Tensor) -> torch.Tensor:
        """Inference: ``orientation (1, 3, H, W)``, ``P (1, 3, 4)``, ``points (M, 3)`` → unit ``(M, 3)``.

        Runs in eval mode without gradients (the training flag is restored afterwards); uses the last stack.
        """
        was_training = self.training
        self.eval()
        try:
            dev = next(self.parameters()).device
            orientation = orientation.to(device=dev, dtype=torch.float32)
            feats = self.encode(orientation)[-1:]
            return self.directions_at(feats, P, points, tuple(orientation.shape[-2:]))
        finally:
            self.train(was_training)
