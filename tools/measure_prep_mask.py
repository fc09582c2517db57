"""IoU of the preparation's mask stage against the rendered fiber masks of the synthetic dataset.

Usage: python tools/measure_prep_mask.py [--split test] [--config default] [--set key=value ...]
                                         [--limit N] [--no-eyes] [--root DIR]

Runs the configured ``brow_maskers`` entry (``conf/prepare/<config>.yaml``, ``mask`` node; ``--set``
overrides its params, values parsed as YAML) on every ``photo.png`` of one split of the default
dataset (``conf/data/synth.yaml``; generated into the cache on first use, see
``EyebrowDataModule.prepare_data``) and compares it with the view's ``mask.png``. The synthetic
views are (nearly) canonical crops already, so the masker gets the template eyes' canonical pixels
for its eye exclusion (``--no-eyes``: none). A view whose mask is rejected ("no eyebrow fibers
visible") counts as IoU 0. Prints mean / median / 10th percentile IoU, and the time per view.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

import numpy as np
import yaml

from ems_lightning.data.datamodule import EyebrowDataModule
from ems_lightning.data.dataset import EyebrowViews
from ems_lightning.errors import DataError
from ems_lightning.evaluation.views import run_tool
from ems_lightning.geometry.camera import project
from ems_lightning.prepare import load_prepare_config
from ems_lightning.prepare.region import EyeSimilarityRegion, template_eye_points
from ems_lightning.registry import BROW_MASKERS


def _default_root() -> Path:
    cache = Path(os.environ.get("EMS_LIGHTNING_CACHE", Path.home() / ".cache" / "ems_lightning")) / "datasets"
    dm = EyebrowDataModule(cache_dir=str(cache))
    dm.prepare_data()
    return dm.dataset_dir


def measure(root: Path, split: str, mask_cfg: dict, eyes: bool = True, limit: int | None = None) -> dict:
    """Per-view IoU of the mask stage on one split; returns ``{"iou": (N,), "rejected": int, "seconds": float}``."""
    masker = BROW_MASKERS.get(mask_cfg["name"])(**mask_cfg.get("params", {}))
    ds = EyebrowViews(root, split, load_photo=True)
    n = len(ds) if limit is None else min(limit, len(ds))
    ious, rejected, seconds = np.zeros(n), 0, 0.0
    canon_eyes = None
    for i in range(n):
        item = ds[i]
        photo = item["photo"][0].numpy()
        truth = item["mask"][0].numpy() > 0.5
        if eyes and canon_eyes is None:
            h, w = photo.shape
            camera = EyeSimilarityRegion(crop_width=w, crop_height=h).camera()
            canon_eyes = project(template_eye_points(), camera.P)[0]  # (2, 2) crop pixels of the template eyes
        t0 = time.perf_counter()
        try:
            pred = masker(photo, f"{split}/{item['model']}/{item['view']}", eyes=canon_eyes).mask
        except DataError:
            rejected += 1
            seconds += time.perf_counter() - t0
            continue
        seconds += time.perf_counter() - t0
        union = np.logical_or(pred, truth).sum()
        ious[i] = np.logical_and(pred, truth).sum() / union if union else 1.0
    return {"iou": ious, "rejected": rejected, "seconds": seconds / max(n, 1)}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--split", default="test")
    parser.add_argument("--config", default="default", help="conf/prepare/<name>.yaml")
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="override a mask param")
    parser.add_argument("--limit", type=int, default=None, help="first N views only")
    parser.add_argument("--no-eyes", action="store_true", help="no eye exclusion")
    parser.add_argument("--root", type=Path, default=None, help="dataset folder (default: the cached default dataset)")
    args = parser.parse_args()
    mask_cfg = load_prepare_config(args.config)["mask"]
    mask_cfg.setdefault("params", {})
    for item in args.set:
        key, _, value = item.partition("=")
        mask_cfg["params"][key] = yaml.safe_load(value)
    root = args.root or _default_root()
    res = measure(root, args.split, mask_cfg, eyes=not args.no_eyes, limit=args.limit)
    iou = res["iou"]
    print(f"dataset {root}, split {args.split}: {len(iou)} views, mask {mask_cfg['name']} {mask_cfg['params']}")
    print(f"mask IoU vs rendered: mean {iou.mean():.4f}, median {np.median(iou):.4f}, "
          f"p10 {np.percentile(iou, 10):.4f}, min {iou.min():.4f}; rejected {res['rejected']}; "
          f"{1000 * res['seconds']:.1f} ms/view")


if __name__ == "__main__":
    sys.exit(run_tool(main, "measure_prep_mask"))
