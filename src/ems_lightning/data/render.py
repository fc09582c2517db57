"""Rasterising fibers into a view: z-buffered orientation map, fiber mask, root visibility.

Fibers are drawn as densely sampled polylines (spacing ≤ ``spacing_px``) splatted
to their nearest pixel; a vectorised z-buffer (per-pixel minimum depth) keeps the
sample nearest the camera, so fibers occlude what lies beneath them. The
orientation of a pixel is the undirected 2D angle θ of that nearest fiber segment
(θ from +u toward +v, see :mod:`ems_lightning.geometry`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..geometry.camera import Camera, project


@dataclass
class FiberRaster:
    """Per-view raster of the fibers (H×W images flattened where noted).

    Attributes:
        mask: (H, W) bool, pixels covered by a fiber.
        theta: (H, W) float, orientation of the nearest fiber (radians in [0, π); 0 off-mask).
        nearest_depth: (H·W,) depth of the nearest sample (inf where empty).
        nearest_fiber: (H·W,) fiber index of that sample (−1 where empty).
        other_depth: (H·W,) depth of the nearest sample of any *other* fiber (inf where none).
        nearest_sample: (H·W,) index (into ``samples_*``) of the nearest sample (−1 where empty).
        samples_uv: (S, 2) all samples' pixel positions, for the photo's splatting.
        samples_step: (S,) pixel length each sample stands for.
        samples_fiber: (S,) fiber index of each sample.
        samples_segment: (S,) segment index (0 = at the root) of each sample.
    """

    mask: np.ndarray
    theta: np.ndarray
    nearest_depth: np.ndarray
    nearest_fiber: np.ndarray
    other_depth: np.ndarray
    nearest_sample: np.ndarray
    samples_uv: np.ndarray
    samples_step: np.ndarray
    samples_fiber: np.ndarray
    samples_segment: np.ndarray


def _first_per_pixel(pix: np.ndarray, depth: np.ndarray, size: int) -> tuple[np.ndarray, np.ndarray]:
    """Indices (into the inputs) of the nearest sample of each covered pixel, and those pixels.

    A vectorised z-buffer: ``np.minimum.at`` finds each pixel's nearest depth, then one sample
    at that depth is kept per pixel (exact depth ties are broken arbitrarily).
    """
    zbuf = np.full(size, np.inf)
    np.minimum.at(zbuf, pix, depth)
    winners = np.nonzero(depth == zbuf[pix])[0]
    owner = np.full(size, -1, dtype=np.int64)
    owner[pix[winners]] = winners
    pixels = np.nonzero(owner >= 0)[0]
    return owner[pixels], pixels


def rasterize_fibers(fibers: np.ndarray, camera: Camera, spacing_px: float = 0.4) -> FiberRaster:
    """Rasterise ``fibers (n, T, 3)`` seen by ``camera`` (see :class:`FiberRaster`)."""
    n, t, _ = fibers.shape
    h, w = camera.height, camera.width
    uv, depth = project(fibers.reshape(-1, 3), camera.P)
    uv, depth = uv.reshape(n, t, 2), depth.reshape(n, t)
    a, b = uv[:, :-1], uv[:, 1:]
    seg_len = np.linalg.norm(b - a, axis=-1)  # (n, T-1)
    k = int(np.clip(np.ceil(np.percentile(seg_len, 99) / spacing_px), 1, 64))
    frac = (np.arange(k) + 0.5) / k  # sample mid-points of k sub-segments
    pts = a[:, :, None] + frac[None, None, :, None] * (b - a)[:, :, None]  # (n, T-1, k, 2)
    dep = depth[:, :-1, None] + frac[None, None, :] * (depth[:, 1:] - depth[:, :-1])[:, :, None]
    d = b - a
    theta_seg = np.mod(np.arctan2(d[..., 1], d[..., 0]), np.pi)  # (n, T-1)
    theta = np.broadcast_to(theta_seg[:, :, None], dep.shape).reshape(-1)
    fiber = np.broadcast_to(np.arange(n)[:, None, None], dep.shape).reshape(-1)
    segment = np.broadcast_to(np.arange(t - 1)[None, :, None], dep.shape).reshape(-1)
    step = np.broadcast_to((seg_len / k)[:, :, None], dep.shape).reshape(-1)
    pts = pts.reshape(-1, 2)
    dep = dep.reshape(-1)

    col, row = np.rint(pts[:, 0]).astype(np.int64), np.rint(pts[:, 1]).astype(np.int64)
    inside = (col >= 0) & (col < w) & (row >= 0) & (row < h) & (dep > 0)
    pix = row[inside] * w + col[inside]
    dep_in, theta_in, fiber_in = dep[inside], theta[inside], fiber[inside]
    sample_in = np.nonzero(inside)[0]

    nearest_depth = np.full(h * w, np.inf)
    nearest_fiber = np.full(h * w, -1, dtype=np.int64)
    theta_img = np.zeros(h * w)
    sel, pixels = _first_per_pixel(pix, dep_in, h * w)
    nearest_depth[pixels] = dep_in[sel]
    nearest_fiber[pixels] = fiber_in[sel]
    theta_img[pixels] = theta_in[sel]
    nearest_sample = np.full(h * w, -1, dtype=np.int64)
    nearest_sample[pixels] = sample_in[sel]

    other_depth = np.full(h * w, np.inf)
    others = fiber_in != nearest_fiber[pix]
    if others.any():
        sel2, pixels2 = _first_per_pixel(pix[others], dep_in[others], h * w)
        other_depth[pixels2] = dep_in[others][sel2]

    mask = nearest_fiber >= 0
    return FiberRaster(
        mask=mask.reshape(h, w),
        theta=theta_img.reshape(h, w),
        nearest_depth=nearest_depth,
        nearest_fiber=nearest_fiber,
        other_depth=other_depth,
        nearest_sample=nearest_sample,
        samples_uv=pts,
        samples_step=step,
        samples_fiber=fiber,
        samples_segment=segment,
    )


def project_roots(
    roots: np.ndarray, normals: np.ndarray, camera: Camera, raster: FiberRaster, depth_eps: float = 1e-4
) -> np.ndarray:
    """Project roots and decide their visibility.

    A root is visible when it is inside the image, its skin faces the camera, and no
    *other* fiber passes in front of it at its pixel (its own fiber starts there).

    Returns:
        (n, 3) float32: u, v, visible ∈ {0, 1}.
    """
    h, w = camera.height, camera.width
    uv, depth = project(roots, camera.P)
    col, row = np.rint(uv[:, 0]).astype(np.int64), np.rint(uv[:, 1]).astype(np.int64)
    inside = (col >= 0) & (col < w) & (row >= 0) & (row < h) & (depth > 0)
    facing = ((camera.center[None] - roots) * normals).sum(1) > 0
    pix = np.where(inside, row * w + col, 0)
    idx = np.arange(len(roots))
    occluder = np.where(raster.nearest_fiber[pix] == idx, raster.other_depth[pix], raster.nearest_depth[pix])
    visible = inside & facing & ~(occluder < depth - depth_eps)
    return np.concatenate([uv, visible[:, None]], axis=1).astype(np.float32)


def encode_orientation(mask: np.ndarray, theta: np.ndarray) -> np.ndarray:
    """Orientation PNG (H, W, 3) uint8 in RGB order: R = mask, G = (cos 2θ+1)/2, B = (sin 2θ+1)/2.

    Off-mask pixels store the zero vector (G = B = 128).
    """
    m = mask.astype(np.float64)
    g = (np.cos(2 * theta) * m + 1.0) / 2.0
    b = (np.sin(2 * theta) * m + 1.0) / 2.0
    rgb = np.stack([m, g, b], -1)
    return np.clip(np.rint(rgb * 255.0), 0, 255).astype(np.uint8)


def decode_orientation(rgb: np.ndarray) -> np.ndarray:
    """Inverse of :func:`encode_orientation`: (H, W, 3) uint8 RGB → (3, H, W) float32 [mask, cos2θ, sin2θ].

    The double-angle channels are multiplied by the mask (zero off the fibers).
    """
    x = rgb.astype(np.float32) / 255.0
    mask = (x[..., 0] > 0.5).astype(np.float32)
    c = (2.0 * x[..., 1] - 1.0) * mask
    s = (2.0 * x[..., 2] - 1.0) * mask
    return np.stack([mask, c, s], 0)
