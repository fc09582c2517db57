"""Root strategies (registry ``roots``): one view → 3D roots.

Calling contract: ``strategy = ROOTS.get(name)(**params)``; ``strategy(view) -> RootResult``
with ``view`` a :class:`RootView`. Every 2D strategy lifts its pixels onto the brow bone with
:class:`~ems_lightning.strategies.lifting.RootLifter` (the paper's nearest projected sample).

============== ======================================================================
name           roots
============== ======================================================================
density        the paper: RootFinder density → DBSCAN count → K-Means centres → lift
               (pixels weighted by density ** ``weight_power``, see ``root_extraction``)
density_count  beyond the paper: the count is ``round(Σ density)`` instead of DBSCAN's, and
               K-Means runs on the map resampled ``supersample`` (2) times finer
               (both density strategies first zero the density outside the fiber mask
               dilated by ``mask_dilate_px``; an empty mask gives zero roots + a warning)
random         the paper's baseline: uniform pixels of the fiber mask → lift; the count
               comes from ``count_source`` = ``gt`` (oracle), ``density`` (the integral of
               the RootFinder's density, gated by the mask as for ``density_count``) or
               ``fixed`` (``fixed_count``), recorded in ``info``; the draw depends
               only on ``seed`` and the view's mask (:func:`view_rng`)
dense_uniform  the scalp-hair convention: ``num_roots`` area-uniform samples of the whole
               brow-bone region, no image evidence
============== ======================================================================

The RootFinder runs on ``device`` (``null``: CPU, where checkpoints are loaded; ``cuda`` for the
paper's 1500×600 maps); clustering and lifting run on the CPU.
"""

from __future__ import annotations

import warnings
import zlib
from dataclasses import dataclass, field

import numpy as np
import torch

from ..errors import ConfigError, DataError
from ..geometry.camera import Camera, project
from ..geometry.head import Head
from ..modules.checkpoints import load_module_checkpoint
from ..registry import ROOTS
from ..utils.checks import config_float, config_int, config_seed
from .lifting import RootLifter
from .root_extraction import count_from_integral, extract_roots_2d


@dataclass
class RootView:
    """One view for a root strategy.

    Attributes:
        orientation: (3, H, W) [mask, cos 2θ, sin 2θ] orientation map.
        camera: the view's camera (its size matches the map).
        head: the head the eyebrow grows on.
        gt_count: number of ground-truth roots (only the oracle ``random`` setting reads it).
    """

    orientation: torch.Tensor
    camera: Camera
    head: Head
    gt_count: int | None = None


@dataclass
class RootResult:
    """``points (n, 3)`` roots on the head, ``uv (n, 2)`` their 2D origin (or projection), ``info``."""

    points: np.ndarray
    uv: np.ndarray
    info: dict = field(default_factory=dict)


def find_roots(strategy, view: RootView, name: str | None = None) -> RootResult:
    """``strategy(view)``, checked: a root strategy returns a :class:`RootResult`.

    Raises:
        ConfigError: naming ``pipeline/roots=<name>`` (the strategy's class when ``name`` is None) when the
            strategy (a plugin's, say) returns anything else, e.g. a bare ``(n, 3)`` array, whose missing
            ``uv`` and ``info`` would fail far from the cause.
    """
    result = strategy(view)
    name = name or type(strategy).__name__
    if not isinstance(result, RootResult):
        raise ConfigError(f"pipeline/roots={name} returned a {type(result).__name__}, not a RootResult "
                          "(points (n, 3), uv (n, 2), info): see ems_lightning.strategies.roots.RootResult")
    points, uv = np.asarray(result.points), np.asarray(result.uv)  # anything else: an object array
    if points.ndim != 2 or points.shape[1] != 3 or points.dtype.kind not in "fiu":
        raise ConfigError(f"pipeline/roots={name} returned points of {points.dtype} {points.shape}, not (n, 3) "
                          "numbers")
    if uv.shape != (len(points), 2):
        raise ConfigError(f"pipeline/roots={name} returned uv of shape {uv.shape} for its {len(points)} points, "
                          f"not ({len(points)}, 2)")
    if not isinstance(result.info, dict):
        raise ConfigError(f"pipeline/roots={name} returned info of type {type(result.info).__name__}, not a dict")
    return result


