"""Face and eye detection for the photo-preparation path (OpenCV Haar cascades).

Conventions: pixel (u, v) with u to the right, v *down*, pixel centres on integers; a box is
``(x, y, w, h)`` with its top-left pixel corner at ``(x, y)`` (OpenCV's convention), so its
centre is ``(x + w/2 − 0.5, y + h/2 − 0.5)`` in pixel-centre coordinates. "Left" and "right"
eye mean *in the image* (the left eye has the smaller u; it is the subject's right eye).

The ``haar`` detector (``FACE_DETECTORS["haar"]``):

1. the largest ``haarcascade_frontalface_default`` detection is the face;
2. every eye cascade (``haarcascade_eye``, ``haarcascade_eye_tree_eyeglasses``) runs inside the
   face box; all candidate eyes are pooled;
3. every pair of candidates is scored and the most plausible one kept: both centres in the upper
   part of the face (``max_eye_v`` of its height), on either side of the face's vertical midline,
   roughly level (tilt ≤ ``max_tilt_deg``), separated by ``separation`` × face width, of similar
   size; among the pairs that pass, the one closest to the average eye positions of a frontal
   face box wins;
4. each chosen eye is refined to the mean centre of the candidates (of every cascade) within
   ``merge_radius`` × face width of it, so the cascades vote.

Fallback (decided: **on** by default, ``eye_fallback: true``): when the face is found but no
plausible pair is, the eyes are placed at the average proportions of a
``frontalface_default`` box, ``fallback_eyes = [[0.30, 0.38], [0.70, 0.38]]`` (fractions of the
box width and height; measured on ``skimage.data.astronaut()``: 0.26/0.36 and 0.73/0.39), and
the result says ``eyes_from="face_box"``, with a ``UserWarning`` naming the photo (the face cascade also
finds "faces" in photos of none, e.g. six in ``skimage.data.coins()``). The cascade's box is
consistent enough for a frontal, upright face that the crop still covers both brows; a tilted head
is then *not* corrected.
With ``eye_fallback: false`` the detector raises ``"no eyes found in the face of X"``.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from ..errors import ConfigError, DataError
from ..registry import FACE_DETECTORS
from .image import as_photo, to_gray_u8


@dataclass
class FaceDetection:
    """One face and its two eye centres, in photo pixels.

    Attributes:
        face: ``(x, y, w, h)`` face box (top-left pixel corner, size), floats.
        left_eye: ``(2,)`` float64 (u, v) centre of the eye with the smaller u.
        right_eye: ``(2,)`` float64 (u, v) centre of the other eye.
        eyes_from: ``"cascade"`` (the eye cascades found the pair) or ``"face_box"`` (average
            proportions of the face box; see the module docstring).
        source: the photo's name (for messages).
        image_size: ``(W, H)`` of the photo.
        num_faces: how many faces the cascade found (the largest is used).
        eye_candidates: ``(K, 4)`` every eye box ``(x, y, w, h)`` the cascades found, photo pixels.
    """

    face: tuple[float, float, float, float]
    left_eye: np.ndarray
    right_eye: np.ndarray
    eyes_from: str
    source: str
    image_size: tuple[int, int]
    num_faces: int = 1
    eye_candidates: np.ndarray = field(default_factory=lambda: np.zeros((0, 4)), repr=False)

    @property
    def eyes(self) -> np.ndarray:
        """``(2, 2)``: rows left eye, right eye; columns u, v."""
        return np.stack([self.left_eye, self.right_eye]).astype(np.float64)

    @property
    def interocular(self) -> float:
        """Distance between the eye centres, pixels."""
        return float(np.linalg.norm(self.right_eye - self.left_eye))

    def to_json(self) -> dict:
        return {
            "face": [round(float(v), 3) for v in self.face],
            "left_eye": [round(float(v), 3) for v in self.left_eye],
            "right_eye": [round(float(v), 3) for v in self.right_eye],
            "eyes_from": self.eyes_from,
            "source": self.source,
            "image_size": list(self.image_size),
            "num_faces": self.num_faces,
        }


def _cascade(name: str) -> cv2.CascadeClassifier:
    path = Path(name)
    if not path.is_file():
        path = Path(cv2.data.haarcascades) / name
    if not path.is_file():
        raise ConfigError(
            f"prepare.detector.params: Haar cascade '{name}' not found (looked in {cv2.data.haarcascades})"
        )
    try:
        cascade = cv2.CascadeClassifier(str(path))
    except (cv2.error, SystemError):  # not a cascade XML at all: OpenCV's parser throws
        cascade = None
    if cascade is None or cascade.empty():
        raise ConfigError(f"prepare.detector.params: cannot load Haar cascade {path}")
    return cascade


def _centres(boxes: np.ndarray) -> np.ndarray:
    """Pixel-centre coordinates ``(K, 2)`` of boxes ``(K, 4)`` given as (x, y, w, h)."""
    return boxes[:, :2] + boxes[:, 2:] / 2.0 - 0.5


@FACE_DETECTORS.register("haar")
class HaarFaceDetector:
    """Largest face + most plausible eye pair with OpenCV's bundled Haar cascades.

    Args:
        face_cascade: cascade file name in ``cv2.data.haarcascades`` (or a path).
        eye_cascades: eye cascade names; all run and their candidates are pooled.
        scale_factor, min_neighbors: ``detectMultiScale`` settings of the face cascade.
        eye_scale_factor, eye_min_neighbors: the same for the eye cascades.
        eye_size: ``[lo, hi]`` smallest and largest eye box side as fractions of the face width (the
            smallest is at least 8 px).
        min_face_frac: smallest face side as a fraction of the shorter image side.
        max_side: the photo is downscaled (area interpolation) so that its longer side is at
            most this many pixels before detection; results are in full-resolution pixels.
        equalize: histogram-equalise the grey image before detection.
        max_eye_v: an eye centre must lie above this fraction of the face height.
        max_tilt_deg: largest angle of the eye line to the horizontal.
        separation: ``[lo, hi]`` allowed eye distance as fractions of the face width.
        max_size_ratio: largest ratio between the two eye boxes' sides.
        merge_radius: candidates within this fraction of the face width of a chosen eye are
            averaged into it.
        eye_fallback: place the eyes by ``fallback_eyes`` when no pair passes (else raise).
        fallback_eyes: ``[[u, v], [u, v]]`` eye centres as fractions of the face box.
    """

    def __init__(
        self,
        face_cascade: str = "haarcascade_frontalface_default.xml",
        eye_cascades: tuple[str, ...] | list[str] = ("haarcascade_eye.xml", "haarcascade_eye_tree_eyeglasses.xml"),
        scale_factor: float = 1.1,
        min_neighbors: int = 5,
        eye_scale_factor: float = 1.05,
        eye_min_neighbors: int = 3,
        eye_size: tuple[float, float] | list[float] = (0.1, 0.5),
        min_face_frac: float = 0.08,
        max_side: int = 1024,
        equalize: bool = False,
        max_eye_v: float = 0.55,
        max_tilt_deg: float = 20.0,
        separation: tuple[float, float] | list[float] = (0.28, 0.65),
        max_size_ratio: float = 2.0,
        merge_radius: float = 0.08,
        eye_fallback: bool = True,
        fallback_eyes: tuple | list = ((0.30, 0.38), (0.70, 0.38)),
    ) -> None:
        def need(ok: bool, key: str, rule: str, value) -> None:
            if not ok:
                raise ConfigError(f"prepare.detector.params.{key} must be {rule}, got {value!r}")

        need(scale_factor > 1.0, "scale_factor", "> 1", scale_factor)
        need(eye_scale_factor > 1.0, "eye_scale_factor", "> 1", eye_scale_factor)
        need(min_neighbors >= 0, "min_neighbors", ">= 0", min_neighbors)
        need(eye_min_neighbors >= 0, "eye_min_neighbors", ">= 0", eye_min_neighbors)
        eye_size = tuple(float(s) for s in eye_size)
        need(len(eye_size) == 2 and 0 < eye_size[0] < eye_size[1] <= 1, "eye_size", "[lo, hi] with 0 < lo < hi <= 1",
             eye_size)
        need(0.0 < min_face_frac < 1.0, "min_face_frac", "in (0, 1)", min_face_frac)
        need(max_side >= 64, "max_side", ">= 64", max_side)
        need(0.0 < max_eye_v <= 1.0, "max_eye_v", "in (0, 1]", max_eye_v)
        need(0.0 <= max_tilt_deg < 90.0, "max_tilt_deg", "in [0, 90)", max_tilt_deg)
        separation = tuple(float(s) for s in separation)
        need(len(separation) == 2 and 0 < separation[0] < separation[1], "separation", "[lo, hi] with 0 < lo < hi",
             separation)
        need(max_size_ratio >= 1.0, "max_size_ratio", ">= 1", max_size_ratio)
        need(merge_radius >= 0.0, "merge_radius", ">= 0", merge_radius)
        fallback = np.asarray(fallback_eyes, dtype=np.float64)
        need(fallback.shape == (2, 2) and fallback[0, 0] < fallback[1, 0], "fallback_eyes",
             "[[u, v], [u, v]] with the left eye first", fallback_eyes)
        if not eye_cascades:
            raise ConfigError("prepare.detector.params.eye_cascades must name at least one cascade")
        self.face_cascade = _cascade(face_cascade)
        self.eye_cascades = [_cascade(name) for name in eye_cascades]
        self.scale_factor = float(scale_factor)
        self.min_neighbors = int(min_neighbors)
        self.eye_scale_factor = float(eye_scale_factor)
        self.eye_min_neighbors = int(eye_min_neighbors)
        self.eye_size = eye_size
        self.min_face_frac = float(min_face_frac)
        self.max_side = int(max_side)
        self.equalize = bool(equalize)
        self.max_eye_v = float(max_eye_v)
        self.max_tilt = math.radians(float(max_tilt_deg))
        self.separation = separation
        self.max_size_ratio = float(max_size_ratio)
        self.merge_radius = float(merge_radius)
        self.eye_fallback = bool(eye_fallback)
        self.fallback_eyes = fallback

    # ------------------------------------------------------------------ steps
    def _grey(self, image: np.ndarray) -> tuple[np.ndarray, float]:
        """uint8 grey for the cascades and the factor ``full-res px / detection px`` (>= 1).

        A uint8 / uint16 photo is shrunk as it is (OpenCV's area averaging, rounded to its type) and only
        the shrunken copy is converted; a float photo is shrunk in float.
        """
        image = as_photo(image)
        h, w = image.shape[:2]
        scale = max(1.0, max(h, w) / self.max_side)
        if scale > 1.0:  # shrink first (area averaging is linear, so it commutes with the grey weights)
            image = cv2.resize(image, (round(w / scale), round(h / scale)), interpolation=cv2.INTER_AREA)
        grey = to_gray_u8(image)
        if self.equalize:
            grey = cv2.equalizeHist(grey)
        return grey, scale

    def faces(self, grey: np.ndarray) -> np.ndarray:
        """Face boxes ``(K, 4)`` float (x, y, w, h) in ``grey``'s pixels, largest first."""
        side = max(24, int(self.min_face_frac * min(grey.shape)))
        found = self.face_cascade.detectMultiScale(
            grey, scaleFactor=self.scale_factor, minNeighbors=self.min_neighbors, minSize=(side, side)
        )
        boxes = np.asarray(found, dtype=np.float64).reshape(-1, 4)
        return boxes[np.argsort(-(boxes[:, 2] * boxes[:, 3]), kind="stable")]

    def eye_candidates(self, grey: np.ndarray, face: np.ndarray) -> np.ndarray:
        """Eye boxes ``(K, 4)`` (x, y, w, h) of all eye cascades inside ``face``, in ``grey``'s pixels."""
        x, y, w, h = (int(round(v)) for v in face)
        roi = grey[max(y, 0): y + h, max(x, 0): x + w]
        side, largest = max(8, int(self.eye_size[0] * w)), int(self.eye_size[1] * w)
        boxes = [
            np.asarray(
                c.detectMultiScale(
                    roi, scaleFactor=self.eye_scale_factor, minNeighbors=self.eye_min_neighbors,
                    minSize=(side, side), maxSize=(largest, largest),
                ),
                dtype=np.float64,
            ).reshape(-1, 4)
            for c in self.eye_cascades
        ]
        out = np.concatenate(boxes)
        out[:, 0] += max(x, 0)
        out[:, 1] += max(y, 0)
        return out

    def best_pair(self, face: np.ndarray, boxes: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
        """The most plausible eye pair among ``boxes (K, 4)`` in ``face``, or None.

        Returns:
            ``(left (2,), right (2,))`` centres (u, v) after merging nearby candidates.
        """
        if len(boxes) < 2:
            return None
        fx, fy, fw, fh = face
        c = _centres(boxes)
        rel = (c - np.array([fx, fy])) / np.array([fw, fh])  # (K, 2) in face-box fractions
        i, j = np.triu_indices(len(boxes), k=1)
        swap = rel[i, 0] > rel[j, 0]
        li, ri = np.where(swap, j, i), np.where(swap, i, j)  # left (smaller u) first
        d = c[ri] - c[li]
        sep = np.hypot(d[:, 0], d[:, 1]) / fw
        tilt = np.abs(np.arctan2(d[:, 1], np.maximum(d[:, 0], 1e-9)))
        size = np.maximum(boxes[li, 2], boxes[ri, 2]) / np.maximum(np.minimum(boxes[li, 2], boxes[ri, 2]), 1e-9)
        ok = (
            (rel[li, 1] < self.max_eye_v) & (rel[ri, 1] < self.max_eye_v)
            & (rel[li, 0] < 0.5) & (rel[ri, 0] > 0.5)
            & (sep >= self.separation[0]) & (sep <= self.separation[1])
            & (tilt <= self.max_tilt) & (size <= self.max_size_ratio)
        )
        if not ok.any():
            return None
        score = np.linalg.norm(rel[li] - self.fallback_eyes[0], axis=1) + np.linalg.norm(
            rel[ri] - self.fallback_eyes[1], axis=1
        ) + tilt
        best = np.flatnonzero(ok)[np.argmin(score[ok])]
        chosen = c[[li[best], ri[best]]]  # (2, 2)
        near = np.linalg.norm(c[None] - chosen[:, None], axis=-1) <= self.merge_radius * fw  # (2, K)
        merged = (near[..., None] * c[None]).sum(1) / near.sum(1, keepdims=True)
        return merged[0], merged[1]

    # ------------------------------------------------------------------ call
    def __call__(self, image: np.ndarray, source: str = "image") -> FaceDetection:
        """Detect the face and eyes of ``image``.

        Args:
            image: grey ``(H, W)`` or RGB ``(H, W, 3)``, float in [0, 1] or uint8.
            source: the photo's name for messages.

        Returns:
            :class:`FaceDetection` in full-resolution photo pixels.

        Raises:
            DataError: ``"no face found in <source>"``; ``"no eyes found in the face of <source>"``
                (only with ``eye_fallback=False``).
        """
        grey, scale = self._grey(image)
        faces = self.faces(grey)
        if len(faces) == 0:
            raise DataError(f"no face found in {source}")
        face = faces[0]
        boxes = self.eye_candidates(grey, face)
        pair = self.best_pair(face, boxes)
        if pair is None:
            if not self.eye_fallback:
                raise DataError(f"no eyes found in the face of {source}")
            fx, fy, fw, fh = face
            pts = np.array([fx, fy]) + self.fallback_eyes * np.array([fw, fh]) - 0.5
            pair, eyes_from = (pts[0], pts[1]), "face_box"
            # a face without eyes is also what the face cascade finds in a photo of no face (coins, a texture)
            warnings.warn(f"{source}: no eye pair found in the largest of its {len(faces)} face box(es); the eyes are "
                          "placed from the face box alone: check the region (reconstruct's prepared/region.png), "
                          "or refuse such photos with prepare.detector.params.eye_fallback=false", stacklevel=2)
        else:
            eyes_from = "cascade"

        def up(p: np.ndarray) -> np.ndarray:  # detection px -> full-resolution px (centres on integers)
            return (np.asarray(p, dtype=np.float64) + 0.5) * scale - 0.5

        full_boxes = boxes * scale
        h, w = np.asarray(image).shape[:2]
        return FaceDetection(
            face=tuple(float(v) for v in face * scale),
            left_eye=up(pair[0]),
            right_eye=up(pair[1]),
            eyes_from=eyes_from,
            source=source,
            image_size=(int(w), int(h)),
            num_faces=len(faces),
            eye_candidates=full_boxes,
        )


__all__ = ["FaceDetection", "HaarFaceDetector"]
