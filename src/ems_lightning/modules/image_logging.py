"""Where the LightningModules send their validation images."""

from __future__ import annotations

import lightning.pytorch as pl


def image_experiment(module: pl.LightningModule):
    """The logger's experiment if it takes images (``add_images``, TensorBoard's) on the global-zero
    process, else ``None``, so the caller builds no image for nothing.

    Under DDP the other ranks' loggers hold Lightning's ``DummyExperiment``, which answers every
    attribute, ``add_images`` too, and drops the call; a rank-zero check keeps them from building the
    grid (for the RootFinder that is a K-Means per image).
    """
    trainer = getattr(module, "_trainer", None)
    if trainer is not None and not trainer.is_global_zero:
        return None
    experiment = getattr(module.logger, "experiment", None)
    if experiment is None or not hasattr(experiment, "add_images"):
        return None
    return experiment
