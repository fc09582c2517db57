"""``evaluate stage=full``: the whole pipeline (roots → orientation → ending) against the ground truth.

Per view, :class:`~ems_lightning.pipeline.EyebrowPipeline` grows an eyebrow from the view alone
(the ground-truth fibers reach only oracle stages and the ``random`` strategy's ``gt`` count).
Row keys:

* ``iou``: :func:`ems_lightning.metrics.eyebrow_iou` of the reconstruction and the ground truth;
* ``fdo``: FDO with nearest fibers by root distance, both sets resampled to 20 points, per-point
  mean (as in ``stage=orientation``);
* ``dcd@φ`` / ``nde@φ``: the grown roots against the ground-truth roots;
* ``ori_l2``: the orienter on the ground-truth segment midpoints;
* ``num_fibers``, ``num_stopped_nonfinite`` and ``seconds`` (the pipeline's time for the view).

MLE needs fibers paired with the ground truth, which predicted roots are not: see
``stage=length``. The first ``render_views`` views are also rendered beside their ground truth
from three viewpoints into ``renders/<model>_<view>.png`` (and TensorBoard ``renders/``).
"""

from __future__ import annotations

from pathlib import Path

import torch

from ..geometry.fibers import PaddedFibers
from ..metrics import eyebrow_iou, orientation_l2, root_metrics
from ..modules.oripredictor import fiber_segment_midpoints
from ..pipeline import EyebrowPipeline
from ..strategies.orienters import OrientationView
from . import roots as roots_stage
from .length import iou_settings
from .orientation import resampled_fdo
from .render import render_comparison
from .views import EvalView


def metric_keys(cfg) -> list[str]:
    """The keys of ``metrics.json`` this stage averages over the views (the stage interface of ``evaluate``)."""
    return ["iou", "fdo", *roots_stage.metric_keys(cfg), "ori_l2"]


def build(cfg, datamodule):
    """What :func:`evaluate_view` needs, built once from the evaluate config (fitted on the training split)."""
    from ..data.dataset import EyebrowViews

    pipe = EyebrowPipeline.from_config(cfg.pipeline, cfg.synthesis)
    pipe.fit(EyebrowViews(datamodule.dataset_dir, datamodule.splits["train"], load_photo=False))
    return {"pipeline": pipe, "rendered": 0, "writer": None}


def evaluate_view(built, view: EvalView, cfg) -> dict:
    """One test view's row of ``per_view.csv``: the :func:`metric_keys` and the stage's extra columns."""
    pipe: EyebrowPipeline = built["pipeline"]
    fibers = view.item["fibers"].double()
    eyebrow = pipe.reconstruct(view.orientation, view.camera, view.head, gt_fibers=fibers)
    grown = eyebrow.fibers
    row = {
        "num_fibers": len(grown),
        "num_stopped_nonfinite": eyebrow.info["num_stopped_nonfinite"],
        "seconds": eyebrow.info["seconds"],
        "count_source": eyebrow.info.get("count_source", ""),
    }
    if "integral_count" in eyebrow.info:  # the density strategies: the count their map integrates to
        row["integral_count"] = eyebrow.info["integral_count"]
    gt = PaddedFibers.full(fibers)
    row["iou"] = eyebrow_iou(grown.points, fibers, pred_counts=grown.counts, **iou_settings(cfg.get("iou")))
    if len(grown):
        row["fdo"] = resampled_fdo(grown.points, grown.counts, fibers)
        row.update(root_metrics(grown.points[:, 0].numpy(), fibers[:, 0].numpy(), [float(r) for r in cfg.radii]))
    field = pipe.orienter.bind(OrientationView(view.orientation, view.camera, view.head, gt_fibers=fibers))
    points, dirs, valid = fiber_segment_midpoints(fibers[None], torch.ones(1, len(fibers), dtype=torch.bool))
    row["ori_l2"] = orientation_l2(field(points[valid].float()).double(), dirs[valid])
    if built["rendered"] < int(cfg.get("render_views", 3)):
        from hydra.core.hydra_config import HydraConfig

        out = Path(HydraConfig.get().runtime.output_dir)
        name = f"{view.item['model']}_{view.item['view']}"
        sheet = render_comparison(grown, gt, out / "renders" / f"{name}.png")
        if built["writer"] is None:
            from torch.utils.tensorboard import SummaryWriter

            built["writer"] = SummaryWriter(str(out / "tensorboard"))
        built["writer"].add_image(f"renders/{name}", torch.from_numpy(sheet).permute(2, 0, 1), 0)
        built["writer"].flush()
        built["rendered"] += 1
    return row
