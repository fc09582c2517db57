"""FiberEnder (paper §5.4): a pixel-aligned stacked-GRU classifier of "continue / stop" per growing step.

The network — ``L(S) = C(G(p_0), …, G(p_{q-1}))`` with the pixel-aligned growing feature
``G(p) = [F(π(p)), Φ(p)]``, a stacked GRU and an MLP decoder — is the plain ``nn.Module``
:class:`~ems_lightning.nets.fiberender.FiberEnder`; this module builds it from ``module.params``
(``self.net``), makes its training pairs, trains it and logs its metrics. Sizes:

* **Encoder** ``F`` — a :class:`~ems_lightning.nets.hourglass.StackedHourglass`; the supplementary uses one
  stack ("only one stack of feature lists"), the default here; with more stacks only the **last** stack's map
  is used (no intermediate supervision). ``Φ(p)`` has 21 dims for ``num_freqs = 3``.
* **Recurrent encoder** — a :class:`~ems_lightning.nets.stacked_gru.StackedGRU` (the paper: hidden size 256;
  its layer count is not stated, 2 here — ``gru_layers``).
* **Decoder** — a :class:`~ems_lightning.nets.mlp.PointMLP` on ``[h_q, Φ(p_{q-1})]`` (the paper's
  277-1024-512-256-128-1: 256 + 21 = 277) → one logit; ``sigmoid`` of it is the probability that the fiber
  **continues** past its tip ``p_{q-1}``. Hidden layers have no norm (a GroupNorm would mix the fibers of a
  batch, so a fiber's decision would depend on the others').

Variants (registered as their own modules, flags of this class, paper Table "fiber length"):
``fiberender_nope`` — no positional encoding anywhere: ``G(p) = F(π(p))`` and the decoder sees ``h_q``
only; ``fiberender_norecurrent`` — no GRU: the decoder sees ``G(p_{q-1})`` only.

**Sequences and labels.** A fiber of length level ``k`` (its length in growing steps s̄ = 0.014, rounded,
≥ 1: :func:`~ems_lightning.geometry.fibers.length_levels`) is a sequence of ``k + 1`` points, root first.
The ender is asked at every step ``j = 0, 1, …`` about the prefix ``p_0 … p_j`` (``q = j + 1`` points,
see :mod:`ems_lightning.synthesis`), and must answer "continue" (label 1) for ``q ≤ k`` and "stop"
(label 0) at ``q = k + 1``. Training pairs (:func:`make_pairs`, the paper's ``{S⁻, S⁺}``): per fiber and
epoch, the full sequence up to the tip labelled 0 and one proper prefix drawn uniformly from
``q ∈ {1, …, k}`` labelled 1 (a one-point fiber gives only its negative). Loss: ``BCEWithLogits``, the
mean over all pairs of the batch.

**Training fibers** (``labels``):

* ``gt`` (default; needs nothing but the dataset): every ground-truth 20-point fiber is resampled in arc
  length to ``k + 1`` points (:func:`fibers_at_levels`), so consecutive points are ``length / k ≈ s̄``
  apart (exactly s̄ when the length is a whole number of steps; within ``[(1 − 1/(2k)) s̄, (1 + 1/(2k)) s̄)``
  for ``k ≥ 2``, ever closer to s̄ as ``k`` grows; below 1.5 s̄ for ``k = 1``, which also holds every fiber
  shorter than s̄/2) — the fiber as the synthesis would grow it along a perfect field.
* ``pseudo`` (the supplementary's recipe): fibers grown by a trained OriPredictor (``pseudo_oripredictor``,
  via the ``learned`` orienter and :func:`~ems_lightning.synthesis.grow` with the θ = 30° smoothing) from
  the ground-truth roots, ended by the ``lengths`` ender at the ground-truth levels ``k``: the labels are
  pseudo-labels "according to the length of the corresponding ground-truth fiber". They are grown on the
  (possibly augmented) view of the batch, every step, under ``no_grad``. A fiber the orienter stopped early
  (non-finite direction) is left out.

All fibers of one view are one batch (the supplementary: "all fibers of one eyebrow are passed into the
network in a batch"); a data batch of ``B`` views concatenates their pairs. To bound memory, the fibers of a
view are processed ``fiber_chunk`` at a time; with more than one chunk each chunk runs under
:func:`torch.utils.checkpoint.checkpoint` (non-reentrant), so only one chunk's activations are alive at a time
and the loss and gradients are those of the unchunked batch. Both pairs of a fiber are prefixes of the same
sequence, so each fiber is run through the GRU once and the decoder is applied at the two prefix ends.

**Metrics.** ``val/loss``; ``val/acc`` — stop/continue accuracy of the pairs (``p ≥ threshold`` ⇔ continue);
``val/mle`` — the paper's mean length error ``s̄·mean|l − l*|`` computed grow-free: for each validation
fiber, the ground-truth fiber resampled at its level (:func:`fibers_at_levels`) and extended straight along
its last segment by ``mle_margin`` more points s̄ apart (:func:`extend_straight`) is fed to the ender
incrementally; the predicted level ``l`` is the first step ``j`` with ``p(continue) < threshold``, or
``k* + mle_margin`` if it never stops (the cap). ``val/mle_mean_length`` is the paper's baseline on the same
fibers (every fiber at the mean level 5). Pseudo-label runs compute ``val/loss`` and ``val/acc`` on pseudo
fibers and ``val/mle`` as above. A TensorBoard image shows the validation view's fibers coloured by length
error (green exact, red too long, blue too short; saturated at 4 steps).

**Threshold calibration.** The paper states no stop threshold. With its balanced pairs a fiber of level ``k``
gives each proper prefix weight ``1/k`` against 1 for the stop, so where the level is uncertain
``p(continue)`` is biased low and the first crossing of 0.5 stops fibers early (on the embedded dataset by
about 1.3 steps on average). ``val/mle_best`` is therefore also logged: the same MLE at the best threshold of
the grid 0.05 … 0.95 (``val/threshold_best``); that threshold is kept in the buffer ``calibrated_threshold``
(saved in checkpoints, not updated by the sanity check) and is what the ``rnn`` ender uses unless it is given
one. ``test/mle_calibrated`` is the test MLE at the calibrated threshold.

**Encoder initialisation** (``init_from``, the supplementary loads an OriPredictor checkpoint): at the start
of fitting (``setup("fit")``, so rebuilding a trained FiberEnder from its own checkpoint never reads that file),
the OriPredictor's encoder tensors are copied into this encoder **by parameter name where the shapes match**
(others keep their initialisation). Names encode the stack: with one FiberEnder stack the stem and the
OriPredictor's *first* stack (``hourglasses.0``, ``features.0``, ``heads.0``) are copied — the stack that
reads the stem directly, so the copied weights see the inputs they were trained on. Nothing matching is an
error, which the train task reports before any run folder or dataset is made (``check_training``). The
copied/skipped counts are kept in ``init_report``.

Optimiser: Adam and MultiStepLR (× ``lr_gamma``); milestones in epochs (``lr_milestones``, the paper: [50] of
100) or as fractions of ``max_epochs`` (``lr_milestone_fractions``, the CPU default [0.5]); exactly one.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import lightning.pytorch as pl
import torch
import torch.nn.functional as F
from lightning.pytorch.utilities import rank_zero_info
from torchmetrics import MeanMetric, Metric

from ..errors import ConfigError
from ..geometry.encoding import positional_encoding_dim
from ..geometry.fibers import STEP_LENGTH
from ..nets.fiberender import FiberEnder
from ..nets.hourglass import StackedHourglass
from ..nets.mlp import PointMLP
from ..nets.stacked_gru import StackedGRU
from ..registry import MODULES
from ..synthesis import checked_growth_settings
from ..utils.checks import config_float, config_int
from .checkpoints import MODULE_TYPE_KEY, load_module_checkpoint
from .fiber_pairs import FiberPairs, extend_straight, fibers_at_levels, first_stop, length_error_image, make_pairs
from .image_logging import image_experiment
from .param_keys import params_named
from .schedules import (
    RunMultiStepLR,
    check_optimizer_settings,
    multistep_milestones,
    warn_unreached_milestones,
)

__all__ = [
    "FIBERENDER_TYPES",
    "FiberEnderModule",
    "FiberEnderNoPEModule",
    "FiberEnderNoRecurrentModule",
    "FiberPairs",
    "ThresholdGridMLE",
    "extend_straight",
    "fibers_at_levels",
    "first_stop",
    "make_pairs",
]

LABEL_SOURCES = ("gt", "pseudo")
THRESHOLD_GRID = tuple(round(0.05 * i, 2) for i in range(1, 20))
"""Thresholds 0.05 … 0.95 over which validation calibrates the stop threshold (``val/mle_best``)."""
MEAN_LEVEL = 5
"""Default of ``mean_level``: the paper's "mean length" baseline puts every fiber at level 5 (0.0714 ≈ 5·s̄)."""


