"""Tests of FDO (:mod:`ems_lightning.metrics.fdo`) and the orientation L2 (:mod:`ems_lightning.metrics.orientation`)."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from ems_lightning.geometry.fibers import PaddedFibers
from ems_lightning.metrics import directed_fdo, fdo, orientation_l2, reversed_fraction


# --------------------------------------------------------------------------- brute-force references (plain loops)
def _bf_directed(src_pts, src_cnt, tgt_pts, tgt_cnt, reduction="sum") -> float:
    total = 0.0
    for i in range(len(src_pts)):
        root = src_pts[i, 0]
        dists = [math.dist(root, tgt_pts[j, 0]) for j in range(len(tgt_pts))]
        j = int(np.argmin(dists))
        k = min(src_cnt[i], tgt_cnt[j]) - 1
        acc = 0.0
        for t in range(k):
            a = src_pts[i, t + 1] - src_pts[i, t]
            b = tgt_pts[j, t + 1] - tgt_pts[j, t]
            a = a / np.linalg.norm(a)
            b = b / np.linalg.norm(b)
            acc += math.sqrt(sum((a[c] - b[c]) ** 2 for c in range(3)))
        if reduction == "mean":
            acc = acc / k if k > 0 else 0.0
        total += acc
    return total / len(src_pts)


def _random_fibers(n: int, t: int, seed: int, full: bool = False):
    rng = np.random.default_rng(seed)
    roots = rng.uniform([-0.8, -0.2, 0.0], [0.8, 0.2, 0.1], size=(n, 3))
    steps = rng.normal(size=(n, t - 1, 3))
    steps = 0.014 * steps / np.linalg.norm(steps, axis=-1, keepdims=True)
    pts = np.concatenate([roots[:, None], roots[:, None] + np.cumsum(steps, axis=1)], axis=1)
    counts = np.full(n, t) if full else rng.integers(1, t + 1, size=n)
    pts[np.arange(t)[None, :] >= counts[:, None]] = np.nan  # padding must never be read
    return pts, counts


@pytest.mark.parametrize("reduction", ["sum", "mean"])
def test_fdo_matches_brute_force(reduction):
    pp, pc = _random_fibers(150, 12, seed=0)
    gp, gc = _random_fibers(120, 20, seed=1)
    out = fdo(pp, gp, pred_counts=pc, gt_counts=gc, reduction=reduction)
    p2g = _bf_directed(pp, pc, gp, gc, reduction)
    g2p = _bf_directed(gp, gc, pp, pc, reduction)
    assert out["fdo_pred_to_gt"] == pytest.approx(p2g, rel=1e-12, abs=1e-12)
    assert out["fdo_gt_to_pred"] == pytest.approx(g2p, rel=1e-12, abs=1e-12)
    assert out["fdo"] == pytest.approx(0.5 * (p2g + g2p), rel=1e-12)
    assert directed_fdo(pp, gp, source_counts=pc, target_counts=gc, reduction=reduction) == pytest.approx(p2g)


def test_fdo_zero_on_identical_and_accepts_padded_fibers_and_tensors():
    pts, cnt = _random_fibers(80, 20, seed=2)
    assert fdo(pts, pts, pred_counts=cnt, gt_counts=cnt)["fdo"] == 0.0
    fib = PaddedFibers(torch.as_tensor(pts, dtype=torch.float32), torch.as_tensor(cnt))
    res = fdo(fib, fib)
    assert res == {"fdo": 0.0, "fdo_pred_to_gt": 0.0, "fdo_gt_to_pred": 0.0}
    other, _ = _random_fibers(30, 20, seed=3, full=True)
    ref = fdo(pts, other, pred_counts=cnt)["fdo"]
    assert fdo(fib, torch.as_tensor(other))["fdo"] == pytest.approx(ref, rel=1e-5)


def test_fdo_hand_computed():
    x, y, z = np.eye(3)
    nan = np.full(3, np.nan)
    pred = np.array([[0 * x, x, 2 * x]])  # one fiber, directions [x, x]
    gt = np.array(
        [
            [0.1 * x, 0.1 * x + y, 0.1 * x + y + z],  # root 0.1 from pred's: directions [y, z]
            [5 * x, 6 * x, nan],  # root far away, 2 points: direction [x]
        ]
    )
    out = fdo(pred, gt, gt_counts=[3, 2])
    r2 = math.sqrt(2.0)
    # FDO': pred → first gt fiber, ‖x − y‖ + ‖x − z‖ = 2√2. FDO*: (2√2 + 0)/2 (second fiber: one pair, x vs x)
    assert out["fdo_pred_to_gt"] == pytest.approx(2 * r2)
    assert out["fdo_gt_to_pred"] == pytest.approx(r2)
    assert out["fdo"] == pytest.approx(1.5 * r2)
    mean = fdo(pred, gt, gt_counts=[3, 2], reduction="mean")
    assert mean["fdo_pred_to_gt"] == pytest.approx(r2)
    assert mean["fdo_gt_to_pred"] == pytest.approx(r2 / 2)
    # a one-point fiber has no direction: contributes 0 but counts in the average
    single = fdo(np.array([[0 * x, nan, nan]]), gt, pred_counts=[1], gt_counts=[3, 2])
    assert single == {"fdo": 0.0, "fdo_pred_to_gt": 0.0, "fdo_gt_to_pred": 0.0}


def test_fdo_symmetric_by_construction():
    a, ac = _random_fibers(60, 15, seed=4)
    b, bc = _random_fibers(90, 20, seed=5)
    ab = fdo(a, b, pred_counts=ac, gt_counts=bc)
    ba = fdo(b, a, pred_counts=bc, gt_counts=ac)
    assert ab["fdo"] == pytest.approx(ba["fdo"], rel=1e-14)
    assert ab["fdo_pred_to_gt"] == ba["fdo_gt_to_pred"] and ab["fdo_gt_to_pred"] == ba["fdo_pred_to_gt"]
    assert ab["fdo_pred_to_gt"] != pytest.approx(ab["fdo_gt_to_pred"])  # the two directions really differ


def test_fdo_input_validation():
    pts, cnt = _random_fibers(5, 4, seed=6)
    with pytest.raises(ValueError, match="pred is empty"):
        fdo(np.zeros((0, 4, 3)), pts, gt_counts=cnt)
    with pytest.raises(ValueError, match="gt is empty"):
        fdo(pts, [], pred_counts=cnt)
    with pytest.raises(ValueError, match="source is empty"):
        directed_fdo(np.zeros((0, 4, 3)), pts, target_counts=cnt)
    with pytest.raises(ValueError, match=r"pred must have shape \(n, T, 3\)"):
        fdo(np.zeros((3, 4)), pts, gt_counts=cnt)
    with pytest.raises(ValueError, match=r"gt counts must lie in \[1, T=4\]"):
        fdo(pts, pts, pred_counts=cnt, gt_counts=[0, 1, 1, 1, 1])
    with pytest.raises(ValueError, match="gt counts must be integers"):
        fdo(pts, pts, pred_counts=cnt, gt_counts=[1.5] * 5)
    with pytest.raises(ValueError, match="non-finite"):
        fdo(pts, pts, gt_counts=cnt)  # NaN padding read as valid when counts are omitted
    with pytest.raises(ValueError, match="already carries counts"):
        fdo(PaddedFibers.full(np.zeros((2, 3, 3))), pts, pred_counts=[1, 1], gt_counts=cnt)
    with pytest.raises(ValueError, match="reduction"):
        fdo(pts, pts, pred_counts=cnt, gt_counts=cnt, reduction="max")


# --------------------------------------------------------------------------- orientation L2
def test_orientation_l2():
    rng = np.random.default_rng(7)
    d = rng.normal(size=(200, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    e = rng.normal(size=(200, 3))
    e /= np.linalg.norm(e, axis=1, keepdims=True)
    bf = sum(math.sqrt(sum((d[i, c] - e[i, c]) ** 2 for c in range(3))) for i in range(200)) / 200
    assert orientation_l2(d, e) == pytest.approx(bf, rel=1e-12)
    assert orientation_l2(torch.as_tensor(d, dtype=torch.float32), torch.as_tensor(e)) == pytest.approx(bf, rel=1e-6)
    assert orientation_l2(e, d) == pytest.approx(orientation_l2(d, e), rel=1e-15)
    assert orientation_l2(d, d) == 0.0
    assert orientation_l2([[1, 0, 0], [0, 0, 1]], [[0, 1, 0], [0, 0, -1]]) == pytest.approx((math.sqrt(2) + 2) / 2)


def test_orientation_l2_validation():
    with pytest.raises(ValueError, match="pred is empty"):
        orientation_l2(np.zeros((0, 3)), np.zeros((0, 3)))
    with pytest.raises(ValueError, match=r"gt must have shape \(N, 3\)"):
        orientation_l2(np.zeros((2, 3)), np.zeros((2, 2)))
    with pytest.raises(ValueError, match="aligned"):
        orientation_l2(np.zeros((2, 3)), np.zeros((3, 3)))
    with pytest.raises(ValueError, match="pred contains non-finite"):
        orientation_l2([[np.nan, 0, 0]], [[1, 0, 0]])


def test_reversed_fraction_counts_backward_directions_only():
    gt = [[1, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]]
    pred = [[-1, 0, 0], [0.1, 1, 0], [0, 1, 0], [1, 0, 0]]  # reversed, forward, same, perpendicular
    assert reversed_fraction(pred, gt) == 0.25
    rng = np.random.default_rng(3)
    d = rng.normal(size=(500, 3))
    e = rng.normal(size=(500, 3))
    brute = sum(1 for i in range(500) if sum(d[i, c] * e[i, c] for c in range(3)) < 0) / 500
    assert reversed_fraction(d, e) == brute and reversed_fraction(d, -d) == 1.0
    with pytest.raises(ValueError, match="aligned"):
        reversed_fraction(np.zeros((2, 3)), np.zeros((3, 3)))
