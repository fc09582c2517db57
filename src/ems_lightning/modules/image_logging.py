"""Where the LightningModules send their validation images."""

from __future__ import annotations

import lightning.pytorch as pl


def image_experiment(module: pl.LightningModule):
    """The logger's experiment if it takes images (``add_images``, TensorBoard's) on the global-zero
    process outside Lightning's sanity check, else ``None``, so the caller builds no image for nothing.

    Under DDP the other ranks' loggers hold Lightning's ``DummyExperiment``, which answers every
    attribute, ``add_images`` too, and drops the call; a rank-zero check keeps them from building the
    grid (for the RootFinder that is a K-Means per image). The sanity check's scalars are not logged
    either (Lightning drops them): its images would show the untrained network, whose RootFinder
    panel can hold thousands of roots, a K-Means of a minute per image.
    """
    trainer = getattr(module, "_trainer", None)
    if trainer is not None and (not trainer.is_global_zero or getattr(trainer, "sanity_checking", False)):
        return None
    experiment = getattr(module.logger, "experiment", None)
    if experiment is None or not hasattr(experiment, "add_images"):
        return None
    return experiment
