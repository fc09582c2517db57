"""``evaluate stage=full``: the assembled pipeline on test views → metrics.json, per-view CSV, renders."""

import json

import cv2
import numpy as np
import torch

from conftest import run_cli
from ems_lightning.geometry.camera import Camera
from ems_lightning.geometry.head import procedural_head
from ems_lightning.pipeline import EyebrowPipeline


def test_full_stage_writes_metrics_csv_and_renders(tiny_dataset, isolated_env, tmp_path):
    res = run_cli(
        [
            "evaluate",
            "stage=full",
            f"data.root={tiny_dataset}",
            "max_views=2",
            "render_views=1",
            "pipeline/roots=random",
            "pipeline/orienter=oracle",
            "pipeline/ender=mean_length",
            "threads=1",
        ],
        env={**isolated_env, "OMP_NUM_THREADS": "2"},
        cwd=tmp_path,
    )
    assert res.returncode == 0, res.stderr[-3000:]
    run = next((tmp_path / "outputs/evaluate/runs").iterdir())
    m = json.loads((run / "metrics.json").read_text())
    assert (m["stage"], m["roots"], m["orienter"], m["ender"]) == ("full", "random", "oracle", "mean_length")
    assert 0 < m["iou"] <= 1 and m["fdo"] > 0 and m["ori_l2"] < 0.05 and m["num_fibers"] > 0
    for r in ("0.04", "0.02", "0.01"):
        assert m[f"dcd@{r}"] > 0 and m[f"nde@{r}"] >= 0
    assert m["count_source"] == "gt" and m["seconds_per_view"] > 0
    assert m["torch_threads"] == 1  # threads=1 wins over OMP_NUM_THREADS=2 and is recorded
    assert len((run / "per_view.csv").read_text().strip().splitlines()) == 3
    renders = list((run / "renders").glob("*.png"))
    assert len(renders) == 1
    sheet = cv2.imread(str(renders[0]))[..., ::-1].astype(int)  # RGB
    assert sheet.shape == (600, 960, 3)  # 3 viewpoints x (reconstruction | truth)
    # fibers are drawn dark on white; the labels ("reconstruction", "ground truth") sit in the top 22 px
    fiber = sheet.min(-1) < 200
    fiber[:22] = False
    for row in range(3):
        pred, truth = fiber[200 * row:200 * (row + 1), :480], fiber[200 * row:200 * (row + 1), 480:]
        assert pred.sum() > 200 and truth.sum() > 200, (row, pred.sum(), truth.sum())
        # the same brow, seen from the same viewpoint: the drawings overlap
        centre = [np.argwhere(panel).mean(0) for panel in (pred, truth)]
        assert np.abs(centre[0] - centre[1]).max() < 25, (row, centre)
    assert list((run / "tensorboard").glob("events.out.tfevents*"))


def test_pipeline_assembles_stages_by_name_and_grows_one_view():
    head = procedural_head()
    cam = Camera.from_look_at([0, 0.35, 4.95], [0, 0.35, 0.95], 731.4, 384, 160)
    pipe = EyebrowPipeline(
        roots={"name": "dense_uniform", "params": {"num_roots": 50}},
        orienter={"name": "mean_direction", "params": {"direction": [1.0, 0.3, 0.0]}},
        ender={"name": "max_steps", "params": {"steps": 4}},
    )
    eyebrow = pipe.reconstruct(torch.zeros(3, 160, 384), cam, head)
    assert eyebrow.fibers.counts.tolist() == [5] * 50 and eyebrow.fiber_meta["steps"].tolist() == [4] * 50
    assert eyebrow.info["roots_strategy"] == "dense_uniform" and eyebrow.info["num_fibers"] == 50
    step = (eyebrow.fibers.points[:, 1:] - eyebrow.fibers.points[:, :-1]).norm(dim=-1)
    assert torch.allclose(step, torch.full_like(step, 0.014))
