"""Photo → model inputs: the preparation of EMS's real-photo path.

:class:`Preparation` chains four swappable stages, each a registry entry configured as
``{name, params}`` (``conf/prepare/default.yaml``):

=========== ======================= ================================================================
stage       registry                does
=========== ======================= ================================================================
detector    ``face_detectors``      face box + two eye centres (:mod:`.detect`, ``haar``)
region      ``brow_regions``        eye similarity → canonical crop, camera, head (:mod:`.region`)
mask        ``brow_maskers``        fiber mask of the crop (:mod:`.mask`, ``darkness``)
orientation ``orientation_filters`` θ of the crop → ``(3, H, W)`` [m, cos 2θ·m, sin 2θ·m]
=========== ======================= ================================================================

Example:
    >>> prep = Preparation.from_config(load_prepare_config("default"))   # doctest: +SKIP
    >>> out = prep.prepare(load_image("portrait.jpg"), source="portrait.jpg")  # doctest: +SKIP
    >>> out.orientation.shape, out.camera.width, out.camera.height          # doctest: +SKIP
    (torch.Size([3, 160, 384]), 384, 160)
"""

from __future__ import annotations

import time
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import torch
from omegaconf import OmegaConf

from ..errors import ConfigError, EMSUserError
from ..geometry.camera import Camera
from ..geometry.head import Head
from ..registry import BROW_MASKERS, BROW_REGIONS, FACE_DETECTORS, Registry
from ..utils.atomic import atomic_path, write_json_atomic
from ..utils.checks import config_mapping
from .detect import FaceDetection
from .image import as_float_image, as_photo
from .orientation import OrientationMapper, orientation_to_bgr
from .region import BrowRegion

STAGES = ("detector", "region", "mask", "orientation")
_DEFAULTS = {
    "detector": {"name": "haar", "params": {}},
    "region": {"name": "eye_similarity", "params": {}},
    "mask": {"name": "darkness", "params": {}},
    "orientation": {"name": "gabor", "params": {"refine_passes": 3}},
}


REGION_IMAGE_MAX_SIDE = 2048
"""Longest side of ``prepared/region.png`` in pixels: a larger photo is shown shrunk (a 64-megapixel
photo at full size made a 37 MB PNG that took 2 s to encode)."""


ONE_SIDED_MASK_FRACTION = 0.1
"""``prepare`` warns when either half of the brow region (split between the eyes) holds less than this
share of the fiber mask: one brow was missed (glasses, hair or a shadow over it) or the other taken for it."""


def mask_sides(mask: np.ndarray, eyes: np.ndarray | None) -> tuple[float, float]:
    """The shares of the fiber mask ``(H, W)`` bool left and right (image-left, image-right) of the
    vertical line midway between ``eyes`` ``(2, 2)`` (u, v crop pixels; None: the crop's centre column).
    ``(0.0, 0.0)`` for an empty mask."""
    total = int(mask.sum())
    if total == 0:
        return 0.0, 0.0
    width = mask.shape[1]
    if eyes is None:
        split = (width - 1) / 2
    else:
        split = float(np.mean(np.asarray(eyes, dtype=np.float64).reshape(2, 2)[:, 0]))
    left = float(mask[:, np.arange(width) < split].sum()) / total
    return left, 1.0 - left


def load_prepare_config(name: str = "default") -> dict:
    """``conf/prepare/<name>.yaml`` as a plain dict (in :func:`~ems_lightning.config_paths.config_dir`)."""
    from ..config_paths import config_dir

    path = config_dir() / "prepare" / f"{name}.yaml"
    if not path.is_file():
        known = sorted(p.stem for p in path.parent.glob("*.yaml"))
        raise ConfigError(f"prepare config '{name}' not found ({path}); known: {known}")
    return OmegaConf.to_container(OmegaConf.load(path), resolve=True)


def _build(registry: Registry, stage: str, node: dict) -> Any:
    cls = registry.get(node["name"])
    try:
        return cls(**node["params"])
    except EMSUserError:  # the stage's own check names its key already
        raise
    except (TypeError, ValueError) as err:  # an unknown key, or a value of the wrong type (crop_width=abc)
        raise ConfigError(f"prepare.{stage}.params ({node['name']}): {err}") from None


