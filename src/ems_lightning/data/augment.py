"""Batch augmentation on the device, after the batch transfer.

:class:`BatchAugment` is meant to be called from a ``LightningDataModule``'s
``on_after_batch_transfer``: it augments a whole collated batch at once on whatever
device the batch lives on (GPU or CPU), with no Python loop over samples or pixels.

Conventions (see :mod:`ems_lightning.geometry`):

* Pixel centres sit on integer coordinates, u to the right, v down; image row ``i``,
  column ``j`` is the pixel ``(u, v) = (j, i)``.
* A 2D pixel transform ``A`` is a (3, 3) matrix mapping homogeneous *source* pixels to
  *destination* pixels; a camera ``P`` (3, 4) seen through it is ``A @ P``. Warps use
  :func:`kornia.geometry.transform.warp_affine` with ``align_corners=True``, whose
  matrix is exactly this source → destination pixel map in the same convention, so
  the ``A`` reported in ``batch["image_transform"]`` is the one applied to the images.
* The 2D orientation θ is measured from +u toward +v, undirected (θ ≡ θ + π) and
  stored double-angle as (cos 2θ, sin 2θ), multiplied by the fibre mask.

Batch format (B images of H × W; N = max fibres in the batch):

* ``"orientation"`` (B, 3, H, W): mask, cos 2θ · mask, sin 2θ · mask.
* ``"mask"`` (B, 1, H, W) in {0, 1}; ``"photo"`` (B, 1, H, W) grey in [0, 1];
  ``"density"`` (B, 1, H, W) root density whose sum ≈ number of roots in the image.
* ``"P"`` (B, 3, 4); ``"roots2d"`` (B, N, 3) = (u, v, visible); ``"root_valid"`` (B, N).
* Every other key (``"fibers"``, ``"fiber_counts"``, ``"index"``, …) passes through
  untouched. Any image key may be absent.
"""

from __future__ import annotations

import inspect
import math
import numbers
from collections.abc import Mapping, Sequence
from typing import Any

import torch
from kornia.augmentation import RandomErasing
from kornia.filters import gaussian_blur2d
from kornia.geometry.transform import warp_affine

from ..errors import ConfigError

__all__ = ["BatchAugment", "affine_about_centre", "IMAGE_KEYS", "PHOTO_PADDING_MODES"]

IMAGE_KEYS = ("orientation", "mask", "photo", "density")
"""Batch keys holding (B, C, H, W) images that the geometric transform warps."""

PHOTO_PADDING_MODES = ("reflection", "border", "zeros")
"""Allowed ``photo_padding`` values (``grid_sample`` padding modes)."""

_ERASE_RATIO = (0.3, 1.0 / 0.3)


# --------------------------------------------------------------------------- validation


def _key(prefix: str, name: str) -> str:
    return f"{prefix}.{name}" if prefix else name


def _real(key: str, value: Any) -> float:
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise ConfigError(f"{key} must be a number, got {value!r}")
    out = float(value)
    if not math.isfinite(out):
        raise ConfigError(f"{key} must be finite, got {value!r}")
    return out


def _bounded(key: str, value: Any, lo: float | None = None, hi: float | None = None) -> float:
    out = _real(key, value)
    if lo is not None and out < lo:
        raise ConfigError(f"{key} must be >= {lo:g}, got {value!r}")
    if hi is not None and out > hi:
        raise ConfigError(f"{key} must be <= {hi:g}, got {value!r}")
    return out


def _flag(key: str, value: Any) -> bool:
    if not isinstance(value, bool):
        raise ConfigError(f"{key} must be true or false, got {value!r}")
    return value


def _range(key: str, value: Any, positive: bool = True, hi: float | None = None) -> tuple[float, float]:
    """A ``(lo, hi)`` pair (tuple, list or OmegaConf ``ListConfig``) with ``0 < lo <= hi``."""
    if isinstance(value, (str, bytes)) or not isinstance(value, Sequence) or len(value) != 2:
        raise ConfigError(f"{key} must be a pair [lo, hi], got {value!r}")
    lo_v, hi_v = (_real(key, v) for v in value)
    if positive and lo_v <= 0:
        raise ConfigError(f"{key} must have lo > 0, got {value!r}")
    if lo_v > hi_v:
        raise ConfigError(f"{key} must have lo <= hi, got {value!r}")
    if hi is not None and hi_v > hi:
        raise ConfigError(f"{key} must have hi <= {hi:g}, got {value!r}")
    return lo_v, hi_v


