"""Behavioural tests of the Gabor filter-bank orientation estimator (:mod:`ems_lightning.data.gabor`)."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest
import torch

from ems_lightning.data.gabor import (
    GaborOrientationFilter,
    OrientationField,
    angular_error_deg,
    gabor_bank,
    opencv_gabor_orientation,
)
from ems_lightning.registry import ORIENTATION_FILTERS

SKIN, FIBRE = 0.8, 0.25


def _line_image(
    angle_deg: float, size: int = 96, supersample: int = 4, thickness: int = 4, seed: int = 0
) -> tuple[np.ndarray, np.ndarray]:
    """A dark anti-aliased straight line through the centre on light noisy skin.

    The line is drawn with ``cv2.line(..., LINE_AA)`` on a ``supersample``-times larger canvas and
    area-averaged down; OpenCV's AA line of thickness t is about 2t − 0.6 px wide, so the defaults give
    a line ≈ 1.85 px wide. The direction is ``angle_deg`` from +u toward +v (v down).

    Returns:
        ``(gray (H, W) float32 in [0, 1], mask (H, W) bool)`` -- mask = pixels at least half covered by
        the line and away from the image border.
    """
    s = supersample
    big = np.zeros((size * s, size * s), np.uint8)
    t = math.radians(angle_deg)
    # Pixel centre (u, v) sits at (s*u + (s-1)/2) on the fine canvas; 4 fractional bits via shift.
    cu = cv = (s * (size - 1) / 2 + (s - 1) / 2) * 16
    half = 2 * size * s * 16
    p1 = (round(cu - half * math.cos(t)), round(cv - half * math.sin(t)))
    p2 = (round(cu + half * math.cos(t)), round(cv + half * math.sin(t)))
    cv2.line(big, p1, p2, 255, thickness, cv2.LINE_AA, shift=4)
    cover = cv2.resize(big.astype(np.float32) / 255.0, (size, size), interpolation=cv2.INTER_AREA)
    rng = np.random.default_rng(seed)
    skin = SKIN + rng.normal(0.0, 0.03, (size, size))
    gray = np.clip(skin * (1.0 - cover) + FIBRE * cover, 0.0, 1.0).astype(np.float32)
    mask = cover > 0.5
    margin = 12
    mask[:margin] = mask[-margin:] = False
    mask[:, :margin] = mask[:, -margin:] = False
    return gray, mask


def _random_image(h: int = 56, w: int = 72, seed: int = 1) -> np.ndarray:
    """Smoothed noise plus a few random dark strokes: a 'random-ish' hair-like test image."""
    rng = np.random.default_rng(seed)
    img = cv2.GaussianBlur(rng.random((h, w)).astype(np.float32), (0, 0), 1.5) * 0.4 + 0.5
    for _ in range(12):
        p1 = tuple(int(x) for x in rng.integers(0, [w, h]))
        p2 = tuple(int(x) for x in rng.integers(0, [w, h]))
        cv2.line(img, p1, p2, float(rng.uniform(0.1, 0.4)), 1, cv2.LINE_AA)
    return np.clip(img + rng.normal(0, 0.02, (h, w)), 0, 1).astype(np.float32)


@pytest.fixture(scope="module")
def filt() -> GaborOrientationFilter:
    return GaborOrientationFilter()


def test_bank_shape_and_normalisation() -> None:
    bank = gabor_bank(num_orientations=16, size=15, dtype=torch.float64)
    assert bank.shape == (16, 1, 15, 15)
    flat = bank.flatten(1)
    assert torch.allclose(flat.sum(1), torch.zeros(16, dtype=torch.float64), atol=1e-12)
    assert torch.allclose(flat.norm(dim=1), torch.ones(16, dtype=torch.float64))
    # Kernel N/2 (θ = 90°) is kernel 0 (θ = 0°) transposed.
    assert torch.allclose(bank[8, 0], bank[0, 0].T, atol=1e-12)


def test_bank_orientation_sign_convention() -> None:
    """Kernel i's positive centre lobe lies along θ_i measured from +u toward +v with v pointing down."""
    n = 8
    k = gabor_bank(num_orientations=n, size=15)[:, 0]
    c = 7
    # θ = 0: the line runs along +u, i.e. along the centre row.
    assert k[0, c, c + 2] > 0 and k[0, c + 2, c] < 0
    # θ = 45° (i = N/4): direction (u, v) = (1, 1) -> down-right on screen = the main diagonal.
    assert k[n // 4, c + 2, c + 2] > 0 and k[n // 4, c - 2, c + 2] < 0
    # θ = 135° (i = 3N/4): direction (−1, 1) -> the anti-diagonal.
    assert k[3 * n // 4, c - 2, c + 2] > 0 and k[3 * n // 4, c + 2, c + 2] < 0


@pytest.mark.parametrize("angle", [0.0, 30.0, 60.0, 90.0, 120.0, 150.0, 7.0, 172.0])
def test_straight_lines_recover_their_angle(filt: GaborOrientationFilter, angle: float) -> None:
    gray, mask = _line_image(angle)
    field = filt(torch.from_numpy(gray)[None, None])
    err = angular_error_deg(field.theta[0, 0].numpy(), math.radians(angle))
    assert mask.sum() > 50
    assert np.median(err[mask]) < 5.0, f"median error {np.median(err[mask]):.2f} deg at {angle} deg"
    # The fibre is where the confidence is: brighter on the line than on the skin around it.
    conf = field.confidence[0, 0].numpy()
    assert np.median(conf[mask]) > 5 * np.median(conf[~mask])


@pytest.mark.parametrize(("thickness", "passes"), [(1, 3), (2, 0)])
def test_thin_and_thick_lines(thickness: int, passes: int) -> None:
    """Direct cv2 AA lines: thickness 1 (≈1.35 px) with the default refinement, and thickness 2
    (≈3.4 px, wider than the design range) without it -- refinement is documented to misorient the
    edge pixels of fibres much wider than λ/2."""
    filt = GaborOrientationFilter(refine_passes=passes)
    for angle in (0.0, 90.0, 30.0):
        gray, mask = _line_image(angle, supersample=1, thickness=thickness)
        field = filt(torch.from_numpy(gray)[None, None])
        err = angular_error_deg(field.theta[0, 0].numpy(), math.radians(angle))
        assert np.median(err[mask]) < 5.0, (thickness, angle, np.median(err[mask]))


def test_invert_flag_matches_inverted_image() -> None:
    gray = torch.from_numpy(_random_image(40, 40))[None, None]
    dark = GaborOrientationFilter(refine_passes=1)(gray)
    bright = GaborOrientationFilter(refine_passes=1, invert=False)(1.0 - gray)
    torch.testing.assert_close(dark.theta, bright.theta)
    torch.testing.assert_close(dark.confidence, bright.confidence)


def test_torch_matches_opencv_reference(filt: GaborOrientationFilter) -> None:
    gray = _random_image()
    theta_cv, conf_cv = opencv_gabor_orientation(gray, filt.bank[:, 0].numpy(), refine_passes=3)
    field = filt(torch.from_numpy(gray)[None, None])
    theta_t, conf_t = field.theta[0, 0].numpy(), field.confidence[0, 0].numpy()
    assert theta_cv.shape == conf_cv.shape == gray.shape
    assert theta_cv.dtype == conf_cv.dtype == np.float32
    diff = angular_error_deg(theta_t, theta_cv)
    assert np.median(diff) < 1.0
    # On the outermost rows/columns reflect-101 padding makes the image locally mirror-symmetric, so
    # kernels θ and π − θ tie exactly there and rounding picks either; everywhere else they agree.
    assert np.mean(diff[1:-1, 1:-1] > 1.0) < 0.005
    scale = float(conf_cv.max())
    assert np.median(np.abs(conf_t - conf_cv)) < 1e-4 * scale
    assert np.mean(np.abs(conf_t - conf_cv) < 1e-3 * scale) > 0.99


def test_batch_equals_single_images(filt: GaborOrientationFilter) -> None:
    a, b = _random_image(seed=2), _random_image(seed=3)
    batch = filt(torch.from_numpy(np.stack([a, b]))[:, None])
    assert isinstance(batch, OrientationField)
    assert batch.theta.shape == batch.confidence.shape == (2, 1, *a.shape)
    assert batch.double_angle().shape == (2, 2, *a.shape)
    for i, img in enumerate((a, b)):
        single = filt(torch.from_numpy(img)[None, None])
        torch.testing.assert_close(batch.theta[i : i + 1], single.theta, atol=1e-5, rtol=0)
        torch.testing.assert_close(batch.confidence[i : i + 1], single.confidence, atol=1e-5, rtol=1e-5)


def test_output_ranges_and_double_angle(filt: GaborOrientationFilter) -> None:
    field = filt(torch.from_numpy(_random_image(40, 48))[None, None])
    assert field.theta.min() >= 0 and field.theta.max() < math.pi
    assert field.confidence.min() >= 0
    da = field.double_angle()
    torch.testing.assert_close(da[:, 0:1], torch.cos(2 * field.theta))
    torch.testing.assert_close(da[:, 1:2], torch.sin(2 * field.theta))
    torch.testing.assert_close(da.norm(dim=1), torch.ones(1, 40, 48))


def test_gradients_flow_to_the_input(filt: GaborOrientationFilter) -> None:
    gray = torch.from_numpy(_random_image(40, 48))[None, None].requires_grad_(True)
    field = filt(gray)
    (field.confidence.sum() + field.theta.sin().sum()).backward()
    assert gray.grad is not None
    assert torch.isfinite(gray.grad).all()
    assert gray.grad.abs().sum() > 0


def test_gradcheck_small_image() -> None:
    """Finite differences agree with autograd (argmax is piecewise constant, the rest is smooth)."""
    filt = GaborOrientationFilter(num_orientations=8, size=7, refine_passes=1).double()
    gray = torch.from_numpy(_random_image(10, 11, seed=4)).double()[None, None].requires_grad_(True)
    assert torch.autograd.gradcheck(lambda x: filt(x).confidence, (gray,), eps=1e-6, atol=1e-5, fast_mode=True)


def test_angular_error_deg_is_undirected() -> None:
    assert angular_error_deg(math.radians(179.0), math.radians(1.0)) == pytest.approx(2.0)
    assert angular_error_deg(0.0, math.pi / 2) == pytest.approx(90.0)
    assert angular_error_deg(0.3, 0.3 + 5 * math.pi) == pytest.approx(0.0, abs=1e-9)
    t = angular_error_deg(torch.tensor([0.1, 3.0]), torch.tensor([0.1 + math.pi, 0.0]))
    assert isinstance(t, torch.Tensor)
    torch.testing.assert_close(t, torch.tensor([0.0, math.degrees(math.pi - 3.0)]), atol=1e-4, rtol=0)
    grid = angular_error_deg(np.linspace(-7, 7, 101)[:, None], np.linspace(-7, 7, 101)[None, :])
    assert grid.min() >= 0 and grid.max() <= 90


def test_registry_lookup() -> None:
    cls = ORIENTATION_FILTERS.get("gabor")
    assert cls is GaborOrientationFilter
    obj = cls(num_orientations=16, refine_passes=0)
    out = obj(torch.full((1, 1, 24, 24), 0.5))
    assert out.theta.shape == (1, 1, 24, 24)
    assert obj.state_dict() == {}


def test_rejects_bad_input(filt: GaborOrientationFilter) -> None:
    with pytest.raises(ValueError):
        filt(torch.rand(1, 3, 32, 32))
    with pytest.raises(ValueError):
        filt(torch.rand(32, 32))
    with pytest.raises(ValueError):
        filt(torch.rand(1, 1, 8, 8))  # smaller than the kernel
