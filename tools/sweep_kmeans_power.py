"""Which K-Means weighting places the RootFinder's roots best? A sweep of ``weight_power``.

The ``density`` / ``density_count`` strategies place their roots as K-Means centres of the responding
pixels, each weighted by ``density ** weight_power`` (see :mod:`ems_lightning.strategies.root_extraction`).
For every power this runs the whole pipeline (the configured roots strategy, orienter and ender) on the
first ``--views`` views of a split and prints the mean IoU and the root metrics (DCD / NDE at
φ = 0.04, 0.02, 0.01) against the ground truth. Run it on the validation split: the test split is for
the tables.

Usage:
    .venv/bin/python tools/sweep_kmeans_power.py [--views 12] [--split val] [--powers 0,1,1.5,2,2.5,3] \
        ckpt.rootfinder=R ckpt.oripredictor=O ckpt.fiberender=F [OVERRIDE ...]

OVERRIDE: Hydra overrides of the evaluate config (default pipeline: ``density_count`` roots,
``learned`` orienter, ``rnn`` ender).
"""

from __future__ import annotations

import sys
import warnings

import numpy as np
import torch

from ems_lightning.data.dataset import EyebrowViews
from ems_lightning.evaluation.views import (
    comma_floats,
    evaluate_config_and_data,
    iter_views,
    run_tool,
    view_tool_parser,
)
from ems_lightning.metrics import DEFAULT_RADII as RADII
from ems_lightning.metrics import eyebrow_iou, root_metrics
from ems_lightning.pipeline import EyebrowPipeline


def main() -> None:
    parser = view_tool_parser(__doc__.splitlines()[0])
    parser.add_argument("--powers", type=comma_floats, default=[0.0, 1.0, 1.5, 2.0, 2.5, 3.0],
                        help="comma-separated weight powers")
    args = parser.parse_args()
    warnings.simplefilter("ignore", RuntimeWarning)
    cfg, dm = evaluate_config_and_data(["pipeline/roots=density_count", *args.overrides])
    pipe = EyebrowPipeline.from_config(cfg.pipeline, cfg.synthesis)
    pipe.fit(EyebrowViews(dm.dataset_dir, dm.splits["train"], load_photo=False))
    if not hasattr(pipe.roots, "weight_power"):
        parser.error(f"pipeline/roots={cfg.pipeline.roots.name} has no weight_power (use density or density_count)")
    views = list(iter_views(dm, args.split, args.views))
    keys = [f"{m}@{r}" for r in RADII for m in ("dcd", "nde")]
    print(f"{len(views)} {args.split} views, roots={cfg.pipeline.roots.name}, ender={cfg.pipeline.ender.name}")
    print("| weight_power | iou | " + " | ".join(keys) + " | roots/view |")
    print("|---" * (len(keys) + 3) + "|")
    for power in args.powers:
        pipe.roots.weight_power = float(power)
        rows = []
        for view in views:
            gt = view.item["fibers"].double()
            with torch.no_grad():
                grown = pipe.reconstruct(view.orientation, view.camera, view.head, gt_fibers=gt).fibers
            row = {"iou": eyebrow_iou(grown.points, gt, pred_counts=grown.counts), "n": len(grown)}
            row.update(root_metrics(grown.points[:, 0].numpy(), gt[:, 0].numpy(), list(RADII)))
            rows.append(row)
        mean = {k: float(np.mean([r[k] for r in rows])) for k in rows[0]}
        cells = " | ".join(f"{mean[k]:.4g}" for k in keys)
        print(f"| {power:g} | {mean['iou']:.4f} | {cells} | {mean['n']:.0f} |", flush=True)


if __name__ == "__main__":
    sys.exit(run_tool(main, "sweep_kmeans_power"))