# --------------------------------------------------------------------------- matrices


def affine_about_centre(
    angle: torch.Tensor,
    scale: torch.Tensor,
    translation: torch.Tensor,
    flip: torch.Tensor,
    height: int,
    width: int,
) -> torch.Tensor:
    """Pixel → pixel affine matrices that flip, scale and rotate about the image centre, then shift.

    ``A = T(c + t) · R(angle) · s · F · T(-c)`` with ``c = ((W-1)/2, (H-1)/2)`` the image
    centre (pixel centres on integers), ``F = diag(-1, 1)`` where ``flip`` is set (a
    horizontal mirror, ``u → W-1-u``) and ``R(a) = [[cos a, -sin a], [sin a, cos a]]``,
    which turns +u toward +v (clockwise on screen, since v points down).

    Args:
        angle: (B,) rotation in radians.
        scale: (B,) isotropic scale factors (> 0).
        translation: (B, 2) shift (Δu, Δv) in pixels, applied last.
        flip: (B,) bool, horizontal flip before the rotation.
        height: image height H.
        width: image width W.

    Returns:
        (B, 3, 3) matrices, dtype/device of ``angle``, mapping homogeneous source
        pixels to destination pixels.
    """
    batch = angle.shape[0]
    cos, sin = torch.cos(angle) * scale, torch.sin(angle) * scale
    mirror = 1.0 - 2.0 * flip.to(angle.dtype)
    lin = torch.stack([torch.stack([cos * mirror, -sin], -1), torch.stack([sin * mirror, cos], -1)], -2)  # (B, 2, 2)
    centre = angle.new_tensor([(width - 1) / 2.0, (height - 1) / 2.0])
    shift = centre + translation - lin @ centre
    out = torch.zeros(batch, 3, 3, dtype=angle.dtype, device=angle.device)
    out[:, :2, :2] = lin
    out[:, :2, 2] = shift
    out[:, 2, 2] = 1.0
    return out


def _warp(images: list[torch.Tensor], A: torch.Tensor, padding: str) -> list[torch.Tensor]:
    """Bilinear ``warp_affine`` (align_corners=True) of several (b, C_i, H, W) images by one A (b, 3, 3)."""
    size = tuple(images[0].shape[-2:])
    if len({x.dtype for x in images}) == 1:
        stacked = torch.cat(images, dim=1) if len(images) > 1 else images[0]
        warped = warp_affine(stacked, A[:, :2].to(stacked.dtype), size, "bilinear", padding, align_corners=True)
        return list(torch.split(warped, [x.shape[1] for x in images], dim=1))
    return [warp_affine(x, A[:, :2].to(x.dtype), size, "bilinear", padding, align_corners=True) for x in images]


