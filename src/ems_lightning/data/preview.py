"""A preview sheet of a dataset: orientation, photo, roots over the mask, density, per model."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from ..errors import DataError
from ..utils.atomic import atomic_path
from .dataset import EyebrowViews


def _to_rgb(img: np.ndarray) -> np.ndarray:
    return np.repeat(img[..., None], 3, -1) if img.ndim == 2 else img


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
        roots = _to_rgb(item["mask"][0].numpy() * 90).copy()
        for u, v, vis in item["roots2d"].numpy():
            cv2.circle(roots, (int(round(u)), int(round(v))), 1, (0, 255, 0) if vis else (255, 60, 60), -1)
        dens = item["density"][0].numpy()
        dens = _to_rgb(dens / max(float(dens.max()), 1e-9) * 255)
        rows.append(np.concatenate([orient, photo, roots, dens], 1))
    sheet = np.clip(np.concatenate(rows, 0), 0, 255).astype(np.uint8)
    with atomic_path(out) as tmp:
        if not cv2.imwrite(str(tmp), sheet[..., ::-1]):
            raise DataError(f"{out}: cannot write the preview image")
    return Path(out)
