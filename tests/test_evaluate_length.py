"""``evaluate stage=length``: enders scored by MLE (×10⁻²), IoU and FDO on fibers grown from GT roots."""

import csv
import json
import math

from conftest import run_cli


def _evaluate(tiny_dataset, env, cwd, ender, *overrides):
    cwd.mkdir(parents=True, exist_ok=True)
    res = run_cli(
        [
            "evaluate",
            "stage=length",
            f"data.root={tiny_dataset}",
            "max_views=1",
            "pipeline/orienter=oracle",
            f"pipeline/ender={ender}",
            *overrides,
        ],
        env={**env, "OMP_NUM_THREADS": "1"},
        cwd=cwd,
    )
    assert res.returncode == 0, res.stderr[-3000:]
    return json.loads(next((cwd / "outputs/evaluate/runs").glob("*/metrics.json")).read_text())


def test_mean_length_and_mesh_cut(tiny_dataset, isolated_env, tmp_path):
    mean = _evaluate(tiny_dataset, isolated_env, tmp_path / "a", "mean_length")
    cut = _evaluate(tiny_dataset, isolated_env, tmp_path / "b", "mesh_cut")
    for m in (mean, cut):
        assert m["stage"] == "length" and m["orienter"] == "oracle" and m["num_views"] == 1
        assert m["mle"] > 0 and 0 < m["iou"] <= 1 and m["fdo"] >= 0 and m["num_stopped_nonfinite"] == 0
    assert mean["ender"] == "mean_length" and cut["ender"] == "mesh_cut"
    # mean_length is fitted on the training split: one level for every fiber
    assert float(mean["mean_level"]).is_integer() and 3 <= mean["mean_level"] <= 8
    # cutting at the ground-truth mesh follows each fiber's own extent: a tighter eyebrow
    assert cut["iou"] > mean["iou"]
    # the IoU's sizes are the config's `iou` node: a coarser grid and fatter particles, the same fibers
    coarse = _evaluate(tiny_dataset, isolated_env, tmp_path / "c", "mean_length", "iou.grid_spacing=0.008",
                       "iou.particle_radius=0.008")
    assert coarse["mle"] == mean["mle"] and coarse["fdo"] == mean["fdo"] and coarse["iou"] != mean["iou"]


def test_iou_settings_are_checked_before_any_work(tiny_dataset, cli_check, tmp_path):
    base = ["evaluate", "stage=length", f"data.root={tiny_dataset}", "pipeline/orienter=oracle",
            "pipeline/ender=mean_length"]
    for override, message in (("iou.grid_spacing=0", "iou.grid_spacing must be a finite number > 0, got 0"),
                              ("+iou.grid=1", "iou.grid is not a setting of the IoU (one of grid_spacing, "),
                              ("iou=5", "iou must be a mapping of settings")):
        code, stderr = cli_check([*base, override])
        assert code == 2 and message in stderr.strip().splitlines()[-1], stderr
    assert not (tmp_path / "outputs").exists()


def test_rnn_ender_needs_a_checkpoint(tiny_dataset, cli_check, tmp_path):
    code, stderr = cli_check(
        ["evaluate", "stage=length", f"data.root={tiny_dataset}", "pipeline/orienter=oracle", "pipeline/ender=rnn"]
    )
    assert code == 2 and stderr.strip().splitlines()[-1] == (
        "ems_lightning: error: pipeline/ender=rnn needs a checkpoint: give ckpt.fiberender=PATH"
    )
    assert not (tmp_path / "outputs").exists()


def test_split_mle_is_pooled_over_fibers_as_the_paper_defines_it():
    """The paper's MLE divides by Σ_i n_i: two eyebrows of 100 and 300 fibers with per-view MLEs 1 and 3
    (×s̄) give 2.5, not the mean of means 2. The split mean (``view_mean`` with the length stage's
    ``POOLED_KEYS``) must equal ``mle`` over every fiber of the split at once; the task's own use of it is
    checked end to end below."""
    import numpy as np

    from ems_lightning.evaluation import length
    from ems_lightning.metrics import mle
    from ems_lightning.tasks.evaluate import view_mean

    rows = [{"mle": 1.0, "num_fibers": 100}, {"mle": 3.0, "num_fibers": 300}]
    assert view_mean(rows, "mle") == 2.0
    assert view_mean(rows, "mle", "num_fibers") == 2.5
    assert length.POOLED_KEYS["mle"] == "num_fibers" and length.POOLED_KEYS["mean_level"] == "num_fibers"
    rng = np.random.default_rng(0)
    pred, gt = [], []
    for n in (37, 480, 5):  # three eyebrows of very different sizes
        gt.append(rng.integers(1, 12, n))
        pred.append(np.clip(gt[-1] + rng.integers(-3, 4, n), 0, None))
    rows = [{"mle": 100.0 * mle(p, g), "num_fibers": len(g)} for p, g in zip(pred, gt, strict=True)]
    pooled = 100.0 * mle(np.concatenate(pred), np.concatenate(gt))
    assert np.isclose(view_mean(rows, "mle", length.POOLED_KEYS["mle"]), pooled, rtol=1e-12)
    assert not np.isclose(view_mean(rows, "mle"), pooled, rtol=1e-3)
    assert np.isnan(view_mean([], "mle", "num_fibers")) and np.isnan(view_mean([{"iou": 1.0}], "mle"))


def test_evaluate_task_pools_the_split_mle_over_the_fibers_of_every_view(tmp_path, isolated_env, tiny_config):
    """``metrics.json``'s ``mle`` of a split with two test eyebrows of different sizes is the fiber-weighted
    mean of ``per_view.csv``, not the mean of its rows."""
    import dataclasses

    from ems_lightning.data.generate import generate_dataset

    data = tmp_path / "two_test_brows"
    generate_dataset(dataclasses.replace(tiny_config, num_identities=4, test_identities=2), data)
    res = run_cli(["evaluate", "stage=length", f"data.root={data}", "pipeline/orienter=oracle",
                   "pipeline/ender=mean_length"], env={**isolated_env, "OMP_NUM_THREADS": "1"}, cwd=tmp_path)
    assert res.returncode == 0, res.stderr[-3000:]
    (run,) = (tmp_path / "outputs/evaluate/runs").iterdir()
    metrics = json.loads((run / "metrics.json").read_text())
    with open(run / "per_view.csv", newline="") as fh:
        views = [(float(r["mle"]), float(r["num_fibers"])) for r in csv.DictReader(fh)]
    assert metrics["num_views"] == len(views) == 12
    assert len({n for _, n in views}) >= 2 and len({m for m, _ in views}) >= 2, views  # two different brows
    pooled = sum(m * n for m, n in views) / sum(n for _, n in views)
    assert math.isclose(metrics["mle"], pooled, rel_tol=1e-9)
    assert not math.isclose(metrics["mle"], sum(m for m, _ in views) / len(views), rel_tol=1e-6)