class _Lifting:
    """Shared lifter cache (one dense sample set per head).

    The cache keeps each head it has seen alive beside its lifter, so a head's ``id`` cannot be
    reused by another head while the entry exists (the check ``entry[0] is head`` guards it anyway).
    """

    def __init__(self, lift_samples: int = 50_000, seed: int = 0) -> None:
        self.lift_samples = config_int(lift_samples, "pipeline.roots.params.lift_samples", minimum=1)
        self.seed = config_int(seed, "pipeline.roots.params.seed", minimum=0)  # numpy generators
        self._lifters: dict[int, tuple[Head, RootLifter]] = {}

    def lift(self, head: Head, uv: np.ndarray, camera: Camera) -> np.ndarray:
        """3D roots ``(n, 3)`` (world units, on the brow bone) of 2D roots ``uv (n, 2)`` (pixels of ``camera``).

        Each root becomes the head's visible brow-region sample whose projection is nearest
        (:class:`~ems_lightning.strategies.lifting.RootLifter`, built once per head).

        Raises:
            DataError: the camera sees none of the head's brow-region samples.
        """
        entry = self._lifters.get(id(head))
        if entry is None or entry[0] is not head:
            entry = self._lifters[id(head)] = (head, RootLifter(head, num_samples=self.lift_samples, seed=self.seed))
        points, _ = entry[1].lift(uv, camera)
        if len(points) and not np.isfinite(points).all():  # RootLifter's answer when no sample is seen
            raise DataError(f"the camera sees none of the head's brow-region samples, so its {len(points)} roots "
                            "cannot be lifted (is the view's camera.json facing the brows?)")
        return points


class _DensityModel:
    """A RootFinder: a checkpoint loaded once (weights only), or a module in memory (validation)."""

    def __init__(self, checkpoint: str | None, module=None, device: str | None = None) -> None:
        if module is not None:
            self.module = module
        elif not checkpoint:
            raise ConfigError("pipeline.roots.params.checkpoint (ckpt.rootfinder) is required for this root strategy")
        else:
            self.module = load_module_checkpoint(checkpoint, "rootfinder")
        if device is not None:
            self.module = self.module.to(device)

    def density(self, orientation: torch.Tensor) -> np.ndarray:
        """Predicted count-preserving density (H, W) of one ``(3, H, W)`` orientation map."""
        dens = self.module.predict_density(orientation[None].to(next(self.module.parameters())))[0, 0].cpu().numpy()
        if not np.isfinite(dens).all():
            raise DataError("the RootFinder predicted a density map with NaN or infinite values for this view")
        return dens

    def gated_density(self, orientation: torch.Tensor, dilate_px: int) -> np.ndarray:
        """:meth:`density`, zero outside the fiber mask (channel 0 of ``orientation``) dilated by
        ``dilate_px`` (:func:`mask_gate`)."""
        mask = orientation[0].cpu().numpy() > 0.5
        return mask_gate(self.density(orientation), mask, dilate_px)


def _warn_empty_mask(view: RootView) -> bool:
    """Warn and return True when the view's fiber mask is empty (no eyebrow: zero roots)."""
    if bool((view.orientation[0] > 0.5).any()):
        return False
    warnings.warn("the eyebrow mask of this view is empty: zero roots", RuntimeWarning, stacklevel=3)
    return True


def mask_gate(density: np.ndarray, mask: np.ndarray, dilate_px: int) -> np.ndarray:
    """``density`` (H, W) zeroed outside ``mask`` (H, W) dilated by ``dilate_px`` (a square window).

    Roots lie under their fibers, so density outside the (slightly dilated) fiber mask is
    noise; ``dilate_px < 0`` disables the gate.
    """
    if dilate_px < 0:
        return density
    import cv2

    keep = mask.astype(np.uint8)
    if dilate_px > 0:
        keep = cv2.dilate(keep, np.ones((2 * dilate_px + 1, 2 * dilate_px + 1), np.uint8))
    return density * keep


