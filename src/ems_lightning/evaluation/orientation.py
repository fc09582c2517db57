"""``evaluate stage=orientation``: an orienter's field and the fibers it grows (paper §6.3).

Per view, with ``D`` the bound orienter (:mod:`ems_lightning.strategies.orienters`):

* ``ori_l2``: mean ``‖D(p) − d*(p)‖₂`` over the ground-truth fiber points ``p`` = the midpoint of
  every segment of every fiber, ``d*`` that segment's unit direction (the points and directions
  ``val/ori_l2`` uses during training)
  (:func:`ems_lightning.metrics.orientation_l2`; the paper reports 0.0951 for OriPredictor);
* ``ori_reversed`` (not in the paper): the share of those points where ``D(p) · d*(p) < 0``, i.e. the
  field grows the fiber backwards along its line (:func:`ems_lightning.metrics.reversed_fraction`);
* ``fdo``: fibers grown from the ground-truth roots with ``D`` by the paper's algorithm
  (:func:`ems_lightning.synthesis.grow`, step s̄, θ-smoothing), each ended at its ground-truth
  length level (the ``lengths`` ender), against the ground-truth fibers. Both sets are resampled to
  20 points by arc length before comparing (the EBStore convention; the synthesis' points are
  s̄ apart, the ground truth's are not), so point ``i`` of either fiber sits at the same fraction
  of its length. ``fdo`` is the per-point mean of the paper's sum (``reduction="mean"``: the paper's
  magnitudes, 0.23–0.98, are per-point), ``fdo_sum`` the paper's literal per-fiber sum.
"""

from __future__ import annotations

import time

import torch

from ..geometry.fibers import fiber_lengths, length_levels, resample_arclength
from ..metrics import fdo, orientation_l2, reversed_fraction
from ..modules.oripredictor import fiber_segment_midpoints
from ..pipeline import build_stage
from ..registry import ENDERS
from ..strategies.orienters import OrientationView
from ..synthesis import grow, synthesis_settings
from .views import EvalView, fit_on_training_split

KEYS = ["ori_l2", "ori_reversed", "fdo", "fdo_sum"]


def metric_keys(cfg) -> list[str]:
    """The keys of ``metrics.json`` this stage averages over the views (the stage interface of ``evaluate``)."""
    return list(KEYS)


def build(cfg, datamodule):
    """What :func:`evaluate_view` needs, built once from the evaluate config (fitted on the training split)."""
    orienter = build_stage("orienter", cfg.pipeline.orienter)
    fit_on_training_split(orienter, datamodule)
    return orienter


def synthesis_kwargs(cfg) -> dict:
    """:func:`~ems_lightning.synthesis.grow` kwargs of the evaluate config's ``synthesis`` node (validated)."""
    return synthesis_settings(cfg.synthesis)


def resampled_fdo(points: torch.Tensor, counts: torch.Tensor, gt_fibers: torch.Tensor,
                  reduction: str = "mean") -> float:
    """FDO of grown fibers ``points (n, T', 3)`` with ``counts (n,)`` valid points against ``gt_fibers
    (m, T, 3)``, both resampled to ``T`` points by arc length first (the stage convention above), so
    point ``i`` of either fiber sits at the same fraction of its length. ``reduction``: as in
    :func:`ems_lightning.metrics.fdo`."""
    num = gt_fibers.shape[1]
    pred = resample_arclength(points, counts, num=num)
    return fdo(pred, resample_arclength(gt_fibers, num=num), reduction=reduction)["fdo"]


def evaluate_view(orienter, view: EvalView, cfg) -> dict:
    """One test view's row of ``per_view.csv``: the :func:`metric_keys` and the stage's extra columns."""
    fibers = view.item["fibers"].double()  # (N, 20, 3)
    start = time.perf_counter()
    field = orienter.bind(OrientationView(view.orientation, view.camera, view.head, gt_fibers=fibers))
    points, dirs, valid = fiber_segment_midpoints(fibers[None], torch.ones(1, len(fibers), dtype=torch.bool))
    pred = field(points[valid].float()).double()
    row = {"ori_l2": orientation_l2(pred, dirs[valid]), "ori_reversed": reversed_fraction(pred, dirs[valid])}
    kwargs = synthesis_kwargs(cfg)
    steps = length_levels(fiber_lengths(fibers), step=kwargs["step_length"])
    grown = grow(fibers[:, 0], field, ENDERS.get("lengths")(steps=steps), context={}, **kwargs)
    row["fdo"] = resampled_fdo(grown.points, grown.counts, fibers)
    row["fdo_sum"] = resampled_fdo(grown.points, grown.counts, fibers, reduction="sum")
    row["num_fibers"] = len(fibers)
    row["num_stopped_nonfinite"] = grown.meta.get("num_stopped_nonfinite", 0)
    row["seconds"] = time.perf_counter() - start
    return row
