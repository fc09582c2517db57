"""A preview sheet of a dataset: orientation, photo, roots over the mask, density, per model."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import torch

from ..errors import DataError
from ..geometry.camera import nearest_pixels
from ..utils.atomic import atomic_path
from .dataset import EyebrowViews


def _to_rgb(img: np.ndarray) -> np.ndarray:
    return np.repeat(img[..., None], 3, -1) if img.ndim == 2 else img


# The pixels of a filled radius-1 disc around a centre (what ``cv2.circle(img, c, 1, colour, -1)`` paints).
_DISC_OFFSETS = torch.tensor([[0.0, 0.0], [1.0, 0.0], [-1.0, 0.0], [0.0, 1.0], [0.0, -1.0]], dtype=torch.float64)
_VISIBLE_COLOUR, _HIDDEN_COLOUR = (0, 255, 0), (255, 60, 60)


def draw_roots(image: np.ndarray, roots2d: torch.Tensor) -> np.ndarray:
    """A copy of the RGB ``image (H, W, 3)`` with 2D roots painted in.

    ``roots2d (n, 3)`` holds ``u, v`` in pixels (u right, v down, pixel centres on integers) and a
    visibility flag. Each root is a radius-1 disc centred on its nearest pixel: green when visible,
    red when hidden; visible roots are painted over hidden ones. Discs are clipped at the border.
    """
    h, w = image.shape[:2]
    image = image.copy()  # C-contiguous, so the reshape below is a view
    flat = image.reshape(h * w, 3)
    visible = roots2d[:, 2] > 0.5
    for keep, colour in ((~visible, _HIDDEN_COLOUR), (visible, _VISIBLE_COLOUR)):
        centres = roots2d[keep, :2].double().round()
        index, _ = nearest_pixels((centres[:, None, :] + _DISC_OFFSETS).reshape(-1, 2), w, h)
        flat[index.numpy()] = colour
    return image


def write_preview(root: str | Path, out: str | Path, models: int = 3) -> Path:
    """Write a PNG sheet with one row per model (view 0) and return its path."""
    ds = EyebrowViews(root, "train" if EyebrowViews(root, "train").items else "test", load_photo=True)
    rows, seen = [], set()
    for i, (model, _) in enumerate(ds.items):
        if model in seen or len(rows) >= models:
            continue
        seen.add(model)
        item = ds[i]
        o = item["orientation"].numpy()
        orient = np.stack([o[0], (o[1] + 1) / 2, (o[2] + 1) / 2], -1) * 255
        photo = _to_rgb(item["photo"][0].numpy() * 255)
        roots = draw_roots(_to_rgb(item["mask"][0].numpy() * 90), item["roots2d"])
        dens = item["density"][0].numpy()
        dens = _to_rgb(dens / max(float(dens.max()), 1e-9) * 255)
        rows.append(np.concatenate([orient, photo, roots, dens], 1))
    sheet = np.clip(np.concatenate(rows, 0), 0, 255).astype(np.uint8)
    with atomic_path(out) as tmp:
        if not cv2.imwrite(str(tmp), sheet[..., ::-1]):
            raise DataError(f"{out}: cannot write the preview image")
    return Path(out)
