"""The FiberEnder network (paper §5.4): a pixel-aligned stacked-GRU classifier of "continue / stop" per step.

A plain ``nn.Module`` (no Lightning, no config): the LightningModule
:class:`~ems_lightning.modules.fiberender.FiberEnderModule` builds its parts from ``module.params`` and
trains it; the ``rnn`` ender runs it step by step.

The ending function of a growing fiber ``S = {p_0 … p_{q-1}}`` (world points, root first) is
``L(S) = C(G(p_0), …, G(p_{q-1}))`` with the per-point growing feature ``G(p) = [F(π(p)), Φ(p)]``:

* ``F`` — the last stack's map of a :class:`~ems_lightning.nets.hourglass.StackedHourglass` on the orientation
  map ``(B, 3, H, W)``, sampled pixel-aligned at the projection ``π(p)`` by the view's ``P (3, 4)``
  (:func:`~ems_lightning.nets.pixel_aligned.sample_in_view`: a point behind the camera or off the image gets
  the zero image feature). ``Φ(p)`` is :func:`~ems_lightning.geometry.encoding.positional_encoding`.
* ``C`` — a :class:`~ems_lightning.nets.stacked_gru.StackedGRU` from the zero code ``h_0`` over
  ``G(p_0) … G(p_{q-1})`` gives ``h_q``; a :class:`~ems_lightning.nets.mlp.PointMLP` on ``[h_q, Φ(p_{q-1})]``
  gives one logit of "continue past the tip ``p_{q-1}``".

Variants: ``use_pe=False`` drops ``Φ`` everywhere (``G(p) = F(π(p))``, the decoder sees ``h_q`` only);
``rnn=None`` drops the recurrence (the decoder sees ``G(p_{q-1})`` of the tip only).
"""

from __future__ import annotations

import torch
from torch import nn
from torch.utils.checkpoint import checkpoint as activation_checkpoint

from ..geometry.camera import project
from ..geometry.encoding import positional_encoding
from .hourglass import StackedHourglass
from .mlp import PointMLP
from .pixel_aligned import sample_in_view
from .stacked_gru import StackedGRU

__all__ = ["FiberEnder"]


