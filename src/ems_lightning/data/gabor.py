"""Dense 2D hair orientation maps from a bank of rotated Gabor filters.

The EMS paper computes the orientation map "with a bank of rotated filters that detects the
dominant orientation at each pixel (Luo et al. 2012), then enhances it with 3 passes of iterative
refinement (Chai et al. 2012)". This module implements exactly that, twice:

* :class:`GaborOrientationFilter` -- batched torch implementation (one ``conv2d`` call with the
  whole bank per pass), differentiable through the responses, CPU or GPU. Registered as
  ``ORIENTATION_FILTERS["gabor"]``.
* :func:`opencv_gabor_orientation` -- the same computation with one ``cv2.filter2D`` per kernel on
  a single ``(H, W)`` image; the reference used by the equality test and ``tools/bench_gabor.py``.

Conventions (see :mod:`ems_lightning.geometry`): pixel centres on integers, u to the right, v
*down*; an orientation θ is the direction of a fibre measured from +u toward +v, undirected
(θ ≡ θ + π) and reported in [0, π); its double-angle form is (cos 2θ, sin 2θ).

Default pipeline (every step is a constructor option of :class:`GaborOrientationFilter`):

0. ``invert`` (dark fibres → bright ridges) and a high-pass ``I − G_σ ∗ I`` (``highpass_sigma``)
   that removes the dark band of a brow, whose outline would otherwise pull the bank toward the
   band's direction.
1. ``F_i = K_i ⋆ I`` for the N kernels (correlation, reflect-101 borders). Kernel ``K_i`` is an even
   Gabor whose *positive* centre lobe lies along θ_i = i·π/N. With ``quadrature=True`` (default)
   its odd partner is applied too and ``F_i = sqrt(even² + odd²)``, the phase-invariant local
   energy (then dark and bright fibres respond alike, so ``invert`` no longer matters).
2. θ = θ_{i*} with ``i* = argmax_i F_i``, refined to sub-bin precision by a parabola through the
   three responses around the peak (circularly in i).
3. Confidence, the Paris et al. (2004) measure also used by Luo et al. (2012): the root-mean-square
   deviation of the (half-wave rectified) responses from the peak, weighted by the angular distance::

       w = sqrt( (1/N) Σ_i sin²(θ_i − θ) · (F⁺_i − F⁺_max)² ),    F⁺ = max(F, 0)

   sin² equals the squared angular distance to second order, is π-periodic, and lets the sum be
   accumulated from three channel moments (weights 1, cos 2θ_i, sin 2θ_i).
4. ``refine_passes`` (paper: 3) passes of refinement, either

   * ``refine="coherence"`` (default): confidence-weighted Gaussian smoothing of the double-angle
     field (σ = ``refine_sigma``), see :func:`smooth_orientation`; or
   * ``refine="confidence"``: Chai et al. (2012) literally — run the bank again on the previous
     pass's confidence map.

   On the project's synthetic photos (sub-pixel fibres crossing in a herringbone) the coherence
   passes, quadrature energy and the high-pass each lower the median error against the rendered
   orientation; ``tools/measure_dataset.py`` reports the figure. ``quadrature=False,
   refine="confidence", highpass_sigma=0`` (with ``sigma_u=2, sigma_v=3.6, wavelength=4.5``) is the
   plain even-filter bank with the literal refinement.

Within about ``1 + refine_passes·⌈3σ⌉`` pixels of the image border, reflect padding can make the
kernels θ and π−θ tie exactly; rounding then decides between them, so θ there may differ between
a batched and a single-image call (or between torch and OpenCV).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch
import torch.nn.functional as F

from ..errors import ConfigError
from ..registry import ORIENTATION_FILTERS

__all__ = [
    "OrientationField",
    "GaborOrientationFilter",
    "angular_error_deg",
    "bank_angles",
    "default_kernel_size",
    "gabor_bank",
    "opencv_gabor_orientation",
]

# Defaults, chosen by the median angular error against the rendered orientation on fiber pixels
# of the synthetic photos at the default 384x160 resolution (tools/measure_dataset.py):
# sub-pixel fibres crossing in a herringbone need a short, narrow kernel (σ_u = 1, σ_v = 2.5,
# λ = 3 px), phase-invariant quadrature energy instead of the even response alone, and
# coherence refinement (confidence-weighted double-angle smoothing, σ = 0.7 px per pass) after a
# high-pass pre-filter (σ = 1.5 px) that removes the dark band of the brow; the
# literal Chai et al. refinement (re-filtering the confidence map) stays available as
# ``refine="confidence"`` and, like the even-only bank, is measurably worse on these images.
DEFAULT_NUM_ORIENTATIONS = 32
DEFAULT_SIGMA_U = 1.0
DEFAULT_SIGMA_V = 2.5
DEFAULT_WAVELENGTH = 3.0

# Smallest value under the square root of the confidence (keeps sqrt's gradient finite).
_CONF_FLOOR = 1e-20
# A parabola through the three responses around the peak is only fitted where it is this curved.
_CURV_EPS = 1e-12


def default_kernel_size(sigma_u: float, sigma_v: float, truncate: float = 2.5) -> int:
    """Odd kernel side that covers ``truncate`` standard deviations of the wider envelope axis.

    Args:
        sigma_u: envelope std across the line, pixels.
        sigma_v: envelope std along the line, pixels.
        truncate: half-width in units of the larger sigma.

    Returns:
        ``2 * ceil(truncate * max(sigma_u, sigma_v)) + 1`` (at least 3).
    """
    half = max(1, int(math.ceil(truncate * max(sigma_u, sigma_v) - 1e-6)))
    return 2 * half + 1


def bank_angles(num_orientations: int) -> np.ndarray:
    """Line directions of the bank, ``θ_i = i·π/N`` in radians; shape ``(N,)`` float64."""
    return np.arange(num_orientations, dtype=np.float64) * (math.pi / num_orientations)


def gabor_bank(
    num_orientations: int = DEFAULT_NUM_ORIENTATIONS,
    sigma_u: float = DEFAULT_SIGMA_U,
    sigma_v: float = DEFAULT_SIGMA_V,
    wavelength: float = DEFAULT_WAVELENGTH,
    size: int | None = None,
    dtype: torch.dtype = torch.float32,
    device: torch.device | str | None = None,
    phase: str = "even",
) -> torch.Tensor:
    """Build a bank of real Gabor kernels tuned to thin bright lines (even = cosine phase, odd = sine).

    In the kernel's own frame, ``b`` runs *across* the line and ``a`` *along* it; for kernel ``i``
    with line direction ``θ_i = i·π/N`` (from +u toward +v, v down) a pixel offset (u, v) maps to
    ``a = u cosθ_i + v sinθ_i`` and ``b = −u sinθ_i + v cosθ_i``. The kernel is::

        K_i(u, v) = exp(−b²/(2σ_u²) − a²/(2σ_v²)) · cos(2π b / λ)

    then made zero-mean by subtracting a multiple of its envelope (so the DC removal stays
    inside the window) and scaled to unit L2 norm. Unit energy matters: with λ near the 2-px
    Nyquist limit, point-sampled kernels at 0°/90° have visibly different coefficient sums than
    oblique ones, and normalising the positive sum instead biases the argmax toward the axes by
    up to 5°; equal-energy kernels respond equally to white noise and to lines of their own angle.

    Args:
        num_orientations: N, the number of directions sampled uniformly in [0, π).
        sigma_u: envelope std across the line (the oscillation axis), pixels.
        sigma_v: envelope std along the line, pixels; larger = sharper angular tuning but less
            tolerance to curvature.
        wavelength: carrier period λ across the line, pixels; the positive centre lobe is λ/2 wide.
        size: odd kernel side; ``None`` picks :func:`default_kernel_size`.
        dtype: dtype of the result.
        device: device of the result.
        phase: ``"even"`` (cos carrier, line detector) or ``"odd"`` (sin carrier, its quadrature
            partner, for phase-invariant energy).

    Returns:
        Tensor ``(N, 1, k, k)``; ``[i, 0, r, c]`` is the weight at offset (u, v) = (c − k//2, r − k//2).

    Raises:
        ConfigError: on a non-positive parameter or an even ``size``.
    """
    if num_orientations < 1:
        raise ConfigError(f"gabor: num_orientations must be >= 1, got {num_orientations}")
    if min(sigma_u, sigma_v, wavelength) <= 0:
        raise ConfigError(f"gabor: sigma_u, sigma_v and wavelength must be > 0, got {sigma_u}, {sigma_v}, {wavelength}")
    if size is None:
        size = default_kernel_size(sigma_u, sigma_v)
    if size < 3 or size % 2 != 1:
        raise ConfigError(f"gabor: kernel size must be odd and >= 3, got {size}")
    half = size // 2
    coords = torch.arange(-half, half + 1, dtype=torch.float64)
    v, u = torch.meshgrid(coords, coords, indexing="ij")  # rows = v, columns = u
    theta = torch.as_tensor(bank_angles(num_orientations)).view(-1, 1, 1)
    cos_t, sin_t = torch.cos(theta), torch.sin(theta)
    along = u * cos_t + v * sin_t
    across = -u * sin_t + v * cos_t
    envelope = torch.exp(-0.5 * (across / sigma_u) ** 2 - 0.5 * (along / sigma_v) ** 2)
    if phase not in ("even", "odd"):
        raise ConfigError(f"gabor: phase must be 'even' or 'odd', got {phase!r}")
    carrier = torch.cos if phase == "even" else torch.sin
    kernel = envelope * carrier((2.0 * math.pi / wavelength) * across)
    dc = kernel.sum(dim=(1, 2), keepdim=True) / envelope.sum(dim=(1, 2), keepdim=True)
    kernel = kernel - dc * envelope
    kernel = kernel / kernel.square().sum(dim=(1, 2), keepdim=True).sqrt()
    return kernel.unsqueeze(1).to(dtype=dtype, device=device)


@dataclass
class OrientationField:
    """A dense undirected 2D orientation map with a per-pixel confidence.

    Attributes:
        theta: ``(B, 1, H, W)`` fibre direction in [0, π) radians, from +u toward +v (v down).
        confidence: ``(B, 1, H, W)`` non-negative reliability (Paris et al. 2004 measure; units of
            filter response, not normalised to [0, 1]).
    """

    theta: torch.Tensor
    confidence: torch.Tensor

    def double_angle(self) -> torch.Tensor:
        """Return ``(B, 2, H, W)``: channel 0 = cos 2θ, channel 1 = sin 2θ."""
        return torch.cat([torch.cos(2.0 * self.theta), torch.sin(2.0 * self.theta)], dim=1)

    def to(self, *args, **kwargs) -> OrientationField:
        """Move / cast both maps like :meth:`torch.Tensor.to`."""
        return OrientationField(self.theta.to(*args, **kwargs), self.confidence.to(*args, **kwargs))


def _undirected_distance(a, b, xp):
    """|a − b| modulo π folded into [0, π/2]; ``xp`` is ``torch`` or ``numpy``."""
    d = xp.remainder(a - b, math.pi)
    return xp.minimum(d, math.pi - d)


def angular_error_deg(theta_a, theta_b):
    """Undirected angular difference in degrees, in [0, 90].

    Args:
        theta_a: angles in radians (tensor, array or float), any shape.
        theta_b: angles in radians, broadcastable with ``theta_a``.

    Returns:
        Same type as the inputs (tensor if either is a tensor, else ndarray), broadcast shape.
    """
    if isinstance(theta_a, torch.Tensor) or isinstance(theta_b, torch.Tensor):
        ref = theta_a if isinstance(theta_a, torch.Tensor) else theta_b
        a = torch.as_tensor(theta_a, dtype=ref.dtype, device=ref.device)
        b = torch.as_tensor(theta_b, dtype=ref.dtype, device=ref.device)
        return torch.rad2deg(_undirected_distance(a, b, torch))
    a = np.asarray(theta_a, dtype=np.float64)
    b = np.asarray(theta_b, dtype=np.float64)
    return np.degrees(_undirected_distance(a, b, np))


REFINE_MODES = ("confidence", "coherence")
"""Refinement passes: re-filter the confidence map (Chai et al. 2012, literal) or smooth the
double-angle field weighted by confidence (coherence smoothing)."""


def _moment_weights(n: int) -> np.ndarray:
    """``(3, N)`` float64 rows ``1, cos 2θ_i, sin 2θ_i`` used to accumulate the confidence."""
    two = 2.0 * bank_angles(n)
    return np.stack([np.ones(n), np.cos(two), np.sin(two)])


def _peak_orientation_torch(
    response: torch.Tensor, interpolate: bool, rectify: bool = True
) -> tuple[torch.Tensor, torch.Tensor]:
    """Orientation and confidence from bank responses (torch path).

    Args:
        response: ``(B, N, H, W)`` bank responses.
        interpolate: parabolic sub-bin refinement of the peak.
        rectify: half-wave rectify the responses before measuring the confidence.

    Returns:
        ``(theta, confidence)``, each ``(B, 1, H, W)``.
    """
    n = response.shape[1]
    step = math.pi / n
    peak, idx = response.max(dim=1, keepdim=True)
    pos = idx.to(response.dtype)
    if interpolate and n >= 3:
        prev = response.gather(1, (idx - 1) % n)
        nxt = response.gather(1, (idx + 1) % n)
        curv = prev - 2.0 * peak + nxt  # <= 0 at a maximum
        ok = curv < -_CURV_EPS
        delta = torch.where(ok, 0.5 * (prev - nxt) / torch.where(ok, curv, -torch.ones_like(curv)), 0.0)
        pos = pos + delta.clamp(-0.5, 0.5)
    theta = torch.remainder(pos * step, math.pi)
    theta = torch.where(theta >= math.pi, theta - math.pi, theta)  # float rounding can give exactly π
    if rectify:
        response, peak = torch.relu(response), torch.relu(peak)
    drop = response - peak
    weights = torch.as_tensor(_moment_weights(n), dtype=response.dtype, device=response.device)
    moments = torch.einsum("kn,bnhw->bkhw", weights, drop * drop)  # (B, 3, H, W)
    two = 2.0 * theta
    var = moments[:, :1] - torch.cos(two) * moments[:, 1:2] - torch.sin(two) * moments[:, 2:3]
    confidence = (var * (0.5 / n)).clamp_min(_CONF_FLOOR).sqrt()
    return theta, confidence


def _peak_orientation_numpy(
    response: np.ndarray, interpolate: bool, rectify: bool = True
) -> tuple[np.ndarray, np.ndarray]:
    """Numpy twin of :func:`_peak_orientation_torch` for ``response (N, H, W)``; returns ``(H, W)`` maps."""
    n = response.shape[0]
    dtype = response.dtype.type
    step = dtype(math.pi / n)
    idx = response.argmax(axis=0)[None]
    peak = np.take_along_axis(response, idx, axis=0)
    pos = idx.astype(response.dtype)
    if interpolate and n >= 3:
        prev = np.take_along_axis(response, (idx - 1) % n, axis=0)
        nxt = np.take_along_axis(response, (idx + 1) % n, axis=0)
        curv = prev - dtype(2.0) * peak + nxt
        ok = curv < -_CURV_EPS
        delta = np.where(ok, dtype(0.5) * (prev - nxt) / np.where(ok, curv, dtype(-1.0)), dtype(0.0))
        pos = pos + np.clip(delta, -0.5, 0.5).astype(response.dtype)
    theta = np.remainder(pos * step, dtype(math.pi))
    theta = np.where(theta >= dtype(math.pi), theta - dtype(math.pi), theta)
    if rectify:
        response, peak = np.maximum(response, 0), np.maximum(peak, 0)
    drop_sq = np.square(response - peak)
    moments = np.tensordot(_moment_weights(n).astype(response.dtype), drop_sq, axes=(1, 0))  # (3, H, W)
    two = dtype(2.0) * theta[0]
    var = moments[0] - np.cos(two) * moments[1] - np.sin(two) * moments[2]
    confidence = np.sqrt(np.maximum(var * dtype(0.5 / n), dtype(_CONF_FLOOR)))
    return theta[0], confidence


@ORIENTATION_FILTERS.register("gabor")
class GaborOrientationFilter(torch.nn.Module):
    """Gabor filter-bank orientation estimator with iterative refinement (Luo 2012, Chai 2012).

    Args:
        num_orientations: number of kernel directions N (bin width π/N).
        sigma_u: envelope std across the line, pixels.
        sigma_v: envelope std along the line, pixels.
        wavelength: carrier period across the line, pixels.
        size: odd kernel side, ``None`` for :func:`default_kernel_size`.
        refine_passes: refinement passes after the first (paper: 3).
        invert: filter ``1 − gray`` in the first pass (dark fibres on lighter skin); no effect
            with ``quadrature=True``.
        interpolate: parabolic sub-bin refinement of the argmax angle (makes θ a smooth function
            of the responses away from bin switches).
        quadrature: use the phase-invariant energy of even + odd kernels instead of the even
            response alone.
        refine: ``"coherence"`` (confidence-weighted double-angle smoothing) or ``"confidence"``
            (re-filter the confidence map, Chai et al. 2012).
        refine_sigma: σ (pixels) of each coherence pass.
        highpass_sigma: σ (pixels) of the high-pass pre-filter; 0 disables it.

    The module has no learnable parameters; the bank is a non-persistent buffer, so ``.to()``
    moves it and ``state_dict()`` stays empty.

    Example:
        >>> filt = GaborOrientationFilter()
        >>> field = filt(torch.rand(2, 1, 64, 48))
        >>> field.theta.shape, field.double_angle().shape
        (torch.Size([2, 1, 64, 48]), torch.Size([2, 2, 64, 48]))
    """

    bank: torch.Tensor

    def __init__(
        self,
        num_orientations: int = DEFAULT_NUM_ORIENTATIONS,
        sigma_u: float = DEFAULT_SIGMA_U,
        sigma_v: float = DEFAULT_SIGMA_V,
        wavelength: float = DEFAULT_WAVELENGTH,
        size: int | None = None,
        refine_passes: int = 3,
        invert: bool = True,
        interpolate: bool = True,
        quadrature: bool = True,
        refine: str = "coherence",
        refine_sigma: float = 0.7,
        highpass_sigma: float = 1.5,
    ) -> None:
        super().__init__()
        if highpass_sigma < 0:
            raise ConfigError(f"gabor: highpass_sigma must be >= 0, got {highpass_sigma}")
        self.highpass_sigma = float(highpass_sigma)
        if refine not in REFINE_MODES:
            raise ConfigError(f"gabor: refine must be one of {list(REFINE_MODES)}, got {refine!r}")
        if refine_sigma <= 0:
            raise ConfigError(f"gabor: refine_sigma must be > 0, got {refine_sigma}")
        self.quadrature = bool(quadrature)
        self.refine = refine
        self.refine_sigma = float(refine_sigma)
        if refine_passes < 0:
            raise ConfigError(f"gabor: refine_passes must be >= 0, got {refine_passes}")
        self.num_orientations = int(num_orientations)
        self.refine_passes = int(refine_passes)
        self.invert = bool(invert)
        self.interpolate = bool(interpolate)
        bank = gabor_bank(num_orientations, sigma_u, sigma_v, wavelength, size)
        self.register_buffer("bank", bank, persistent=False)
        odd = gabor_bank(num_orientations, sigma_u, sigma_v, wavelength, size, phase="odd") if quadrature else None
        self.register_buffer("bank_odd", odd, persistent=False)

    @property
    def kernel_size(self) -> int:
        return int(self.bank.shape[-1])

    def responses(self, image: torch.Tensor) -> torch.Tensor:
        """Correlate ``image (B, 1, H, W)`` with the whole bank; returns ``(B, N, H, W)``."""
        bank = self.bank.to(dtype=image.dtype, device=image.device)
        half = self.kernel_size // 2
        if min(image.shape[-2:]) <= half:
            raise ValueError(f"gabor: image {tuple(image.shape[-2:])} is too small for a {self.kernel_size}px kernel")
        padded = F.pad(image, (half, half, half, half), mode="reflect")
        if self.bank_odd is None:
            return F.conv2d(padded, bank)
        both = F.conv2d(padded, torch.cat([bank, self.bank_odd.to(bank)], 0))
        even, odd = both.split(bank.shape[0], dim=1)
        return (even.square() + odd.square() + _CONF_FLOOR).sqrt()  # phase-invariant local energy

    def single_pass(self, image: torch.Tensor) -> OrientationField:
        """One filtering pass on ``image (B, 1, H, W)`` (no inversion) -> :class:`OrientationField`."""
        theta, confidence = _peak_orientation_torch(self.responses(image), self.interpolate)
        return OrientationField(theta, confidence)

    def forward(self, gray: torch.Tensor) -> OrientationField:
        """Estimate the orientation field of grey images.

        Args:
            gray: ``(B, 1, H, W)`` float intensities in [0, 1].

        Returns:
            :class:`OrientationField` with ``theta`` and ``confidence`` of shape ``(B, 1, H, W)``
            from the last pass.
        """
        if gray.ndim != 4 or gray.shape[1] != 1:
            raise ValueError(f"gabor: expected gray of shape (B, 1, H, W), got {tuple(gray.shape)}")
        if not gray.is_floating_point():
            raise ValueError(f"gabor: expected a floating-point image, got {gray.dtype}")
        image = 1.0 - gray if self.invert else gray
        if self.highpass_sigma > 0:
            image = highpass(image, self.highpass_sigma)
        field = self.single_pass(image)
        for _ in range(self.refine_passes):
            if self.refine == "confidence":
                field = self.single_pass(field.confidence)
            else:
                field = smooth_orientation(field, self.refine_sigma)
        return field

    def extra_repr(self) -> str:
        return (
            f"num_orientations={self.num_orientations}, kernel_size={self.kernel_size}, "
            f"refine_passes={self.refine_passes}, invert={self.invert}, interpolate={self.interpolate}, "
            f"quadrature={self.quadrature}, refine={self.refine!r}, refine_sigma={self.refine_sigma}, "
            f"highpass_sigma={self.highpass_sigma}"
        )


def highpass(image: torch.Tensor, sigma: float) -> torch.Tensor:
    """``image − G_σ ∗ image`` (reflect borders): removes the dark band of a brow so that its
    outline does not pull the bank toward the band's direction, keeping the fiber texture."""
    import kornia

    k = 2 * int(math.ceil(3 * sigma)) + 1
    return image - kornia.filters.gaussian_blur2d(image, (k, k), (sigma, sigma), border_type="reflect")


def smooth_orientation(field: OrientationField, sigma: float) -> OrientationField:
    """Confidence-weighted Gaussian smoothing of the double-angle field (``sigma`` in pixels).

    θ' = ½·atan2(G∗(w·sin 2θ), G∗(w·cos 2θ)) with w the confidence; the new confidence is the
    length of the smoothed vector (coherent neighbourhoods keep it, conflicting ones lose it).
    """
    import kornia

    k = 2 * int(math.ceil(3 * sigma)) + 1
    vec = field.double_angle() * field.confidence
    vec = kornia.filters.gaussian_blur2d(vec, (k, k), (sigma, sigma), border_type="reflect")
    theta = torch.remainder(0.5 * torch.atan2(vec[:, 1:2], vec[:, 0:1]), math.pi)
    theta = torch.where(theta >= math.pi, theta - math.pi, theta)  # float32 rounding can give exactly π
    return OrientationField(theta, vec.norm(dim=1, keepdim=True))


def opencv_gabor_orientation(
    gray: np.ndarray,
    bank: np.ndarray,
    refine_passes: int = 3,
    invert: bool = True,
    interpolate: bool = True,
    bank_odd: np.ndarray | None = None,
    refine: str = "confidence",
    refine_sigma: float = 0.7,
    highpass_sigma: float = 0.0,
) -> tuple[np.ndarray, np.ndarray]:
    """Reference implementation of :class:`GaborOrientationFilter` with ``cv2.filter2D``.

    Args:
        gray: ``(H, W)`` float32 intensities in [0, 1].
        bank: ``(N, k, k)`` kernels, e.g. ``gabor_bank(...)[:, 0].numpy()``.
        refine_passes: passes run on the previous confidence map.
        invert: filter ``1 − gray`` in the first pass.
        interpolate: parabolic sub-bin refinement of the peak angle.
        bank_odd: ``(N, k, k)`` odd partners for quadrature energy (``quadrature=True``), or None.
        refine: ``"confidence"`` (re-filter the confidence map) or ``"coherence"`` (confidence-weighted
            smoothing of the double angle, see :func:`smooth_orientation`), as in the torch module.
        refine_sigma: the coherence smoothing's σ in pixels.
        highpass_sigma: σ of the high-pass pre-filter (see :func:`highpass`); 0 = off.

    Returns:
        ``(theta, confidence)``, each ``(H, W)`` float32; θ in [0, π).
    """
    import cv2

    if refine_passes < 0:
        raise ValueError(f"opencv_gabor_orientation: refine_passes must be >= 0, got {refine_passes}")
    if gray.ndim != 2:
        raise ValueError(f"opencv_gabor_orientation: expected gray of shape (H, W), got {gray.shape}")
    kernels = [np.ascontiguousarray(k, dtype=np.float32) for k in np.asarray(bank)]
    image = np.ascontiguousarray(gray, dtype=np.float32)
    if invert:
        image = np.float32(1.0) - image
    if highpass_sigma > 0:
        k = 2 * int(math.ceil(3 * highpass_sigma)) + 1
        image = image - cv2.GaussianBlur(image, (k, k), highpass_sigma, borderType=cv2.BORDER_REFLECT_101)
    theta = confidence = None
    odd = None if bank_odd is None else [np.ascontiguousarray(k, dtype=np.float32) for k in np.asarray(bank_odd)]

    def filt(img, ks):
        return np.stack([cv2.filter2D(img, cv2.CV_32F, k, borderType=cv2.BORDER_REFLECT_101) for k in ks])

    def one_pass(img):
        response = filt(img, kernels)
        if odd is not None:
            response = np.sqrt(np.square(response) + np.square(filt(img, odd)) + np.float32(_CONF_FLOOR))
        return _peak_orientation_numpy(response, interpolate)

    theta, confidence = one_pass(image)
    for _ in range(refine_passes):
        if refine == "confidence":
            theta, confidence = one_pass(confidence)
            continue
        k = 2 * int(math.ceil(3 * refine_sigma)) + 1
        c = cv2.GaussianBlur(np.cos(2 * theta) * confidence, (k, k), refine_sigma, borderType=cv2.BORDER_REFLECT_101)
        s = cv2.GaussianBlur(np.sin(2 * theta) * confidence, (k, k), refine_sigma, borderType=cv2.BORDER_REFLECT_101)
        theta = np.remainder(0.5 * np.arctan2(s, c), np.pi).astype(np.float32)
        theta = np.where(theta >= np.float32(np.pi), theta - np.float32(np.pi), theta)
        confidence = np.sqrt(c * c + s * s).astype(np.float32)
    return theta, confidence
