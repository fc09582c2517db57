"""``evaluate stage=roots``: a root strategy against the ground-truth roots (paper Table "roots").

Per view: the strategy's 3D roots against the first point of every ground-truth fiber, the
paper's bidirectional NDE and DCD at each radius φ (:func:`ems_lightning.metrics.root_metrics`).
"""

from __future__ import annotations

import time
import warnings

from ..metrics import root_metrics
from ..pipeline import build_stage
from ..strategies.roots import RootView
from .views import EvalView, fit_on_training_split


def metric_keys(cfg) -> list[str]:
    return [k for r in cfg.radii for k in (f"dcd@{float(r):g}", f"nde@{float(r):g}")]


def build(cfg, datamodule):
    strategy = build_stage("roots", cfg.pipeline.roots)
    fit_on_training_split(strategy, datamodule)
    return strategy


def evaluate_view(strategy, view: EvalView, cfg) -> dict:
    item = view.item
    gt = item["fibers"][:, 0].double().numpy()
    start = time.perf_counter()
    result = strategy(RootView(view.orientation, view.camera, view.head, gt_count=len(gt)))
    row = {
        "num_roots": len(result.points),
        "num_gt_roots": len(gt),
        "seconds": time.perf_counter() - start,
        "count_source": result.info.get("count_source", ""),
    }
    if len(result.points):
        row.update(root_metrics(result.points, gt, [float(r) for r in cfg.radii]))
    else:
        warnings.warn(f"{item['model']} view {item['view']}: no roots predicted", RuntimeWarning, stacklevel=1)
    return row
