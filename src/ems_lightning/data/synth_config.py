"""Configuration of the procedural dataset, validated with messages that name the key.

The generator keys live flat under ``data.`` in ``conf/data/synth*.yaml`` (so the
command line reads ``data.num_identities=K``). :meth:`SynthConfig.from_cfg`
reads them, checks every value, and :meth:`SynthConfig.config_hash` identifies
the dataset a config produces (the cache folder name and ``dataset.json``).
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
from dataclasses import dataclass, fields
from typing import Any

from ..errors import ConfigError, did_you_mean

GENERATOR_VERSION = 3
"""Bumped whenever the generator's output for a given config changes.

For a version 4: the fiber growth (``data.brows``) keeps fibers above the skin with the closest-point
query of version 3 (``SurfaceSamples.closest(..., sample_faces=8)``), which overestimates a few heights
near face edges (3 of 2,499 fibers of a 3-identity set moved, by at most 7.7e-4, when the exact query
replaced it). It is kept so that cached datasets, the bundled weights and the committed results stay
those of this version; the next change that bumps the version should drop ``sample_faces`` there."""


@dataclass(frozen=True)
class SynthConfig:
    """Generator settings (world units: face width 2; angles in degrees; sizes in pixels)."""

    seed: int = 0
    num_identities: int = 60
    val_identities: int = 4
    test_identities: int = 6
    flip: bool = True
    views_per_model: int = 3
    image_width: int = 384
    image_height: int = 160
    camera_radius: float = 4.0
    azimuth_range_deg: float = 10.0
    polar_range_deg: float = 15.0
    view_half_width: float = 1.05
    """Half of the world width covered by the image at the eyebrow centre."""
    mean_fibers: float = 973.6
    """Mean fibers per model (the paper: 389,447 over 400 models)."""
    between_brows_prob: float = 0.35
    head_samples: int = 50_000
    min_clearance: float = 0.0008
    """Lowest height of a non-root fiber point above the skin."""
    fiber_width_px: float = 0.6
    """Fiber width in the photo at 384 px image width (scaled with the width)."""

    # ------------------------------------------------------------------ build
    @classmethod
    def from_cfg(cls, cfg: Any, prefix: str = "data", strict: bool = False) -> SynthConfig:
        """Read the generator keys of a config node (``DictConfig`` or dict). The others are ignored (the
        ``data`` node also holds the loader's settings), or with ``strict`` refused: a node of generator
        keys only, where any other key is a typo.

        Raises:
            ConfigError: a value of the wrong type or range, or with ``strict`` an unknown key
                (``"<prefix>.<key>: not a dataset setting; did you mean ...?"``).
        """
        if strict and cfg is not None:
            known = [f.name for f in fields(cls)]
            unknown = sorted(str(k) for k in cfg if k not in known)
            if unknown:
                raise ConfigError(f"{prefix}.{unknown[0]}: not a dataset setting{did_you_mean(unknown[0], known)}")
        values = {}
        for f in fields(cls):
            if cfg is not None and f.name in cfg:
                values[f.name] = _coerce(cfg[f.name], f.type, f"{prefix}.{f.name}")
        config = cls(**values)
        config.validate(prefix)
        return config

    def validate(self, prefix: str = "data") -> None:
        def need(ok: bool, key: str, rule: str) -> None:
            if not ok:
                raise ConfigError(f"{prefix}.{key} must be {rule}, got {getattr(self, key)!r}")

        for f in dataclasses.fields(self):  # inf passes "> 1.5" and would break the cameras much later
            value = getattr(self, f.name)
            if isinstance(value, float):
                need(math.isfinite(value), f.name, "a finite number")
        need(self.seed >= 0, "seed", ">= 0")
        need(self.num_identities >= 1, "num_identities", ">= 1")
        need(self.val_identities >= 0, "val_identities", ">= 0")
        need(self.test_identities >= 0, "test_identities", ">= 0")
        need(
            self.val_identities + self.test_identities < self.num_identities,
            "num_identities",
            f"> val_identities + test_identities ({self.val_identities + self.test_identities})",
        )
        need(self.views_per_model >= 1, "views_per_model", ">= 1")
        need(self.image_width >= 16, "image_width", ">= 16")
        need(self.image_height >= 16, "image_height", ">= 16")
        need(self.camera_radius > 1.5, "camera_radius", "> 1.5 (outside the head)")
        need(0 <= self.azimuth_range_deg <= 60, "azimuth_range_deg", "in [0, 60]")
        need(0 <= self.polar_range_deg <= 60, "polar_range_deg", "in [0, 60]")
        need(self.view_half_width > 0, "view_half_width", "> 0")
        need(self.mean_fibers >= 10, "mean_fibers", ">= 10")
        need(0.0 <= self.between_brows_prob <= 1.0, "between_brows_prob", "in [0, 1]")
        need(self.head_samples >= 1000, "head_samples", ">= 1000")
        need(0 < self.min_clearance < 0.05, "min_clearance", "in (0, 0.05)")
        need(self.fiber_width_px > 0, "fiber_width_px", "> 0")

    # ---------------------------------------------------------------- derived
    @property
    def focal(self) -> float:
        """Focal length (px) so that ``view_half_width`` spans half the image at the eyebrow."""
        return self.image_width * self.camera_radius / (2.0 * self.view_half_width)

    def to_json(self) -> dict:
        return dataclasses.asdict(self)

    def config_hash(self) -> str:
        """SHA-256 of the canonical config plus :data:`GENERATOR_VERSION`."""
        blob = json.dumps({"generator_version": GENERATOR_VERSION, **self.to_json()}, sort_keys=True)
        return hashlib.sha256(blob.encode()).hexdigest()


def _coerce(value: Any, type_name: Any, key: str) -> Any:
    type_name = type_name if isinstance(type_name, str) else getattr(type_name, "__name__", str(type_name))
    try:
        if type_name == "bool":
            if isinstance(value, bool):
                return value
            raise ValueError
        if type_name == "int":
            if isinstance(value, bool) or float(value) != int(float(value)):
                raise ValueError
            return int(value)
        if type_name == "float":
            if isinstance(value, bool):
                raise ValueError
            return float(value)
    except (TypeError, ValueError):
        raise ConfigError(f"{key} must be of type {type_name}, got {value!r}") from None
    return value
