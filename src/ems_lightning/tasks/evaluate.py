"""``evaluate`` task: run a strategy over a split and write ``metrics.json`` + a per-view CSV.

``stage=roots``: the root strategy ``pipeline/roots`` on every view of ``split``; per view the
paper's bidirectional NDE and DCD at each radius against the ground-truth roots (the first
point of every ground-truth fiber); ``metrics.json`` holds their means over views (keys
``dcd@0.04``, ``nde@0.04``, …), the count source, the mean number of roots and seconds per view.
"""

from __future__ import annotations

import csv
import io
import time
import warnings
from pathlib import Path

import numpy as np

from ..errors import ConfigError
from ..plugins import load_config_plugins
from ..registry import ROOTS
from ..utils.atomic import atomic_path, write_json_atomic

STAGES = ("roots",)


def validate_evaluate(cfg) -> None:
    if cfg.stage not in STAGES:
        raise ConfigError(f"stage must be one of {list(STAGES)}, got {cfg.stage!r}")
    if cfg.get("max_views") is not None and int(cfg.max_views) < 1:
        raise ConfigError(f"max_views must be >= 1 or null, got {cfg.max_views!r}")
    if not cfg.radii or any(float(r) <= 0 for r in cfg.radii):
        raise ConfigError(f"radii must be positive, got {list(cfg.radii)}")
    from ..data.datamodule import EyebrowDataModule

    EyebrowDataModule.from_config(cfg.data)
    load_config_plugins(cfg.get("plugins"))
    ROOTS.get(cfg.pipeline.roots.name)


def run_evaluate(cfg) -> dict:
    from hydra.core.hydra_config import HydraConfig
    from omegaconf import OmegaConf

    from ..data.datamodule import EyebrowDataModule
    from ..data.dataset import EyebrowViews
    from ..geometry.camera import Camera
    from ..geometry.head import Head
    from ..metrics import root_metrics
    from ..strategies.roots import RootView

    load_config_plugins(cfg.get("plugins"))
    params = OmegaConf.to_container(cfg.pipeline.roots.get("params") or {}, resolve=True)
    strategy = ROOTS.get(cfg.pipeline.roots.name)(**params)
    dm = EyebrowDataModule.from_config(cfg.data)
    dm.prepare_data()
    split = dm.splits.get(cfg.split, cfg.split)
    views = EyebrowViews(dm.dataset_dir, split, load_photo=False)
    n_views = len(views) if cfg.get("max_views") is None else min(len(views), int(cfg.max_views))
    radii = [float(r) for r in cfg.radii]
    heads: dict[str, Head] = {}
    rows = []
    for i in range(n_views):
        item = views[i]
        if item["head"] not in heads:
            heads[item["head"]] = Head.load(item["head"])
        head = heads[item["head"]]
        h, w = item["orientation"].shape[-2:]
        camera = Camera(item["P"].double().numpy(), w, h)
        gt = item["fibers"][:, 0].double().numpy()
        start = time.perf_counter()
        result = strategy(RootView(item["orientation"], camera, head, gt_count=len(gt)))
        seconds = time.perf_counter() - start
        row = {"model": item["model"], "view": item["view"], "num_roots": len(result.points),
               "num_gt_roots": len(gt), "seconds": seconds, "count_source": result.info.get("count_source", "")}
        if len(result.points):
            row.update(root_metrics(result.points, gt, radii))
        else:
            warnings.warn(f"{item['model']} view {item['view']}: no roots predicted", RuntimeWarning, stacklevel=1)
        rows.append(row)
    metrics: dict = {"stage": cfg.stage, "roots": cfg.pipeline.roots.name, "split": split, "num_views": n_views}
    keys = [k for r in radii for k in (f"dcd@{r:g}", f"nde@{r:g}")]
    for key in keys:
        values = [r[key] for r in rows if key in r]
        metrics[key] = float(np.mean(values)) if values else float("nan")
    metrics["num_roots"] = float(np.mean([r["num_roots"] for r in rows])) if rows else 0.0
    metrics["num_gt_roots"] = float(np.mean([r["num_gt_roots"] for r in rows])) if rows else 0.0
    metrics["count_source"] = rows[0]["count_source"] if rows else ""
    metrics["seconds_per_view"] = float(np.mean([r["seconds"] for r in rows])) if rows else 0.0
    metrics["views_without_roots"] = sum(1 for r in rows if keys[0] not in r)
    out = Path(HydraConfig.get().runtime.output_dir)
    buf = io.StringIO()
    fields = ["model", "view", "num_roots", "num_gt_roots", "count_source", "seconds", *keys]
    writer = csv.DictWriter(buf, fieldnames=fields, extrasaction="ignore")
    writer.writeheader()
    writer.writerows(rows)
    with atomic_path(out / "per_view.csv") as tmp:
        tmp.write_text(buf.getvalue())
    write_json_atomic(out / "metrics.json", metrics)
    print(" ".join(f"{k}={metrics[k]:.4f}" for k in keys), f"num_roots={metrics['num_roots']:.0f}",
          f"-> {out / 'metrics.json'}")
    return metrics
