"""``evaluate stage=length``: an ender's fiber lengths (paper Table "determination of fiber length").

Per view, every ground-truth root grows a fiber with the orienter ``pipeline/orienter`` (the
paper: OriPredictor, ``learned``) and the ender ``pipeline/ender`` by the paper's algorithm
(:func:`ems_lightning.synthesis.grow`). The ender sees the context
``{"orientation", "camera", "head", "gt_fibers", "gt_steps"}``. Row keys:

* ``mle``: the paper's MLE, ``s̄·|l − l*|`` averaged over the fibers of the view, ``l`` the grown
  and ``l*`` the ground-truth length level (fiber ``i`` ↔ root ``i``), **×10⁻² as the paper prints
  it** (``mle = 100 · mean s̄·|l − l*|``; :func:`ems_lightning.metrics.mle`);
* ``iou``: :func:`ems_lightning.metrics.eyebrow_iou` of the grown and ground-truth eyebrows;
* ``fdo``: as in ``stage=orientation`` (both sets resampled to 20 points, per-point mean);
* ``mean_level``: the mean grown length level, ``num_stopped_nonfinite``: fibers stopped by a
  non-finite direction.

Over the split, ``mle`` and ``mean_level`` are pooled over all fibers (``POOLED_KEYS``), as the
paper's formula divides by the total number of fibers; ``iou`` and ``fdo`` are means over views.
"""

from __future__ import annotations

import time

import torch

from ..errors import ConfigError
from ..geometry.fibers import fiber_lengths, length_levels
from ..metrics import eyebrow_iou, mle, steps_from_counts
from ..pipeline import build_stage
from ..strategies.orienters import OrientationView
from ..synthesis import grow
from . import orientation
from .views import EvalView, fit_on_training_split

IOU_KEYS = ("grid_spacing", "kernel_radius", "particle_radius")
"""The ``iou`` config node: :func:`~ems_lightning.metrics.eyebrow_iou`'s grid and particle sizes (world units)."""


def iou_settings(node) -> dict[str, float]:
    """The evaluate config's ``iou`` node as :func:`~ems_lightning.metrics.eyebrow_iou` kwargs (missing = its defaults).

    Raises:
        ConfigError: not a mapping, an unknown key, or a value that is not a finite number > 0, naming
            ``iou`` / ``iou.<key>``.
    """
    from ..utils.checks import config_float, config_mapping

    node = config_mapping(node, "iou")
    unknown = sorted(set(node) - set(IOU_KEYS))
    if unknown:
        raise ConfigError(f"iou.{unknown[0]} is not a setting of the IoU (one of {', '.join(IOU_KEYS)})")
    return {key: config_float(node[key], f"iou.{key}", positive=True) for key in IOU_KEYS if key in node}

KEYS = ["mle", "iou", "fdo", "mean_level"]
POOLED_KEYS = {"mle": "num_fibers", "mean_level": "num_fibers"}
"""Means over fibers: ``metrics.json`` pools them over every fiber of the split (the paper's MLE
divides by ``Σ_i n_i``), so each view's value counts with its number of fibers."""


def metric_keys(cfg) -> list[str]:
    """The keys of ``metrics.json`` this stage averages over the views (the stage interface of ``evaluate``)."""
    return list(KEYS)


def build(cfg, datamodule):
    """What :func:`evaluate_view` needs, built once from the evaluate config (fitted on the training split)."""
    ender = build_stage("ender", cfg.pipeline.ender)
    fit_on_training_split(ender, datamodule)
    return orientation.build(cfg, datamodule), ender


def evaluate_view(built, view: EvalView, cfg) -> dict:
    """One test view's row of ``per_view.csv``: the :func:`metric_keys` and the stage's extra columns."""
    orienter, ender = built
    fibers = view.item["fibers"].double()  # (N, 20, 3)
    kwargs = orientation.synthesis_kwargs(cfg)
    gt_steps = length_levels(fiber_lengths(fibers), step=kwargs["step_length"])
    start = time.perf_counter()
    field = orienter.bind(OrientationView(view.orientation, view.camera, view.head, gt_fibers=fibers))
    context = {
        "orientation": view.orientation,
        "camera": view.camera,
        "head": view.head,
        "gt_fibers": fibers,
        "gt_steps": gt_steps,
    }
    grown = grow(fibers[:, 0], field, ender, context=context, **kwargs)
    seconds = time.perf_counter() - start
    steps = steps_from_counts(grown.counts)
    return {
        "mle": 100.0 * mle(steps, gt_steps.numpy(), kwargs["step_length"]),
        "iou": eyebrow_iou(grown.points, fibers, pred_counts=grown.counts, **iou_settings(cfg.get("iou"))),
        "fdo": orientation.resampled_fdo(grown.points, grown.counts, fibers),
        "mean_level": float(torch.as_tensor(steps).double().mean()),
        "num_fibers": len(fibers),
        "num_stopped_nonfinite": grown.meta.get("num_stopped_nonfinite", 0),
        "seconds": seconds,
    }
