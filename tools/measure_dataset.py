"""Dataset statistics against the paper: fibers per model, length levels, Gabor orientation error.

Usage: python tools/measure_dataset.py [--root DIR] [--identities K] [--seed S]

Without --root it generates (or reuses from the cache) the default dataset of ``conf/data/synth.yaml``
with the given size, then prints: fibers per model, mean length, the total-variation distance of
the length-level histogram to the paper's supplementary table, the share of visible roots, the
nearest-neighbour distance between the projected roots of a view (pixels), and the median angular
error of the default Gabor filter (photo -> orientation) on fiber pixels of every view.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path

import numpy as np
import torch
from scipy.spatial import cKDTree

from ems_lightning.data.datamodule import EyebrowDataModule
from ems_lightning.data.dataset import EyebrowViews, collate_views
from ems_lightning.data.gabor import GaborOrientationFilter, angular_error_deg
from ems_lightning.data.lengths import PAPER_LEVEL_SHARES
from ems_lightning.data.synth_config import SynthConfig
from ems_lightning.evaluation.views import run_tool
from ems_lightning.tasks.synth import dataset_statistics


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--root", type=Path, default=None)
    parser.add_argument("--identities", type=int, default=SynthConfig.num_identities)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    root = args.root
    if root is None:
        cache = Path(os.environ.get("EMS_LIGHTNING_CACHE", Path.home() / ".cache" / "ems_lightning")) / "datasets"
        synth = SynthConfig(seed=args.seed, num_identities=args.identities)
        dm = EyebrowDataModule(synth=synth, cache_dir=str(cache))
        dm.prepare_data()
        root = dm.dataset_dir
    index = json.loads((root / "dataset.json").read_text())
    stats = dataset_statistics(root, index)
    gabor = GaborOrientationFilter()
    errors, visible, spacing = [], [], []
    for split in index["splits"]:
        ds = EyebrowViews(root, split, load_photo=True)
        for start in range(0, len(ds), 16):
            batch = collate_views([ds[i] for i in range(start, min(start + 16, len(ds)))])
            with torch.no_grad():
                theta = gabor(batch["photo"]).theta[:, 0]
            fiber = batch["orientation"][:, 0] > 0.5
            rendered = torch.remainder(torch.atan2(batch["orientation"][:, 2], batch["orientation"][:, 1]) / 2, np.pi)
            errors.append(angular_error_deg(theta[fiber], rendered[fiber]).numpy())
            vis = batch["roots2d"][..., 2][batch["root_valid"]]
            visible.append(vis.numpy())
            height, width = batch["orientation"].shape[-2:]
            for roots, valid in zip(batch["roots2d"].numpy(), batch["root_valid"].numpy(), strict=True):
                xy = roots[valid, :2]
                xy = xy[(xy >= 0).all(1) & (xy[:, 0] < width) & (xy[:, 1] < height)]
                if len(xy) > 1:
                    spacing.append(cKDTree(xy).query(xy, k=2)[0][:, 1])
    errors = np.concatenate(errors)
    print(f"dataset {root}: {stats['num_models']} models, {stats['num_views']} views")
    print(f"fibers per model: mean {stats['fibers_per_model']:.1f} (paper 973.6), "
          f"min {stats['fibers_min']}, max {stats['fibers_max']}")
    print(f"mean fiber length: {stats['mean_length']:.4f} (paper 0.0714)")
    print("length-level shares (1..11, >=12):", " ".join(f"{100 * s:.2f}" for s in stats["length_shares"]))
    print("paper                            :", " ".join(f"{100 * s:.2f}" for s in PAPER_LEVEL_SHARES))
    print(f"length-level total-variation distance to the paper: {stats['length_tv']:.4f}")
    print(f"visible roots: {100 * np.concatenate(visible).mean():.1f}%")
    spacing = np.concatenate(spacing)
    print(f"nearest-neighbour distance between a view's projected roots: median {np.median(spacing):.2f} px, "
          f"mean {spacing.mean():.2f} px, 10th percentile {np.quantile(spacing, 0.1):.2f} px")
    print(f"Gabor (default filter, photo) vs rendered orientation on fiber pixels: median {np.median(errors):.2f} deg, "
          f"mean {errors.mean():.2f} deg over {len(errors)} pixels")


if __name__ == "__main__":
    sys.exit(run_tool(main, "measure_dataset"))
