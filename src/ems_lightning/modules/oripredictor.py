"""OriPredictor (paper §5.3) training: the LightningModule of the orientation field ``D(F(π(p)), Φ(p)) = d``.

The network itself (stacked Hourglass encoder, pixel-aligned query with ``Φ(p)``, MLP decoder) is the plain
``nn.Module`` :class:`~ems_lightning.nets.oripredictor.OriPredictor`; this module builds it from
``module.params`` (``self.net``), trains it and logs it.

Loss: the paper's L1 between the predicted unit direction ``d`` and the ground-truth direction
``d*``, i.e. the mean absolute component error over the query points, computed for **every**
stack (intermediate supervision) and averaged over the stacks (so its scale does not depend on
``num_stacks``). At inference only the last stack is used.

Ground truth: ``d*`` at a point of a ground-truth fiber is the direction of the polyline
segment it lies on (root → tip, i.e. the growing direction). Training points
(:func:`sample_fiber_points`) are drawn per view: a valid fiber uniformly (``root_valid``), a
segment uniformly, a uniform position in it, plus isotropic Gaussian jitter of standard deviation
``point_jitter`` world units (default 0.002 ≈ one seventh of the growing step s̄ = 0.014, so the
field is also learned slightly off the fibers, where synthesis queries it); ``d*`` is the segment
direction of the un-jittered point. Validation/test points (:func:`fiber_segment_midpoints`) are
every segment midpoint of every valid fiber, no jitter; ``val/ori_l2`` is the paper's orientation
L2 error (``mean ‖d − d*‖₂``, the paper reports 0.0951, see
:func:`~ems_lightning.metrics.orientation.orientation_l2`) of the last stack over all validation
points of the epoch.

Optimiser: Adam(lr, weight_decay) and a MultiStepLR (× ``lr_gamma`` at each milestone epoch).
Milestones are given in epochs (``lr_milestones``, the paper: [60] of 100) or as fractions of
``max_epochs`` (``lr_milestone_fractions``, the CPU default: [0.6]); exactly one of the two.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import lightning.pytorch as pl
import torch
import torch.nn.functional as F
from torchmetrics import MeanMetric

from ..errors import ConfigError
from ..geometry.camera import nearest_pixels, project
from ..geometry.encoding import positional_encoding_dim
from ..nets.hourglass import StackedHourglass
from ..nets.mlp import PointMLP
from ..nets.oripredictor import OriPredictor
from ..registry import MODULES
from ..utils.checks import config_float, config_int
from .checkpoints import MODULE_TYPE_KEY
from .image_logging import image_experiment
from .param_keys import params_named
from .schedules import (
    RunMultiStepLR,
    check_optimizer_settings,
    multistep_milestones,
    warn_unreached_milestones,
)

__all__ = ["OriPredictorModule", "fiber_segment_midpoints", "sample_fiber_points"]

_EPS = 1e-9


def _segments(fibers: torch.Tensor, root_valid: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Segment starts ``(B, N, T-1, 3)``, vectors ``(B, N, T-1, 3)`` and validity ``(B, N, T-1)``."""
    start = fibers[:, :, :-1]
    vec = fibers[:, :, 1:] - start
    ok = root_valid[:, :, None] & (vec.norm(dim=-1) > _EPS)
    return start, vec, ok


