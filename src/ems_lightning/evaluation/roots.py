"""``evaluate stage=roots``: a root strategy against the ground-truth roots (paper Table "roots").

Per view: the strategy's 3D roots against the first point of every ground-truth fiber, the
paper's bidirectional NDE and DCD at each radius φ (:func:`ems_lightning.metrics.root_metrics`).
"""

from __future__ import annotations

import math
import time
import warnings

from ..metrics import root_metrics
from ..pipeline import build_stage
from ..strategies.roots import RootView, find_roots
from .views import EvalView, fit_on_training_split


def metric_keys(cfg) -> list[str]:
    """The keys of ``metrics.json`` this stage averages over the views (the stage interface of ``evaluate``)."""
    return [k for r in cfg.radii for k in (f"dcd@{float(r):g}", f"nde@{float(r):g}")]


def build(cfg, datamodule):
    """What :func:`evaluate_view` needs, built once from the evaluate config (fitted on the training split)."""
    strategy = build_stage("roots", cfg.pipeline.roots)
    fit_on_training_split(strategy, datamodule)
    return strategy


def evaluate_view(strategy, view: EvalView, cfg) -> dict:
    """One test view's row of ``per_view.csv``: the :func:`metric_keys` and the stage's extra columns."""
    item = view.item
    gt = item["fibers"][:, 0].double().numpy()
    start = time.perf_counter()
    name = cfg.pipeline.roots.name if hasattr(cfg, "pipeline") else None  # a bare cfg (tests) has no pipeline
    result = find_roots(strategy, RootView(view.orientation, view.camera, view.head, gt_count=len(gt)), name)
    row = {
        "num_roots": len(result.points),
        "num_gt_roots": len(gt),
        "seconds": time.perf_counter() - start,
        "count_source": result.info.get("count_source", ""),
    }
    if "integral_count" in result.info:  # the density strategies: the count their map integrates to
        row["integral_count"] = result.info["integral_count"]
    if len(result.points):
        row.update(root_metrics(result.points, gt, [float(r) for r in cfg.radii]))
    else:
        warnings.warn(f"{item['model']} view {item['view']}: no roots predicted", RuntimeWarning, stacklevel=1)
    return row


def root_metrics_markdown(rows: dict[str, list[dict]], radii, label: str,
                          extra: tuple[tuple[str, str, str], ...] = ()) -> str:
    """A markdown table of the mean DCD / NDE per variant, for the measurement scripts in ``tools/``.

    Args:
        rows: ``{variant: [per-view dict with dcd@φ, nde@φ and the extra keys]}``.
        radii: the radii φ (columns ``dcd@φ``, ``nde@φ`` for each, in order).
        label: the header of the first column.
        extra: ``(header, key, format spec)`` of further columns: the mean of ``key`` over the views,
            formatted with the spec (``"–"`` where the mean is NaN).
    """
    keys = [f"{m}@{float(r):g}" for r in radii for m in ("dcd", "nde")]
    lines = [f"| {label} | " + " | ".join(keys + [h for h, _, _ in extra]) + " |",
             "|---" * (len(keys) + len(extra) + 1) + "|"]
    for name, measured in rows.items():
        mean = {k: sum(r[k] for r in measured) / len(measured) for k in keys + [k for _, k, _ in extra]}
        cells = [f"{mean[k]:.4g}" for k in keys]
        cells += ["–" if math.isnan(mean[k]) else format(mean[k], spec) for _, k, spec in extra]
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
    return "\n".join(lines)
