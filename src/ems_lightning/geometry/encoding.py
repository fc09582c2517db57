"""NeRF-style positional encoding Φ(p)."""

from __future__ import annotations

import torch


def positional_encoding_dim(num_freqs: int = 3, in_dim: int = 3, include_input: bool = True) -> int:
    """Output size of :func:`positional_encoding`: ``in_dim·(include_input + 2·num_freqs)`` (21 for L=3)."""
    return in_dim * (int(include_input) + 2 * num_freqs)


def positional_encoding(x: torch.Tensor, num_freqs: int = 3, include_input: bool = True) -> torch.Tensor:
    """Φ(x) = [x, sin(2⁰x), cos(2⁰x), …, sin(2^{L-1}x), cos(2^{L-1}x)].

    Args:
        x: (..., D) coordinates (world units, face width 2).
        num_freqs: L, the number of octaves (the paper: 3, giving 3 + 3·2·3 = 21 dims).
        include_input: keep the raw coordinates as the first ``D`` channels.

    Returns:
        (..., D·(include_input + 2L)) features, grouped by frequency: for each
        octave k, ``sin(2^k x)`` (D values) then ``cos(2^k x)`` (D values).

    Example:
        >>> positional_encoding(torch.zeros(2, 3)).shape
        torch.Size([2, 21])
    """
    parts = [x] if include_input else []
    for k in range(num_freqs):
        scaled = x * (2.0**k)
        parts += [torch.sin(scaled), torch.cos(scaled)]
    return torch.cat(parts, dim=-1)