@dataclass
class Prepared:
    """Everything the real-photo path needs from one portrait.

    Attributes:
        source: the photo's name.
        photo: the input image, grey ``(H0, W0)`` or RGB ``(H0, W0, 3)``: uint8 / uint16 as given
            (:func:`~.image.as_photo`; no float copy of a large photo), else float32 in [0, 1].
        crop: ``(H, W)`` float32 grey canonical eyebrow crop in [0, 1].
        mask: ``(H, W)`` bool fiber mask of the crop.
        orientation: ``(3, H, W)`` float32 tensor [mask, cos 2θ·mask, sin 2θ·mask] (model input).
        camera: the pseudo camera of the crop (world → crop pixels).
        head: the template head placed so that its eyes project onto the detected eyes.
        detection: the face and eyes in photo pixels.
        region: the crop geometry (affines, polygon, validity).
        timings: seconds per stage.
    """

    source: str
    photo: np.ndarray = field(repr=False)
    crop: np.ndarray = field(repr=False)
    mask: np.ndarray = field(repr=False)
    orientation: torch.Tensor = field(repr=False)
    camera: Camera
    head: Head = field(repr=False)
    detection: FaceDetection
    region: BrowRegion = field(repr=False)
    timings: dict[str, float] = field(default_factory=dict)

    @property
    def polygon(self) -> np.ndarray:
        """``(4, 2)`` the brow region's corners in photo pixels."""
        return self.region.polygon

    def region_image(self, max_side: int = REGION_IMAGE_MAX_SIDE) -> np.ndarray:
        """The photo (uint8 BGR) with the region polygon (green), face box (blue) and eyes (red),
        shrunk (area interpolation) so that its longer side is at most ``max_side`` px."""
        h, w = self.photo.shape[:2]
        scale = min(1.0, max_side / max(h, w))  # output px per photo px
        photo = self.photo
        if scale < 1.0:
            photo = cv2.resize(photo, (max(1, round(w * scale)), max(1, round(h * scale))),
                               interpolation=cv2.INTER_AREA)
        if photo.dtype != np.uint8:  # float [0, 1] or uint16: to 8 bits (uint8 as it is)
            photo = np.clip(np.rint(as_float_image(photo) * 255.0), 0, 255).astype(np.uint8)
        img = cv2.cvtColor(photo, cv2.COLOR_GRAY2BGR) if photo.ndim == 2 else cv2.cvtColor(photo, cv2.COLOR_RGB2BGR)

        def px(p: np.ndarray) -> np.ndarray:  # photo px -> output px (pixel centres on integers)
            return (np.asarray(p, dtype=np.float64) + 0.5) * scale - 0.5

        thick = max(1, round(max(img.shape[:2]) / 400))
        shift = 4  # sub-pixel drawing: coordinates in 1/16 px
        poly = np.rint(px(self.polygon) * (1 << shift)).astype(np.int32)
        cv2.polylines(img, [poly], True, (0, 255, 0), thick, cv2.LINE_AA, shift)
        x, y, bw, bh = (v * scale for v in self.detection.face)  # box edges scale without the centre shift
        cv2.rectangle(img, (round(x), round(y)), (round(x + bw) - 1, round(y + bh) - 1), (255, 128, 0), thick)
        radius = max(2.0, 0.06 * self.detection.interocular * scale)
        for eye in self.detection.eyes:
            c = np.rint(px(eye) * (1 << shift)).astype(np.int32)
            cv2.circle(img, (int(c[0]), int(c[1])), int(radius * (1 << shift)), (0, 0, 255), thick, cv2.LINE_AA, shift)
        return img

    def to_json(self) -> dict:
        return {
            "source": self.source,
            "detection": self.detection.to_json(),
            "camera": self.camera.to_json(),
            "photo_to_crop": self.region.photo_to_crop.tolist(),
            "crop_to_photo": self.region.crop_to_photo.tolist(),
            "polygon": self.polygon.tolist(),
            "mask_fraction": float(self.mask.mean()),
            "mask_sides": list(mask_sides(self.mask, self.region.eyes_crop)),
            "timings_s": {k: round(v, 4) for k, v in self.timings.items()},
        }

    def save(self, out_dir: str | Path) -> dict[str, Path]:
        """Write ``crop.png``, ``mask.png``, ``orientation.png`` (hue = θ, value = mask),
        ``region.png`` (photo with region, face and eyes) and ``prepared.json`` into ``out_dir``.

        Each file is written to a temporary name and renamed into place, so a file is either
        complete or absent. Returns the written paths by name.
        """
        out_dir = Path(out_dir)
        out_dir.mkdir(parents=True, exist_ok=True)
        images = {
            "crop": np.clip(np.rint(self.crop * 255.0), 0, 255).astype(np.uint8),
            "mask": self.mask.astype(np.uint8) * 255,
            "orientation": orientation_to_bgr(self.orientation),
            "region": self.region_image(),
        }
        written = {}
        for name, img in images.items():
            path = out_dir / f"{name}.png"
            ok, buf = cv2.imencode(".png", img)
            if not ok:
                raise OSError(f"{path}: PNG encoding failed")
            with atomic_path(path) as tmp:
                tmp.write_bytes(buf.tobytes())
            written[name] = path
        written["json"] = out_dir / "prepared.json"
        write_json_atomic(written["json"], self.to_json())
        return written


