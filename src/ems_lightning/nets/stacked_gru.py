"""A stacked one-directional GRU over per-step features, with an incremental (one step at a time) API.

FiberEnder (paper §5.4) encodes a growing fiber ``p_0 … p_{q-1}`` by passing its per-point features
``G(p_i)`` one after the other through a stacked GRU that starts from the zero hidden code ``h_0``;
the top layer's hidden code after the last point, ``h_q``, summarises the fiber. Fibers only grow
forward, so the RNN is monodirectional.

Three ways to run the same recurrence (same weights, same numbers up to float rounding):

* :meth:`StackedGRU.forward` ``(seq (B, L, C), lengths (B,)) -> h_top (B, H)``: the top layer's hidden
  code after ``lengths[b]`` steps of sequence ``b`` (padded sequences are packed, so padding is never
  read); ``lengths[b] = 0`` gives the zero code ``h_0``.
* :meth:`StackedGRU.outputs` ``(seq, lengths) -> (B, L, H)``: the top layer's code after every prefix
  (row ``t`` = after ``t + 1`` steps; zero past ``lengths``). Causal: row ``t`` depends only on
  ``seq[:, :t + 1]``.
* :meth:`StackedGRU.step` ``(x (n, C), state) -> (h_top (n, H), new_state)``: one more step of ``n``
  independent sequences; ``state (num_layers, n, H)`` (``None`` = zeros). Running ``step`` ``L``
  times equals :meth:`forward` on the length-``L`` prefix.

This module is a plain :class:`torch.nn.Module`: it reads no config and knows nothing about Lightning.

Example:
    >>> gru = StackedGRU(5, hidden_size=8, num_layers=2)
    >>> seq = torch.randn(3, 4, 5)
    >>> state = None
    >>> for t in range(4):
    ...     h, state = gru.step(seq[:, t], state)
    >>> torch.allclose(h, gru(seq), atol=1e-6)
    True
"""

from __future__ import annotations

import torch
from torch import nn
from torch.nn.utils.rnn import pack_padded_sequence, pad_packed_sequence

from ..errors import ConfigError
from .common import positive_int

__all__ = ["StackedGRU"]


class StackedGRU(nn.Module):
    """``num_layers`` stacked GRU cells (Cho et al. 2014) over ``(B, L, input_size)`` sequences.

    Args:
        input_size: per-step feature size ``C``.
        hidden_size: hidden code size ``H`` of every layer (the paper's FiberEnder: 256).
        num_layers: stacked layers (≥ 1).
        dropout: dropout between layers during training (``nn.GRU``'s; 0 keeps training deterministic
            and the incremental API exact in train mode too).
    """

    def __init__(self, input_size: int, hidden_size: int = 256, num_layers: int = 2, dropout: float = 0.0) -> None:
        super().__init__()
        self.input_size = positive_int(input_size, "input_size")
        self.hidden_size = positive_int(hidden_size, "hidden_size")
        self.num_layers = positive_int(num_layers, "num_layers")
        if not 0.0 <= float(dropout) < 1.0:
            raise ConfigError(f"dropout must be in [0, 1), got {dropout!r}")
        self.gru = nn.GRU(self.input_size, self.hidden_size, self.num_layers, batch_first=True,
                          dropout=float(dropout) if self.num_layers > 1 else 0.0)

    def initial_state(self, n: int, device=None, dtype=None) -> torch.Tensor:
        """The zero state ``h_0`` of ``n`` sequences: ``(num_layers, n, H)``."""
        p = self.gru.weight_ih_l0
        return torch.zeros(self.num_layers, n, self.hidden_size, device=device or p.device, dtype=dtype or p.dtype)

    def _check(self, seq: torch.Tensor, lengths: torch.Tensor | None) -> torch.Tensor:
        if seq.ndim != 3 or seq.shape[-1] != self.input_size:
            raise ValueError(f"StackedGRU expects (B, L, {self.input_size}), got {tuple(seq.shape)}")
        b, L = seq.shape[:2]
        if lengths is None:
            return torch.full((b,), L, dtype=torch.long)
        lengths = torch.as_tensor(lengths).detach().to("cpu", torch.long).reshape(-1)
        if lengths.shape != (b,) or (b and (int(lengths.min()) < 0 or int(lengths.max()) > L)):
            raise ValueError(f"lengths must be (B,) = ({b},) integers in [0, {L}], got {lengths.tolist()}")
        return lengths

    def outputs(self, seq: torch.Tensor, lengths: torch.Tensor | None = None) -> torch.Tensor:
        """Top-layer codes after every prefix: ``(B, L, H)``; zero at and past ``lengths[b]``.

        Args:
            seq: ``(B, L, C)`` per-step features (padded past ``lengths``; padding is never read).
            lengths: ``(B,)`` valid steps per sequence in ``[0, L]`` (default: all ``L``).
        """
        lengths = self._check(seq, lengths)
        b, L = seq.shape[:2]
        if b == 0 or L == 0:
            return seq.new_zeros(b, L, self.hidden_size)
        if bool((lengths == L).all()):
            return self.gru(seq)[0]
        packed = pack_padded_sequence(seq, lengths.clamp_min(1), batch_first=True, enforce_sorted=False)
        out = pad_packed_sequence(self.gru(packed)[0], batch_first=True, total_length=L)[0]
        return out * (lengths > 0).to(out.device, out.dtype)[:, None, None]

    def forward(self, seq: torch.Tensor, lengths: torch.Tensor | None = None) -> torch.Tensor:
        """The top layer's code ``h`` after the last valid step of each sequence: ``(B, H)``.

        Args:
            seq: ``(B, L, C)``; lengths: ``(B,)`` in ``[0, L]`` (default all ``L``; 0 gives ``h_0 = 0``).
        """
        lengths = self._check(seq, lengths)
        b, L = seq.shape[:2]
        if b == 0 or L == 0:
            return seq.new_zeros(b, self.hidden_size)
        packed = pack_padded_sequence(seq, lengths.clamp_min(1), batch_first=True, enforce_sorted=False)
        h_n = self.gru(packed)[1]  # (num_layers, B, H), in the original order
        return h_n[-1] * (lengths > 0).to(h_n.device, h_n.dtype)[:, None]

    def step(self, x: torch.Tensor, state: torch.Tensor | None = None) -> tuple[torch.Tensor, torch.Tensor]:
        """One step of ``n`` sequences: ``x (n, C)``, ``state (num_layers, n, H)`` or ``None`` (= ``h_0``).

        Returns:
            ``(h_top (n, H), new_state (num_layers, n, H))``.
        """
        if x.ndim != 2 or x.shape[-1] != self.input_size:
            raise ValueError(f"StackedGRU.step expects (n, {self.input_size}), got {tuple(x.shape)}")
        if state is None:
            state = self.initial_state(x.shape[0], x.device, x.dtype)
        elif state.shape != (self.num_layers, x.shape[0], self.hidden_size):
            raise ValueError(
                f"state must be ({self.num_layers}, {x.shape[0]}, {self.hidden_size}), got {tuple(state.shape)}"
            )
        if x.shape[0] == 0:
            return x.new_zeros(0, self.hidden_size), state
        out, new_state = self.gru(x[:, None], state.contiguous())
        return out[:, 0], new_state
