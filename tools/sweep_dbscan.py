"""How many roots does the paper's DBSCAN count find? A sweep over its settings.

For the first ``--views`` views of a split, runs :func:`extract_roots_2d` with ``count="dbscan"``
over a grid of responding-pixel thresholds, ``eps`` and ``min_samples`` on (a) the ground-truth
density (the best a RootFinder could predict) and, with ``--checkpoint``, (b) a RootFinder's
predicted density (mask-gated as the ``density`` strategy does). Prints, per setting, the median
ratio of the DBSCAN count to the number of ground-truth roots in view, next to the ratio the
density integral gives (``density_count``).

Usage:
    .venv/bin/python tools/sweep_dbscan.py [--views 6] [--split val] [--checkpoint PATH] [OVERRIDE ...]

OVERRIDE: Hydra overrides of the dataset, e.g. ``data=synth_paper data.num_identities=3
data.val_identities=1 data.test_identities=1`` (the paper's 1500x600 resolution, 3 identities).
"""

from __future__ import annotations

import argparse
import itertools
import statistics
import sys
import warnings

import numpy as np
import torch

from ems_lightning.data.dataset import EyebrowViews
from ems_lightning.evaluation.views import evaluate_config_and_data, run_tool
from ems_lightning.modules.checkpoints import load_module_checkpoint
from ems_lightning.strategies.root_extraction import count_from_integral, dbscan_count, responding_pixels
from ems_lightning.strategies.roots import mask_gate

THRESHOLDS = (0.005, 0.01, 0.05, 0.1, 0.2, 0.3, 0.5)
EPS = (1.0, 1.5, 2.0)
MIN_SAMPLES = (1, 2, 4)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--views", type=int, default=6)
    parser.add_argument("--split", default="val")
    parser.add_argument("--checkpoint", default=None)
    parser.add_argument("overrides", nargs="*", help="Hydra overrides of the evaluate config (data=...)")
    args = parser.parse_args()
    warnings.simplefilter("ignore", RuntimeWarning)
    _, dm = evaluate_config_and_data(args.overrides)
    views = EyebrowViews(dm.dataset_dir, args.split, load_photo=False, density=dm.density)  # the training target
    module = load_module_checkpoint(args.checkpoint, "rootfinder") if args.checkpoint else None
    maps = {"ground truth": []}
    if module is not None:
        maps["predicted"] = []
    truths = []
    for i in range(min(args.views, len(views))):
        item = views[i]
        truths.append(float(item["density"].sum()))
        maps["ground truth"].append(item["density"][0].numpy())
        if module is not None:
            with torch.no_grad():
                pred = module.predict_density(item["orientation"][None])[0, 0].numpy()
            maps["predicted"].append(mask_gate(pred, item["mask"][0].numpy() > 0.5, 2))
    for name, dens in maps.items():
        integral = statistics.median(count_from_integral(d) / t for d, t in zip(dens, truths, strict=True))
        print(f"== {name} density: integral count / truth = {integral:.3f} (median of {len(dens)} views)")
        best = []
        for th, eps, ms in itertools.product(THRESHOLDS, EPS, MIN_SAMPLES):
            ratios = [dbscan_count(responding_pixels(d, th)[0], eps, ms) / t for d, t in zip(dens, truths, strict=True)]
            best.append((statistics.median(ratios), th, eps, ms))
        for ratio, th, eps, ms in sorted(best, key=lambda r: abs(np.log(max(r[0], 1e-6))))[:8]:
            print(f"   threshold={th:<6g} eps={eps:<4g} min_samples={ms}: DBSCAN count / truth = {ratio:.3f}")


if __name__ == "__main__":
    sys.exit(run_tool(main, "sweep_dbscan"))
