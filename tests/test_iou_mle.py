"""Tests of the eyebrow IoU (:mod:`ems_lightning.metrics.iou`) and the Mean Length Error (:mod:`...metrics.mle`)."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from ems_lightning.geometry.fibers import PaddedFibers
from ems_lightning.metrics import eyebrow_iou, length_errors, mle, steps_from_counts

# a coarse setting so the brute-force reference stays small
COARSE = {"grid_spacing": 0.01, "kernel_radius": 0.025, "particle_radius": 0.01}


def _fibers(n: int, seed: int, t: int = 5, offset=(0.0, 0.0, 0.0)) -> np.ndarray:
    rng = np.random.default_rng(seed)
    roots = rng.uniform([-0.05, -0.02, 0.0], [0.05, 0.02, 0.01], (n, 3)) + np.asarray(offset)
    dirs = rng.normal([1.0, 0.3, 0.0], 0.3, (n, 3))
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    return roots[:, None] + np.linspace(0, 0.04, t)[None, :, None] * dirs[:, None]


def _brute_particles(fibers: np.ndarray, spacing: float) -> list[np.ndarray]:
    out = []
    for f in fibers:
        for a, b in zip(f[:-1], f[1:], strict=True):
            k = max(1, math.ceil(np.linalg.norm(b - a) / spacing))
            out += [a + m / k * (b - a) for m in range(k)]
        out.append(f[-1])
    return out


def _brute_inside(g: np.ndarray, particles: list[np.ndarray], r: float, R: float) -> bool:
    wsum, xs = 0.0, np.zeros(3)
    for p in particles:
        s = math.dist(g, p) / R
        w = max(0.0, 1.0 - s * s) ** 3
        wsum, xs = wsum + w, xs + w * p
    return wsum > 0 and math.dist(g, xs / wsum) - r < 0


def _brute_iou(a: np.ndarray, b: np.ndarray, h: float, R: float, r: float) -> float:
    pa, pb = _brute_particles(a, h / 2), _brute_particles(b, h / 2)
    allp = np.array(pa + pb)
    lo = np.floor((allp.min(0) - R - 2 * h) / h) * h
    hi = np.ceil((allp.max(0) + R + 2 * h) / h) * h
    inter = union = 0
    for x in np.arange(lo[0], hi[0] + h / 2, h):
        for y in np.arange(lo[1], hi[1] + h / 2, h):
            for z in np.arange(lo[2], hi[2] + h / 2, h):
                g = np.array([x, y, z])
                ia, ib = _brute_inside(g, pa, r, R), _brute_inside(g, pb, r, R)
                inter += ia and ib
                union += ia or ib
    return inter / union


def test_iou_matches_brute_force():
    a = _fibers(3, seed=0, t=3)
    b = _fibers(3, seed=1, t=3, offset=(0.01, 0.0, 0.0))
    ref = _brute_iou(a, b, COARSE["grid_spacing"], COARSE["kernel_radius"], COARSE["particle_radius"])
    assert 0.05 < ref < 0.95
    assert eyebrow_iou(a, b, **COARSE) == pytest.approx(ref, abs=1e-12)


def test_iou_identical_disjoint_symmetric_deterministic():
    a = _fibers(40, seed=2)
    b = _fibers(40, seed=3)
    assert eyebrow_iou(a, a) == 1.0
    far = a + np.array([0.5, 0.0, 0.0])
    assert eyebrow_iou(a, far) == 0.0
    ab = eyebrow_iou(a, b)
    assert 0.0 < ab < 1.0
    assert eyebrow_iou(b, a) == ab
    assert eyebrow_iou(a, b) == ab
    shifted = [eyebrow_iou(a, a + np.array([dx, 0.0, 0.0])) for dx in (0.002, 0.006, 0.012)]
    assert 1.0 > shifted[0] > shifted[1] > shifted[2] > 0.0


def test_iou_inputs_counts_and_torch():
    a = _fibers(10, seed=4, t=6)
    counts = np.full(10, 6)
    counts[:3] = [1, 2, 4]
    padded = a.copy()
    for i, c in enumerate(counts):
        padded[i, c:] = np.nan  # padding is never read
    pf = PaddedFibers(torch.from_numpy(padded).float(), torch.from_numpy(counts))
    ref = eyebrow_iou(pf, a)
    assert 0.0 < ref < 1.0
    assert eyebrow_iou(padded, a, pred_counts=counts) == pytest.approx(ref, abs=0.02)  # float32 vs float64
    assert eyebrow_iou(torch.from_numpy(padded), torch.from_numpy(a), torch.from_numpy(counts)) == eyebrow_iou(
        padded, a, counts
    )


def test_iou_edge_cases():
    a = _fibers(5, seed=5)
    empty = np.zeros((0, 20, 3))
    assert eyebrow_iou(empty, a) == 0.0
    assert eyebrow_iou(a, empty) == 0.0
    assert eyebrow_iou(empty, empty) == 1.0
    assert eyebrow_iou([], []) == 1.0
    one = a[:, :1]  # fibers of a single point (particles)
    assert eyebrow_iou(one, one) == 1.0
    assert 0.0 < eyebrow_iou(one, a) < 1.0
    single = np.array([[[0.1, 0.2, 0.3]]])
    assert eyebrow_iou(single, single) == 1.0
    # both occupancies empty although both hold fibers (particles far thinner than a voxel): 0/0 := 1 too
    assert eyebrow_iou(a, _fibers(5, seed=6), particle_radius=1e-9) == 1.0
    with pytest.raises(ValueError, match="pred_fibers"):
        eyebrow_iou(np.zeros((3, 3)), a)
    with pytest.raises(ValueError, match="gt_fibers"):
        eyebrow_iou(a, np.full((1, 2, 3), np.nan))
    with pytest.raises(ValueError, match="gt_fibers"):
        eyebrow_iou(a, a, gt_counts=np.zeros(5, dtype=int))
    with pytest.raises(ValueError, match="grid_spacing"):
        eyebrow_iou(a, a, grid_spacing=0)


# ------------------------------------------------------------------------------------------------- MLE
def test_mle_hand_computed():
    s = 0.014
    assert mle([5, 5, 5], [4, 5, 8]) == pytest.approx(s * 4 / 3)
    assert mle(np.array([0, 3]), np.array([2, 3]), step_length=0.01) == pytest.approx(0.01)
    assert mle(torch.tensor([1, 2, 3]), torch.tensor([1, 2, 3])) == 0.0
    assert np.allclose(length_errors([0, 7], [3, 1]), [3 * s, 6 * s])
    # several eyebrows (one of 1 fiber with error 4 steps, one of 3 exact fibers): the paper pools
    # all fibers, 4 s̄ / 4, where the mean of the per-eyebrow means would be 2 s̄. The evaluate task's
    # pooling of per-view rows is tested in test_evaluate_length.py.
    e1, e2 = ([5], [1]), ([5, 5, 5], [5, 5, 5])
    pooled = mle(np.concatenate([e1[0], e2[0]]), np.concatenate([e1[1], e2[1]]))
    assert pooled == pytest.approx(4 * s / 4)
    assert (mle(*e1) + mle(*e2)) / 2 == pytest.approx(2 * s)
    # paper table convention: 100 * mle, e.g. 2.9926 (x1e-2) for the mean-length baseline
    assert 100 * mle([5], [7]) == pytest.approx(2.8)


def test_steps_from_counts():
    assert steps_from_counts([1, 2, 6]).tolist() == [0, 1, 5]
    assert steps_from_counts(torch.tensor([3])).tolist() == [2]
    assert steps_from_counts(np.array([4.0])).dtype == np.int64
    with pytest.raises(ValueError, match="counts"):
        steps_from_counts([0, 2])
    with pytest.raises(ValueError, match="counts"):
        steps_from_counts([[1, 2]])


def test_mle_bad_input():
    with pytest.raises(ValueError, match="pred_steps has 2 fibers"):
        mle([1, 2], [1, 2, 3])
    with pytest.raises(ValueError, match="empty"):
        mle([], [])
    with pytest.raises(ValueError, match="pred_steps"):
        mle([1.5], [1])
    with pytest.raises(ValueError, match="gt_steps"):
        mle([1], [-1])
    with pytest.raises(ValueError, match="gt_steps"):
        mle([1], [np.nan])
    with pytest.raises(ValueError, match="step_length"):
        mle([1], [1], step_length=0)
    with pytest.raises(ValueError, match="pred_steps"):
        mle([True], [1])
