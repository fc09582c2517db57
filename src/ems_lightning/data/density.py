"""Ground-truth root density maps with geometry-adaptive Gaussian kernels.

As in crowd counting (Zhang et al. 2016, "MCNN"), each root gets a Gaussian whose
σ is ``beta`` times the mean distance to its ``k`` nearest projected roots,
clamped to ``[sigma_min, sigma_max]`` pixels. Each kernel is truncated at 3σ and
normalised *over the pixels inside the image*, so the map's integral equals the
number of roots that project inside the image (count-preserving). A kernel too narrow to cover any pixel
centre puts its root on its nearest pixel.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree


def density_map(
    roots_uv: np.ndarray,
    height: int,
    width: int,
    k: int = 3,
    beta: float = 0.3,
    sigma_min: float = 0.8,
    sigma_max: float = 4.0,
) -> np.ndarray:
    """Density (H, W) float32 of 2D roots.

    Args:
        roots_uv: (n, 2) pixel coordinates (u right, v down, pixel centres on integers);
            roots outside the image contribute nothing.
        k, beta, sigma_min, sigma_max: the adaptive kernel (σ in pixels).

    Example:
        >>> d = density_map(np.array([[10.0, 5.0], [30.0, 12.0]]), 20, 40)
        >>> round(float(d.sum()), 4)
        2.0
    """
    uv = np.asarray(roots_uv, dtype=np.float64).reshape(-1, 2)
    inside = (uv[:, 0] > -0.5) & (uv[:, 0] < width - 0.5) & (uv[:, 1] > -0.5) & (uv[:, 1] < height - 0.5)
    uv = uv[inside]
    if len(uv) == 0:
        return np.zeros((height, width), dtype=np.float32)
    if len(uv) > 1:
        kk = min(k, len(uv) - 1)
        dist, _ = cKDTree(uv).query(uv, k=kk + 1)
        sigma = beta * dist[:, 1:].reshape(len(uv), kk).mean(1)
    else:
        sigma = np.array([sigma_max])
    sigma = np.clip(sigma, sigma_min, sigma_max)
    radius = int(np.ceil(3 * sigma_max))
    off = np.arange(-radius, radius + 1)
    oy, ox = np.meshgrid(off, off, indexing="ij")
    cx, cy = np.rint(uv[:, 0]).astype(np.int64), np.rint(uv[:, 1]).astype(np.int64)
    px = cx[:, None] + ox.reshape(1, -1)
    py = cy[:, None] + oy.reshape(1, -1)
    d2 = (px - uv[:, :1]) ** 2 + (py - uv[:, 1:2]) ** 2
    weight = np.exp(-d2 / (2 * sigma[:, None] ** 2))
    weight *= d2 <= (3 * sigma[:, None]) ** 2
    weight *= (px >= 0) & (px < width) & (py >= 0) & (py < height)
    # a kernel narrower than the distance to every pixel centre (3σ < 0.5 px, or exp underflow) holds no
    # pixel: its root goes whole to its nearest pixel, which is always inside the image, so no root is lost
    empty = weight.sum(1) == 0
    weight[empty, (2 * radius + 1) * radius + radius] = 1.0  # the offset (0, 0): the pixel (cx, cy)
    weight /= weight.sum(1, keepdims=True)
    valid = weight > 0
    out = np.bincount((py * width + px)[valid], weights=weight[valid], minlength=height * width)
    return out.reshape(height, width).astype(np.float32)
