"""Pixel-aligned feature sampling: ``F(π(p))`` read off a strided feature map at input pixels.

Conventions (see :mod:`ems_lightning.geometry` and :mod:`ems_lightning.nets.hourglass`):

* Input pixels ``uv (..., 2)`` are ``(u, v)``, u right, v down, with the centre of input pixel
  (row i, column j) at ``(u, v) = (j, i)`` — exactly what :func:`~ems_lightning.geometry.camera.project`
  returns.
* A feature map of stride ``s`` has cell ``(i, j)`` standing for the input pixels
  ``[s·i, s·i + s) × [s·j, s·j + s)``; its centre is therefore at input pixel coordinate
  ``s·j + (s − 1)/2`` (and the same for rows). So input coordinate ``x`` sits at the
  fractional feature coordinate ``f = (x − (s − 1)/2) / s``; ``s = 1`` is the identity.
  This is the tiling convention, not the receptive field: the hourglass stem (7×7 conv of stride 2,
  padding 3, then a 2×2 average pool for ``s = 4``) centres cell ``j`` on input pixel ``4j + 1``
  (``2j`` for ``s = 2``), half an input pixel before the tile centre. The networks are trained with
  this mapping, so the constant half-pixel shift is learned around; changing it would change what the
  bundled weights read.
* ``grid_sample`` is called with ``align_corners=True`` (the project's one choice): normalised
  −1/+1 are the centres of the first/last feature cells, ``g = 2 f / (w − 1) − 1``. This is the
  same sampling as ``align_corners=False`` normalised by the map's pixel span ``s·w`` (the hourglass
  docstring's recipe); it does *not* depend on the input size, because a map of
  ``ceil(W / s)`` cells covers ``s·ceil(W / s) ≥ W`` input columns.
* Bilinear interpolation between cell centres; outside the outermost centres the ``padding_mode``
  of ``grid_sample`` applies (``"border"`` by default: the edge cell's value, so points slightly
  off the image still see the nearest image evidence; or ``"zeros"``).
* ``grid_sample``'s backward on CUDA has no deterministic implementation (it raises under
  ``torch.use_deterministic_algorithms(True)``, which ``trainer.deterministic=true`` sets). In that
  case (``backend="auto"``, CUDA features that require grad, deterministic mode on) the same bilinear
  sampling is computed with four ``torch.gather`` s instead, whose backward is deterministic on CUDA.
  Both paths agree to rounding (tested on CPU).
"""

from __future__ import annotations

import torch
import torch.nn.functional as F

__all__ = ["pixels_to_feature_coords", "sample_pixel_aligned"]

PADDING_MODES = ("border", "zeros")
BACKENDS = ("auto", "grid_sample", "gather")


def pixels_to_feature_coords(uv: torch.Tensor, stride: int) -> torch.Tensor:
    """Input pixel coordinates ``(..., 2)`` → fractional feature-cell coordinates ``(..., 2)``.

    Example:
        >>> pixels_to_feature_coords(torch.tensor([[1.5, 5.5], [0.0, 3.0]]), 4).tolist()
        [[0.0, 1.0], [-0.375, 0.375]]
    """
    s = float(stride)
    return (uv - (s - 1.0) / 2.0) / s


