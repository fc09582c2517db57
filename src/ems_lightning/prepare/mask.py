"""The eyebrow fiber mask of a canonical crop (a classical stand-in for hair matting).

``BROW_MASKERS["darkness"]`` segments hair against skin by *relative darkness*:

1. **Skin estimate**: a morphological closing of the grey crop with a disc larger than a fiber
   cluster is wide (``skin_close_px``) fills in dark, thin structures with the surrounding skin;
   a Gaussian (``skin_blur_px``) smooths the closing's plateaus.
2. **Darkness** ``d = clip((skin − I) / skin, 0, 1)``: how much darker than the local skin a pixel
   is, as a fraction (invariant to skin tone and smooth shading).
3. **Threshold**: Otsu's threshold of ``d`` over the allowed band (``threshold: otsu``), never
   below ``min_threshold``; or a fixed relative threshold (``threshold: 0.16``).
4. **Cleanup**: a closing with a small disc (``fill_px``) merges the fibers of a brow into one
   region (the rendered masks cover the brow almost solidly at 384x160); components that touch
   the crop border (hair, a hat, the image edge) are dropped when ``drop_border_components``;
   only the **plausible brow band** is kept: the box ``band_u x band_v`` (fractions of the crop
   width / height) minus an ellipse around each eye (semi-axes ``eye_exclusion`` x the eye
   distance; the eyes are at the template eyes' pixels in a canonical crop); components smaller
   than ``min_area_px`` are dropped; so are strands of hair at the temples (``max_lateral_tilt_deg``)
   and on the forehead (``max_rise_iod``).

Pixel sizes are given for a 384 px wide crop and scale with the crop width (areas with its
square). Defaults were tuned on the train split of the default synthetic dataset
(``tools/measure_prep_mask.py``).

The mask is ``(H, W)`` bool, True on fibers; v points down.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np

from ..errors import ConfigError, DataError
from ..registry import BROW_MASKERS

REFERENCE_WIDTH = 384
"""Crop width at which the pixel parameters are given."""


@dataclass
class BrowMask:
    """Result of a masker.

    Attributes:
        mask: ``(H, W)`` bool fiber mask.
        darkness: ``(H, W)`` float32 relative darkness in [0, 1] (0 = skin tone or lighter).
        threshold: the darkness threshold used.
        band: ``(H, W)`` bool, where fibers were allowed.
        area_fraction: ``mask.mean()``.
    """

    mask: np.ndarray
    darkness: np.ndarray = field(repr=False)
    threshold: float
    band: np.ndarray = field(repr=False)
    area_fraction: float


def _disc(diameter_px: float) -> np.ndarray:
    d = max(1, int(round(diameter_px)))
    d += 1 - d % 2  # odd
    return cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (d, d))


@BROW_MASKERS.register("darkness")
class DarknessBrowMasker:
    """Relative-darkness brow segmentation (see the module docstring).

    Args:
        skin_close_px: diameter of the closing disc of the skin estimate.
        skin_blur_px: σ of the Gaussian on the closed image.
        threshold: ``"otsu"`` or a fixed relative darkness in (0, 1).
        min_threshold: lower bound of the Otsu threshold (keeps plain skin noise out).
        fill_px: diameter of the closing disc that merges fibers (<= 1 disables it).
        min_area_px: smallest kept component, pixels (at 384 px crop width).
        band_u, band_v: ``[lo, hi]`` allowed box as fractions of the crop width / height.
        eye_exclusion: ``[a_u, a_v]`` semi-axes of the excluded ellipse around each eye as
            fractions of the eye distance; ``null`` keeps the eyes' surroundings.
        drop_border_components: drop components touching the crop border.
        max_lateral_tilt_deg: a component lying laterally of both eyes (its centroid outside the
            eyes' u span) whose major axis is tilted more than this from horizontal, and which is
            elongated (axis ratio >= 2), is a strand of hair at the temple, not a brow: dropped.
            ``null`` keeps every component. Needs ``eyes``.
        max_rise_iod: a component whose centroid lies more than this many eye distances above the
            eyes' mean height is hair of the fringe hanging onto the forehead, not a brow: dropped.
            Brows sit lower: over the 360 views of the default dataset, the rendered masks' brow
            components rise 0.21-0.33 eye distances above the eyes (centroids), this masker's own
            components on the views' photos at most 0.31. ``null`` keeps every component. Needs ``eyes``.
        min_area_fraction: raise when the mask covers less than this fraction of the crop.
    """

    def __init__(
        self,
        skin_close_px: float = 21.0,
        skin_blur_px: float = 3.0,
        threshold: str | float = "otsu",
        min_threshold: float = 0.16,
        fill_px: float = 9.0,
        min_area_px: float = 80.0,
        band_u: tuple[float, float] | list[float] = (0.03, 0.97),
        band_v: tuple[float, float] | list[float] = (0.22, 0.80),
        eye_exclusion: tuple[float, float] | list[float] | None = (0.32, 0.14),
        drop_border_components: bool = True,
        max_lateral_tilt_deg: float | None = 45.0,
        max_rise_iod: float | None = 0.45,
        min_area_fraction: float = 0.003,
    ) -> None:
        def need(ok: bool, key: str, rule: str, value) -> None:
            if not ok:
                raise ConfigError(f"prepare.mask.params.{key} must be {rule}, got {value!r}")

        need(skin_close_px >= 3, "skin_close_px", ">= 3", skin_close_px)
        need(skin_blur_px >= 0, "skin_blur_px", ">= 0", skin_blur_px)
        if isinstance(threshold, str):
            need(threshold == "otsu", "threshold", "'otsu' or a number in (0, 1)", threshold)
        else:
            need(0.0 < float(threshold) < 1.0, "threshold", "'otsu' or a number in (0, 1)", threshold)
            threshold = float(threshold)
        need(0.0 <= min_threshold < 1.0, "min_threshold", "in [0, 1)", min_threshold)
        need(fill_px >= 0, "fill_px", ">= 0", fill_px)
        need(min_area_px >= 0, "min_area_px", ">= 0", min_area_px)
        for key, band in (("band_u", band_u), ("band_v", band_v)):
            need(len(band) == 2 and 0.0 <= band[0] < band[1] <= 1.0, key, "[lo, hi] with 0 <= lo < hi <= 1", band)
        if eye_exclusion is not None:
            need(len(eye_exclusion) == 2 and min(eye_exclusion) > 0, "eye_exclusion", "null or [a_u, a_v] > 0",
                 eye_exclusion)
        need(0.0 <= min_area_fraction < 1.0, "min_area_fraction", "in [0, 1)", min_area_fraction)
        if max_lateral_tilt_deg is not None:
            need(0.0 <= float(max_lateral_tilt_deg) <= 90.0, "max_lateral_tilt_deg", "null or in [0, 90]",
                 max_lateral_tilt_deg)
        if max_rise_iod is not None:
            need(float(max_rise_iod) > 0.0, "max_rise_iod", "null or > 0", max_rise_iod)
        self.skin_close_px = float(skin_close_px)
        self.skin_blur_px = float(skin_blur_px)
        self.threshold = threshold
        self.min_threshold = float(min_threshold)
        self.fill_px = float(fill_px)
        self.min_area_px = float(min_area_px)
        self.band_u = tuple(float(b) for b in band_u)
        self.band_v = tuple(float(b) for b in band_v)
        self.eye_exclusion = None if eye_exclusion is None else tuple(float(e) for e in eye_exclusion)
        self.drop_border_components = bool(drop_border_components)
        self.max_lateral_tilt_deg = None if max_lateral_tilt_deg is None else float(max_lateral_tilt_deg)
        self.max_rise_iod = None if max_rise_iod is None else float(max_rise_iod)
        self.min_area_fraction = float(min_area_fraction)

    # ------------------------------------------------------------------ steps
    def darkness(self, crop: np.ndarray, scale: float = 1.0) -> np.ndarray:
        """Relative darkness ``(H, W)`` float32 of a grey crop ``(H, W)`` in [0, 1]."""
        grey = np.ascontiguousarray(crop, dtype=np.float32)
        disc = _disc(self.skin_close_px * scale)
        skin = cv2.morphologyEx(grey, cv2.MORPH_CLOSE, disc, borderType=cv2.BORDER_REPLICATE)
        if self.skin_blur_px > 0:
            skin = cv2.GaussianBlur(skin, (0, 0), self.skin_blur_px * scale, borderType=cv2.BORDER_REPLICATE)
        return np.clip((skin - grey) / np.maximum(skin, 1e-3), 0.0, 1.0).astype(np.float32)

    def band(self, shape: tuple[int, int], eyes: np.ndarray | None = None) -> np.ndarray:
        """``(H, W)`` bool: the band box minus the eye ellipses (``eyes (2, 2)`` crop pixels (u, v))."""
        h, w = shape
        v, u = np.mgrid[0:h, 0:w].astype(np.float32)
        band = (
            (u >= self.band_u[0] * w) & (u <= self.band_u[1] * w)
            & (v >= self.band_v[0] * h) & (v <= self.band_v[1] * h)
        )
        if eyes is not None and self.eye_exclusion is not None:
            eyes = np.asarray(eyes, dtype=np.float64).reshape(2, 2)
            iod = float(np.linalg.norm(eyes[1] - eyes[0]))
            au, av = self.eye_exclusion[0] * iod, self.eye_exclusion[1] * iod
            for eu, ev in eyes:
                band &= ((u - eu) / au) ** 2 + ((v - ev) / av) ** 2 > 1.0
        return band

    def temple_strands(self, labels: np.ndarray, n: int, eyes: np.ndarray) -> np.ndarray:
        """``(n,)`` bool: which of the ``n`` labelled components (``labels (H, W)``, 0 = background) are
        strands of hair at the temples (see ``max_lateral_tilt_deg``). Eyes ``(2, 2)`` in crop pixels.

        Every component's area, centroid and second central moments come from one ``np.bincount`` each
        over the label image (u = column, v = row)."""
        v, u = np.indices(labels.shape, dtype=np.float64)
        flat = labels.ravel()

        def total(weights: np.ndarray | None = None) -> np.ndarray:
            return np.bincount(flat, None if weights is None else weights.ravel(), minlength=n)[:n]

        area = total()
        with np.errstate(invalid="ignore", divide="ignore"):  # a label without pixels: no centroid
            cu, cv = total(u) / area, total(v) / area
            mu20 = total(u * u) / area - cu * cu  # variances and covariance of u and v
            mu02 = total(v * v) / area - cv * cv
            mu11 = total(u * v) / area - cu * cv
        spread = np.sqrt(((mu20 - mu02) / 2) ** 2 + mu11**2)
        major, minor = (mu20 + mu02) / 2 + spread, (mu20 + mu02) / 2 - spread  # principal axes' variances
        tilt = np.abs(np.degrees(0.5 * np.arctan2(2 * mu11, mu20 - mu02)))  # major axis from +u, in [0, 90]
        beside = (cu < eyes[:, 0].min()) | (cu > eyes[:, 0].max())  # laterally of both eyes
        elongated = major >= 4.0 * np.maximum(minor, 1e-9)  # axis ratio >= 2
        strands = (area > 0) & beside & (tilt > self.max_lateral_tilt_deg) & elongated
        strands[0] = False  # the background
        return strands

    def forehead_strands(self, centroids: np.ndarray, eyes: np.ndarray) -> np.ndarray:
        """``(n,)`` bool: which components, by their centroids ``(n, 2)`` (u, v crop pixels, row 0 the
        background), are hair on the forehead (see ``max_rise_iod``). Eyes ``(2, 2)`` in crop pixels."""
        iod = float(np.linalg.norm(eyes[1] - eyes[0]))
        rise = (eyes[:, 1].mean() - centroids[:, 1]) / max(iod, 1e-9)  # v points down: up is positive
        strands = rise > self.max_rise_iod
        strands[0] = False  # the background
        return strands

    def __call__(self, crop: np.ndarray, source: str = "image", eyes: np.ndarray | None = None) -> BrowMask:
        """Segment the brow fibers of a canonical crop.

        Args:
            crop: ``(H, W)`` float grey in [0, 1] (a canonical crop or a dataset photo).
            source: the photo's name for messages.
            eyes: ``(2, 2)`` eye centres in crop pixels (image-left first), or None.

        Returns:
            :class:`BrowMask`.

        Raises:
            DataError: ``"no eyebrow fibers visible in the brow region of <source>"`` when the
                mask covers less than ``min_area_fraction`` of the crop.
        """
        crop = np.asarray(crop, dtype=np.float32)
        if crop.ndim != 2:
            raise ValueError(f"darkness masker: expected a grey (H, W) crop, got shape {crop.shape}")
        h, w = crop.shape
        scale = w / REFERENCE_WIDTH
        dark = self.darkness(crop, scale)
        band = self.band((h, w), eyes)
        if self.threshold == "otsu":
            vals = np.clip(np.rint(dark[band] * 255.0), 0, 255).astype(np.uint8).reshape(-1, 1)
            otsu = cv2.threshold(vals, 0, 255, cv2.THRESH_BINARY + cv2.THRESH_OTSU)[0] / 255.0 if vals.size else 1.0
            thr = max(float(otsu), self.min_threshold)
        else:
            thr = float(self.threshold)
        raw = (dark > thr).astype(np.uint8)
        if self.fill_px > 1:
            raw = cv2.morphologyEx(raw, cv2.MORPH_CLOSE, _disc(self.fill_px * scale))
        if self.drop_border_components:
            n, lab = cv2.connectedComponents(raw, connectivity=8)
            edge = np.zeros(n, bool)
            edge[np.concatenate([lab[0], lab[-1], lab[:, 0], lab[:, -1]])] = True
            edge[0] = False
            raw[edge[lab]] = 0
        raw &= band.astype(np.uint8)
        n, lab, stats, centroids = cv2.connectedComponentsWithStats(raw, connectivity=8)
        keep = stats[:, cv2.CC_STAT_AREA] >= self.min_area_px * scale * scale
        keep[0] = False
        if eyes is not None:
            eyes = np.asarray(eyes, dtype=np.float64).reshape(2, 2)
            if self.max_lateral_tilt_deg is not None:
                keep &= ~self.temple_strands(lab, n, eyes)
            if self.max_rise_iod is not None:
                keep &= ~self.forehead_strands(centroids, eyes)
        mask = keep[lab]
        area = float(mask.mean())
        if area < self.min_area_fraction:
            raise DataError(f"no eyebrow fibers visible in the brow region of {source}")
        return BrowMask(mask=mask, darkness=dark, threshold=thr, band=band, area_fraction=area)


__all__ = ["BrowMask", "DarknessBrowMasker"]
