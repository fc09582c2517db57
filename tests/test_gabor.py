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
    default_kernel_size,
    gabor_bank,
    opencv_gabor_orientation,
    smooth_orientation,
)
from ems_lightning.errors import ConfigError
from ems_lightning.registry import ORIENTATION_FILTERS

SKIN, FIBRE = 0.8, 0.25

# The kernel of the previous defaults (σ_u = 1.8, σ_v = 3.6, λ = 4 px).
LEGACY_KERNEL = {"sigma_u": 1.8, "sigma_v": 3.6, "wavelength": 4.0}
# The complete previous configuration: that kernel, the even-only bank, the literal Chai et al.
# refinement (re-filtering the confidence map) and no high-pass pre-filter.
LEGACY = {**LEGACY_KERNEL, "quadrature": False, "refine": "confidence", "highpass_sigma": 0.0}
# Named configurations the behavioural tests run with: the defaults, the defaults with the
# even-only bank, and the previous configuration.
CONFIGS = {"default": {}, "even": {"quadrature": False}, "legacy": LEGACY}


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


_FILTERS: dict[str, GaborOrientationFilter] = {}


def _configured(name: str) -> GaborOrientationFilter:
    """One shared filter per entry of :data:`CONFIGS` (building the banks is the slow part)."""
    if name not in _FILTERS:
        _FILTERS[name] = GaborOrientationFilter(**CONFIGS[name])
    return _FILTERS[name]


def _reference(gray: np.ndarray, filt: GaborOrientationFilter) -> tuple[np.ndarray, np.ndarray]:
    """The OpenCV reference run with every setting of ``filt``."""
    return opencv_gabor_orientation(
        gray,
        filt.bank[:, 0].numpy(),
        refine_passes=filt.refine_passes,
        invert=filt.invert,
        interpolate=filt.interpolate,
        bank_odd=None if filt.bank_odd is None else filt.bank_odd[:, 0].numpy(),
        refine=filt.refine,
        refine_sigma=filt.refine_sigma,
        highpass_sigma=filt.highpass_sigma,
    )


def _border_tie_margin(filt: GaborOrientationFilter) -> int:
    """Width of the border band where θ may legitimately depend on float rounding.

    On the outermost rows and columns reflect-101 padding makes the image locally mirror-symmetric,
    so kernels θ and π − θ respond *exactly* equally there and rounding picks either (the confidence
    is the same for both). ``refine="confidence"`` re-filters only the confidence, so the ambiguity
    stays on that one pixel ring; ``refine="coherence"`` averages the double-angle vectors, and each
    pass carries the ring's choice one smoothing radius (3σ rounded up) further inwards.
    """
    if filt.refine == "confidence" or filt.refine_passes == 0:
        return 1
    return 1 + filt.refine_passes * int(math.ceil(3 * filt.refine_sigma))


def test_bank_shape_and_normalisation() -> None:
    bank = gabor_bank(num_orientations=16, size=15, dtype=torch.float64)
    assert bank.shape == (16, 1, 15, 15)
    flat = bank.flatten(1)
    assert torch.allclose(flat.sum(1), torch.zeros(16, dtype=torch.float64), atol=1e-12)
    assert torch.allclose(flat.norm(dim=1), torch.ones(16, dtype=torch.float64))
    # Kernel N/2 (θ = 90°) is kernel 0 (θ = 0°) transposed.
    assert torch.allclose(bank[8, 0], bank[0, 0].T, atol=1e-12)


def test_odd_bank_is_the_quadrature_partner() -> None:
    even = gabor_bank(num_orientations=16, size=15, dtype=torch.float64)
    odd = gabor_bank(num_orientations=16, size=15, dtype=torch.float64, phase="odd")
    assert odd.shape == even.shape
    flat = odd.flatten(1)
    assert torch.allclose(flat.sum(1), torch.zeros(16, dtype=torch.float64), atol=1e-12)
    assert torch.allclose(flat.norm(dim=1), torch.ones(16, dtype=torch.float64))
    # Even kernels are point-symmetric, odd ones point-antisymmetric, hence orthogonal pairs.
    torch.testing.assert_close(even, even.flip(-1, -2), atol=1e-12, rtol=0)
    torch.testing.assert_close(odd, -odd.flip(-1, -2), atol=1e-12, rtol=0)
    pair = (even.flatten(1) * flat).sum(1)
    assert torch.allclose(pair, torch.zeros(16, dtype=torch.float64), atol=1e-12)
    # Transposing swaps u and v, which maps θ = 0 to θ = 90° but flips the normal's side.
    assert torch.allclose(odd[8, 0], -odd[0, 0].T, atol=1e-12)