MASK_DILATE_PX = 2
"""The default ``mask_dilate_px`` of the RootFinder strategies and of ``random``'s density count
(``conf/pipeline/roots/density.yaml`` and ``random.yaml`` set the same; a test checks)."""


def view_rng(seed: int, mask: np.ndarray) -> np.random.Generator:
    """A generator that depends only on ``seed`` and the pixels of ``mask`` (H, W, bool).

    Random roots drawn from it are the same for a view whichever views came before it (in an
    ``evaluate`` run, a ``max_views`` prefix or the view alone) and whatever its orientation
    channels hold.
    """
    mask = np.ascontiguousarray(mask, dtype=bool)
    digest = zlib.crc32(np.packbits(mask).tobytes(), zlib.crc32(np.asarray(mask.shape, np.int64).tobytes()))
    return np.random.default_rng(np.random.SeedSequence([int(seed), digest]))


def random_mask_points(mask: np.ndarray, count: int, rng: np.random.Generator) -> np.ndarray:
    """``count`` uniform random 2D points (count, 2) as (u, v) in the pixels of ``mask`` (H, W, bool).

    Each point is a uniformly drawn mask pixel centre jittered uniformly within its pixel; zero
    points for ``count <= 0`` or an empty mask.
    """
    rows, cols = np.nonzero(mask)
    if count <= 0 or len(rows) == 0:
        return np.zeros((0, 2))
    pick = rng.integers(0, len(rows), count)
    return np.stack([cols[pick], rows[pick]], 1) + rng.uniform(-0.5, 0.5, (count, 2))


@ROOTS.register("density")
class DensityRoots(_Lifting):
    """The paper's RootFinder roots (see the module docstring)."""

    checkpoint_modules = ("rootfinder",)
    count = "dbscan"

    def __init__(self, checkpoint: str | None = None, threshold: float = 0.01, eps: float = 1.5,
                 min_samples: int = 2, mask_dilate_px: int = MASK_DILATE_PX, weight_power: float = 2.0,
                 lift_samples: int = 50_000, seed: int = 0, module=None, device: str | None = None,
                 supersample: int = 1) -> None:
        super().__init__(lift_samples, seed)
        config_seed(seed, "pipeline.roots.params.seed")  # also K-Means' random_state: below 2**32
        self.threshold = config_float(threshold, "pipeline.roots.params.threshold", positive=True)
        self.eps = config_float(eps, "pipeline.roots.params.eps", positive=True)
        self.min_samples = config_int(min_samples, "pipeline.roots.params.min_samples", minimum=1)
        self.mask_dilate_px = config_int(mask_dilate_px, "pipeline.roots.params.mask_dilate_px", minimum=-1)
        self.model = _DensityModel(checkpoint, module, device)
        self.weight_power = config_float(weight_power, "pipeline.roots.params.weight_power", minimum=0.0)
        self.supersample = config_int(supersample, "pipeline.roots.params.supersample", minimum=1)

    def gated_density(self, orientation: torch.Tensor) -> np.ndarray:
        """The RootFinder's density (H, W) for ``orientation`` (3, H, W), zero outside the fiber mask
        (channel 0) dilated by ``mask_dilate_px``."""
        return self.model.gated_density(orientation, self.mask_dilate_px)

    def roots_2d(self, density: np.ndarray) -> tuple[np.ndarray, dict]:
        """2D roots (n, 2) in pixels of a density map (H, W) by this strategy's count rule (DBSCAN or the
        integral) and K-Means, with the extraction info (:func:`extract_roots_2d`)."""
        return extract_roots_2d(density, self.threshold, self.count, self.eps, self.min_samples, self.seed,
                                self.weight_power, self.supersample)

    def __call__(self, view: RootView) -> RootResult:
        if _warn_empty_mask(view):
            return RootResult(np.zeros((0, 3)), np.zeros((0, 2)),
                              {"count_source": self.count, "count": 0, "integral_count": 0})
        uv, info = self.roots_2d(self.gated_density(view.orientation))
        return RootResult(self.lift(view.head, uv, view.camera), uv, info)


