"""Orienter strategies (registry ``orienters``): the 3D orientation field ``D(p)`` of one view.

Calling contract::

    orienter = ORIENTERS.get(name)(**params)      # once (loads checkpoints, reads settings)
    field = orienter.bind(view)                   # once per view (an OrientationView): caches per-view work
    d = field(points)                             # points (m, 3) tensor -> unit directions (m, 3)

``field`` is batched (no Python loop over points) and returns float32 unit vectors on the device of
``points`` (any float dtype in; ``m = 0`` gives ``(0, 3)``). The synthesis
(:func:`ems_lightning.synthesis.grow`) takes ``field`` as its ``orienter``. Directions are *growing*
directions: root → tip.

=========== ================================================================================
name        D(p)
=========== ================================================================================
learned     the paper's OriPredictor from a checkpoint (``pipeline.orienter.params.checkpoint``): the
            image is encoded once per :meth:`bind`, each call only samples features + runs the MLP
oracle      the direction of the nearest ground-truth fiber segment (needs ``view.gt_fibers``)
image_lift  rule-based: the image's 2D orientation at ``π(p)`` lifted onto the skin's tangent
            plane at ``p``, the 180° ambiguity resolved by "grow laterally" (see
            :class:`ImageLiftOrienter`)
=========== ================================================================================
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import torch
import torch.nn.functional as F
from scipy.spatial import cKDTree

from ..errors import ConfigError, DataError
from ..geometry.camera import Camera, pixels_to_grid
from ..geometry.head import Head
from ..modules import oripredictor as _oripredictor  # noqa: F401  (registers modules: oripredictor)
from ..modules.checkpoints import load_module_checkpoint
from ..registry import ORIENTERS
from ..utils.checks import config_float, config_int

__all__ = ["ImageLiftOrienter", "LearnedOrienter", "OracleOrienter", "OrientationView", "lateral_sign_rule"]

Field = Callable[[torch.Tensor], torch.Tensor]
"""A bound orienter: ``points (m, 3) -> unit directions (m, 3)`` (float32, on ``points``' device)."""

_TIE = 1e-6
"""|score| at or below which the lateral sign rule is a tie (then broken toward +y)."""


@dataclass
class OrientationView:
    """One view for an orienter.

    Attributes:
        orientation: ``(3, H, W)`` [mask, cos 2θ, sin 2θ] orientation map (θ from +u toward +v, v down).
        camera: the view's camera (its size matches the map).
        head: the head the eyebrow grows on.
        gt_fibers: ``(N, T, 3)`` ground-truth fibers, root first (only the ``oracle`` reads them).
    """

    orientation: torch.Tensor
    camera: Camera
    head: Head
    gt_fibers: torch.Tensor | None = None


def _output(d: torch.Tensor, like: torch.Tensor) -> torch.Tensor:
    return d.to(device=like.device, dtype=torch.float32)


def _check_points(points: torch.Tensor) -> None:
    if not isinstance(points, torch.Tensor) or points.ndim != 2 or points.shape[-1] != 3:
        got = tuple(points.shape) if isinstance(points, torch.Tensor) else type(points).__name__
        raise ValueError(f"an orienter takes points of shape (m, 3), got {got}")


# ----------------------------------------------------------------------------------------- learned
class _LearnedField:
    """OriPredictor features of one view (last stack) + camera; each call samples and decodes."""

    def __init__(self, module, features: list[torch.Tensor], P: torch.Tensor, image_size: tuple[int, int],
                 chunk: int) -> None:
        self.module, self.features, self.P, self.image_size, self.chunk = module, features, P, image_size, chunk

    def __call__(self, points: torch.Tensor) -> torch.Tensor:
        _check_points(points)
        d = self.module.net.directions_at(self.features, self.P, points, self.image_size, self.chunk)
        return _output(F.normalize(d, dim=-1, eps=1e-12), points)


@ORIENTERS.register("learned")
class LearnedOrienter:
    """The paper's OriPredictor (§5.3) from a checkpoint written by ``train module=oripredictor``.

    Args:
        checkpoint: path of the checkpoint (``ckpt.oripredictor``), loaded weights-only.
        module: an in-memory ``OriPredictorModule`` instead of a checkpoint (validation, tests).
        device: where the network runs (default: where the module already is, i.e. CPU after loading).
        chunk: query points per decoder call.
    """

    checkpoint_modules = ("oripredictor",)

    def __init__(self, checkpoint: str | None = None, module=None, device: str | None = None,
                 chunk: int = 65536) -> None:
        if module is None:
            if not checkpoint:
                raise ConfigError(
                    "pipeline.orienter.params.checkpoint (ckpt.oripredictor) is required for the learned orienter"
                )
            module = load_module_checkpoint(checkpoint, "oripredictor")
        if device is not None:
            module = module.to(device)
        self.module, self.chunk = module, config_int(chunk, "pipeline.orienter.params.chunk", minimum=1)

    @torch.no_grad()
    def bind(self, view: OrientationView) -> Field:
        """Encode the view's image once; the returned field only samples features and runs the MLP."""
        module = self.module
        was_training = module.training
        module.eval()
        try:
            dev = next(module.parameters()).device
            image = view.orientation.to(device=dev, dtype=torch.float32)[None]
            features = module.net.encode(image)[-1:]  # inference uses the last stack only
        finally:
            module.train(was_training)
        P = torch.as_tensor(view.camera.P, dtype=torch.float32, device=dev)[None]
        return _LearnedField(module, features, P, tuple(image.shape[-2:]), self.chunk)


# ------------------------------------------------------------------------------------------ oracle
class _OracleField:
    """Nearest ground-truth segment: KD-tree over segment midpoints, exact point–segment distance."""

    def __init__(self, start: np.ndarray, vec: np.ndarray, candidates: int) -> None:
        self.start, self.vec = start, vec
        self.len2 = (vec**2).sum(-1)
        self.unit = torch.from_numpy(vec / np.sqrt(self.len2)[:, None])
        self.tree = cKDTree(start + 0.5 * vec)
        self.k = min(int(candidates), len(start))

    def __call__(self, points: torch.Tensor) -> torch.Tensor:
        _check_points(points)
        q = points.detach().cpu().to(torch.float64).numpy()
        if len(q) == 0:
            return _output(torch.zeros(0, 3), points)
        _, idx = self.tree.query(q, k=self.k)
        idx = idx.reshape(len(q), self.k)
        a, v = self.start[idx], self.vec[idx]  # (m, k, 3)
        t = np.clip(((q[:, None] - a) * v).sum(-1) / self.len2[idx], 0.0, 1.0)
        d2 = ((q[:, None] - (a + t[..., None] * v)) ** 2).sum(-1)
        best = idx[np.arange(len(q)), d2.argmin(1)]
        return _output(self.unit[torch.from_numpy(best)], points)


@ORIENTERS.register("oracle")
class OracleOrienter:
    """The ground truth: the unit direction (root → tip) of the nearest ground-truth fiber segment.

    The ``candidates`` segments whose midpoints are nearest (KD-tree) are compared by exact
    point-to-segment distance, so the answer is exact for points on (or near, relative to the fiber
    spacing) the ground-truth fibers; zero-length segments are ignored.
    """

    needs_ground_truth = True  # reads the view's ground-truth fibers: evaluation only, never a photo

    def __init__(self, candidates: int = 8) -> None:
        self.candidates = config_int(candidates, "pipeline.orienter.params.candidates", minimum=1)

    def bind(self, view: OrientationView) -> Field:
        if view.gt_fibers is None:
            raise ConfigError("the oracle orienter needs the view's ground-truth fibers (gt_fibers); none given")
        fibers = torch.as_tensor(view.gt_fibers).detach().cpu().to(torch.float64).numpy()
        if fibers.ndim != 3 or fibers.shape[-1] != 3 or fibers.shape[1] < 2:
            raise DataError(f"gt_fibers must be (N, T >= 2, 3), got {fibers.shape}")
        start = fibers[:, :-1].reshape(-1, 3)
        vec = (fibers[:, 1:] - fibers[:, :-1]).reshape(-1, 3)
        keep = (vec**2).sum(-1) > 1e-24
        if not keep.any():
            raise DataError("gt_fibers has no segment of non-zero length")
        return _OracleField(start[keep], vec[keep], self.candidates)


# -------------------------------------------------------------------------------------- image_lift
def lateral_sign_rule(t: torch.Tensor, points: torch.Tensor, up_weight: float = 0.0) -> torch.Tensor:
    """Resolve the 180° ambiguity of undirected directions ``t (m, 3)`` at ``points (m, 3)``.

    Eyebrow fibers grow away from the brow's medial end. In the face frame (+y up, +z out of the face,
    the midline at x = 0; the right brow at x > 0, the left at x < 0) both medial ends face x = 0, so
    "lateral" is ``(sign(p_x), 0, 0)``. The sign of each ``t`` is chosen so that
    ``score = sign(p_x)·t_x + up_weight·t_y > 0``; a tie (``|score| ≤ 1e-6``, e.g. ``p_x = 0`` on the
    midline or a vertical ``t``) is broken toward +y (up). ``up_weight = 0`` is the plain lateral rule.
    """
    score = torch.sign(points[:, 0]) * t[:, 0] + up_weight * t[:, 1]
    tie = score.abs() <= _TIE
    flip = torch.where(tie, t[:, 1] < 0, score < 0)
    return torch.where(flip[:, None], -t, t)


class _ImageLiftField:
    """One view's orientation map, camera and head normals; each call lifts the 2D orientation."""

    def __init__(self, orientation: torch.Tensor, P: np.ndarray, samples, mask_threshold: float,
                 up_weight: float) -> None:
        self.image = orientation.detach().cpu().to(torch.float64)[None]  # (1, 3, H, W)
        self.P = torch.from_numpy(np.asarray(P, dtype=np.float64))
        self.samples = samples
        self.mask_threshold, self.up_weight = mask_threshold, up_weight

    def __call__(self, points: torch.Tensor) -> torch.Tensor:
        _check_points(points)
        q = points.detach().cpu().to(torch.float64)
        if len(q) == 0:
            return _output(torch.zeros(0, 3), points)
        # skin normal at the nearest surface point (k-NN tangent planes of the dense brow samples)
        _, normal, _ = self.samples.closest(q.numpy(), exact_below=0.0)
        n = torch.from_numpy(normal)
        t1, t2 = _tangent_basis(n)
        # camera Jacobian d(u, v)/dp at p (exact for the pinhole P)
        M, p4 = self.P[:, :3], self.P[:, 3]
        hom = q @ M.T + p4
        w = hom[:, 2:3]
        uv = hom[:, :2] / w
        ju = (M[0][None] - uv[:, :1] * M[2][None]) / w  # (m, 3)
        jv = (M[1][None] - uv[:, 1:] * M[2][None]) / w
        # the 2D orientation at π(p): bilinear double angle, align_corners=True (pixel centres on integers)
        h, wd = self.image.shape[-2:]
        grid = pixels_to_grid(uv, wd, h)[None, None]  # (1, 1, m, 2)
        mask, c2, s2 = F.grid_sample(self.image, grid, mode="bilinear", padding_mode="zeros",
                                     align_corners=True)[0, :, 0]
        theta = 0.5 * torch.atan2(s2, c2)
        e_perp = torch.stack([-torch.sin(theta), torch.cos(theta)], -1)  # ⊥ to the 2D line direction
        # t = α t1 + β t2 with J t ∥ e  ⇔  e⊥ · J t = 0  ⇒  (α, β) ∝ (a2, −a1), a_i = e⊥ · J t_i
        a1 = e_perp[:, 0] * (ju * t1).sum(-1) + e_perp[:, 1] * (jv * t1).sum(-1)
        a2 = e_perp[:, 0] * (ju * t2).sum(-1) + e_perp[:, 1] * (jv * t2).sum(-1)
        t = a2[:, None] * t1 - a1[:, None] * t2
        scale = (ju.norm(dim=-1) + jv.norm(dim=-1)).clamp_min(1e-30)
        ok = (mask >= self.mask_threshold) & (c2 * c2 + s2 * s2 > 1e-6) & (t.norm(dim=-1) > 1e-9 * scale)
        t = F.normalize(t, dim=-1, eps=1e-30)
        t = torch.where(ok[:, None], t, _lateral_tangent(n, q))
        return _output(lateral_sign_rule(t, q, self.up_weight), points)


def _tangent_basis(n: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Orthonormal ``t1, t2 (m, 3)`` spanning the planes ⊥ unit normals ``n (m, 3)``."""
    ref = torch.zeros_like(n)
    use_x = n[:, 1].abs() > 0.9
    ref[use_x, 0] = 1.0
    ref[~use_x, 1] = 1.0
    t1 = F.normalize(torch.cross(n, ref, dim=-1), dim=-1)
    return t1, torch.cross(n, t1, dim=-1)


def _lateral_tangent(n: torch.Tensor, q: torch.Tensor) -> torch.Tensor:
    """The fallback direction: lateral ``(sign(p_x), 0, 0)`` projected onto the tangent plane (+y on the midline)."""
    ref = torch.zeros_like(q)
    side = torch.sign(q[:, 0])
    ref[:, 0] = side
    ref[side == 0, 1] = 1.0
    t = ref - (ref * n).sum(-1, keepdim=True) * n
    bad = t.norm(dim=-1) < 1e-6  # the normal is (anti)parallel to the reference: use +y instead
    up = torch.zeros_like(q)
    up[:, 1] = 1.0
    t_up = up - (up * n).sum(-1, keepdim=True) * n
    return F.normalize(torch.where(bad[:, None], t_up, t), dim=-1, eps=1e-30)


@ORIENTERS.register("image_lift")
class ImageLiftOrienter:
    """Rule-based orientation (a baseline in the spirit of Herrera et al. / Rotger et al.).

    For a point ``p``: the undirected 2D orientation θ at ``π(p)`` (bilinear sample of cos 2θ, sin 2θ,
    ``θ = atan2(sin 2θ, cos 2θ)/2``) is lifted to the unique line ``t`` in the skin's tangent plane at
    ``p`` whose projection is parallel to θ: with the exact camera Jacobian ``J = ∂π/∂p`` at ``p`` and a
    tangent basis ``t1, t2`` (normal from the nearest dense brow samples), ``t ∝ a2·t1 − a1·t2`` with
    ``a_i = e⊥ · J t_i``. Its sign follows :func:`lateral_sign_rule` (grow away from the medial end,
    ties up). Where the mask at ``π(p)`` is below ``mask_threshold`` (off the eyebrow or off the image),
    the orientation there is zero, or the tangent plane is seen edge-on, ``t`` falls back to the lateral
    direction projected onto the tangent plane.

    Args:
        normal_samples, seed: the head's dense brow samples used for normals (``Head.brow_samples``).
        mask_threshold: minimum bilinear mask value at ``π(p)`` to trust the image.
        up_weight: weight of ``t_y`` in the sign rule (0 = purely lateral; > 0 favours upward growth).
    """

    def __init__(self, normal_samples: int = 50_000, seed: int = 0, mask_threshold: float = 0.5,
                 up_weight: float = 0.0) -> None:
        self.normal_samples = config_int(normal_samples, "pipeline.orienter.params.normal_samples", minimum=3)
        self.seed = config_int(seed, "pipeline.orienter.params.seed", minimum=0)
        self.mask_threshold = config_float(mask_threshold, "pipeline.orienter.params.mask_threshold")
        self.up_weight = config_float(up_weight, "pipeline.orienter.params.up_weight")

    def bind(self, view: OrientationView) -> Field:
        o = view.orientation
        if o.ndim != 3 or o.shape[0] != 3:
            raise DataError(f"orientation must be (3, H, W), got {tuple(o.shape)}")
        samples = view.head.brow_samples(self.normal_samples, seed=self.seed)
        return _ImageLiftField(o, view.camera.P, samples, self.mask_threshold, self.up_weight)