def sample_fiber_points(
    fibers: torch.Tensor,
    root_valid: torch.Tensor,
    num_points: int,
    jitter: float = 0.0,
    generator: torch.Generator | None = None,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Random points on ground-truth fibers with their segment directions (training queries).

    Per view: ``num_points`` times a valid fiber uniformly, a segment uniformly, a uniform position
    in it (so points are uniform over segments), then ``jitter``-σ isotropic Gaussian noise.

    Args:
        fibers: ``(B, N, T, 3)`` ground-truth fibers, root first (padded to the batch's N).
        root_valid: ``(B, N)`` bool, real (non-padding) fibers.
        num_points: points per view ``M``.
        jitter: standard deviation of the Gaussian offset, world units.
        generator: optional ``torch.Generator`` on the fibers' device (else the global RNG).

    Returns:
        ``points (B, M, 3)``, unit ``directions (B, M, 3)`` (of the un-jittered segment) and
        ``valid (B, M)`` bool (False for views without a valid fiber, or a degenerate segment).
    """
    b, n, t, _ = fibers.shape
    dev = fibers.device
    start, vec, ok = _segments(fibers, root_valid)
    weights = root_valid.to(fibers.dtype)
    has = weights.sum(1, keepdim=True) > 0
    weights = torch.where(has, weights, torch.ones_like(weights))
    fiber = torch.multinomial(weights, num_points, replacement=True, generator=generator)  # (B, M)
    seg = torch.randint(0, t - 1, (b, num_points), device=dev, generator=generator)
    frac = torch.rand(b, num_points, 1, device=dev, dtype=fibers.dtype, generator=generator)
    rows = torch.arange(b, device=dev)[:, None]
    p0, d = start[rows, fiber, seg], vec[rows, fiber, seg]  # (B, M, 3)
    valid = ok[rows, fiber, seg] & has
    points = p0 + frac * d
    if jitter > 0:
        noise = torch.randn(points.shape, device=dev, dtype=fibers.dtype, generator=generator)
        points = points + jitter * noise
    return points, F.normalize(d, dim=-1, eps=_EPS), valid


def fiber_segment_midpoints(
    fibers: torch.Tensor, root_valid: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Every segment midpoint of every fiber with its direction (deterministic validation queries).

    Args:
        fibers: ``(B, N, T, 3)``; root_valid: ``(B, N)``.

    Returns:
        ``points (B, N·(T−1), 3)``, unit ``directions (B, N·(T−1), 3)``, ``valid (B, N·(T−1))``.
    """
    start, vec, ok = _segments(fibers, root_valid)
    b = fibers.shape[0]
    mid = (start + 0.5 * vec).reshape(b, -1, 3)
    return mid, F.normalize(vec, dim=-1, eps=_EPS).reshape(b, -1, 3), ok.reshape(b, -1)


def _hue(angle: torch.Tensor) -> torch.Tensor:
    """A colour wheel: ``angle (n,)`` radians → RGB ``(n, 3)`` in [0, 1]."""
    third = 2.0 * math.pi / 3.0
    return 0.5 + 0.5 * torch.stack([angle.cos(), (angle - third).cos(), (angle + third).cos()], -1)


def direction_image(
    points: torch.Tensor, directions: torch.Tensor, P: torch.Tensor, height: int, width: int, eps: float = 0.01
) -> torch.Tensor:
    """Colour-coded projected 3D directions ``(3, H, W)``: hue = 2D angle of ``π(p + ε d) − π(p)``.

    Args:
        points, directions: ``(M, 3)`` world points and directions; P: ``(3, 4)``.

    Hue encodes the *directed* 2D angle measured from +u toward +v; pixels without a point are black.
    """
    uv, _ = project(points, P)
    uv2, _ = project(points + eps * directions, P)
    d2 = uv2 - uv
    idx, inside = nearest_pixels(uv, width, height)
    img = points.new_zeros(3, height * width)
    img[:, idx] = _hue(torch.atan2(d2[inside, 1], d2[inside, 0])).T.to(img.dtype)
    return img.view(3, height, width)


@MODULES.register("oripredictor")
class OriPredictorModule(pl.LightningModule):
    """LightningModule of the OriPredictor orientation field (see the module docstring).

    Args:
        num_stacks, depth, width, out_channels, num_groups, stem_stride, upsample: the
            :class:`~ems_lightning.nets.hourglass.StackedHourglass` (the ``paper`` preset: 4 stacks,
            width 256, out 256).
        mlp_channels: decoder layer sizes; ``mlp_channels[0]`` must be
            ``out_channels + positional_encoding_dim(num_freqs)`` and the last entry 3
            (the paper: ``[277, 1024, 512, 256, 128, 3]``).
        refeed_input: PIFu-style re-feeding of the joint feature into every decoder layer.
        mlp_activation, mlp_norm: decoder hidden activation / norm (see ``PointMLP``).
        num_freqs: octaves ``L`` of ``Φ(p)`` (3 → 21 dims).
        lr, weight_decay: Adam settings.
        lr_milestones: epochs at which the learning rate is multiplied by ``lr_gamma``.
        lr_milestone_fractions: the same as fractions of ``max_epochs`` (used when
            ``lr_milestones`` is null; rounded to whole epochs).
        lr_gamma: the decay factor (the paper: 0.1).
        max_epochs: the run's length (for ``lr_milestone_fractions``).
        points_per_view: training query points per view ``M``.
        point_jitter: σ of the Gaussian jitter of training points, world units.
        image_log_every: log a TensorBoard image every this many epochs (0 = never).
    """

    def __init__(
        self,
        num_stacks: int = 2,
        depth: int = 3,
        width: int = 64,
        out_channels: int = 64,
        num_groups: int = 32,
        stem_stride: int = 4,
        upsample: str = "nearest",
        mlp_channels: Sequence[int] = (85, 256, 128, 64, 3),
        refeed_input: bool = False,
        mlp_activation: str = "leaky_relu",
        mlp_norm: str = "none",
        num_freqs: int = 3,
        lr: float = 1e-3,
        weight_decay: float = 0.0,
        lr_milestones: Sequence[int] | None = None,
        lr_milestone_fractions: Sequence[float] | None = (0.6,),
        lr_gamma: float = 0.1,
        max_epochs: int = 20,
        points_per_view: int = 4096,
        point_jitter: float = 0.002,
        image_log_every: int = 1,
    ) -> None:
        super().__init__()
        # plain lists (not tuples / ListConfig) in the saved hyper-parameters; read from the frame's locals
        mlp_channels = [int(c) for c in mlp_channels]
        lr_milestones = None if lr_milestones is None else [int(m) for m in lr_milestones]
        lr_milestone_fractions = None if lr_milestone_fractions is None else [float(f) for f in lr_milestone_fractions]
        self.save_hyperparameters()
        feat_in = int(out_channels) + positional_encoding_dim(int(num_freqs))
        if mlp_channels[0] != feat_in or mlp_channels[-1] != 3:
            raise ConfigError(
                f"module.params.mlp_channels must start with out_channels + PE dims = {feat_in} and end with 3, "
                f"got {mlp_channels}"
            )
        config_int(points_per_view, "module.params.points_per_view", minimum=1)
        config_float(point_jitter, "module.params.point_jitter", minimum=0.0)
        multistep_milestones(self.hparams)  # validate now
        check_optimizer_settings(self.hparams, "lr_gamma")
        with params_named():
            encoder = StackedHourglass(
                in_channels=3, num_stacks=num_stacks, depth=depth, width=width, out_channels=out_channels,
                num_groups=num_groups, stem_stride=stem_stride, upsample=upsample,
            )
        with params_named(channels="mlp_channels", activation="mlp_activation", norm="mlp_norm"):
            decoder = PointMLP(
                mlp_channels, refeed_input=refeed_input, activation=mlp_activation, norm=mlp_norm,
                num_groups=num_groups, final_activation="normalize",
            )
        self.net = OriPredictor(encoder, decoder, num_freqs)
        self.val_ori_l2 = MeanMetric()
        self.test_ori_l2 = MeanMetric()

    def forward(self, orientation: torch.Tensor, P: torch.Tensor, points: torch.Tensor) -> torch.Tensor:
        """Unit directions of every stack ``(S, B, M, 3)`` at ``points (B, M, 3)`` (see ``OriPredictor.forward``)."""
        return self.net(orientation, P, points)

    # ------------------------------------------------------------------ losses
    @staticmethod
    def stack_losses(pred: torch.Tensor, target: torch.Tensor, valid: torch.Tensor) -> torch.Tensor:
        """Per-stack L1 losses ``(S,)``: mean ``|d − d*|`` over the components of the valid points.

        Args:
            pred: ``(S, B, M, 3)``; target: ``(B, M, 3)``; valid: ``(B, M)`` bool.
        """
        w = valid.to(pred.dtype)
        err = (pred - target[None]).abs().mean(-1)  # (S, B, M)
        return (err * w).sum((1, 2)) / w.sum().clamp_min(1.0)

    def _step(self, batch: dict, stage: str) -> tuple[torch.Tensor, torch.Tensor, tuple]:
        if stage == "train":
            queries = sample_fiber_points(
                batch["fibers"], batch["root_valid"], self.hparams.points_per_view, self.hparams.point_jitter
            )
        else:
            queries = fiber_segment_midpoints(batch["fibers"], batch["root_valid"])
        points, target, valid = queries
        pred = self(batch["orientation"], batch["P"], points)
        losses = self.stack_losses(pred, target, valid)
        loss = losses.mean()
        bs = batch["orientation"].shape[0]
        self.log(f"{stage}/loss", loss, prog_bar=True, batch_size=bs, sync_dist=stage != "train")
        err = (pred[-1] - target).norm(dim=-1)[valid]  # last stack, ‖d − d*‖₂ per valid point
        if stage == "train":
            if err.numel():
                self.log("train/ori_l2", err.mean(), batch_size=bs)
        else:
            for i, value in enumerate(losses):
                self.log(f"{stage}/loss_stack{i}", value, batch_size=bs, sync_dist=True)
            metric = self.val_ori_l2 if stage == "val" else self.test_ori_l2
            if err.numel():
                metric.update(err)
            self.log(f"{stage}/ori_l2", metric, prog_bar=stage == "val", on_step=False, on_epoch=True)
        return loss, pred, queries

    def training_step(self, batch: dict, batch_idx: int) -> torch.Tensor:
        return self._step(batch, "train")[0]

    def validation_step(self, batch: dict, batch_idx: int) -> None:
        _, pred, queries = self._step(batch, "val")
        every = self.hparams.image_log_every
        if batch_idx == 0 and every and self.current_epoch % every == 0:
            self._log_images(batch, pred[-1], queries)

    def test_step(self, batch: dict, batch_idx: int) -> None:
        self._step(batch, "test")

    def _log_images(self, batch: dict, pred: torch.Tensor, queries: tuple) -> None:
        """TensorBoard image per first sample: input orientation | predicted | ground-truth directions."""
        experiment = image_experiment(self)
        if experiment is None:
            return
        points, target, valid = queries
        o = batch["orientation"][0]
        h, w = o.shape[-2:]
        keep = valid[0]
        pts, P = points[0][keep], batch["P"][0]
        orient = torch.stack([o[0], (o[1] + 1) / 2, (o[2] + 1) / 2], 0)
        pred_img = direction_image(pts, pred[0][keep].detach(), P, h, w)
        gt_img = direction_image(pts, target[0][keep], P, h, w)
        grid = torch.cat([orient, pred_img, gt_img], dim=2)  # side by side
        experiment.add_images("val/directions_input_pred_gt", grid[None].clamp(0, 1), self.global_step)

    # --------------------------------------------------------------- lifecycle
    def on_save_checkpoint(self, checkpoint: dict) -> None:
        checkpoint[MODULE_TYPE_KEY] = "oripredictor"


    def configure_optimizers(self):
        opt = torch.optim.Adam(self.parameters(), lr=self.hparams.lr, weight_decay=self.hparams.weight_decay)
        milestones = multistep_milestones(self.hparams)
        warn_unreached_milestones(milestones, self.trainer.max_epochs if self._trainer is not None else None)
        sched = RunMultiStepLR(opt, milestones=milestones, gamma=self.hparams.lr_gamma)
        return {"optimizer": opt, "lr_scheduler": {"scheduler": sched, "interval": "epoch"}}