DENSITY_COUNT_SUPERSAMPLE = 2
"""``density_count``'s default grid (``conf/pipeline/roots/density_count.yaml`` sets the same; a test checks)."""


@ROOTS.register("density_count")
class DensityCountRoots(DensityRoots):
    """RootFinder roots whose count is the density integral (beyond the paper). K-Means places them on
    the map resampled twice finer by default (``supersample=2``, as in ``conf/pipeline/roots/density_count.yaml``):
    with ~0.3 roots per pixel, centres restricted to the means of a few pixel centres lose much of the
    layout (README, RootFinder)."""

    count = "integral"

    def __init__(self, *args, supersample: int = DENSITY_COUNT_SUPERSAMPLE, **kwargs) -> None:
        super().__init__(*args, supersample=supersample, **kwargs)


@ROOTS.register("random")
class RandomRoots(_Lifting):
    """Uniform random pixels of the fiber mask, lifted (the paper's baseline)."""

    checkpoint_modules = ("rootfinder",)  # read only with count_source=density

    @classmethod
    def checkpoint_required(cls, params: dict) -> bool:
        """Only ``count_source=density`` reads the RootFinder (see ``check_stage_checkpoint``)."""
        return params.get("count_source", "gt") == "density"

    def __init__(self, count_source: str = "gt", fixed_count: int = 1000, checkpoint: str | None = None,
                 mask_dilate_px: int = MASK_DILATE_PX, lift_samples: int = 50_000, seed: int = 0,
                 device: str | None = None, module=None) -> None:
        super().__init__(lift_samples, seed)
        if count_source not in ("gt", "density", "fixed"):
            raise ConfigError(f"pipeline.roots.params.count_source must be gt, density or fixed, got {count_source!r}")
        self.count_source = count_source
        self.fixed_count = config_int(fixed_count, "pipeline.roots.params.fixed_count", minimum=0)
        self.mask_dilate_px = config_int(mask_dilate_px, "pipeline.roots.params.mask_dilate_px", minimum=-1)
        self.model = _DensityModel(checkpoint, module, device) if count_source == "density" else None

    @property
    def needs_ground_truth(self) -> bool:
        """The oracle count (``count_source=gt``) reads the view's ground-truth count: evaluation only."""
        return self.count_source == "gt"

    def _count(self, view: RootView) -> int:
        if self.count_source == "gt":
            if view.gt_count is None:
                raise ConfigError("pipeline.roots.params.count_source=gt needs the ground-truth count of the view")
            return int(view.gt_count)
        if self.count_source == "density":  # the same gated integral as density_count's
            return count_from_integral(self.model.gated_density(view.orientation, self.mask_dilate_px))
        return self.fixed_count

    def __call__(self, view: RootView) -> RootResult:
        if _warn_empty_mask(view):
            return RootResult(np.zeros((0, 3)), np.zeros((0, 2)), {"count_source": self.count_source, "count": 0})
        n = self._count(view)
        info = {"count_source": self.count_source, "count": int(n)}
        if n == 0:
            return RootResult(np.zeros((0, 3)), np.zeros((0, 2)), info)
        mask = view.orientation[0].cpu().numpy() > 0.5
        uv = random_mask_points(mask, n, view_rng(self.seed, mask))
        return RootResult(self.lift(view.head, uv, view.camera), uv, info)


@ROOTS.register("dense_uniform")
class DenseUniformRoots:
    """``num_roots`` area-uniform samples of the whole brow-bone region (scalp-hair convention)."""

    def __init__(self, num_roots: int = 4000, seed: int = 0) -> None:
        self.num_roots = config_int(num_roots, "pipeline.roots.params.num_roots", minimum=1)
        self.seed = config_int(seed, "pipeline.roots.params.seed", minimum=0)

    def __call__(self, view: RootView) -> RootResult:
        points, _ = view.head.sample_brow_region(self.num_roots, seed=self.seed)
        uv, _ = project(points, view.camera.P)
        return RootResult(points, uv, {"count_source": "fixed", "count": self.num_roots})
