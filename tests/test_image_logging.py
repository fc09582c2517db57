"""Validation images are built only where they are written: on the global-zero process, for a logger
that takes images."""

from types import SimpleNamespace

from lightning.pytorch.loggers.logger import DummyExperiment

from ems_lightning.modules.image_logging import image_experiment
from ems_lightning.modules.rootfinder import RootFinderModule


class _Images:
    def add_images(self, *args, **kwargs):
        pass


class _Module(RootFinderModule):
    """A RootFinder whose logger and trainer the test sets."""

    test_logger = None

    @property
    def logger(self):
        return self.test_logger


def _make(experiment, is_global_zero=None, sanity_checking=False):
    module = _Module(base_channels=4, depth=2)
    module.test_logger = None if experiment is None else SimpleNamespace(experiment=experiment)
    if is_global_zero is not None:
        module._trainer = SimpleNamespace(is_global_zero=is_global_zero, sanity_checking=sanity_checking)
    return module


def test_a_tensorboard_like_experiment_on_rank_zero_or_without_a_trainer_gets_the_images():
    images = _Images()
    assert image_experiment(_make(images)) is images
    assert image_experiment(_make(images, is_global_zero=True)) is images


def test_other_ranks_build_no_image_though_their_dummy_experiment_answers_add_images():
    dummy = DummyExperiment()
    assert hasattr(dummy, "add_images")  # why the rank check is needed
    assert image_experiment(_make(dummy, is_global_zero=False)) is None
    assert image_experiment(_make(_Images(), is_global_zero=False)) is None


def test_the_sanity_check_builds_no_image():
    """Lightning logs no scalar in its sanity check; the images of the untrained network are skipped too."""
    assert image_experiment(_make(_Images(), is_global_zero=True, sanity_checking=True)) is None
    assert image_experiment(_make(_Images(), is_global_zero=True, sanity_checking=False)) is not None


def test_no_logger_or_one_without_images_gets_none():
    assert image_experiment(_make(None)) is None
    assert image_experiment(_make(SimpleNamespace())) is None  # e.g. the CSV logger's writer


def test_a_real_training_run_logs_its_grid_at_the_epochs_validation_not_in_the_sanity_check(tiny_dataset, tmp_path,
                                                                                           one_thread):
    import lightning.pytorch as pl
    from lightning.pytorch.loggers import TensorBoardLogger
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    from ems_lightning.data.datamodule import EyebrowDataModule

    pl.seed_everything(0)
    dm = EyebrowDataModule(root=str(tiny_dataset), batch_size=1, augment={"enabled": False})
    trainer = pl.Trainer(max_epochs=1, limit_train_batches=1, limit_val_batches=1, num_sanity_val_steps=1,
                         log_every_n_steps=1, logger=TensorBoardLogger(tmp_path, name="tb"), enable_checkpointing=False,
                         enable_progress_bar=False, enable_model_summary=False, accelerator="cpu")
    trainer.fit(RootFinderModule(base_channels=4, depth=2, max_epochs=1), datamodule=dm)
    (events,) = tmp_path.rglob("events.out.tfevents*")
    accumulator = EventAccumulator(str(events), size_guidance={"images": 0})
    accumulator.Reload()
    assert [e.step for e in accumulator.Images("val/orientation_pred_gt_roots")] == [1]  # the sanity check's 0 is not
