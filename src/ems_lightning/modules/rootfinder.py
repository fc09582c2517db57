"""RootFinder (paper §5.2): a U-Net from the orientation map to the root density map.

Input ``orientation (B, 3, H, W)`` = [mask, cos 2θ, sin 2θ] (the mask is channel 0, so the
network sees "the orientation map plus mask"); output ``(B, 1, H, W)`` density. The loss is the
paper's pixel-wise MSE against the ground-truth density ``P*`` (adaptive Gaussian kernels whose
integral is the number of roots in view). Raw ``P*`` values are small (≈ 0.3 roots per pixel
inside a brow at 384×160; a lone σ = 1.5 px kernel peaks at 0.07), so the target is multiplied by
``density_scale`` (default 10, bringing it to O(1)) for training and :meth:`predict_density`
divides it back: predictions are count-preserving densities again. Measured on the default data:
with ×100 the network needed several epochs just to reach the output scale (the predicted count
was 43 % of the truth after 6 epochs); with ×10 it is within 10 % after 3. The loss is
the pixel MSE, the mean over every pixel of every map, where the paper writes
``1/N Σ_i ‖P(O_i) − P*_i‖²`` (a sum over each map's pixels, averaged over maps): the two differ by
the constant ``H·W / density_scale²``, which moves neither the minimum nor, Adam being invariant to a
constant loss scale, the updates (apart from its ε and a non-zero ``weight_decay``). That is the
default, ``loss_cell_sizes=[1]``; coarser cells add the count errors of whole cells
(:mod:`.density_loss`, beyond the paper).

Optimiser: Adam(lr, weight_decay); the learning rate decays exponentially to
``lr · lr_decay`` over ``max_epochs`` (the paper: lr 1e-5 "decayed by the factor of 0.01" over
300 epochs; the per-epoch schedule is our reading of that sentence).
"""

from __future__ import annotations

import warnings
from collections.abc import Sequence

import lightning.pytorch as pl
import torch

from ..geometry.camera import nearest_pixels
from ..nets.unet import UNet
from ..registry import MODULES
from ..utils.checks import config_float, config_int
from .checkpoints import MODULE_TYPE_KEY
from .density_loss import cell_count_mse, check_cell_sizes
from .image_logging import image_experiment
from .param_keys import params_named
from .schedules import RunExponentialLR, check_optimizer_settings


