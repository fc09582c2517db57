"""Tests of the EMS root-localisation metrics NDE and DCD (:mod:`ems_lightning.metrics.nde_dcd`)."""

from __future__ import annotations

import importlib

import numpy as np
import pytest
import torch

from ems_lightning.metrics import DEFAULT_RADII, directed_nde_dcd, nde_dcd, neighbour_density, root_metrics

# The package attribute ``root_metrics`` is the function, so fetch the submodule explicitly.
rm_module = importlib.import_module("ems_lightning.metrics.nde_dcd")

RADII = (0.04, 0.02, 0.01)


# --------------------------------------------------------------------------- brute-force reference (O(N²))
def _dist(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return np.sqrt(((a[:, None, :] - b[None, :, :]) ** 2).sum(-1))


def _bf_density(points: np.ndarray, radius: float) -> np.ndarray:
    return (_dist(points, points) <= radius).sum(1) - 1  # other points within the closed ball


def _bf_directed(src: np.ndarray, tgt: np.ndarray, radius: float) -> tuple[float, float]:
    d = _dist(src, tgt)
    nn = d.argmin(1)
    diff = _bf_density(src, radius) - _bf_density(tgt, radius)[nn]
    return float(np.abs(diff).mean()), float((np.abs(diff + 1) * d[np.arange(len(src)), nn]).mean())


def _line(xs) -> np.ndarray:
    """Points on the x axis (dyadic coordinates, so every distance is exact in float64)."""
    pts = np.zeros((len(xs), 3))
    pts[:, 0] = xs
    return pts


def _cloud(rng: np.random.Generator, n: int, box: tuple[float, float, float]) -> np.ndarray:
    return rng.uniform(0.0, 1.0, (n, 3)) * np.asarray(box)


# --------------------------------------------------------------------------- (a) against the reference
@pytest.mark.parametrize(
    ("n_pred", "n_gt", "box", "seed"),
    [
        (50, 80, (0.2, 0.1, 0.05), 0),
        (300, 200, (0.4, 0.2, 0.05), 1),
        (200, 300, (0.16, 0.05, 0.02), 2),  # dense: dozens of neighbours at φ = 0.04
        (1, 40, (0.1, 0.1, 0.1), 3),
        (120, 1, (0.1, 0.1, 0.1), 4),
    ],
)
def test_matches_brute_force(n_pred, n_gt, box, seed):
    rng = np.random.default_rng(seed)
    pred, gt = _cloud(rng, n_pred, box), _cloud(rng, n_gt, box)
    table = root_metrics(pred, gt)
    assert list(table) == ["nde@0.04", "dcd@0.04", "nde@0.02", "dcd@0.02", "nde@0.01", "dcd@0.01"]
    saw_neighbours = False
    for r in RADII:
        np.testing.assert_array_equal(neighbour_density(pred, r), _bf_density(pred, r))
        np.testing.assert_array_equal(neighbour_density(gt, r), _bf_density(gt, r))
        saw_neighbours |= bool(_bf_density(pred, r).any())
        nde_p, dcd_p = _bf_directed(pred, gt, r)
        nde_g, dcd_g = _bf_directed(gt, pred, r)
        res = nde_dcd(pred, gt, r)
        expected = {
            "nde": (nde_p + nde_g) / 2,
            "dcd": (dcd_p + dcd_g) / 2,
            "nde_pred_to_gt": nde_p,
            "nde_gt_to_pred": nde_g,
            "dcd_pred_to_gt": dcd_p,
            "dcd_gt_to_pred": dcd_g,
        }
        assert set(res) == set(expected)
        for key, value in expected.items():
            assert res[key] == pytest.approx(value, rel=1e-12, abs=1e-12), (r, key)
        assert directed_nde_dcd(pred, gt, r) == pytest.approx((nde_p, dcd_p), rel=1e-12, abs=1e-12)
        assert directed_nde_dcd(gt, pred, r) == pytest.approx((nde_g, dcd_g), rel=1e-12, abs=1e-12)
        assert table[f"nde@{r:g}"] == pytest.approx(expected["nde"], rel=1e-12, abs=1e-12)
        assert table[f"dcd@{r:g}"] == pytest.approx(expected["dcd"], rel=1e-12, abs=1e-12)
    if n_pred > 1:
        assert saw_neighbours  # the comparison exercised non-zero densities


def test_trees_built_once_per_set(monkeypatch):
    built = []

    class CountingTree(rm_module.cKDTree):
        def __init__(self, data, *args, **kwargs):
            built.append(len(data))
            super().__init__(data, *args, **kwargs)

    monkeypatch.setattr(rm_module, "cKDTree", CountingTree)
    rng = np.random.default_rng(5)
    root_metrics(_cloud(rng, 30, (0.1, 0.1, 0.1)), _cloud(rng, 20, (0.1, 0.1, 0.1)), radii=(0.04, 0.02, 0.01, 0.005))
    assert sorted(built) == [20, 30]


# --------------------------------------------------------------------------- (b) identical clouds
def test_identical_clouds_are_exactly_zero():
    rng = np.random.default_rng(6)
    pts = _cloud(rng, 400, (0.2, 0.1, 0.05))
    pts = np.concatenate([pts, pts[:10]])  # coincident duplicates must not break it
    for value in root_metrics(pts, pts.copy()).values():
        assert value == 0.0
    res = nde_dcd(pts, pts, 0.02)
    assert all(v == 0.0 for v in res.values())


# --------------------------------------------------------------------------- (c) hand-computed case
def test_hand_computed_line():
    # φ = 0.25 (closed ball). pred R' = {0, 0.25, 1}, gt R* = {0.0625, 0.75, 0.875, 1} on the x axis.
    # den(·, R'):  0 → 1 (0.25 at exactly φ), 0.25 → 1, 1 → 0.
    # den(·, R*):  0.0625 → 0, 0.75 → 2 (0.875, and 1 at exactly φ), 0.875 → 2, 1 → 2.
    # pred → gt:  0 → 0.0625 (d 1/16), 0.25 → 0.0625 (d 3/16), 1 → 1 (d 0); den diffs 1, 1, −2.
    #   NDE' = (1 + 1 + 2)/3 = 4/3;  DCD' = (|2|·1/16 + |2|·3/16 + |−1|·0)/3 = (1/8 + 3/8)/3 = 1/6.
    # gt → pred:  0.0625 → 0 (d 1/16), 0.75 → 1 (d 1/4), 0.875 → 1 (d 1/8), 1 → 1 (d 0); diffs −1, 2, 2, 2.
    #   NDE* = (1 + 2 + 2 + 2)/4 = 7/4;  DCD* = (|0|·1/16 + |3|·1/4 + |3|·1/8 + |3|·0)/4 = (3/4 + 3/8)/4 = 9/32.
    # NDE = (4/3 + 7/4)/2 = 37/24;  DCD = (1/6 + 9/32)/2 = 43/192.
    pred = _line([0.0, 0.25, 1.0])
    gt = _line([0.0625, 0.75, 0.875, 1.0])
    np.testing.assert_array_equal(neighbour_density(pred, 0.25), [1, 1, 0])
    np.testing.assert_array_equal(neighbour_density(gt, 0.25), [0, 2, 2, 2])
    np.testing.assert_array_equal(neighbour_density(gt, 0.25, include_self=True), [1, 3, 3, 3])
    res = nde_dcd(pred, gt, 0.25)
    assert res["nde_pred_to_gt"] == pytest.approx(4 / 3, abs=1e-15)
    assert res["dcd_pred_to_gt"] == pytest.approx(1 / 6, abs=1e-15)
    assert res["nde_gt_to_pred"] == pytest.approx(7 / 4, abs=1e-15)
    assert res["dcd_gt_to_pred"] == pytest.approx(9 / 32, abs=1e-15)
    assert res["nde"] == pytest.approx(37 / 24, abs=1e-15)
    assert res["dcd"] == pytest.approx(43 / 192, abs=1e-15)
    assert root_metrics(pred, gt, radii=(0.25,)) == {"nde@0.25": res["nde"], "dcd@0.25": res["dcd"]}
    # Just below φ the boundary pairs drop out: den(R') = 0, 0, 0 and den(R*) = 0, 1, 2, 1.
    np.testing.assert_array_equal(neighbour_density(gt, 0.25 - 1e-9), [0, 1, 2, 1])


def test_tree_argument_is_reused_and_checked():
    pts = _line([0.0, 0.25, 1.0])
    tree = rm_module.cKDTree(pts)
    np.testing.assert_array_equal(neighbour_density(pts, 0.25, tree=tree), [1, 1, 0])
    with pytest.raises(ValueError, match="tree"):
        neighbour_density(pts[:2], 0.25, tree=tree)
    gt = _line([0.0625, 0.75, 0.875, 1.0])
    assert directed_nde_dcd(pts, gt, 0.25, source_tree=tree, target_tree=rm_module.cKDTree(gt)) == pytest.approx(
        (4 / 3, 1 / 6), abs=1e-15
    )


# --------------------------------------------------------------------------- (d) edge cases
@pytest.mark.parametrize("empty", [np.zeros((0, 3)), [], torch.zeros(0, 3)])
def test_empty_set_raises_naming_it(empty):
    one = np.zeros((1, 3))
    with pytest.raises(ValueError, match=r"pred is empty"):
        nde_dcd(empty, one, 0.02)
    with pytest.raises(ValueError, match=r"gt is empty"):
        root_metrics(one, empty)
    with pytest.raises(ValueError, match=r"target is empty"):
        directed_nde_dcd(one, empty, 0.02)
    assert neighbour_density(empty, 0.02).shape == (0,)  # density of an empty cloud is just empty


def test_one_point_each():
    a, b = np.array([[0.1, 0.2, 0.3]]), np.array([[0.1, 0.2, 0.3 + 0.005]])
    np.testing.assert_array_equal(neighbour_density(a, 0.04), [0])
    res = nde_dcd(a, b, 0.04)
    assert res["nde"] == 0.0
    assert res["dcd"] == pytest.approx(0.005, abs=1e-15)  # |0 − 0 + 1| · ‖a − b‖ in both directions
    table = root_metrics(a, b)
    for r in RADII:
        assert table[f"nde@{r:g}"] == 0.0
        assert table[f"dcd@{r:g}"] == pytest.approx(0.005, abs=1e-15)


@pytest.mark.parametrize(
    ("bad", "pattern"),
    [
        (np.zeros((4, 2)), r"shape"),
        (np.zeros(3), r"shape"),
        (np.zeros((2, 3, 1)), r"shape"),
        (np.array([[0.0, np.nan, 0.0]]), r"non-finite"),
        (np.array([[0.0, np.inf, 0.0]]), r"non-finite"),
        ([["a", "b", "c"]], r"numeric"),
    ],
)
def test_bad_points_raise_naming_argument(bad, pattern):
    good = np.zeros((2, 3))
    with pytest.raises(ValueError, match=rf"^pred .*{pattern}"):
        nde_dcd(bad, good, 0.02)
    with pytest.raises(ValueError, match=rf"^gt .*{pattern}"):
        root_metrics(good, bad)
    with pytest.raises(ValueError, match=rf"^source .*{pattern}"):
        directed_nde_dcd(bad, good, 0.02)
    with pytest.raises(ValueError, match=rf"^points .*{pattern}"):
        neighbour_density(bad, 0.02)


@pytest.mark.parametrize("radius", [0.0, -0.01, float("nan"), float("inf"), "x"])
def test_bad_radius_raises(radius):
    pts = np.zeros((2, 3))
    with pytest.raises(ValueError, match="radius"):
        nde_dcd(pts, pts, radius)
    with pytest.raises(ValueError, match="radii"):
        root_metrics(pts, pts, radii=(0.04, radius))


def test_bad_radii_lists_raise():
    pts = np.zeros((2, 3))
    with pytest.raises(ValueError, match="at least one"):
        root_metrics(pts, pts, radii=())
    with pytest.raises(ValueError, match="duplicate"):
        root_metrics(pts, pts, radii=(0.04, 0.04000000001))


# --------------------------------------------------------------------------- (e) asymmetry
def test_directions_differ_and_bidirectional_is_their_mean():
    rng = np.random.default_rng(7)
    pred = _cloud(rng, 150, (0.2, 0.1, 0.05))
    gt = np.concatenate([_cloud(rng, 100, (0.2, 0.1, 0.05)), _cloud(rng, 100, (0.05, 0.05, 0.05))])  # a clump
    for r in RADII:
        res = nde_dcd(pred, gt, r)
        assert res["nde_pred_to_gt"] != pytest.approx(res["nde_gt_to_pred"], rel=1e-3)
        assert res["dcd_pred_to_gt"] != pytest.approx(res["dcd_gt_to_pred"], rel=1e-3)
        assert res["nde"] == 0.5 * (res["nde_pred_to_gt"] + res["nde_gt_to_pred"])
        assert res["dcd"] == 0.5 * (res["dcd_pred_to_gt"] + res["dcd_gt_to_pred"])
        assert directed_nde_dcd(pred, gt, r) == (res["nde_pred_to_gt"], res["dcd_pred_to_gt"])
        assert directed_nde_dcd(gt, pred, r) == (res["nde_gt_to_pred"], res["dcd_gt_to_pred"])
        swapped = nde_dcd(gt, pred, r)
        assert swapped["nde"] == res["nde"] and swapped["dcd"] == res["dcd"]
        assert swapped["nde_pred_to_gt"] == res["nde_gt_to_pred"]


# --------------------------------------------------------------------------- (f) torch input
def test_torch_input_matches_numpy():
    rng = np.random.default_rng(8)
    pred = torch.rand(120, 3, dtype=torch.float32, requires_grad=True) * torch.tensor([0.2, 0.1, 0.05])
    gt = _cloud(rng, 90, (0.2, 0.1, 0.05))
    from_torch = root_metrics(pred, torch.from_numpy(gt))
    from_numpy = root_metrics(pred.detach().numpy().astype(np.float64), gt)
    assert from_torch == from_numpy
    assert list(from_torch) == [f"{m}@{r:g}" for r in DEFAULT_RADII for m in ("nde", "dcd")]
    dens = neighbour_density(torch.from_numpy(gt).to(torch.bfloat16), 0.04)
    assert dens.dtype == np.int64 and dens.shape == (90,)
