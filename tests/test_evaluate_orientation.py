"""``evaluate stage=orientation``: orienters scored by ori_l2 and the FDO of fibers grown at GT lengths."""

import json
import os

import numpy as np
import pytest
import torch

from conftest import REPO, run_cli


def _evaluate(tiny_dataset, isolated_env, tmp_path, *overrides):
    res = run_cli(
        ["evaluate", "stage=orientation", f"data.root={tiny_dataset}", "max_views=2", *overrides],
        env=isolated_env,
        cwd=tmp_path,
    )
    return res


@pytest.fixture(scope="module")
def scores(tiny_dataset, tmp_path_factory):
    isolated_env = {
        **os.environ,
        "EMS_LIGHTNING_CACHE": str(tmp_path_factory.mktemp("cache")),
        "PYTHONPATH": os.pathsep.join(filter(None, [str(REPO / "src"), os.environ.get("PYTHONPATH")])),
    }
    out = {}
    for name in ("oracle", "image_lift"):
        tmp = tmp_path_factory.mktemp(name)
        res = _evaluate(
            tiny_dataset,
            isolated_env,
            tmp,
            f"pipeline/orienter={name}",
            "pipeline.orienter.params.normal_samples=20000" if name == "image_lift" else "seed=0",
        )
        assert res.returncode == 0, res.stderr[-3000:]
        run = next((tmp / "outputs/evaluate/runs").iterdir())
        out[name] = (json.loads((run / "metrics.json").read_text()), (run / "per_view.csv").read_text())
    return out


def test_oracle_is_near_exact_and_beats_the_rule_based_orienter(scores):
    oracle, rule = scores["oracle"][0], scores["image_lift"][0]
    assert oracle["stage"] == "orientation" and oracle["orienter"] == "oracle" and oracle["num_views"] == 2
    # The oracle returns the nearest ground-truth segment's direction: only points at a fiber's
    # joints (or where another fiber passes closer) differ.
    assert oracle["ori_l2"] < 0.05 and oracle["fdo"] < 0.1
    assert rule["ori_l2"] > oracle["ori_l2"] and rule["fdo"] > oracle["fdo"]
    for m in (oracle, rule):
        assert m["fdo_sum"] > m["fdo"] > 0 and m["num_fibers"] > 0


def test_per_view_csv(scores):
    header, *rows = scores["oracle"][1].strip().splitlines()
    assert header.split(",")[:2] == ["model", "view"] and {"ori_l2", "fdo"} <= set(header.split(","))
    assert len(rows) == 2


def test_learned_orienter_needs_a_checkpoint(tiny_dataset, cli_check, tmp_path):
    code, stderr = cli_check(["evaluate", "stage=orientation", f"data.root={tiny_dataset}", "max_views=2",
                              "pipeline/orienter=learned"])
    assert code == 2 and stderr.strip().splitlines()[-1] == (
        "ems_lightning: error: pipeline/orienter=learned needs a checkpoint: give ckpt.oripredictor=PATH"
    )
    assert not (tmp_path / "outputs").exists()


def test_fdo_resamples_the_ground_truth_too():
    """A ground-truth fiber whose 20 points are unevenly spaced along an L is the same curve as the evenly
    spaced grown one: the stages' FDO is ~0, while comparing the raw points index by index is not."""
    from ems_lightning.evaluation.orientation import resampled_fdo
    from ems_lightning.geometry.fibers import resample_arclength
    from ems_lightning.metrics import fdo

    def on_l(fractions: np.ndarray) -> torch.Tensor:  # the L (0,0,0) -> (1,0,0) -> (1,1,0), by arc fraction
        f = torch.as_tensor(fractions, dtype=torch.float64)[:, None]
        first = torch.cat([2 * f, 0 * f, 0 * f], 1)
        second = torch.cat([1 + 0 * f, 2 * f - 1, 0 * f], 1)
        return torch.where(f <= 0.5, first, second)

    uneven = np.concatenate([0.5 * (np.arange(10) / 9) ** 2, 0.5 + 0.5 * (np.arange(1, 11) / 10) ** 2])
    gt = on_l(uneven)[None]  # (1, 20, 3), the corner is one of its points
    grown = resample_arclength(on_l(np.array([0.0, 0.5, 1.0]))[None], num=20)
    counts = torch.tensor([20])
    assert resampled_fdo(grown, counts, gt) < 1e-9
    assert resampled_fdo(grown, counts, gt, reduction="sum") < 1e-9
    assert fdo(grown, gt, reduction="mean")["fdo"] > 0.02  # 0.040: index i is not the same place