class Preparation:
    """The configured preparation stages (see the module docstring).

    Args:
        detector, region, masker: stage objects (registry entries' instances).
        orientation: the orientation stage.
        config: the resolved ``{stage: {name, params}}`` they were built from.
    """

    def __init__(self, detector: Any, region: Any, masker: Any, orientation: OrientationMapper,
                 config: dict | None = None) -> None:
        self.detector, self.region, self.masker, self.orientation = detector, region, masker, orientation
        self.config = config or {}

    @classmethod
    def from_config(cls, cfg: Any = None) -> Preparation:
        """Build from ``{detector, region, mask, orientation}``, each ``{name, params}`` (missing stages,
        names or params take the defaults: haar, eye_similarity, darkness, gabor with 3 refinement passes).

        Raises:
            ConfigError: on an unknown stage key, a malformed node or bad parameters;
            RegistryError: on an unknown entry name.
        """
        if cfg is None:
            cfg = {}
        if OmegaConf.is_config(cfg):
            cfg = OmegaConf.to_container(cfg, resolve=True)
        if not isinstance(cfg, dict):
            raise ConfigError(f"prepare: expected a mapping of stages {list(STAGES)}, got {type(cfg).__name__}")
        unknown = sorted(set(cfg) - set(STAGES))
        if unknown:
            raise ConfigError(f"prepare: unknown stage(s) {unknown}; known: {list(STAGES)}")
        resolved = {}
        for stage in STAGES:
            node = cfg.get(stage) or {}
            if not isinstance(node, dict) or set(node) - {"name", "params"}:
                raise ConfigError(f"prepare.{stage} must be {{name, params}}, got {node!r}")
            params = config_mapping(node.get("params"), f"prepare.{stage}.params")
            resolved[stage] = {
                "name": node.get("name") or _DEFAULTS[stage]["name"],
                "params": params or (dict(_DEFAULTS[stage]["params"]) if not node.get("name") else {}),
            }
        detector = _build(FACE_DETECTORS, "detector", resolved["detector"])
        region = _build(BROW_REGIONS, "region", resolved["region"])
        masker = _build(BROW_MASKERS, "mask", resolved["mask"])
        orientation = OrientationMapper(resolved["orientation"]["name"], resolved["orientation"]["params"])
        return cls(detector, region, masker, orientation, resolved)

    def prepare(self, image: np.ndarray, source: str = "image") -> Prepared:
        """Run every stage on one portrait.

        Args:
            image: grey ``(H, W)`` or RGB ``(H, W, 3)`` (RGBA is composited over white), float in
                [0, 1] or uint8/uint16 (e.g. from :func:`~.image.load_image`). uint8/uint16 grey or RGB
                is not converted as a whole: each stage converts only the part it reads.
            source: the photo's name, used in every error message.

        Raises:
            DataError: ``no face found in <source>``, ``no eyes found in the face of <source>``,
                ``no eyebrow fibers visible in the brow region of <source>`` or a bad image.
        """
        photo = as_photo(image, source)
        timings = {}
        t0 = time.perf_counter()
        detection = self.detector(photo, source)
        t1 = time.perf_counter()
        region = self.region(photo, detection, source)
        t2 = time.perf_counter()
        brow = self.masker(region.crop, source, eyes=region.eyes_crop)
        mask = brow.mask & region.valid
        sides = mask_sides(mask, region.eyes_crop)
        if min(sides) < ONE_SIDED_MASK_FRACTION:
            found, missed = ("left", "right") if sides[0] > sides[1] else ("right", "left")
            warnings.warn(f"{source}: the eyebrow mask lies on the image-{found} side ({max(sides):.0%} of it); "
                          f"the image-{missed} brow was not found (glasses, hair or a shadow over it?): "
                          "check the mask (reconstruct's prepared/mask.png)", stacklevel=2)
        t3 = time.perf_counter()
        orientation = self.orientation(region.crop, mask)
        t4 = time.perf_counter()
        timings.update(detect=t1 - t0, region=t2 - t1, mask=t3 - t2, orientation=t4 - t3, total=t4 - t0)
        return Prepared(
            source=source, photo=photo, crop=region.crop, mask=mask, orientation=orientation,
            camera=region.camera, head=region.head, detection=detection, region=region, timings=timings,
        )

    __call__ = prepare


__all__ = ["ONE_SIDED_MASK_FRACTION", "STAGES", "Preparation", "Prepared", "load_prepare_config", "mask_sides"]
