"""From a predicted density map to 2D roots (paper §5.2): DBSCAN counts, K-Means places.

``density`` is count-preserving (its integral ≈ the number of roots in view). The *responding
pixels* are those with density ≥ ``threshold``. The paper's rule: DBSCAN on the responding
pixels gives the number of root clusters ``k``; weighted K-Means then places ``k`` centres on the
same pixels — the 2D roots. The variant :func:`count_from_integral` takes ``k = round(Σ density)``
instead of DBSCAN's count.

K-Means weights: in 2D, the centres of weighted K-Means settle with a density proportional to the
square root of the weights (the asymptotic quantisation result, point density ∝ w^(d/(d+2)) with
d = 2). So each pixel is weighed by ``density ** weight_power``; the default power 2 makes the centres
follow the density itself, power 1 would spread them too evenly.

Grid (beyond the paper): with ``supersample = n > 1`` K-Means runs on the responding sub-pixels of the
map resampled n times finer (:func:`supersampled_pixels`) instead of on the pixels. A brow holds ~0.3
roots per pixel at 384×160, so a centre would otherwise be the mean of about six pixel centres. The
gain lies in where k-means++ draws its seeds: Lloyd's iterations on the finer grid, started from seeds
drawn on the pixels, keep the pixels' layout (``tools/compare_kmeans_seeding.py``).

An all-zero map, one with no responding pixel, or one where DBSCAN finds only noise, gives zero roots
and a warning, never an error.
"""

from __future__ import annotations

import warnings

import cv2
import numpy as np
from sklearn.cluster import DBSCAN, KMeans

from ..utils.checks import config_float, config_int


def responding_pixels(density: np.ndarray, threshold: float) -> tuple[np.ndarray, np.ndarray]:
    """Pixel centres (M, 2) as (u, v) with density ≥ ``threshold``, and their densities (M,)."""
    density = np.asarray(density, dtype=np.float64)
    rows, cols = np.nonzero(density >= threshold)
    return np.stack([cols, rows], 1).astype(np.float64), density[rows, cols]


def supersampled_pixels(density: np.ndarray, threshold: float, factor: int) -> tuple[np.ndarray, np.ndarray]:
    """Responding *sub-pixels*: the map bilinearly resampled to ``factor`` × its size (OpenCV, pixel
    centres aligned), as centres (M, 2) in the original pixel frame (u, v) and densities (M,) per
    original pixel area. A sub-pixel responds when its interpolated density is ≥ ``threshold``.
    ``factor = 1`` is :func:`responding_pixels`."""
    if factor == 1:
        return responding_pixels(density, threshold)
    density = np.asarray(density, dtype=np.float32)
    h, w = density.shape
    fine = cv2.resize(density, (w * factor, h * factor), interpolation=cv2.INTER_LINEAR).astype(np.float64)
    rows, cols = np.nonzero(fine >= threshold)
    centres = (np.stack([cols, rows], 1).astype(np.float64) + 0.5) / factor - 0.5
    return centres, fine[rows, cols]


def dbscan_count(pixels: np.ndarray, eps: float = 1.5, min_samples: int = 2) -> int:
    """Number of DBSCAN clusters (noise excluded) among responding pixels (M, 2)."""
    if len(pixels) == 0:
        return 0
    labels = DBSCAN(eps=eps, min_samples=min_samples).fit(pixels).labels_
    return int(len(set(labels.tolist()) - {-1}))


def count_from_integral(density: np.ndarray) -> int:
    """``round(Σ density)``: the count a count-preserving density map implies."""
    return int(round(float(np.asarray(density, dtype=np.float64).clip(min=0).sum())))


def kmeans_centres(pixels: np.ndarray, weights: np.ndarray, k: int, seed: int = 0,
                   init: np.ndarray | None = None) -> np.ndarray:
    """``k`` weighted K-Means centres (k, 2) of the responding pixels (M, 2), weights (M,).

    Lloyd's iterations start from scikit-learn's k-means++ seeds on the same points (``seed`` its
    random state), or from ``init`` (k, 2) when given, e.g. seeds drawn on another grid
    (``tools/compare_kmeans_seeding.py``); ``init`` must then hold exactly ``min(k, M)`` rows.
    """
    k = int(min(k, len(pixels)))
    if k <= 0:
        return np.zeros((0, 2))
    if init is not None and np.shape(init) != (k, 2):
        raise ValueError(f"init must hold {k} centres (k, 2), got shape {np.shape(init)}")
    km = KMeans(n_clusters=k, init="k-means++" if init is None else init, n_init=1, max_iter=100, random_state=seed)
    km.fit(pixels, sample_weight=weights)
    return km.cluster_centers_


def extract_roots_2d(
    density: np.ndarray,
    threshold: float = 0.01,
    count: str = "dbscan",
    eps: float = 1.5,
    min_samples: int = 2,
    seed: int = 0,
    weight_power: float = 2.0,
    supersample: int = 1,
) -> tuple[np.ndarray, dict]:
    """2D roots (n, 2) in pixels (u, v) from a density map (H, W).

    Args:
        density: count-preserving density map.
        threshold: responding-pixel threshold (density per pixel).
        count: ``"dbscan"`` (the paper) or ``"integral"`` (``round(Σ density)``).
        eps, min_samples: DBSCAN settings (pixels).
        seed: K-Means seed.
        weight_power: K-Means weighs each responding pixel by ``density ** weight_power`` (see the
            module docstring: 2 makes the centres follow the density).
        supersample: K-Means places its centres on the responding sub-pixels of the map resampled
            ``supersample`` times finer (:func:`supersampled_pixels`); 1, the paper's, uses the pixels
            themselves. The count (DBSCAN on the pixels, or the integral) does not change.

    Returns:
        ``(roots_uv, info)`` with ``info = {"count_source": ..., "count": n, "responding": M,
        "integral_count": round(Σ density)}``; ``integral_count`` is recorded with either rule, so a
        DBSCAN count can be read beside the count the map integrates to.
    """
    threshold = config_float(threshold, "threshold", positive=True)  # 0 would make every pixel respond
    factor = config_int(supersample, "supersample", minimum=1)
    pixels, weights = responding_pixels(density, threshold)
    integral = count_from_integral(density)
    if count == "dbscan":
        k = dbscan_count(pixels, eps, min_samples)
    elif count == "integral":
        k = integral
    else:
        raise ValueError(f"count must be 'dbscan' or 'integral', got {count!r}")
    info = {"count_source": count, "count": 0, "responding": int(len(pixels)), "integral_count": integral}
    if len(pixels) == 0:
        warnings.warn("density map has no responding pixels: zero roots", RuntimeWarning, stacklevel=2)
        return np.zeros((0, 2)), info
    if k == 0:
        warnings.warn(f"the {count} count of the density map is 0: zero roots", RuntimeWarning, stacklevel=2)
        return np.zeros((0, 2)), info
    if factor > 1:
        pixels, weights = supersampled_pixels(density, threshold, factor)
    roots = kmeans_centres(pixels, weights ** config_float(weight_power, "weight_power", minimum=0.0), k, seed)
    info["count"] = int(len(roots))
    return roots, info
