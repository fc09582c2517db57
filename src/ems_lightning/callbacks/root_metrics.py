"""Validation NDE/DCD of a RootFinder during training.

The RootFinder's loss is a pixel-wise MSE; what the paper reports is the root metrics after
clustering and lifting. :class:`RootMetricsCallback` closes that gap: at the end of every
``every_n_epochs``-th validation epoch it runs the given root strategies (by default the
paper's ``density`` and ``density_count``) with the module being trained on the first
``num_views`` validation views, lifts the roots onto each view's head, and logs
``val/<strategy>/nde@φ``, ``val/<strategy>/dcd@φ`` and ``val/<strategy>/num_roots`` (means over the
views) against the ground-truth roots (the first point of every ground-truth fiber).
"""

from __future__ import annotations

import inspect
import warnings
from collections.abc import Sequence

import lightning.pytorch as pl
import numpy as np
import torch

from ..data.dataset import collate_views
from ..errors import ConfigError, EMSUserError
from ..geometry.camera import Camera
from ..geometry.head import Head
from ..metrics import root_metrics
from ..registry import ROOTS
from ..strategies.roots import RootView
from ..utils.checks import config_int, config_radii

CONFIG_KEY = "module.callbacks.root_metrics"
"""Where the RootFinder's config (``conf/module/rootfinder.yaml``) puts this callback; its errors name it."""


def _module_strategies(names, key: str) -> list[str]:
    """``names`` checked: registered ``roots`` strategies that take the module being trained (``module=``).

    Raises:
        ConfigError: naming ``key``, for an unknown name (with the closest one) or a strategy without
            ``module`` (``dense_uniform``, which reads no density map).
    """
    if isinstance(names, str) or not isinstance(names, Sequence):
        raise ConfigError(f"{key} must be a list of roots strategy names, got {names!r}")
    for name in names:
        try:
            cls = ROOTS.get(name)
        except EMSUserError as err:
            raise ConfigError(f"{key}: {err}") from None
        if not _takes_module(cls):
            raise ConfigError(f"{key}: pipeline/roots={name} takes no module= (the RootFinder being trained); "
                              "give strategies that do, e.g. [density, density_count]")
    return list(names)


def _takes_module(cls) -> bool:
    """Whether ``cls(module=...)`` is accepted: an ``__init__`` along the MRO names ``module``, reached through
    ``**kwargs`` of the ones before it (``density_count`` passes its keywords on to ``density``)."""
    for klass in cls.__mro__:
        init = klass.__dict__.get("__init__")
        if init is None:
            continue
        params = inspect.signature(init).parameters
        if "module" in params:
            return True
        if not any(p.kind is inspect.Parameter.VAR_KEYWORD for p in params.values()):
            return False
    return False


class RootMetricsCallback(pl.Callback):
    """Log root metrics of the module's predicted density on a few validation views.

    Args:
        num_views: the first this many views of the validation split (fixed, so epochs compare).
        every_n_epochs: evaluate every this many epochs (and after the last one).
        strategies: ``roots`` registry names that accept ``module=`` (density, density_count; random, which
            gets each view's ground-truth count, as the baseline).
        radii: the radii φ.
        lift_samples: dense brow samples for lifting (the paper: ≥ 50k).
    """

    def __init__(
        self,
        num_views: int = 4,
        every_n_epochs: int = 1,
        strategies: Sequence[str] = ("density", "density_count"),
        radii: Sequence[float] = (0.04, 0.02, 0.01),
        lift_samples: int = 50_000,
    ) -> None:
        super().__init__()
        key = CONFIG_KEY
        self.num_views = config_int(num_views, f"{key}.num_views", minimum=0)
        self.every_n_epochs = config_int(every_n_epochs, f"{key}.every_n_epochs", minimum=1)
        self.strategy_names = _module_strategies(strategies, f"{key}.strategies")
        self.radii = config_radii(radii, f"{key}.radii")
        self.lift_samples = config_int(lift_samples, f"{key}.lift_samples", minimum=1)
        self._heads: dict[str, Head] = {}
        self._strategies: dict | None = None
        self._module = None

    def _due(self, trainer: pl.Trainer) -> bool:
        if trainer.sanity_checking or self.num_views <= 0:
            return False
        epoch = trainer.current_epoch + 1
        return epoch % self.every_n_epochs == 0 or epoch >= (trainer.max_epochs or epoch)

    def on_validation_epoch_end(self, trainer: pl.Trainer, pl_module: pl.LightningModule) -> None:
        # rank 0 alone: every rank would score the same views with the same weights
        if not self._due(trainer) or trainer.datamodule is None or trainer.global_rank != 0:
            return
        was_training = pl_module.training
        pl_module.eval()
        try:
            values = self.compute(pl_module, trainer.datamodule)
        finally:
            pl_module.train(was_training)
        for key, value in values.items():
            pl_module.log(f"val/{key}", value, batch_size=self.num_views, rank_zero_only=True)

    def compute(self, module: torch.nn.Module, datamodule) -> dict[str, float]:
        """``{"<strategy>/nde@φ": mean, "<strategy>/dcd@φ": mean, "<strategy>/num_roots": mean}``.

        ``module`` is anything with ``predict_density(orientation (B, 3, H, W)) -> (B, 1, H, W)``;
        ``datamodule`` an :class:`~ems_lightning.data.datamodule.EyebrowDataModule` (its
        ``on_after_batch_transfer`` supplies Gabor orientation maps when configured). Views where a
        strategy finds no root enter ``num_roots`` only.
        """
        if "val" not in datamodule.datasets:
            datamodule.setup("validate")
        dataset = datamodule.datasets["val"]
        n = min(self.num_views, len(dataset))
        if n == 0:
            return {}
        if self._strategies is None or self._module is not module:
            self._module = module
            self._strategies = {
                name: ROOTS.get(name)(module=module, lift_samples=self.lift_samples) for name in self.strategy_names
            }
        items = [dataset[i] for i in range(n)]
        device = next(module.parameters()).device
        batch = collate_views(items)
        batch = datamodule.on_after_batch_transfer(
            {k: v.to(device) if isinstance(v, torch.Tensor) else v for k, v in batch.items()}, 0
        )
        sums: dict[str, list[float]] = {}
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)  # zero-root views show in num_roots
            for i, item in enumerate(items):
                if item["head"] not in self._heads:
                    self._heads[item["head"]] = Head.load(item["head"])
                h, w = item["orientation"].shape[-2:]
                gt = item["fibers"][:, 0].double().numpy()
                view = RootView(batch["orientation"][i], Camera(item["P"].double().numpy(), w, h),
                                self._heads[item["head"]], gt_count=len(gt))  # random's oracle count
                for name, strategy in self._strategies.items():
                    result = strategy(view)
                    sums.setdefault(f"{name}/num_roots", []).append(float(len(result.points)))
                    if len(result.points) == 0:
                        continue
                    for key, value in root_metrics(result.points, gt, self.radii).items():
                        sums.setdefault(f"{name}/{key}", []).append(float(value))
        return {key: float(np.mean(values)) for key, values in sums.items()}