@pytest.mark.parametrize("params", [{}, LEGACY_KERNEL], ids=["default", "legacy"])
def test_bank_orientation_sign_convention(params: dict) -> None:
    """Kernel i's positive centre lobe lies along θ_i measured from +u toward +v with v pointing down.

    ``k[i, c + v, c + u]`` is the weight at offset (u, v). The even kernel's negative side lobes lie
    at λ/4 < |b| < 3λ/4 across the line, so the across probes are 2 px for the axis kernels and
    √2 px for the diagonal ones (inside that band for λ = 3 and λ = 4 alike); the odd kernel is zero
    on the line and positive on the side of the normal (−sin θ_i, cos θ_i).
    """
    n = 8
    even = gabor_bank(num_orientations=n, size=15, **params)[:, 0]
    odd = gabor_bank(num_orientations=n, size=15, phase="odd", **params)[:, 0]
    c = 7

    def at(k: torch.Tensor, u: int, v: int) -> float:
        return float(k[c + v, c + u])

    # (kernel index, unit step along θ_i on the pixel grid, across-probe scale)
    cases = [
        (0, (1, 0), 2),  # θ = 0: the line runs along +u, i.e. along the centre row
        (n // 4, (1, 1), 1),  # θ = 45°: direction (1, 1) -> down-right on screen = the main diagonal
        (n // 2, (0, 1), 2),  # θ = 90°: along +v, down the centre column
        (3 * n // 4, (-1, 1), 1),  # θ = 135°: direction (−1, 1) -> the anti-diagonal
    ]
    for i, (du, dv), s in cases:
        nu, nv = -dv, du  # the normal (−sin θ_i, cos θ_i), up to a positive factor
        for t in (1, 2):
            assert at(even[i], t * du, t * dv) > 0 and at(even[i], -t * du, -t * dv) > 0, (i, t)
            assert abs(at(odd[i], t * du, t * dv)) < 1e-6, (i, t)
        assert at(even[i], s * nu, s * nv) < 0 and at(even[i], -s * nu, -s * nv) < 0, i
        assert at(odd[i], nu, nv) > 0 > at(odd[i], -nu, -nv), i


@pytest.mark.parametrize("config", list(CONFIGS))
@pytest.mark.parametrize("angle", [0.0, 30.0, 60.0, 90.0, 120.0, 150.0, 7.0, 172.0])
def test_straight_lines_recover_their_angle(config: str, angle: float) -> None:
    filt = _configured(config)
    gray, mask = _line_image(angle)
    field = filt(torch.from_numpy(gray)[None, None])
    err = angular_error_deg(field.theta[0, 0].numpy(), math.radians(angle))
    assert mask.sum() > 50
    assert np.median(err[mask]) < 5.0, f"median error {np.median(err[mask]):.2f} deg at {angle} deg"
    # The fibre is where the confidence is: brighter on the line than on the skin around it.
    conf = field.confidence[0, 0].numpy()
    assert np.median(conf[mask]) > 5 * np.median(conf[~mask])


@pytest.mark.parametrize(
    ("thickness", "kwargs"),
    [
        (1, {}),
        (1, {"quadrature": False}),
        (2, {}),
        (2, {**LEGACY, "refine_passes": 0}),
    ],
    ids=["thin-default", "thin-even", "thick-default", "thick-legacy-no-refine"],
)
def test_thin_and_thick_lines(thickness: int, kwargs: dict) -> None:
    """Direct cv2 AA lines: thickness 1 (≈1.35 px) and thickness 2 (≈3.4 px, wider than λ = 3).

    The default coherence refinement keeps thick lines right; the legacy configuration's literal
    re-filtering refinement is documented to misorient the edge pixels of fibres much wider than
    λ/2, so that case runs without refinement (as it always did).
    """
    filt = GaborOrientationFilter(**kwargs)
    for angle in (0.0, 90.0, 30.0, 150.0):
        gray, mask = _line_image(angle, supersample=1, thickness=thickness)
        field = filt(torch.from_numpy(gray)[None, None])
        err = angular_error_deg(field.theta[0, 0].numpy(), math.radians(angle))
        assert np.median(err[mask]) < 5.0, (thickness, angle, np.median(err[mask]))


def test_invert_flag_matches_inverted_image() -> None:
    """With the even-only bank (polarity-sensitive; the quadrature energy ignores polarity, see below, so it
    could not tell whether ``invert`` did anything), ``invert`` on an image equals no ``invert`` on its negative."""
    gray = torch.from_numpy(_random_image(40, 40))[None, None]
    dark = GaborOrientationFilter(refine_passes=1, quadrature=False)(gray)
    bright = GaborOrientationFilter(refine_passes=1, quadrature=False, invert=False)(1.0 - gray)
    torch.testing.assert_close(dark.theta, bright.theta)
    torch.testing.assert_close(dark.confidence, bright.confidence)


def test_quadrature_energy_ignores_polarity() -> None:
    """sqrt(even² + odd²) is the same for an image and its negative: with the default quadrature
    bank ``invert`` changes nothing (off the border band), while the even-only bank tells dark
    fibres from bright ones."""
    gray = torch.from_numpy(_random_image(48, 56))[None, None]
    quad = GaborOrientationFilter()
    m = _border_tie_margin(quad)
    a, b = quad(gray), GaborOrientationFilter(invert=False)(gray)
    inner = (..., slice(m, -m), slice(m, -m))
    assert angular_error_deg(a.theta[inner], b.theta[inner]).max() < 0.01
    torch.testing.assert_close(a.confidence[inner], b.confidence[inner], atol=1e-5, rtol=1e-4)
    a, b = GaborOrientationFilter(quadrature=False)(gray), GaborOrientationFilter(quadrature=False, invert=False)(gray)
    assert angular_error_deg(a.theta[inner], b.theta[inner]).median() > 5.0


@pytest.mark.parametrize("refine", ["confidence", "coherence"])
@pytest.mark.parametrize("quadrature", [True, False], ids=["quadrature", "even"])
def test_torch_matches_opencv_reference(quadrature: bool, refine: str) -> None:
    filt = GaborOrientationFilter(quadrature=quadrature, refine=refine, highpass_sigma=0.0)
    _assert_matches_reference(filt, _random_image())


def test_torch_matches_opencv_reference_default_settings(filt: GaborOrientationFilter) -> None:
    assert filt.quadrature and filt.refine == "coherence" and filt.highpass_sigma > 0
    _assert_matches_reference(filt, _random_image())


@pytest.mark.parametrize(
    "highpass_sigma",
    [
        0.0,
        pytest.param(
            None,
            id="default",
        ),
    ],
)
def test_single_pass_confidence_matches_reference_up_to_the_border(highpass_sigma: float | None) -> None:
    """Without refinement the confidence is immune to the border θ / π − θ ties, so torch and OpenCV
    must agree on every pixel, border included -- this checks the pre-filter's border handling."""
    kwargs = {} if highpass_sigma is None else {"highpass_sigma": highpass_sigma}
    filt = GaborOrientationFilter(refine_passes=0, **kwargs)
    gray = _random_image()
    _, conf_cv = _reference(gray, filt)
    conf_t = filt(torch.from_numpy(gray)[None, None]).confidence[0, 0].numpy()
    assert np.abs(conf_t - conf_cv).max() < 1e-5 * float(conf_cv.max())


def _assert_matches_reference(filt: GaborOrientationFilter, gray: np.ndarray) -> None:
    theta_cv, conf_cv = _reference(gray, filt)
    field = filt(torch.from_numpy(gray)[None, None])
    theta_t, conf_t = field.theta[0, 0].numpy(), field.confidence[0, 0].numpy()
    assert theta_cv.shape == conf_cv.shape == gray.shape
    assert theta_cv.dtype == conf_cv.dtype == np.float32
    diff = angular_error_deg(theta_t, theta_cv)
    assert np.median(diff) < 1.0
    # Off the border band of exact θ / π − θ ties (see _border_tie_margin) they agree everywhere.
    m = _border_tie_margin(filt)
    inner = (slice(m, -m), slice(m, -m))
    assert np.mean(diff[inner] > 1.0) < 0.005
    scale = float(conf_cv.max())
    err = np.abs(conf_t - conf_cv)
    assert np.median(err) < 1e-4 * scale
    assert np.mean(err[inner] < 1e-3 * scale) > 0.99


def test_batch_equals_single_images(filt: GaborOrientationFilter) -> None:
    a, b = _random_image(seed=2), _random_image(seed=3)
    batch = filt(torch.from_numpy(np.stack([a, b]))[:, None])
    assert isinstance(batch, OrientationField)
    assert batch.theta.shape == batch.confidence.shape == (2, 1, *a.shape)
    assert batch.double_angle().shape == (2, 2, *a.shape)
    # Batched and single convolutions round differently, which is enough to flip the exact border
    # ties (see _border_tie_margin); off that band the results agree to rounding.
    m = _border_tie_margin(filt)
    inner = (..., slice(m, -m), slice(m, -m))
    for i, img in enumerate((a, b)):
        single = filt(torch.from_numpy(img)[None, None])
        dtheta = angular_error_deg(batch.theta[i : i + 1][inner], single.theta[inner])
        assert dtheta.max() < math.degrees(1e-5)
        torch.testing.assert_close(batch.confidence[i : i + 1][inner], single.confidence[inner], atol=1e-5, rtol=1e-5)


def test_output_ranges_and_double_angle(filt: GaborOrientationFilter) -> None:
    field = filt(torch.from_numpy(_random_image(40, 48))[None, None])
    assert field.theta.min() >= 0 and field.theta.max() < math.pi
    assert field.confidence.min() >= 0
    da = field.double_angle()
    torch.testing.assert_close(da[:, 0:1], torch.cos(2 * field.theta))
    torch.testing.assert_close(da[:, 1:2], torch.sin(2 * field.theta))
    torch.testing.assert_close(da.norm(dim=1), torch.ones(1, 40, 48))


def test_coherence_smoothing_keeps_theta_below_pi() -> None:
    # Near-horizontal fibres just below π (the largest float32 values in [0, π)) and just above 0.
    theta = torch.cat([torch.linspace(math.pi - 3e-7, math.pi - 1e-7, 64), torch.linspace(0.0, 3e-7, 64)])
    theta = theta.clamp_max(float(np.nextafter(np.float32(math.pi), np.float32(0)))).view(1, 1, 8, 16)
    assert theta.max() < math.pi
    out = smooth_orientation(OrientationField(theta, torch.ones_like(theta)), 0.7)
    assert out.theta.min() >= 0 and out.theta.max() < math.pi


def test_gradients_flow_to_the_input(filt: GaborOrientationFilter) -> None:
    """The default configuration (quadrature energy, coherence refinement) is differentiable."""
    assert filt.quadrature and filt.refine == "coherence"
    gray = torch.from_numpy(_random_image(40, 48))[None, None].requires_grad_(True)
    field = filt(gray)
    (field.confidence.sum() + field.double_angle().mul(field.confidence).sum()).backward()
    assert gray.grad is not None
    assert torch.isfinite(gray.grad).all()
    assert gray.grad.abs().sum() > 0


def test_gradcheck_small_image() -> None:
    """Finite differences agree with autograd (argmax is piecewise constant, the rest is smooth).

    The legacy configuration (even-only bank, confidence refinement): its confidence is a smooth
    function of the image everywhere, the border ring included.
    """
    filt = GaborOrientationFilter(num_orientations=8, size=7, refine_passes=1, **LEGACY).double()
    gray = torch.from_numpy(_random_image(10, 11, seed=4)).double()[None, None].requires_grad_(True)
    assert torch.autograd.gradcheck(lambda x: filt(x).confidence, (gray,), eps=1e-6, atol=1e-5, fast_mode=True)


def test_gradcheck_default_configuration_interior() -> None:
    """The same with quadrature energy, coherence refinement and the high-pass pre-filter.

    Checked off the border band: there θ flips between exactly tied kernels θ and π − θ under any
    perturbation (see :func:`_border_tie_margin`), and coherence smoothing carries that jump inwards.
    The double-angle vector weighted by the confidence is checked instead of θ, which wraps at 0/π.
    """
    filt = GaborOrientationFilter(num_orientations=8, size=7, refine_passes=1).double()
    assert filt.quadrature and filt.refine == "coherence" and filt.highpass_sigma > 0
    m = _border_tie_margin(filt)
    gray = torch.from_numpy(_random_image(16, 17, seed=4)).double()[None, None].requires_grad_(True)

    def fn(x: torch.Tensor) -> torch.Tensor:
        field = filt(x)
        return torch.cat([field.confidence, field.double_angle() * field.confidence], 1)[..., m:-m, m:-m]

    assert torch.autograd.gradcheck(fn, (gray,), eps=1e-6, atol=1e-5, fast_mode=True)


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
    with pytest.raises(ValueError, match=r"expected gray of shape \(B, 1, H, W\), got \(1, 3, 32, 32\)"):
        filt(torch.rand(1, 3, 32, 32))
    with pytest.raises(ValueError, match=r"expected gray of shape .* got \(32, 32\)"):
        filt(torch.rand(32, 32))
    with pytest.raises(ValueError, match="floating-point"):
        filt(torch.randint(0, 255, (1, 1, 32, 32)))
    # The default kernel is 15 px (σ_v = 2.5): an image side of 7 = k // 2 is too small, 8 is enough.
    assert filt.kernel_size == default_kernel_size(1.0, 2.5) == 15
    half = filt.kernel_size // 2
    for h, w in ((half, half), (half, 32), (32, half)):
        with pytest.raises(ValueError, match=rf"image \({h}, {w}\) is too small for a 15px kernel"):
            filt(torch.rand(1, 1, h, w))
    assert filt(torch.rand(1, 1, half + 1, half + 1)).theta.shape == (1, 1, half + 1, half + 1)


def test_rejects_bad_config() -> None:
    with pytest.raises(ConfigError, match="phase must be 'even' or 'odd'"):
        gabor_bank(phase="quadrature")
    with pytest.raises(ConfigError, match="refine must be one of"):
        GaborOrientationFilter(refine="smooth")
    with pytest.raises(ConfigError, match="refine_sigma must be > 0"):
        GaborOrientationFilter(refine_sigma=0.0)