def _small_matmul(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """``a @ b`` for tiny (…, 3, 3) @ (…, 3, k) matrices as a broadcast sum.

    Elementwise arithmetic keeps full float32 precision even when the caller allowed
    TF32 matmuls (``torch.set_float32_matmul_precision``), which would cost cameras
    and pixel coordinates ~1e-3 relative accuracy.
    """
    return (a[..., :, :, None] * b[..., None, :, :]).sum(-2)


def _reencode_orientation(warped: torch.Tensor, lin: torch.Tensor) -> torch.Tensor:
    """Re-encode a bilinearly warped orientation map (b, 3, H, W) through the linear part lin (b, 2, 2).

    Per pixel θ = atan2(sin 2θ, cos 2θ) / 2, the direction (cos θ, sin θ) is mapped by
    ``lin`` and its double angle is re-encoded and multiplied by the warped mask
    channel. Exact for rotations, scales and flips (a mirror negates sin 2θ).
    """
    mask = warped[:, 0:1]
    theta = 0.5 * torch.atan2(warped[:, 2:3], warped[:, 1:2])
    cos, sin = torch.cos(theta), torch.sin(theta)
    lin = lin.to(warped.dtype)[:, :, :, None, None, None]  # (b, 2, 2, 1, 1, 1)
    du = lin[:, 0, 0] * cos + lin[:, 0, 1] * sin
    dv = lin[:, 1, 0] * cos + lin[:, 1, 1] * sin
    norm = (du * du + dv * dv).clamp_min(torch.finfo(warped.dtype).tiny)
    cos2 = (du * du - dv * dv) / norm
    sin2 = 2.0 * du * dv / norm
    return torch.cat([mask, cos2 * mask, sin2 * mask], dim=1)


# --------------------------------------------------------------------------- module


class BatchAugment(torch.nn.Module):
    """Camera-consistent geometric and photometric augmentation of a collated batch.

    Geometric (one affine ``A`` per sample, applied with probability ``p_geometric``):
    rotation about the image centre by U(-rotation_deg, rotation_deg) degrees
    (positive turns +u toward +v), isotropic scale U(scale), translation
    U(±translate_frac)·(W, H) pixels and, if ``hflip``, a horizontal mirror with
    probability 0.5. The same ``A`` (source → destination pixels, pixel centres on
    integers) is applied to

    * ``orientation``: bilinear warp of the 3 channels, then the orientation is
      re-encoded through the linear part of ``A`` and multiplied by the warped mask;
    * ``mask``: bilinear warp, thresholded at 0.5 (like orientation channel 0);
    * ``photo``: bilinear warp with ``photo_padding`` at the border;
    * ``density``: bilinear warp divided by ``|det A_lin|`` so its integral is kept;
    * ``roots2d``: (u, v) mapped through ``A``, visibility kept, padded rows stay zero;
    * ``P``: replaced by ``A @ P``, so projecting with the new camera lands on the
      warped pixels.

    ``A`` is returned as ``batch["image_transform"]`` (B, 3, 3), the identity for
    samples that were not transformed (those are returned bit-for-bit unchanged); an
    ``"image_transform"`` already in the batch is replaced (``P`` already holds any
    earlier crop or resize).
    Note that a flip gives ``A`` a negative determinant: ``A @ P`` is then a mirrored
    (left-handed) camera, so ``hflip`` is only meant for purely 2D modules.

    Photometric, each applied per sample with probability ``p_photometric`` (photo only):
    Gaussian blur with σ ~ U(blur_sigma) (:func:`kornia.filters.gaussian_blur2d`), then
    additive Gaussian noise of std ``noise_std``, clamped to [0, 1].

    Orientation jitter: every sample's orientation map is turned by one random angle
    δ ~ U(±orientation_jitter_deg) (2δ on the double angle). This intentionally breaks
    the exact camera consistency of the orientation map (``P`` and ``roots2d`` are not
    changed), so it is off by default.

    Mask dropout: with probability ``mask_dropout_p`` per sample one random rectangle
    covering a fraction U(mask_dropout_size) of the image area (aspect 0.3–3.3) is
    zeroed in the orientation map and the mask (the same rectangle in both;
    :class:`kornia.augmentation.RandomErasing`). The photo is not touched.

    All random draws use torch's global generators (parameters are drawn on the CPU,
    per-pixel noise on the batch's device), so ``torch.manual_seed`` /
    ``lightning.seed_everything`` make the augmentation reproducible. When ``enabled``
    is false or the module is in eval mode, :meth:`forward` returns the batch unchanged
    plus an identity ``"image_transform"``.

    Args:
        enabled: master switch.
        rotation_deg: maximum absolute rotation in degrees, in [0, 180].
        scale: (lo, hi) range of the isotropic scale, 0 < lo <= hi.
        translate_frac: maximum shift as a fraction of W (for u) and H (for v), in [0, 1].
        hflip: mirror horizontally with probability 0.5 (2D modules only, see above).
        p_geometric: probability per sample of applying the geometric transform.
        photo_padding: how the photo is filled outside the source image:
            ``"reflection"``, ``"border"`` or ``"zeros"`` (other images are zero-padded).
        noise_std: std of the additive Gaussian noise on the photo, >= 0.
        blur_sigma: (lo, hi) range of the Gaussian blur σ in pixels, or None for no blur.
        p_photometric: probability per sample of applying blur and noise.
        orientation_jitter_deg: maximum random turn of the orientation map, in [0, 90].
        mask_dropout_p: probability per sample of erasing one rectangle of orientation and mask.
        mask_dropout_size: (lo, hi) range of the erased area as a fraction of the image, in (0, 1].
        key_prefix: config path used in :class:`~ems_lightning.errors.ConfigError` messages.

    Raises:
        ConfigError: on an invalid value; the message names ``key_prefix.<argument>``.

    Example:
        >>> aug = BatchAugment(rotation_deg=15, scale=(0.9, 1.1), p_geometric=1.0)
        >>> batch = {"photo": torch.rand(2, 1, 8, 12), "P": torch.eye(3, 4).repeat(2, 1, 1)}
        >>> out = aug(batch)
        >>> out["image_transform"].shape, torch.allclose(out["P"], out["image_transform"] @ batch["P"])
        (torch.Size([2, 3, 3]), True)
    """

    def __init__(
        self,
        *,
        enabled: bool = True,
        rotation_deg: float = 10.0,
        scale: Sequence[float] = (0.9, 1.1),
        translate_frac: float = 0.05,
        hflip: bool = False,
        p_geometric: float = 0.5,
        photo_padding: str = "reflection",
        noise_std: float = 0.0,
        blur_sigma: Sequence[float] | None = None,
        p_photometric: float = 1.0,
        orientation_jitter_deg: float = 0.0,
        mask_dropout_p: float = 0.0,
        mask_dropout_size: Sequence[float] = (0.02, 0.1),
        key_prefix: str = "data.augment",
    ) -> None:
        super().__init__()

        def k(name: str) -> str:
            return _key(key_prefix, name)

        self.key_prefix = key_prefix
        self.enabled = _flag(k("enabled"), enabled)
        self.rotation_deg = _bounded(k("rotation_deg"), rotation_deg, 0.0, 180.0)
        self.scale = _range(k("scale"), scale)
        self.translate_frac = _bounded(k("translate_frac"), translate_frac, 0.0, 1.0)
        self.hflip = _flag(k("hflip"), hflip)
        self.p_geometric = _bounded(k("p_geometric"), p_geometric, 0.0, 1.0)
        if photo_padding not in PHOTO_PADDING_MODES:
            raise ConfigError(
                f"{k('photo_padding')} must be one of {', '.join(PHOTO_PADDING_MODES)}, got {photo_padding!r}"
            )
        self.photo_padding = photo_padding
        self.noise_std = _bounded(k("noise_std"), noise_std, 0.0)
        self.blur_sigma = None if blur_sigma is None else _range(k("blur_sigma"), blur_sigma)
        self.p_photometric = _bounded(k("p_photometric"), p_photometric, 0.0, 1.0)
        self.orientation_jitter_deg = _bounded(k("orientation_jitter_deg"), orientation_jitter_deg, 0.0, 90.0)
        self.mask_dropout_p = _bounded(k("mask_dropout_p"), mask_dropout_p, 0.0, 1.0)
        self.mask_dropout_size = _range(k("mask_dropout_size"), mask_dropout_size, hi=1.0)
        self.eraser = (
            RandomErasing(scale=self.mask_dropout_size, ratio=_ERASE_RATIO, value=0.0, p=self.mask_dropout_p)
            if self.mask_dropout_p > 0
            else None
        )

    @classmethod
    def from_config(cls, cfg: Mapping[str, Any] | None, key_prefix: str = "data.augment") -> BatchAugment:
        """Build from a mapping (dict or OmegaConf ``DictConfig``) of constructor arguments.

        Raises:
            ConfigError: on an unknown key or an invalid value (naming ``key_prefix.<key>``).
        """
        options = dict(cfg or {})
        known = set(inspect.signature(cls.__init__).parameters) - {"self", "key_prefix"}
        unknown = sorted(set(options) - known)
        if unknown:
            raise ConfigError(
                f"{_key(key_prefix, str(unknown[0]))} is not an augmentation option (known: {', '.join(sorted(known))})"
            )
        return cls(**options, key_prefix=key_prefix)

    @property
    def geometric_active(self) -> bool:
        """Whether the geometric transform can differ from the identity."""
        return self.p_geometric > 0 and (
            self.rotation_deg > 0 or self.scale != (1.0, 1.0) or self.translate_frac > 0 or self.hflip
        )

    def extra_repr(self) -> str:
        names = [
            "enabled", "rotation_deg", "scale", "translate_frac", "hflip", "p_geometric",
            "photo_padding", "noise_std", "blur_sigma", "p_photometric", "orientation_jitter_deg",
            "mask_dropout_p", "mask_dropout_size",
        ]  # fmt: skip
        return ", ".join(f"{n}={getattr(self, n)!r}" for n in names)

    # ------------------------------------------------------------------ sampling

    def sample_transforms(self, batch_size: int, height: int, width: int) -> tuple[torch.Tensor, torch.Tensor]:
        """Draw the per-sample affine matrices (on the CPU, float64, from torch's global generator).

        Args:
            batch_size: B.
            height: image height H.
            width: image width W.

        Returns:
            ``(A, applied)``: A (B, 3, 3) source → destination pixel matrices (identity
            where not applied) and applied (B,) bool.
        """
        f64 = torch.float64
        applied = torch.rand(batch_size, dtype=f64) < self.p_geometric
        angle = (2.0 * torch.rand(batch_size, dtype=f64) - 1.0) * math.radians(self.rotation_deg)
        lo, hi = self.scale
        scale = lo + (hi - lo) * torch.rand(batch_size, dtype=f64)
        shift = (2.0 * torch.rand(batch_size, 2, dtype=f64) - 1.0) * self.translate_frac
        shift = shift * torch.tensor([float(width), float(height)], dtype=f64)
        flip = torch.rand(batch_size, dtype=f64) < 0.5 if self.hflip else torch.zeros(batch_size, dtype=torch.bool)
        A = affine_about_centre(angle, scale, shift, flip, height, width)
        A = torch.where(applied[:, None, None], A, torch.eye(3, dtype=f64).expand_as(A))
        return A, applied

    # ------------------------------------------------------------------ forward

    @staticmethod
    def _layout(batch: Mapping[str, Any]) -> tuple[int, int, int, torch.device, torch.dtype]:
        images = [batch[key] for key in IMAGE_KEYS if key in batch]
        if not images:
            raise ValueError(f"BatchAugment: the batch has none of the image keys {IMAGE_KEYS}")
        for key in IMAGE_KEYS:
            if key in batch and (
                batch[key].ndim != 4
                or batch[key].shape[0] != images[0].shape[0]
                or batch[key].shape[-2:] != images[0].shape[-2:]
            ):
                raise ValueError(
                    f"BatchAugment: batch[{key!r}] must be (B, C, H, W) like the other images, "
                    f"got {tuple(batch[key].shape)}"
                )
        b, _, h, w = images[0].shape
        P = batch.get("P")
        dtype = P.dtype if isinstance(P, torch.Tensor) and P.is_floating_point() else torch.float32
        return b, h, w, images[0].device, dtype

    @torch.no_grad()
    def forward(self, batch: Mapping[str, Any]) -> dict[str, Any]:
        """Augment a batch (see the module docstring for the keys and shapes).

        Args:
            batch: mapping of tensors on any device; not modified in place.

        Returns:
            A new dict with the augmented tensors, the untouched other keys and
            ``"image_transform"`` (B, 3, 3), the pixel transform applied to each sample.
        """
        out = dict(batch)
        b, h, w, device, dtype = self._layout(batch)
        if not (self.enabled and self.training):
            out["image_transform"] = torch.eye(3, dtype=dtype, device=device).expand(b, 3, 3).clone()
            return out
        if self.geometric_active:
            A64, applied = self.sample_transforms(b, h, w)
            A = A64.to(device=device, dtype=dtype)
            self._apply_geometric(out, A, applied)
        else:
            A = torch.eye(3, dtype=dtype, device=device).expand(b, 3, 3).clone()
        out["image_transform"] = A
        self._apply_photometric(out)
        self._apply_orientation_jitter(out)
        self._apply_mask_dropout(out)
        return out

    def _apply_geometric(self, out: dict[str, Any], A: torch.Tensor, applied: torch.Tensor) -> None:
        idx_cpu = applied.nonzero().squeeze(1)
        if idx_cpu.numel() == 0:
            return
        device = A.device
        everyone = idx_cpu.numel() == applied.numel()
        idx = idx_cpu.to(device)
        A_sub = A if everyone else A.index_select(0, idx)
        lin = A_sub[:, :2, :2]

        def select(x: torch.Tensor) -> torch.Tensor:
            return x if everyone else x.index_select(0, idx)

        def put(key: str, new: torch.Tensor) -> None:
            old = out[key]
            out[key] = new.to(old.dtype) if everyone else old.index_copy(0, idx, new.to(old.dtype))

        zero_padded = [key for key in ("orientation", "mask", "density") if key in out]
        if zero_padded:
            warped = dict(
                zip(zero_padded, _warp([select(out[key]) for key in zero_padded], A_sub, "zeros"), strict=True)
            )
            if "orientation" in warped:
                put("orientation", _reencode_orientation(warped["orientation"], lin))
            if "mask" in warped:
                put("mask", (warped["mask"] >= 0.5).to(warped["mask"].dtype))
            if "density" in warped:
                det = (lin[:, 0, 0] * lin[:, 1, 1] - lin[:, 0, 1] * lin[:, 1, 0]).abs()
                put("density", warped["density"] / det.to(warped["density"].dtype)[:, None, None, None])
        if "photo" in out:
            put("photo", _warp([select(out["photo"])], A_sub, self.photo_padding)[0])

        keep = applied.to(device)
        if "P" in out:
            P = out["P"]
            out["P"] = torch.where(keep[:, None, None], _small_matmul(A.to(P.dtype), P), P)
        if "roots2d" in out:
            roots = out["roots2d"]
            A_r = A.to(roots.dtype)
            uv = (roots[..., None, :2] * A_r[:, None, :2, :2]).sum(-1) + A_r[:, None, :2, 2]
            moved = keep[:, None, None]
            if "root_valid" in out:
                moved = moved & out["root_valid"].to(device=device, dtype=torch.bool)[..., None]
            out["roots2d"] = torch.cat([torch.where(moved, uv, roots[..., :2]), roots[..., 2:]], dim=-1)

    def _apply_photometric(self, out: dict[str, Any]) -> None:
        if "photo" not in out or self.p_photometric <= 0 or (self.noise_std <= 0 and self.blur_sigma is None):
            return
        photo = out["photo"]
        b, _, h, w = photo.shape
        chosen = (torch.rand(b, dtype=torch.float64) < self.p_photometric).to(photo.device)[:, None, None, None]
        result = photo
        if self.blur_sigma is not None:
            lo, hi = self.blur_sigma
            sigma = lo + (hi - lo) * torch.rand(b, dtype=torch.float64)
            sigma = sigma[:, None].expand(b, 2).to(device=photo.device, dtype=photo.dtype)
            radius = min(math.ceil(3.0 * hi), min(h, w) - 1)
            if radius > 0:
                blurred = gaussian_blur2d(photo, 2 * radius + 1, sigma, border_type="reflect")
                result = torch.where(chosen, blurred, result)
        if self.noise_std > 0:
            noisy = (result + self.noise_std * torch.randn_like(result)).clamp(0.0, 1.0)
            result = torch.where(chosen, noisy, result)
        out["photo"] = result

    def _apply_orientation_jitter(self, out: dict[str, Any]) -> None:
        if "orientation" not in out or self.orientation_jitter_deg <= 0:
            return
        ori = out["orientation"]
        b = ori.shape[0]
        delta = (2.0 * torch.rand(b, dtype=torch.float64) - 1.0) * math.radians(self.orientation_jitter_deg)
        cos = torch.cos(2.0 * delta).to(device=ori.device, dtype=ori.dtype)[:, None, None]
        sin = torch.sin(2.0 * delta).to(device=ori.device, dtype=ori.dtype)[:, None, None]
        c, s = ori[:, 1], ori[:, 2]
        out["orientation"] = torch.stack([ori[:, 0], c * cos - s * sin, c * sin + s * cos], dim=1)

    def _apply_mask_dropout(self, out: dict[str, Any]) -> None:
        keys = [key for key in ("orientation", "mask") if key in out]
        if self.eraser is None or not keys:
            return
        parts = [out[key] for key in keys]
        dtype = torch.promote_types(parts[0].dtype, parts[-1].dtype)
        erased = self.eraser(torch.cat([x.to(dtype) for x in parts], dim=1))
        for key, piece in zip(keys, torch.split(erased, [x.shape[1] for x in parts], dim=1), strict=True):
            out[key] = piece.to(out[key].dtype)