@MODULES.register("rootfinder")
class RootFinderModule(pl.LightningModule):
    """LightningModule wrapping :class:`~ems_lightning.nets.unet.UNet` for root density maps.

    Args:
        base_channels, depth, norm: U-Net size (the ``paper`` preset: 64, 4, batch).
        lr, weight_decay: Adam settings.
        lr_decay: total factor of the exponential learning-rate decay over ``max_epochs``.
        max_epochs: epochs over which ``lr_decay`` is reached.
        density_scale: target multiplier (see the module docstring).
        loss_cell_sizes: cell sizes (px) of :func:`~.density_loss.cell_count_mse`; ``[1]``, the
            default and the paper's, is the pixel MSE. Beyond the paper: e.g. ``[1, 3, 6, 12]``
            also weighs the density's layout at the radii of the root metrics.
        image_log_every: log a TensorBoard image grid every this many epochs (0 = never).
    """

    def __init__(
        self,
        base_channels: int = 16,
        depth: int = 4,
        norm: str = "batch",
        lr: float = 1e-3,
        weight_decay: float = 0.0,
        lr_decay: float = 0.1,
        max_epochs: int = 30,
        density_scale: float = 10.0,
        loss_cell_sizes: Sequence[int] = (1,),
        image_log_every: int = 1,
    ) -> None:
        super().__init__()
        # a plain list (not a tuple / ListConfig) in the saved hyper-parameters; read from the frame's locals
        loss_cell_sizes = list(check_cell_sizes(loss_cell_sizes))
        self.save_hyperparameters()
        check_optimizer_settings(self.hparams, "lr_decay")
        config_float(density_scale, "module.params.density_scale", positive=True)  # divides every prediction
        config_int(image_log_every, "module.params.image_log_every", minimum=0)
        with params_named():
            self.net = UNet(in_channels=3, out_channels=1, base_channels=base_channels, depth=depth, norm=norm)

    def forward(self, orientation: torch.Tensor) -> torch.Tensor:
        """Scaled density ``(B, 1, H, W)`` (divide by ``density_scale`` for counts)."""
        return self.net(orientation)

    @torch.no_grad()
    def predict_density(self, orientation: torch.Tensor) -> torch.Tensor:
        """Count-preserving density ``(B, 1, H, W)``, clamped at 0."""
        return (self(orientation) / self.hparams.density_scale).clamp_min(0.0)

    def _step(self, batch: dict, stage: str) -> tuple[torch.Tensor, torch.Tensor]:
        pred = self(batch["orientation"])
        target = batch["density"] * self.hparams.density_scale
        loss = cell_count_mse(pred, target, self.hparams.loss_cell_sizes)
        bs = batch["orientation"].shape[0]
        self.log(f"{stage}/loss", loss, prog_bar=True, batch_size=bs, sync_dist=stage != "train")
        if list(self.hparams.loss_cell_sizes) != [1]:  # the paper's loss too, comparable across runs
            self.log(f"{stage}/pixel_mse", cell_count_mse(pred.detach(), target), batch_size=bs,
                     sync_dist=stage != "train")
        count_err = (pred.sum((1, 2, 3)) - target.sum((1, 2, 3))).abs() / self.hparams.density_scale
        self.log(f"{stage}/count_abs_error", count_err.mean(), batch_size=bs, sync_dist=stage != "train")
        return loss, pred

    def training_step(self, batch: dict, batch_idx: int) -> torch.Tensor:
        return self._step(batch, "train")[0]

    def validation_step(self, batch: dict, batch_idx: int) -> None:
        _, pred = self._step(batch, "val")
        every = self.hparams.image_log_every
        if batch_idx == 0 and every and self.current_epoch % every == 0:
            self._log_images(batch, pred)

    def test_step(self, batch: dict, batch_idx: int) -> None:
        self._step(batch, "test")

    def _log_images(self, batch: dict, pred: torch.Tensor) -> None:
        """TensorBoard grid per sample, stacked vertically: input orientation | predicted density |
        ground-truth density | extracted roots (:meth:`roots_panel`)."""
        experiment = image_experiment(self)
        if experiment is None:
            return
        o = batch["orientation"][:4]
        orient = torch.stack([o[:, 0], (o[:, 1] + 1) / 2, (o[:, 2] + 1) / 2], 1)
        target = batch["density"][:4] * self.hparams.density_scale
        peak = target.amax((1, 2, 3), keepdim=True).clamp_min(1e-6)
        dens = [(x / peak).clamp(0, 1).expand(-1, 3, -1, -1) for x in (pred[:4].clamp_min(0), target)]
        density = (pred[:4].detach().clamp_min(0) / self.hparams.density_scale)[:, 0]
        gt_uv = [r[valid, :2] for r, valid in zip(batch["roots2d"][:4], batch["root_valid"][:4], strict=True)]
        roots = torch.stack([roots_panel(o[i, 0], density[i], gt_uv[i]) for i in range(len(o))])
        grid = torch.cat([orient, *dens, roots.to(orient)], dim=2)
        experiment.add_images("val/orientation_pred_gt_roots", grid, self.global_step)

    def on_save_checkpoint(self, checkpoint: dict) -> None:
        checkpoint[MODULE_TYPE_KEY] = "rootfinder"

    def check_training(self) -> None:
        """The settings only training reads (the train task calls this before any run folder is made; a
        checkpoint of any ``max_epochs`` still loads for inference).

        Raises:
            ConfigError: ``max_epochs`` null or -1 (no epoch limit): the exponential schedule spreads
                ``lr_decay`` over ``max_epochs``, so it needs a number of epochs.
        """
        config_int(self.hparams.max_epochs,
                   "module.params.max_epochs (trainer.max_epochs: lr decays by lr_decay over it)", minimum=1)

    def configure_optimizers(self):
        self.check_training()
        opt = torch.optim.Adam(self.parameters(), lr=self.hparams.lr, weight_decay=self.hparams.weight_decay)
        gamma = self.hparams.lr_decay ** (1.0 / self.hparams.max_epochs)
        sched = RunExponentialLR(opt, gamma=gamma)
        return {"optimizer": opt, "lr_scheduler": {"scheduler": sched, "interval": "epoch"}}


def roots_panel(mask: torch.Tensor, density: torch.Tensor, gt_uv: torch.Tensor,
                supersample: int | None = None, mask_dilate_px: int | None = None) -> torch.Tensor:
    """An RGB image ``(3, H, W)`` in [0, 1] of the roots extracted from ``density``.

    ``mask (H, W)`` is drawn dark grey, the ground-truth 2D roots ``gt_uv (n, 2)`` (pixels, u right,
    v down) green, and the roots that the ``density_count`` rule with its default settings places on
    the count-preserving ``density (H, W)`` red: the density outside ``mask`` dilated by
    ``mask_dilate_px`` is dropped (:func:`~ems_lightning.strategies.roots.mask_gate`), then the
    integral count and K-Means on the map resampled ``supersample`` times finer
    (:func:`~ems_lightning.strategies.root_extraction.extract_roots_2d`). A pixel holding both is
    yellow. ``supersample`` / ``mask_dilate_px``: None is ``density_count``'s.
    """
    from ..strategies.root_extraction import extract_roots_2d
    from ..strategies.roots import DENSITY_COUNT_SUPERSAMPLE, MASK_DILATE_PX, mask_gate

    if supersample is None:
        supersample = DENSITY_COUNT_SUPERSAMPLE
    if mask_dilate_px is None:
        mask_dilate_px = MASK_DILATE_PX

    h, w = density.shape
    inside = mask.detach().float().cpu() > 0.5
    image = inside.float().mul(0.25).expand(3, h, w).reshape(3, h * w).clone()
    gated = mask_gate(density.detach().double().cpu().numpy(), inside.numpy(), mask_dilate_px)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # an empty map simply draws no red roots
        uv, _ = extract_roots_2d(gated, count="integral", supersample=supersample)
    for channel, points in ((1, gt_uv.detach().cpu()), (0, torch.as_tensor(uv))):
        image[channel, nearest_pixels(points.double(), w, h)[0]] = 1.0
    return image.view(3, h, w)
