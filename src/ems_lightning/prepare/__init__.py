"""Preparation of the real-photo path: portrait → canonical eyebrow crop, fiber mask, orientation map,
pseudo camera and template head (see :mod:`.prepare` for the stages and :mod:`.region` for the rule).

Registries: ``face_detectors`` (``haar``), ``brow_regions`` (``eye_similarity``), ``brow_maskers``
(``darkness``); the orientation stage uses ``orientation_filters`` (``gabor``).
"""

from .detect import FaceDetection, HaarFaceDetector
from .image import MIN_IMAGE_SIDE, as_float_image, as_photo, load_image, to_gray
from .mask import BrowMask, DarknessBrowMasker
from .orientation import OrientationMapper, orientation_to_bgr
from .prepare import STAGES, Preparation, Prepared, load_prepare_config
from .region import (
    BrowRegion,
    EyeSimilarityRegion,
    canonical_brow_center,
    canonical_frontal_camera,
    similarity_from_points,
    template_eye_points,
    template_head,
)

__all__ = [
    "MIN_IMAGE_SIDE",
    "STAGES",
    "BrowMask",
    "BrowRegion",
    "DarknessBrowMasker",
    "EyeSimilarityRegion",
    "FaceDetection",
    "HaarFaceDetector",
    "OrientationMapper",
    "Preparation",
    "Prepared",
    "as_float_image",
    "as_photo",
    "canonical_brow_center",
    "canonical_frontal_camera",
    "load_image",
    "load_prepare_config",
    "orientation_to_bgr",
    "similarity_from_points",
    "template_eye_points",
    "template_head",
    "to_gray",
]
