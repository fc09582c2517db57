"""The eyebrow-region rule: from two detected eye centres to the training data's canonical frame.

The synthetic training views (:mod:`ems_lightning.data.generate`) look at the eyebrow centre
``center`` (the mean of a model's fiber roots) from ``camera_radius`` with a small azimuth /
polar jitter; the view with no jitter (azimuth = polar = 0) on the template head
(:func:`~ems_lightning.geometry.head.procedural_head` with the default shape) is the
**canonical frontal view** (``SynthConfig`` image size, 384x160 by default, focal
``W·radius / (2·view_half_width)``). Its ``center`` is the expected root centre of the
generator's brows on the template head (:func:`canonical_brow_center`: the generator's own
brow layout, averaged over ``center_styles`` seeded style draws).

Rule (``BROW_REGIONS["eye_similarity"]``):

1. The template eye centres ``(∓(EYE_INNER_X + EYE_WIDTH/2), EYE_Y)`` lifted onto the head
   surface (the front-most surface point at that world x, y) are projected with the canonical
   camera: ``c_L, c_R`` (canonical pixels; ``c_L`` is the template eye at x < 0, which the
   frontal camera shows at the smaller u, i.e. the image-left eye).
2. The 2D similarity ``S`` (uniform scale, rotation, translation; no reflection) with
   ``S(c_L) = e_L`` and ``S(c_R) = e_R`` maps canonical pixels to photo pixels (``e`` = the
   detected eye centres, image-left first). Two point pairs determine it exactly.
3. The brow region in the photo is ``S`` applied to the canonical image rectangle (pixel edges
   ``[-0.5, W-0.5] x [-0.5, H-0.5]``): a rotated rectangle spanning both brows and the glabella.
4. The crop is the photo resampled on the canonical pixel grid, scaled to the output size
   ``(crop_width, crop_height)``: ``A_out = Z · S⁻¹`` maps photo → crop pixels, with the
   pixel-centre scale ``Z: u' = (u + 0.5)·crop_width/W − 0.5`` (same for v). It is done by
   ``cv2.warpAffine`` with ``WARP_INVERSE_MAP`` and the crop → photo matrix, bilinear, replicated
   borders; when a crop pixel covers more than one photo pixel the photo is first low-passed
   (Gaussian, σ = ½·√(s² − 1) photo px for a shrink factor s) so the crop does not alias.
5. The pseudo camera is the canonical camera seen through ``Z`` (``camera.transformed(Z)``), and
   the head is the template head: "the template head placed so that its eyes project onto the
   detected eyes". By construction ``project(template eyes, camera.P) = A_out(detected eyes)``.

All pixel coordinates: u right, v *down*, pixel centres on integers; affines are ``(2, 3)``
float64 acting on ``(u, v, 1)``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from functools import lru_cache

import cv2
import numpy as np

from ..data.synth_config import SynthConfig
from ..errors import ConfigError, DataError
from ..geometry.camera import Camera, project
from ..geometry.head import EYE_INNER_X, EYE_WIDTH, EYE_Y, Head, barycentric_xy, procedural_head
from ..registry import BROW_REGIONS
from ..utils.checks import config_float, config_int, config_mapping, config_seed
from .detect import FaceDetection
from .image import as_photo, to_gray


@lru_cache(maxsize=1)
def template_head() -> Head:
    """The template head (``procedural_head()`` with the default :class:`HeadShape`), built once."""
    return procedural_head()


def surface_points_from_front(head: Head, xy: np.ndarray) -> np.ndarray:
    """The front-most point of the head surface at world ``(x, y)``, seen from +z.

    Args:
        xy: ``(N, 2)`` world x, y.

    Returns:
        ``(N, 3)`` points on the mesh (barycentric on the front-facing face containing (x, y)
        with the largest z).

    Raises:
        DataError: if some (x, y) is outside the head's silhouette.
    """
    xy = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
    mesh = head.mesh
    front = np.flatnonzero(mesh.face_normals[:, 2] > 0.0)
    tri = mesh.vertices[mesh.faces[front]]  # (F, 3, 3)
    bary = barycentric_xy(tri[None], xy[:, None])  # (N, F, 3)
    inside = bary.min(-1) >= -1e-9
    z = (bary * tri[None, :, :, 2]).sum(-1)
    z = np.where(inside, z, -np.inf)
    best = z.argmax(1)
    rows = np.arange(len(xy))
    if not np.all(np.isfinite(z[rows, best])):
        bad = xy[~np.isfinite(z[rows, best])][0]
        raise DataError(f"{head.name}: (x={bad[0]:.3f}, y={bad[1]:.3f}) is outside the head seen from the front")
    return (bary[rows, best, :, None] * tri[best]).sum(1)


def template_eye_points(head: Head | None = None) -> np.ndarray:
    """The template eye centres on the head surface, ``(2, 3)``: row 0 at x < 0 (image-left in
    the frontal view), row 1 at x > 0."""
    head = head or template_head()
    x = EYE_INNER_X + EYE_WIDTH / 2.0
    return surface_points_from_front(head, np.array([[-x, EYE_Y], [x, EYE_Y]]))


def canonical_brow_center(
    head: Head | None = None, cfg: SynthConfig | None = None, num_styles: int = 64, seed: int = 0,
    roots_per_brow: int = 400,
) -> np.ndarray:
    """Expected eyebrow centre ``(3,)`` on ``head``: what :func:`~ems_lightning.data.generate.generate_identity`
    uses as the camera target (``roots.mean(0)``), averaged over ``num_styles`` style draws.

    Uses the generator's own brow template (``sample_identity_style``, the band sampler and the
    centre-line) with a fixed seed, so the result is deterministic; glabella fibers (a few
    percent of the roots, at x ≈ 0) are left out. Over the default dataset the per-model
    centres have a standard deviation of about 0.016 (x, y) and 0.04 (z) world units.
    """
    from ..data.brows import _sample_band, sample_identity_style

    head = head or template_head()
    cfg = cfg or SynthConfig()
    rng = np.random.default_rng(np.random.SeedSequence([seed, 0xB0C]))
    centres = []
    for _ in range(num_styles):
        style = sample_identity_style(rng, cfg.mean_fibers, cfg.between_brows_prob)
        shape = style.shape
        t, w = _sample_band(rng, shape, roots_per_brow)
        x = shape.x_head + t * (shape.x_tail - shape.x_head)
        y = shape.centerline(t) + w * shape.thickness(t)
        xy = np.concatenate([np.stack([x, y], 1), np.stack([-x, y], 1)])
        roots, _ = head.front_points(xy)
        centres.append(roots.mean(0))
    return np.mean(centres, axis=0)


@lru_cache(maxsize=8)
def _canonical(cfg: SynthConfig, num_styles: int, seed: int) -> tuple[Camera, np.ndarray, np.ndarray]:
    head = template_head()
    center = canonical_brow_center(head, cfg, num_styles, seed)
    eye = center + np.array([0.0, 0.0, cfg.camera_radius])  # azimuth = polar = 0 in _view_cameras
    camera = Camera.from_look_at(eye, center, cfg.focal, cfg.image_width, cfg.image_height)
    eyes3d = template_eye_points(head)
    uv, _ = project(eyes3d, camera.P)
    return camera, center, uv


def canonical_frontal_camera(
    cfg: SynthConfig | None = None, num_styles: int = 64, seed: int = 0
) -> tuple[Camera, np.ndarray, np.ndarray]:
    """The dataset's frontal camera on the template head.

    Returns:
        ``(camera, center (3,), eyes_px (2, 2))``: the canonical camera (``cfg``'s image size),
        the eyebrow centre it looks at, and the template eye centres' pixels (image-left first).
    """
    camera, center, uv = _canonical(cfg or SynthConfig(), int(num_styles), int(seed))
    return Camera(camera.P.copy(), camera.width, camera.height), center.copy(), uv.copy()


def similarity_from_points(src: np.ndarray, dst: np.ndarray) -> np.ndarray:
    """The 2D similarity ``(2, 3)`` (scale, rotation, translation) mapping ``src[k]`` to ``dst[k]``.

    Exact for two point pairs; the least-squares (Umeyama, no reflection) fit for more. Four lines of
    complex arithmetic (scale·rotation is one complex number) rather than a library estimator:
    OpenCV's ``estimateAffinePartial2D`` is a robust (RANSAC / LMedS) estimator, and scikit-image's
    ``SimilarityTransform`` changed its estimation API within the versions we support (``estimate``,
    deprecated in 0.26 for ``from_estimate``). A test checks it against scikit-image's fit.

    Args:
        src, dst: ``(K, 2)`` points, K >= 2, not all coincident.
    """
    src = np.asarray(src, dtype=np.float64).reshape(-1, 2)
    dst = np.asarray(dst, dtype=np.float64).reshape(-1, 2)
    if len(src) != len(dst) or len(src) < 2:
        raise ValueError("similarity_from_points: need K >= 2 matching points")
    zs = src[:, 0] + 1j * src[:, 1]
    zd = dst[:, 0] + 1j * dst[:, 1]
    ms, md = zs.mean(), zd.mean()
    den = np.sum(np.abs(zs - ms) ** 2)
    if den < 1e-18:
        raise ValueError("similarity_from_points: source points coincide")
    a = np.sum(np.conj(zs - ms) * (zd - md)) / den  # complex scale·rotation
    b = md - a * ms
    return np.array([[a.real, -a.imag, b.real], [a.imag, a.real, b.imag]])


def invert_affine(m: np.ndarray) -> np.ndarray:
    """Inverse of a ``(2, 3)`` affine."""
    full = np.vstack([np.asarray(m, dtype=np.float64), [0.0, 0.0, 1.0]])
    return np.linalg.inv(full)[:2]


def apply_affine(m: np.ndarray, pts: np.ndarray) -> np.ndarray:
    """Apply a ``(2, 3)`` affine to points ``(..., 2)``."""
    pts = np.asarray(pts, dtype=np.float64)
    return pts @ m[:, :2].T + m[:, 2]


def region_window(polygon: np.ndarray, margin: int, shape: tuple[int, int]) -> tuple[int, int, int, int]:
    """The photo window ``(x0, y0, x1, y1)`` (slice bounds: columns ``x0:x1``, rows ``y0:y1``) holding
    every pixel within ``margin`` px of ``polygon`` (``(k, 2)`` photo pixels, u right, v down),
    clipped to a photo of ``shape = (H, W)``. Bilinear sampling inside the polygon reads only
    pixels of the window when ``margin >= 1``."""
    h, w = shape
    lo = np.floor(polygon.min(axis=0)).astype(int) - margin
    hi = np.ceil(polygon.max(axis=0)).astype(int) + margin + 1
    x0, y0 = int(np.clip(lo[0], 0, w - 1)), int(np.clip(lo[1], 0, h - 1))
    return x0, y0, int(np.clip(hi[0], x0 + 1, w)), int(np.clip(hi[1], y0 + 1, h))


def _homogeneous(m: np.ndarray) -> np.ndarray:
    return np.vstack([m, [0.0, 0.0, 1.0]])


@dataclass
class BrowRegion:
    """The canonical eyebrow crop of a photo.

    Attributes:
        crop: ``(H, W)`` float32 grey in [0, 1], ``H x W`` = the output size.
        photo_to_crop: ``(2, 3)`` affine, photo pixels → crop pixels.
        crop_to_photo: ``(2, 3)`` its inverse.
        polygon: ``(4, 2)`` the crop rectangle's corners in photo pixels (top-left, top-right,
            bottom-right, bottom-left of the crop; pixel edges).
        camera: the pseudo camera of the crop (``crop.shape`` pixels).
        head: the template head.
        eyes_crop: ``(2, 2)`` detected eyes in crop pixels (= the template eyes' projection).
        valid: ``(H, W)`` bool, crop pixels whose source lies inside the photo.
        photo_px_per_crop_px: the similarity's scale (photo pixels per crop pixel, horizontal).
    """

    crop: np.ndarray
    photo_to_crop: np.ndarray
    crop_to_photo: np.ndarray
    polygon: np.ndarray
    camera: Camera
    head: Head = field(repr=False)
    eyes_crop: np.ndarray
    valid: np.ndarray = field(repr=False)
    photo_px_per_crop_px: float


MAX_CROP_SIDE = 4096
"""Largest accepted crop side in pixels (the paper's input is 1500x600): the fiber mask's morphology grows
with the crop, and at 100000 px it would run for hours."""


@BROW_REGIONS.register("eye_similarity")
class EyeSimilarityRegion:
    """The eye-similarity region rule (see the module docstring).

    Args:
        crop_width, crop_height: output size (the model's input), pixels.
        synth: :class:`SynthConfig` keys overriding the default dataset's (image size, camera
            radius, view half-width, ...) that define the canonical view.
        center_styles, center_seed: Monte-Carlo size and seed of :func:`canonical_brow_center`.
        antialias: low-pass the photo before shrinking it into the crop.
        min_interocular_px: smallest accepted eye distance in the photo, pixels.
    """

    def __init__(
        self,
        crop_width: int = 384,
        crop_height: int = 160,
        synth: dict | None = None,
        center_styles: int = 64,
        center_seed: int = 0,
        antialias: bool = True,
        min_interocular_px: float = 8.0,
    ) -> None:
        key = "prepare.region.params"
        self.crop_width = config_int(crop_width, f"{key}.crop_width", minimum=16)
        self.crop_height = config_int(crop_height, f"{key}.crop_height", minimum=16)
        if max(self.crop_width, self.crop_height) > MAX_CROP_SIDE:  # the mask's morphology would run for hours
            raise ConfigError(f"{key}: crop size must be at most {MAX_CROP_SIDE}x{MAX_CROP_SIDE} px (the paper's "
                              f"input is 1500x600), got {self.crop_width}x{self.crop_height}")
        self.synth = SynthConfig.from_cfg(config_mapping(synth, f"{key}.synth"), prefix=f"{key}.synth", strict=True)
        self.center_styles = config_int(center_styles, f"{key}.center_styles", minimum=1)
        self.center_seed = config_seed(center_seed, f"{key}.center_seed")
        self.antialias = bool(antialias)
        self.min_interocular_px = config_float(min_interocular_px, f"{key}.min_interocular_px", minimum=0.0)

    @property
    def canonical(self) -> tuple[Camera, np.ndarray, np.ndarray]:
        """``(camera, center, eyes_px)`` of the canonical view (see :func:`canonical_frontal_camera`)."""
        return canonical_frontal_camera(self.synth, self.center_styles, self.center_seed)

    @property
    def zoom(self) -> np.ndarray:
        """``(3, 3)`` canonical pixels → output pixels (pixel-centre scale)."""
        sx = self.crop_width / self.synth.image_width
        sy = self.crop_height / self.synth.image_height
        return np.array([[sx, 0.0, 0.5 * sx - 0.5], [0.0, sy, 0.5 * sy - 0.5], [0.0, 0.0, 1.0]])

    def camera(self) -> Camera:
        """The pseudo camera of the output crop."""
        cam, _, _ = self.canonical
        return cam.transformed(self.zoom, self.crop_width, self.crop_height)

    def affines(self, eyes: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(canonical→photo similarity, photo→crop, crop→photo)`` affines ``(2, 3)`` for eyes ``(2, 2)``."""
        _, _, canon_eyes = self.canonical
        sim = similarity_from_points(canon_eyes, eyes)
        photo_to_crop = (self.zoom @ _homogeneous(invert_affine(sim)))[:2]
        return sim, photo_to_crop, invert_affine(photo_to_crop)

    def __call__(self, image: np.ndarray, detection: FaceDetection, source: str = "image") -> BrowRegion:
        """Crop ``image`` (grey or RGB, float [0, 1] or uint8) around the eyes of ``detection``.

        Raises:
            DataError: if the detected eyes are closer than ``min_interocular_px``.
        """
        eyes = detection.eyes
        if detection.interocular < self.min_interocular_px:
            raise DataError(
                f"{source}: the eyes are {detection.interocular:.1f} px apart, too small for an eyebrow crop "
                f"(need >= {self.min_interocular_px:g} px)"
            )
        photo = as_photo(image, source)  # uint8 / uint16 stay so: only the window below is converted
        sim, photo_to_crop, crop_to_photo = self.affines(eyes)
        cw, ch = self.synth.image_width, self.synth.image_height
        rect = np.array([[-0.5, -0.5], [cw - 0.5, -0.5], [cw - 0.5, ch - 0.5], [-0.5, ch - 0.5]])
        polygon = apply_affine(sim, rect)
        shrink = math.hypot(crop_to_photo[0, 0], crop_to_photo[1, 0])  # photo px per crop px along u
        sigma = 0.5 * math.sqrt(shrink * shrink - 1.0) if self.antialias and shrink > 1.0 else 0.0
        # Only the photo pixels the crop samples, plus the blur's reach, are converted and blurred:
        # the same crop as from the whole photo, without a full-size blur of a 50-megapixel image.
        x0, y0, x1, y1 = region_window(polygon, math.ceil(4.0 * sigma) + 2, photo.shape[:2])
        grey = to_gray(photo[y0:y1, x0:x1])
        if sigma > 0.0:
            grey = cv2.GaussianBlur(grey, (0, 0), sigma, borderType=cv2.BORDER_REPLICATE)
        crop_to_window = crop_to_photo - np.array([[0.0, 0.0, x0], [0.0, 0.0, y0]])
        size = (self.crop_width, self.crop_height)
        flags = cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP
        crop = cv2.warpAffine(grey, crop_to_window, size, flags=flags, borderMode=cv2.BORDER_REPLICATE)
        inside = np.ones(grey.shape, np.uint8)
        valid = cv2.warpAffine(inside, crop_to_window, size, flags=cv2.INTER_NEAREST | cv2.WARP_INVERSE_MAP,
                               borderMode=cv2.BORDER_CONSTANT, borderValue=0) > 0
        return BrowRegion(
            crop=np.clip(crop, 0.0, 1.0).astype(np.float32),
            photo_to_crop=photo_to_crop,
            crop_to_photo=crop_to_photo,
            polygon=polygon,
            camera=self.camera(),
            head=template_head(),
            eyes_crop=apply_affine(photo_to_crop, eyes),
            valid=valid,
            photo_px_per_crop_px=float(shrink),
        )


__all__ = [
    "BrowRegion",
    "EyeSimilarityRegion",
    "apply_affine",
    "canonical_brow_center",
    "canonical_frontal_camera",
    "invert_affine",
    "region_window",
    "similarity_from_points",
    "surface_points_from_front",
    "template_eye_points",
    "template_head",
]