def sample_pixel_aligned(
    features: torch.Tensor,
    uv: torch.Tensor,
    stride: int = 1,
    image_size: tuple[int, int] | None = None,
    padding_mode: str = "border",
    backend: str = "auto",
) -> torch.Tensor:
    """Bilinearly sample ``features (B, C, h, w)`` at input pixels ``uv (B, M, 2)`` → ``(B, C, M)``.

    Args:
        features: a feature map of ``stride`` input pixels per cell (see the module docstring).
        uv: ``(B, M, 2)`` input pixel coordinates ``(u, v)`` (u right, v down, pixel centres on integers).
        stride: input pixels per feature cell along each axis (``StackedHourglass.stride``).
        image_size: optional ``(H, W)`` of the input image; when given, the map must have
            ``(ceil(H / stride), ceil(W / stride))`` cells (the hourglass output-size rule), else
            a ``ValueError`` is raised. The mapping itself never uses it.
        padding_mode: ``grid_sample`` padding outside the outermost cell centres
            (``"border"`` or ``"zeros"``).
        backend: ``"grid_sample"``, ``"gather"`` (deterministic backward on CUDA) or ``"auto"``
            (``gather`` only where ``grid_sample``'s backward would be refused, see the module docstring).

    Returns:
        ``(B, C, M)`` features, channels first (ready for :class:`~ems_lightning.nets.mlp.PointMLP`).

    Example:
        >>> feat = torch.arange(4.0, dtype=torch.float64).view(1, 1, 1, 4)  # cell j holds j; 16 input columns
        >>> out = sample_pixel_aligned(feat, torch.tensor([[[1.5, 1.5], [5.5, 0.0], [3.5, 2.0]]]), 4)
        >>> out.shape, [round(x, 6) for x in out[0, 0].tolist()]
        (torch.Size([1, 1, 3]), [0.0, 1.0, 0.5])
    """
    if features.ndim != 4:
        raise ValueError(f"features must be (B, C, h, w), got {tuple(features.shape)}")
    if uv.ndim != 3 or uv.shape[-1] != 2 or uv.shape[0] != features.shape[0]:
        raise ValueError(f"uv must be (B, M, 2) with B = {features.shape[0]}, got {tuple(uv.shape)}")
    h, w = features.shape[-2:]
    if image_size is not None:
        s = int(stride)
        expected = (-(-int(image_size[0]) // s), -(-int(image_size[1]) // s))
        if (h, w) != expected:
            raise ValueError(
                f"a {image_size[0]}x{image_size[1]} image at stride {s} gives {expected[0]}x{expected[1]} "
                f"feature cells, got {h}x{w}"
            )
    if padding_mode not in PADDING_MODES:
        raise ValueError(f"padding_mode must be one of {', '.join(PADDING_MODES)}, got {padding_mode!r}")
    if backend not in BACKENDS:
        raise ValueError(f"backend must be one of {', '.join(BACKENDS)}, got {backend!r}")
    f = pixels_to_feature_coords(uv.to(features.dtype), stride)
    if backend == "auto":
        refused = features.is_cuda and features.requires_grad and torch.are_deterministic_algorithms_enabled()
        backend = "gather" if refused else "grid_sample"
    if backend == "gather":
        return _bilinear_gather(features, f, padding_mode)
    scale = f.new_tensor([2.0 / max(w - 1, 1), 2.0 / max(h - 1, 1)])
    grid = (f * scale - 1.0)[:, :, None, :]  # (B, M, 1, 2), x (columns) first
    out = F.grid_sample(features, grid, mode="bilinear", padding_mode=padding_mode, align_corners=True)
    return out[..., 0]  # (B, C, M)


def _bilinear_gather(features: torch.Tensor, f: torch.Tensor, padding_mode: str) -> torch.Tensor:
    """``grid_sample(bilinear, align_corners=True)`` at fractional cells ``f (B, M, 2)`` with gathers."""
    b, c, h, w = features.shape
    m = f.shape[1]
    x, y = f[..., 0], f[..., 1]
    if padding_mode == "border":
        x, y = x.clamp(0, w - 1), y.clamp(0, h - 1)
    x0, y0 = x.floor(), y.floor()
    wx, wy = x - x0, y - y0
    flat = features.reshape(b, c, h * w)
    out = features.new_zeros(b, c, m)
    for dx, dy, weight in ((0, 0, (1 - wx) * (1 - wy)), (1, 0, wx * (1 - wy)), (0, 1, (1 - wx) * wy), (1, 1, wx * wy)):
        xi, yi = x0 + dx, y0 + dy
        inside = (xi >= 0) & (xi <= w - 1) & (yi >= 0) & (yi <= h - 1)
        idx = (yi.clamp(0, h - 1) * w + xi.clamp(0, w - 1)).long()
        value = torch.gather(flat, 2, idx[:, None, :].expand(b, c, m))
        out = out + value * (weight * inside)[:, None, :]
    return out


def in_view(
    uv: torch.Tensor, depth: torch.Tensor, image_size: tuple[int, int], min_depth: float = 1e-6
) -> torch.Tensor:
    """``(B, M)`` bool: the projection is finite, in front of the camera and inside the image.

    "Inside" is the image's pixel area ``[-0.5, W - 0.5] × [-0.5, H - 0.5]`` (pixel centres on integers).
    """
    h, w = int(image_size[0]), int(image_size[1])
    finite = torch.isfinite(uv).all(-1) & torch.isfinite(depth)
    u, v = uv[..., 0], uv[..., 1]
    inside = (u >= -0.5) & (u <= w - 0.5) & (v >= -0.5) & (v <= h - 0.5)
    return finite & (depth > min_depth) & inside


def sample_in_view(
    features: torch.Tensor,
    uv: torch.Tensor,
    depth: torch.Tensor,
    stride: int,
    image_size: tuple[int, int],
    backend: str = "auto",
) -> torch.Tensor:
    """:func:`sample_pixel_aligned` whose features are exactly **zero** where the point is not in view.

    A point behind the camera (``depth ≤ 1e-6``), with a non-finite projection, or projecting outside
    the image (see :func:`in_view`) gets the zero feature vector, never NaN; the others are sampled
    as usual (``"border"`` padding between the outermost cell centres and the image edge).

    Args:
        features: ``(B, C, h, w)``; uv: ``(B, M, 2)`` input pixels; depth: ``(B, M)`` camera depths.
    """
    visible = in_view(uv, depth, image_size)
    safe_uv = torch.where(visible[..., None], uv, torch.zeros_like(uv))
    out = sample_pixel_aligned(features, safe_uv, stride, image_size, "border", backend)
    return out * visible[:, None, :].to(out.dtype)
