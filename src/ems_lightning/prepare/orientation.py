"""The model's orientation input from a canonical crop: ``(3, H, W)`` = [m, cos 2θ·m, sin 2θ·m].

The same construction as :meth:`~ems_lightning.data.datamodule.EyebrowDataModule.orientation_from_photo`
(``orientation_source=gabor``): θ from an ``ORIENTATION_FILTERS`` entry (default ``gabor``, with
``refine_passes: 3`` — the paper's three refinement passes) run on the grey crop in [0, 1], masked
by the fiber mask ``m``. θ is undirected, measured from +u toward +v (v down), in [0, π).
"""

from __future__ import annotations

from typing import Any

import cv2
import numpy as np
import torch

from ..errors import ConfigError, EMSUserError
from ..registry import ORIENTATION_FILTERS


class OrientationMapper:
    """Builds the ``(3, H, W)`` orientation map with a registered orientation filter.

    Args:
        name: ``ORIENTATION_FILTERS`` entry.
        params: its constructor keywords; for ``gabor`` ``refine_passes`` defaults to 3.
        device: torch device the filter runs on.
    """

    def __init__(self, name: str = "gabor", params: dict[str, Any] | None = None, device: str = "cpu") -> None:
        params = dict(params or {})
        if name == "gabor":
            params.setdefault("refine_passes", 3)
        cls = ORIENTATION_FILTERS.get(name)
        try:
            self.filter = cls(**params)
        except EMSUserError:  # the filter's own check names its key already
            raise
        except (TypeError, ValueError) as err:  # an unknown key, or a value of the wrong type
            raise ConfigError(f"prepare.orientation.params: {err}") from None
        self.device = torch.device(device)
        self.filter = self.filter.to(self.device).eval()
        self.name, self.params = name, params

    def theta(self, crop: np.ndarray) -> np.ndarray:
        """Orientation ``(H, W)`` float32 in [0, π) of a grey crop ``(H, W)`` in [0, 1]."""
        grey = torch.as_tensor(np.ascontiguousarray(crop, dtype=np.float32), device=self.device)[None, None]
        with torch.no_grad():
            field = self.filter(grey)
        return field.theta[0, 0].cpu().numpy()

    def __call__(self, crop: np.ndarray, mask: np.ndarray) -> torch.Tensor:
        """``(3, H, W)`` float32 tensor ``[m, cos 2θ·m, sin 2θ·m]`` (CPU) for ``crop`` and ``mask (H, W)``."""
        theta = torch.from_numpy(self.theta(crop))
        m = torch.from_numpy(np.asarray(mask, dtype=np.float32))
        return torch.stack([m, torch.cos(2.0 * theta) * m, torch.sin(2.0 * theta) * m]).float()


def orientation_to_bgr(orientation: torch.Tensor | np.ndarray) -> np.ndarray:
    """Visualise a ``(3, H, W)`` orientation map: hue = θ (0..180°), value = mask; ``(H, W, 3)`` uint8 BGR.

    θ = ½·atan2(sin 2θ, cos 2θ) in [0, π); OpenCV's 8-bit hue runs over [0, 180), i.e. one hue
    degree per degree of θ, so θ and θ + π share a colour.
    """
    o = orientation.detach().cpu().numpy() if isinstance(orientation, torch.Tensor) else np.asarray(orientation)
    theta = np.degrees(np.remainder(0.5 * np.arctan2(o[2], o[1]), np.pi))
    hsv = np.stack(
        [np.rint(theta) % 180, np.full_like(theta, 255.0), np.clip(np.rint(o[0] * 255.0), 0, 255)], -1
    ).astype(np.uint8)
    return cv2.cvtColor(hsv, cv2.COLOR_HSV2BGR)


__all__ = ["OrientationMapper", "orientation_to_bgr"]
