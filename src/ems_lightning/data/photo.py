"""Synthetic grey-level portraits of the eyebrow region (the real-image path's training input).

Skin with a varied tone, low- and high-frequency texture and Lambert shading from
the head's normals; fibers composited darker with sub-pixel coverage (bilinear
splatting of the rasteriser's samples); then optical blur and sensor noise.
"""

from __future__ import annotations

import cv2
import numpy as np

from ..geometry.camera import Camera, project
from .render import FiberRaster


def _splat(uv: np.ndarray, values: np.ndarray, height: int, width: int) -> np.ndarray:
    """Bilinear splat of ``values (S,)`` or ``(S, C)`` at ``uv (S, 2)`` into ``(H, W)`` or ``(C, H, W)``."""
    vals = values[:, None] if values.ndim == 1 else values
    u0 = np.floor(uv[:, 0]).astype(np.int64)
    v0 = np.floor(uv[:, 1]).astype(np.int64)
    fu, fv = uv[:, 0] - u0, uv[:, 1] - v0
    out = np.zeros((vals.shape[1], height * width))
    for du, dv, wgt in ((0, 0, (1 - fu) * (1 - fv)), (1, 0, fu * (1 - fv)), (0, 1, (1 - fu) * fv), (1, 1, fu * fv)):
        cu, cv = u0 + du, v0 + dv
        ok = (cu >= 0) & (cu < width) & (cv >= 0) & (cv < height)
        flat, w_ok = (cv * width + cu)[ok], wgt[ok]
        for c in range(vals.shape[1]):
            out[c] += np.bincount(flat, weights=vals[ok, c] * w_ok, minlength=height * width)
    out = out.reshape(-1, height, width)
    return out[0] if values.ndim == 1 else out


def render_photo(
    rng: np.random.Generator,
    camera: Camera,
    raster: FiberRaster,
    skin_points: np.ndarray,
    skin_normals: np.ndarray,
    fiber_darkness: float,
    fiber_width_px: float,
    fiber_tangents: np.ndarray,
) -> np.ndarray:
    """A grey photo (H, W) uint8 of the view.

    Args:
        rng: the view's generator (tone, texture, light, blur and noise).
        raster: the fibers' raster of this view (its samples are splatted).
        skin_points, skin_normals: (M, 3) head vertices and unit normals for the shading.
        fiber_darkness: fiber tone as a fraction of the local skin tone (lower = darker).
        fiber_width_px: fiber width in pixels (sets the coverage of each sample).
        fiber_tangents: (n, T-1, 3) unit 3D direction of every fiber segment (for the shading).
    """
    h, w = camera.height, camera.width
    tone = rng.uniform(0.45, 0.85)
    # shading from the skin's normals, filled across the image by normalised convolution
    facing = ((camera.center[None] - skin_points) * skin_normals).sum(1) > 0
    uv, _ = project(skin_points[facing], camera.P)
    light = rng.normal([0.0, 0.5, 1.0], [0.3, 0.2, 0.1])
    light /= np.linalg.norm(light)
    lambert = np.clip(skin_normals[facing] @ light, 0.0, 1.0)
    num, den = _splat(uv, np.stack([lambert, np.ones(len(lambert))], 1), h, w)
    sigma = max(3.0, w / 64.0)
    num, den = cv2.GaussianBlur(num, (0, 0), sigma), cv2.GaussianBlur(den, (0, 0), sigma)
    shade = np.where(den > 1e-3, num / np.maximum(den, 1e-3), np.nan)
    shade = np.where(np.isnan(shade), np.nanmean(shade) if np.isfinite(shade).any() else 0.8, shade)
    skin_img = tone * (0.7 + 0.3 * shade)
    # texture: blotches and pores
    low = cv2.GaussianBlur(rng.standard_normal((h, w)), (0, 0), max(2.0, w / 48.0))
    high = cv2.GaussianBlur(rng.standard_normal((h, w)), (0, 0), 0.7)
    skin_img *= 1.0 + 0.05 * low / max(low.std(), 1e-6) + 0.025 * high / max(high.std(), 1e-6)
    # fibers: each has its own tone (lighter toward the tip, Kajiya-Kay-like brightness from
    # its 3D direction against the light); a pixel shows the tone of the fiber nearest the
    # camera, with sub-pixel coverage from the samples (width x length of each)
    n_fibers = int(raster.samples_fiber.max()) + 1 if len(raster.samples_fiber) else 0
    base = fiber_darkness * rng.uniform(0.4, 1.6, n_fibers)
    sin_tl = np.sqrt(np.clip(1.0 - (fiber_tangents @ light) ** 2, 0.0, 1.0))  # (n, T-1)
    seg = raster.samples_segment
    tone = base[raster.samples_fiber] * (0.25 + 1.1 * sin_tl[raster.samples_fiber, seg])
    tone = tone * (1.0 + 0.5 * seg / max(int(seg.max()), 1))
    tone = np.clip(tone, 0.0, 1.0)
    step = raster.samples_step
    weight, weighted_tone = _splat(raster.samples_uv, np.stack([step, step * tone], 1), h, w)
    alpha = 1.0 - np.exp(-2.0 * fiber_width_px * weight)  # coverage = Σ width x length
    tone_mean = weighted_tone / np.maximum(weight, 1e-9)
    nearest = raster.nearest_sample.reshape(h, w)
    tone_px = np.where(nearest >= 0, tone[np.maximum(nearest, 0)], tone_mean)
    photo = skin_img * (1.0 - alpha) + skin_img * tone_px * alpha
    photo = cv2.GaussianBlur(photo, (0, 0), rng.uniform(0.25, 0.5))
    photo += rng.normal(0.0, rng.uniform(0.003, 0.012), photo.shape)
    return np.clip(np.rint(photo * 255.0), 0, 255).astype(np.uint8)
