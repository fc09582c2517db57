"""Checkpoints are written beside their destination and renamed into place (never half-written)."""

import errno

import pytest
import torch
from omegaconf import OmegaConf

from ems_lightning.tasks.train import build_trainer
from ems_lightning.utils import atomic_checkpoint_io
from ems_lightning.utils.atomic_checkpoint_io import AtomicCheckpointIO


def test_save_round_trips_and_leaves_no_temporary(tmp_path):
    path = tmp_path / "sub" / "best.ckpt"
    AtomicCheckpointIO().save_checkpoint({"state_dict": {"w": torch.arange(3.0)}, "epoch": 2}, path)
    loaded = torch.load(path, weights_only=True)
    assert loaded["epoch"] == 2 and torch.equal(loaded["state_dict"]["w"], torch.arange(3.0))
    assert [p.name for p in path.parent.iterdir()] == ["best.ckpt"]


def test_a_save_that_fails_midway_keeps_the_previous_file(tmp_path, monkeypatch):
    path = tmp_path / "last.ckpt"
    io = AtomicCheckpointIO()
    io.save_checkpoint({"epoch": 0}, path)
    before = path.read_bytes()
    real_open = open

    class FullDisk:  # some bytes reach the file, then the disk is full (a write error names no file)
        def __init__(self, name, mode):
            self.file = real_open(name, mode)

        def __enter__(self):
            return self

        def __exit__(self, *exc):
            self.file.close()

        def write(self, data):
            self.file.write(bytes(data[:100]))
            raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(atomic_checkpoint_io, "open", FullDisk, raising=False)
    with pytest.raises(OSError, match="No space") as failed:
        io.save_checkpoint({"epoch": 1}, path)
    assert failed.value.filename == str(path)  # the one-line CLI error can name the checkpoint
    assert path.read_bytes() == before
    assert [p.name for p in tmp_path.iterdir()] == ["last.ckpt"]
    with pytest.raises(OSError):
        io.save_checkpoint({"epoch": 1}, tmp_path / "new.ckpt")
    assert not (tmp_path / "new.ckpt").exists() and len(list(tmp_path.iterdir())) == 1


def test_storage_options_are_refused(tmp_path):
    with pytest.raises(TypeError, match="storage_options"):
        AtomicCheckpointIO().save_checkpoint({}, tmp_path / "x.ckpt", storage_options={"a": 1})


def test_the_trainer_writes_its_checkpoints_through_it(tmp_path, monkeypatch):
    from lightning.pytorch.callbacks import ModelCheckpoint
    from lightning.pytorch.demos.boring_classes import BoringModel

    saved = []
    original = AtomicCheckpointIO.save_checkpoint

    def spy(self, checkpoint, path, storage_options=None):
        saved.append(str(path))
        return original(self, checkpoint, path, storage_options)

    monkeypatch.setattr(AtomicCheckpointIO, "save_checkpoint", spy)
    cfg = OmegaConf.create({"trainer": {"_target_": "lightning.pytorch.Trainer", "accelerator": "cpu",
                                        "max_steps": 2, "limit_val_batches": 0, "enable_progress_bar": False,
                                        "enable_model_summary": False, "default_root_dir": str(tmp_path)}})
    trainer = build_trainer(cfg, [], [ModelCheckpoint(dirpath=tmp_path / "ckpt", save_last=True)])
    assert isinstance(trainer.strategy.checkpoint_io, AtomicCheckpointIO)
    trainer.fit(BoringModel())
    assert saved and all(p.startswith(str(tmp_path / "ckpt")) for p in saved)
    for path in saved:
        assert torch.load(path, weights_only=True)["global_step"] == 2