class FiberEnder(nn.Module):
    """Stop/continue logits of growing fibers from image features along them.

    Args:
        encoder: the image encoder (only its last stack is used); ``encoder.stride`` is its output stride.
        rnn: the recurrent encoder over ``G(p)``, or ``None`` for the variant without recurrence.
        decoder: the logit decoder (one output); its input size is ``rnn.hidden_size`` (+ PE dims with
            ``use_pe``), or the size of ``G(p)`` without ``rnn``.
        num_freqs: octaves of ``Φ(p)`` (3 → 21 dims).
        use_pe: whether ``Φ(p)`` is part of ``G(p)`` and of the decoder's input.
    """

    def __init__(
        self, encoder: StackedHourglass, rnn: StackedGRU | None, decoder: PointMLP, num_freqs: int, use_pe: bool
    ) -> None:
        super().__init__()
        self.encoder, self.rnn, self.decoder = encoder, rnn, decoder
        self.num_freqs, self.use_pe = int(num_freqs), bool(use_pe)

    @property
    def recurrent(self) -> bool:
        """Whether the network has the GRU (the paper's full model and ``fiberender_nope``)."""
        return self.rnn is not None

    def encode(self, orientation: torch.Tensor) -> torch.Tensor:
        """Image features of the last stack: ``orientation (B, 3, H, W) -> (B, C, ceil(H/s), ceil(W/s))``."""
        return self.encoder(orientation)[-1]

    def point_features(
        self, features: torch.Tensor, P: torch.Tensor, points: torch.Tensor, image_size: tuple[int, int]
    ) -> torch.Tensor:
        """Growing features ``G(p)`` ``(B, M, D)`` at ``points (B, M, 3)`` (``D = C + 21``, or ``C`` without PE).

        Args:
            features: ``(B, C, h, w)`` from :meth:`encode`; P: ``(B, 3, 4)``; image_size: ``(H, W)``.
        """
        uv, depth = project(points, P.to(points.dtype))
        g = sample_in_view(features, uv, depth, self.encoder.stride, image_size).transpose(1, 2)  # (B, M, C)
        if self.use_pe:
            g = torch.cat([g, positional_encoding(points, self.num_freqs).to(g.dtype)], -1)
        return g

    def view_features(self, features, P, points, image_size) -> torch.Tensor:
        """``G`` of one view's fibers ``points (n, L, 3) -> (n, L, D)``; features ``(1, C, h, w)``, P ``(1, 3, 4)``."""
        n, L, _ = points.shape
        P = P.reshape(1, 3, 4)
        return self.point_features(features, P, points.reshape(1, n * L, 3), image_size).view(n, L, -1)

    def decode(self, code: torch.Tensor, points: torch.Tensor) -> torch.Tensor:
        """Logits ``(N,)`` of "continue" from per-sequence codes ``code (N, ·)`` and tips ``points (N, 3)``.

        ``code`` is ``h_q`` (recurrent variants; ``[h_q, Φ(p_{q-1})]`` is decoded when PE is on) or
        ``G(p_{q-1})`` (without recurrence, which already holds ``Φ``).
        """
        if self.recurrent and self.use_pe:
            code = torch.cat([code, positional_encoding(points, self.num_freqs).to(code.dtype)], -1)
        if code.shape[0] == 0:
            return code.new_zeros(0)
        return self.decoder(code.T[None])[0, 0]

    def prefix_logits(
        self, features: torch.Tensor, P: torch.Tensor, points: torch.Tensor, counts: torch.Tensor,
        image_size: tuple[int, int],
    ) -> torch.Tensor:
        """Logits after every prefix of one view's fibers: ``(n, L)``, entry ``j`` for ``p_0 … p_j``.

        One causal pass (what the incremental ender computes step by step); entries ``j ≥ counts`` are
        meaningless. Args as :meth:`fiber_logits`, with ``counts (n,)`` the points of each fiber.
        """
        n, L, _ = points.shape
        g = self.view_features(features, P, points, image_size)
        code = self.rnn.outputs(g, counts) if self.recurrent else g
        return self.decode(code.reshape(n * L, -1), points.reshape(n * L, 3)).view(n, L)

    def fiber_logits(
        self, features: torch.Tensor, P: torch.Tensor, points: torch.Tensor, lengths: torch.Tensor,
        image_size: tuple[int, int],
    ) -> torch.Tensor:
        """``L(S)`` logits ``(n,)`` of the prefixes ``p_0 … p_{lengths−1}`` of one view's fibers (a full run each).

        Args:
            features: ``(1, C, h, w)``; P: ``(1, 3, 4)`` or ``(3, 4)``; points: ``(n, L, 3)`` padded fibers;
            lengths: ``(n,)`` prefix lengths in points, in ``[1, L]``; image_size: ``(H, W)``.
        """
        n = points.shape[0]
        rows = torch.arange(n, device=points.device)
        tips = points[rows, lengths - 1]
        if not self.recurrent:
            return self.decode(self.view_features(features, P, tips[:, None], image_size)[:, 0], tips)
        g = self.view_features(features, P, points, image_size)
        return self.decode(self.rnn(g, lengths), tips)

    def initial_state(self, n: int, device=None) -> torch.Tensor | None:
        """The zero recurrent state of ``n`` fibers ``(layers, n, H)`` (``None`` without a GRU)."""
        return self.rnn.initial_state(n, device) if self.recurrent else None

    def step(
        self, features: torch.Tensor, P: torch.Tensor, points: torch.Tensor, state: torch.Tensor | None,
        image_size: tuple[int, int],
    ) -> tuple[torch.Tensor, torch.Tensor | None]:
        """One incremental step: feed ``G(p_j)`` of ``points (m, 3)`` → ``(logits (m,), new_state)``.

        ``state (layers, m, H)`` is the fibers' GRU state after ``p_0 … p_{j−1}`` (``None`` = ``h_0``).
        """
        g = self.view_features(features, P, points[:, None], image_size)[:, 0]
        if not self.recurrent:
            return self.decode(g, points), None
        h, new_state = self.rnn.step(g, state)
        return self.decode(h, points), new_state

    def _chunk_logits(self, features, P, points, counts, fiber, length, image_size) -> torch.Tensor:
        """Logits of the prefixes ``(fiber, length)`` of a chunk of fibers ``points (c, L, 3)``."""
        if not self.recurrent:
            tips = points[fiber, length - 1]
            return self.decode(self.view_features(features, P, tips[:, None], image_size)[:, 0], tips)
        g = self.view_features(features, P, points, image_size)
        out = self.rnn.outputs(g, counts)  # (c, L, H)
        return self.decode(out[fiber, length - 1], points[fiber, length - 1])

    def pair_logits(
        self, features: torch.Tensor, P: torch.Tensor, points: torch.Tensor, counts: torch.Tensor,
        fiber: torch.Tensor, length: torch.Tensor, image_size: tuple[int, int], chunk: int,
    ) -> torch.Tensor:
        """Logits ``(K,)`` of the prefixes ``p_0 … p_{length−1}`` of fibers ``fiber`` (``(K,)`` each, in that order).

        Each fiber runs through the GRU once, ``chunk`` fibers at a time; with more than one chunk and
        gradients on, every chunk is activation-checkpointed (non-reentrant), so only one chunk's activations
        are alive at a time and the result and its gradients are those of the unchunked batch.

        Args:
            features: ``(1, C, h, w)``; P: ``(1, 3, 4)``; points: ``(n, L, 3)`` one view's padded fibers;
            counts: ``(n,)`` their points; image_size: ``(H, W)``; chunk: fibers per chunk.
        """
        n = points.shape[0]
        if n <= chunk:
            return self._chunk_logits(features, P, points, counts, fiber, length, image_size)
        logits, order = [], []
        which = fiber // chunk
        for c, start in enumerate(range(0, n, chunk)):
            sel = (which == c).nonzero(as_tuple=True)[0]
            if sel.numel() == 0:
                continue
            c_counts = counts[start : start + chunk]
            c_points = points[start : start + chunk, : int(c_counts.max())]
            args = (features, P, c_points, c_counts, fiber[sel] - start, length[sel], image_size)
            if torch.is_grad_enabled():
                logits.append(activation_checkpoint(self._chunk_logits, *args, use_reentrant=False))
            else:
                logits.append(self._chunk_logits(*args))
            order.append(sel)
        return torch.cat(logits)[torch.argsort(torch.cat(order))]