# ---------------------------------------------------------------------------------------- module
class ThresholdGridMLE(Metric):
    """Mean absolute level error ``(G,)`` of predicted levels at each of ``G`` thresholds (summed across ranks)."""

    full_state_update = False

    def __init__(self, num_thresholds: int) -> None:
        super().__init__()
        self.add_state("err", default=torch.zeros(num_thresholds), dist_reduce_fx="sum")
        self.add_state("count", default=torch.zeros(()), dist_reduce_fx="sum")

    def update(self, levels: torch.Tensor, target: torch.Tensor) -> None:
        """``levels (G, n)`` predicted at each threshold, ``target (n,)`` ground-truth levels."""
        self.err += (levels - target[None]).abs().sum(1).to(self.err.dtype)
        self.count += target.numel()

    def compute(self) -> torch.Tensor:
        """``(G,)`` mean absolute level error per threshold (NaN before any update)."""
        return self.err / self.count if float(self.count) > 0 else torch.full_like(self.err, float("nan"))


@MODULES.register("fiberender")
class FiberEnderModule(pl.LightningModule):
    """LightningModule of FiberEnder (see the module docstring).

    Args:
        num_stacks, depth, width, out_channels, num_groups, stem_stride, upsample: the encoder
            (:class:`~ems_lightning.nets.hourglass.StackedHourglass`; the paper preset: 1 stack, width/out 256).
        num_freqs: octaves of ``Φ(p)`` (3 → 21 dims).
        gru_hidden, gru_layers: the stacked GRU (the paper: hidden 256; layers not stated, 2).
        mlp_channels: decoder layer sizes, the input size first and 1 last (the paper:
            ``[277, 1024, 512, 256, 128, 1]``). The input size is ``gru_hidden + 21`` (full model),
            ``gru_hidden`` (``fiberender_nope``) or ``out_channels + 21`` (``fiberender_norecurrent``);
            ``None`` = ``[input, 128, 64, 1]``.
        mlp_activation: ``leaky_relu`` or ``relu``.
        labels: ``gt`` (ground-truth fibers resampled at s̄) or ``pseudo`` (grown by ``pseudo_oripredictor``).
        pseudo_oripredictor: OriPredictor checkpoint for ``labels=pseudo``.
        init_from: OriPredictor checkpoint whose encoder initialises this encoder (names and shapes that match).
        fiber_chunk: fibers per GRU/decoder chunk (memory bound; > fibers of a view = no chunking).
        threshold: ``p(continue)`` below which the fiber stops (accuracy, MLE).
        mle_margin: extra straight steps past the tip that ``val/mle`` lets the ender grow.
        mean_level: the constant length level of the ``val/mle_mean_length`` reference (the paper's mean
            length, level 5; set your dataset's mean level for another dataset).
        step_length: the growing step s̄ (world units) of the training fibers, of their length levels and of
            the MLE; the synthesis that runs the trained ender should use the same (``synthesis.step_length``).
        theta_deg: the synthesis' smoothing threshold θ when ``labels=pseudo`` grows the training fibers.
        lr, weight_decay, lr_milestones, lr_milestone_fractions, lr_gamma, max_epochs: Adam + MultiStepLR.
        image_log_every: a TensorBoard length-error image every this many epochs (0 = never).
    """

    MODULE_TYPE = "fiberender"
    CHECKPOINT_PARAMS = {"pseudo_oripredictor": ("oripredictor",), "init_from": ("oripredictor",)}
    """Parameters naming checkpoints, with the module types they accept (``train`` checks them up front)."""
    USE_PE = True
    RECURRENT = True

    def __init__(
        self,
        num_stacks: int = 1,
        depth: int = 3,
        width: int = 64,
        out_channels: int = 64,
        num_groups: int = 32,
        stem_stride: int = 4,
        upsample: str = "nearest",
        num_freqs: int = 3,
        gru_hidden: int = 64,
        gru_layers: int = 2,
        mlp_channels: Sequence[int] | None = None,
        mlp_activation: str = "leaky_relu",
        labels: str = "gt",
        pseudo_oripredictor: str | None = None,
        init_from: str | None = None,
        fiber_chunk: int = 2048,
        threshold: float = 0.5,
        mle_margin: int = 8,
        mean_level: int = MEAN_LEVEL,
        step_length: float = STEP_LENGTH,
        theta_deg: float = 30.0,
        lr: float = 1e-3,
        weight_decay: float = 0.0,
        lr_milestones: Sequence[int] | None = None,
        lr_milestone_fractions: Sequence[float] | None = (0.5,),
        lr_gamma: float = 0.1,
        max_epochs: int = 20,
        image_log_every: int = 1,
    ) -> None:
        super().__init__()
        pe_dim = positional_encoding_dim(int(num_freqs)) if self.USE_PE else 0
        dec_in = int(gru_hidden) + pe_dim if self.RECURRENT else int(out_channels) + pe_dim
        # plain lists (not tuples / ListConfig) in the saved hyper-parameters; read from the frame's locals
        mlp_channels = [dec_in, 128, 64, 1] if mlp_channels is None else [int(c) for c in mlp_channels]
        lr_milestones = None if lr_milestones is None else [int(m) for m in lr_milestones]
        lr_milestone_fractions = None if lr_milestone_fractions is None else [float(f) for f in lr_milestone_fractions]
        self.save_hyperparameters()
        if mlp_channels[0] != dec_in or mlp_channels[-1] != 1:
            what = {(True, True): "gru_hidden + PE dims", (True, False): "gru_hidden",
                    (False, True): "out_channels + PE dims", (False, False): "out_channels"}
            raise ConfigError(
                f"module.params.mlp_channels must start with {what[(self.RECURRENT, self.USE_PE)]} = {dec_in} "
                f"and end with 1, got {mlp_channels}"
            )
        if labels not in LABEL_SOURCES:
            raise ConfigError(f"module.params.labels must be one of {', '.join(LABEL_SOURCES)}, got {labels!r}")
        if labels == "pseudo" and not pseudo_oripredictor:
            raise ConfigError("module.params.labels=pseudo needs module.params.pseudo_oripredictor (a checkpoint)")
        config_int(fiber_chunk, "module.params.fiber_chunk", minimum=1)
        if not 0.0 < config_float(threshold, "module.params.threshold") < 1.0:
            raise ConfigError(f"module.params.threshold must lie in (0, 1), got {threshold!r}")
        config_int(mle_margin, "module.params.mle_margin", minimum=0)
        config_int(mean_level, "module.params.mean_level", minimum=1)
        checked_growth_settings(step_length, theta_deg, 0, prefix="module.params.")
        multistep_milestones(self.hparams)  # validate now
        check_optimizer_settings(self.hparams, "lr_gamma")
        with params_named():
            encoder = StackedHourglass(
                in_channels=3, num_stacks=num_stacks, depth=depth, width=width, out_channels=out_channels,
                num_groups=num_groups, stem_stride=stem_stride, upsample=upsample,
            )
        self.feature_dim = int(out_channels) + pe_dim  # size of G(p)
        with params_named(hidden_size="gru_hidden", num_layers="gru_layers"):
            rnn = StackedGRU(self.feature_dim, int(gru_hidden), int(gru_layers)) if self.RECURRENT else None
        with params_named(channels="mlp_channels", activation="mlp_activation"):
            decoder = PointMLP(mlp_channels, activation=mlp_activation, norm="none")
        self.net = FiberEnder(encoder, rnn, decoder, num_freqs, use_pe=self.USE_PE)
        self._pseudo: list = []  # the pseudo-label OriPredictor (a list: not a submodule, not saved)
        self._initialised = False
        self.init_report: dict[str, int] = {}
        self.val_acc, self.val_mle, self.val_mle_mean = MeanMetric(), MeanMetric(), MeanMetric()
        self.test_acc, self.test_mle, self.test_mle_mean = MeanMetric(), MeanMetric(), MeanMetric()
        self.val_grid = ThresholdGridMLE(len(THRESHOLD_GRID))
        self.test_mle_calibrated = MeanMetric()
        # the validation-best stop threshold of the last validation epoch (NaN until then); saved with the weights
        self.register_buffer("calibrated_threshold", torch.tensor(float("nan")))

    # ------------------------------------------------------------------ network
    def forward(self, orientation: torch.Tensor) -> torch.Tensor:
        """Image features of the last stack ``(B, C, ceil(H/s), ceil(W/s))`` (see ``FiberEnder.encode``)."""
        return self.net.encode(orientation)

    def pair_logits(
        self, features: torch.Tensor, P: torch.Tensor, points: torch.Tensor, counts: torch.Tensor,
        pairs: FiberPairs, image_size: tuple[int, int], chunk: int | None = None,
    ) -> torch.Tensor:
        """Logits ``(K,)`` of one view's ``K`` pairs (in the pairs' order), ``fiber_chunk`` fibers at a time.

        See ``FiberEnder.pair_logits``: with more than one chunk and gradients on, every chunk is
        activation-checkpointed.
        """
        chunk = int(chunk or self.hparams.fiber_chunk)
        return self.net.pair_logits(features, P, points, counts, pairs.fiber, pairs.length, image_size, chunk)

    @torch.no_grad()
    def predicted_levels(
        self, features: torch.Tensor, P: torch.Tensor, points: torch.Tensor, counts: torch.Tensor,
        image_size: tuple[int, int], thresholds: Sequence[float] | None = None, chunk: int | None = None,
    ) -> torch.Tensor:
        """Grow-free predicted levels along given fibers ``points (n, L, 3)`` (see :func:`first_stop`).

        Returns ``(n,)`` at ``hparams.threshold``, or ``(len(thresholds), n)`` when ``thresholds`` are given.
        """
        chunk = int(chunk or self.hparams.fiber_chunk)
        grid = [self.hparams.threshold] if thresholds is None else [float(t) for t in thresholds]
        out = []
        for start in range(0, points.shape[0], chunk):
            c_counts = counts[start : start + chunk]
            c_points = points[start : start + chunk, : int(c_counts.max())]
            prob = torch.sigmoid(self.net.prefix_logits(features, P, c_points, c_counts, image_size))
            out.append(torch.stack([first_stop(prob, c_counts, t) for t in grid]))
        levels = torch.cat(out, 1) if out else counts.new_zeros(len(grid), 0)
        return levels[0] if thresholds is None else levels

    # ------------------------------------------------------------------ training fibers
    def _pseudo_module(self):
        if not self._pseudo:
            module = load_module_checkpoint(self.hparams.pseudo_oripredictor, "oripredictor")
            for p in module.parameters():
                p.requires_grad_(False)
            self._pseudo.append(module.eval())
        module = self._pseudo[0]
        if next(module.parameters()).device != self.device:
            self._pseudo[0] = module = module.to(self.device)
        return module

    @torch.no_grad()
    def pseudo_fibers(
        self, orientation: torch.Tensor, P: torch.Tensor, roots: torch.Tensor, levels: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Fibers grown by the pseudo-label OriPredictor from ``roots (n, 3)``, ended at ``levels (n,)``.

        Args:
            orientation: ``(3, H, W)`` of the view; P: ``(3, 4)``.

        Returns:
            ``points (n, max(levels) + 1, 3)`` and ``counts (n,)`` (``levels + 1`` unless a non-finite
            direction stopped the fiber earlier).
        """
        # Layering exception, on purpose: the paper's recipe grows training fibers with the synthesis and the
        # learned orienter (layers below this one); imported here, at use, so importing modules stays cheap.
        from ..geometry.camera import Camera
        from ..strategies.enders import FixedLengthEnder
        from ..strategies.orienters import LearnedOrienter, OrientationView
        from ..synthesis import grow

        h, w = orientation.shape[-2:]
        camera = Camera(P.detach().to("cpu", torch.float64).numpy(), int(w), int(h))
        field = LearnedOrienter(module=self._pseudo_module()).bind(OrientationView(orientation, camera, None))
        steps = levels.detach().cpu()
        grown = grow(roots, field, FixedLengthEnder(steps), step_length=self.hparams.step_length,
                     theta_deg=self.hparams.theta_deg, max_steps=int(steps.max()) if len(steps) else 0)
        return grown.points.to(roots.dtype), grown.counts.to(roots.device)

    def _view_fibers(self, batch: dict, b: int) -> dict:
        """The view's ground-truth fibers at their levels and the training fibers of the label source."""
        gt = batch["fibers"][b][batch["root_valid"][b]]
        points, counts, levels = fibers_at_levels(gt, step=self.hparams.step_length)
        out = {"gt_points": points, "gt_counts": counts, "levels": levels}
        if self.hparams.labels == "gt":
            out["points"], out["counts"] = points, counts
        else:
            pts, cnt = self.pseudo_fibers(batch["orientation"][b], batch["P"][b], gt[:, 0].contiguous(), levels)
            keep = cnt == levels + 1  # fibers stopped early by a non-finite direction are left out
            out["points"], out["counts"] = pts[keep], cnt[keep]
        return out

    # ------------------------------------------------------------------ steps
    def _step(self, batch: dict, batch_idx: int, stage: str):
        orientation = batch["orientation"]
        size = tuple(orientation.shape[-2:])
        feats = self.net.encode(orientation)
        generator = None if stage == "train" else torch.Generator().manual_seed(int(batch_idx))
        logits, labels, views = [], [], []
        for b in range(orientation.shape[0]):
            fib = self._view_fibers(batch, b)
            views.append(fib)
            if fib["points"].shape[0] == 0:
                continue
            pairs = make_pairs(fib["counts"], generator)
            logits.append(self.pair_logits(feats[b : b + 1], batch["P"][b : b + 1], fib["points"], fib["counts"],
                                           pairs, size))
            labels.append(pairs.label)
        if logits:
            logits_t, labels_t = torch.cat(logits), torch.cat(labels)
            loss = F.binary_cross_entropy_with_logits(logits_t, labels_t)
        else:  # no fiber in the whole batch: a zero loss that still touches every parameter
            logits_t = labels_t = feats.new_zeros(0)
            loss = feats.sum() * 0.0 + sum(p.sum() * 0.0 for p in self.parameters())
        self.log(f"{stage}/loss", loss, prog_bar=True, batch_size=max(1, labels_t.numel()), sync_dist=stage != "train")
        if stage != "train" and labels_t.numel():
            acc = self.val_acc if stage == "val" else self.test_acc
            acc.update(((torch.sigmoid(logits_t) >= self.hparams.threshold).float() == labels_t).float())
            self.log(f"{stage}/acc", acc, prog_bar=stage == "val", on_step=False, on_epoch=True)
        return loss, feats, views

    def _length_metrics(self, batch: dict, feats: torch.Tensor, views: list[dict], stage: str) -> list:
        val = stage == "val"
        mle, mle_mean = (self.val_mle, self.val_mle_mean) if val else (self.test_mle, self.test_mle_mean)
        calibrated = float(self.calibrated_threshold)
        # validation: the fixed threshold + the calibration grid; test: the fixed + the calibrated threshold
        extra = list(THRESHOLD_GRID) if val else ([calibrated] if math.isfinite(calibrated) else [])
        size = tuple(batch["orientation"].shape[-2:])
        step = self.hparams.step_length
        results = []
        for b, fib in enumerate(views):
            if fib["gt_points"].shape[0] == 0:
                results.append(None)
                continue
            pts, cnt = extend_straight(fib["gt_points"], fib["gt_counts"], int(self.hparams.mle_margin),
                                       step=self.hparams.step_length)
            pred = self.predicted_levels(feats[b : b + 1], batch["P"][b : b + 1], pts, cnt, size,
                                         thresholds=[self.hparams.threshold, *extra])
            err = (pred[0] - fib["levels"]).to(torch.float32)
            mle.update(step * err.abs())
            mle_mean.update(step * (self.hparams.mean_level - fib["levels"]).abs().to(torch.float32))
            if val:
                self.val_grid.update(pred[1:], fib["levels"])
            elif extra:
                self.test_mle_calibrated.update(step * (pred[1] - fib["levels"]).abs().to(torch.float32))
            results.append(err)
        self.log(f"{stage}/mle", mle, prog_bar=val, on_step=False, on_epoch=True)
        self.log(f"{stage}/mle_mean_length", mle_mean, on_step=False, on_epoch=True)
        if not val and extra:
            self.log("test/mle_calibrated", self.test_mle_calibrated, on_step=False, on_epoch=True)
        return results

    def on_validation_epoch_end(self) -> None:
        """Log ``val/mle_best`` / ``val/threshold_best`` and keep the best threshold (not in the sanity check)."""
        if float(self.val_grid.count) > 0 or self.trainer.world_size > 1:
            errors = self.val_grid.compute()  # mean |l − l*| per threshold (synchronised across ranks)
            if torch.isfinite(errors).all():
                best = int(errors.argmin())
                self.log("val/mle_best", self.hparams.step_length * errors[best], prog_bar=True, sync_dist=True)
                self.log("val/threshold_best", THRESHOLD_GRID[best], sync_dist=True)
                if not self.trainer.sanity_checking:
                    self.calibrated_threshold.fill_(THRESHOLD_GRID[best])
        self.val_grid.reset()

    def training_step(self, batch: dict, batch_idx: int) -> torch.Tensor:
        return self._step(batch, batch_idx, "train")[0]

    def validation_step(self, batch: dict, batch_idx: int) -> None:
        _, feats, views = self._step(batch, batch_idx, "val")
        errors = self._length_metrics(batch, feats, views, "val")
        every = self.hparams.image_log_every
        if batch_idx == 0 and every and self.current_epoch % every == 0 and errors and errors[0] is not None:
            self._log_image(batch, views[0], errors[0])

    def test_step(self, batch: dict, batch_idx: int) -> None:
        _, feats, views = self._step(batch, batch_idx, "test")
        self._length_metrics(batch, feats, views, "test")

    def _log_image(self, batch: dict, fib: dict, err: torch.Tensor) -> None:
        """TensorBoard image of the first view: orientation mask | fibers coloured by length error."""
        experiment = image_experiment(self)
        if experiment is None:
            return
        o = batch["orientation"][0]
        h, w = o.shape[-2:]
        mask = o[0:1].expand(3, -1, -1) * 0.5
        fibers = length_error_image(fib["gt_points"], fib["gt_counts"], err, batch["P"][0], h, w)
        grid = torch.cat([mask, fibers], dim=2)
        experiment.add_images("val/length_error", grid[None].clamp(0, 1), self.global_step)

    # --------------------------------------------------------------- lifecycle
    def _matching_encoder_tensors(self, path: str) -> tuple[dict[str, torch.Tensor], int]:
        """The encoder tensors of the OriPredictor checkpoint ``path`` (read weights-only) whose names and shapes
        match this encoder's, and the number of encoder tensors in the checkpoint.

        Raises:
            ConfigError: none match, naming ``module.params.init_from`` and the file.
        """
        source = load_module_checkpoint(path, "oripredictor").net.encoder.state_dict()
        target = self.net.encoder.state_dict()
        matching = {k: v for k, v in source.items() if k in target and target[k].shape == v.shape}
        if not matching:
            raise ConfigError(
                f"module.params.init_from: no encoder tensor of {path} matches this encoder's names and shapes "
                "(use the same width/out_channels/depth/stem as the OriPredictor)"
            )
        return matching, len(source)

    def check_training(self) -> None:
        """The settings only training reads, checked by the train task before any run folder or dataset is
        made: an ``init_from`` checkpoint must share encoder tensors with this encoder (a CPU-size
        OriPredictor for the paper-size FiberEnder shares none).

        Raises:
            ConfigError: as :meth:`_matching_encoder_tensors`.
        """
        if self.hparams.init_from:
            self._matching_encoder_tensors(self.hparams.init_from)

    def init_encoder_from(self, path: str) -> dict[str, int]:
        """Copy an OriPredictor checkpoint's encoder tensors whose names and shapes match (see the module docs)."""
        copied, num_source = self._matching_encoder_tensors(path)
        target = self.net.encoder.state_dict()
        self.net.encoder.load_state_dict(copied, strict=False)
        self.init_report = {"copied": len(copied), "skipped": len(target) - len(copied),
                            "source_unused": num_source - len(copied)}
        rank_zero_info(f"FiberEnder encoder initialised from {path}: {self.init_report}")
        return self.init_report

    def setup(self, stage: str) -> None:
        if stage == "fit" and self.hparams.init_from and not self._initialised:
            self.init_encoder_from(self.hparams.init_from)
            self._initialised = True

    def on_save_checkpoint(self, checkpoint: dict) -> None:
        checkpoint[MODULE_TYPE_KEY] = self.MODULE_TYPE

    def configure_optimizers(self):
        opt = torch.optim.Adam(self.parameters(), lr=self.hparams.lr, weight_decay=self.hparams.weight_decay)
        milestones = multistep_milestones(self.hparams)
        warn_unreached_milestones(milestones, self.trainer.max_epochs if self._trainer is not None else None)
        sched = RunMultiStepLR(opt, milestones=milestones, gamma=self.hparams.lr_gamma)
        return {"optimizer": opt, "lr_scheduler": {"scheduler": sched, "interval": "epoch"}}


@MODULES.register("fiberender_nope")
class FiberEnderNoPEModule(FiberEnderModule):
    """FiberEnder without positional encoding: ``G(p) = F(π(p))``, the decoder sees ``h_q`` only."""

    MODULE_TYPE = "fiberender_nope"
    USE_PE = False


@MODULES.register("fiberender_norecurrent")
class FiberEnderNoRecurrentModule(FiberEnderModule):
    """FiberEnder without the recurrent module: an MLP on ``G(p_{q−1}) = [F(π(p)), Φ(p)]`` of the tip alone."""

    MODULE_TYPE = "fiberender_norecurrent"
    RECURRENT = False


FIBERENDER_TYPES = ("fiberender", "fiberender_nope", "fiberender_norecurrent")
"""The ``modules`` registry names (and checkpoint types) of the FiberEnder variants."""
