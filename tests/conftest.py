"""Shared fixtures: a tiny generated dataset (once per session) and an isolated cache."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from ems_lightning.data.datamodule import EyebrowDataModule
from ems_lightning.data.dataset import collate_views
from ems_lightning.data.generate import generate_dataset
from ems_lightning.data.synth_config import SynthConfig

REPO = Path(__file__).resolve().parents[1]
TINY = SynthConfig(seed=7, num_identities=3, val_identities=1, test_identities=1, head_samples=20_000)


@pytest.fixture(scope="session", autouse=True)
def config_resolvers() -> None:
    """The ``${ems_...:}`` resolvers, registered as the CLI does before it composes: tests that compose a
    task's config with Hydra's API pass when run alone, not only after a test that ran the CLI in-process."""
    from ems_lightning.utils.resolvers import register_resolvers

    register_resolvers()


@pytest.fixture(autouse=True)
def signal_handlers():
    """Every test starts with no recorded signal and leaves SIGINT/SIGTERM handled as it found them: a test
    that runs the CLI in this process installs its handlers (utils/interrupts.py), one that signals itself
    records a signal that would refuse every later atomic write."""
    import signal

    from ems_lightning.utils import interrupts

    handlers = {sig: signal.getsignal(sig) for sig in (signal.SIGINT, signal.SIGTERM)}
    interrupts.reset()
    yield
    interrupts.reset()
    for sig, handler in handlers.items():
        signal.signal(sig, handler)


@pytest.fixture(scope="session")
def tiny_config() -> SynthConfig:
    return TINY


@pytest.fixture(scope="session")
def tiny_dataset(tmp_path_factory) -> Path:
    """A 3-identity dataset (6 models, 18 views) at the default resolution."""
    root = tmp_path_factory.mktemp("data") / "tiny"
    generate_dataset(TINY, root)
    return root


@pytest.fixture()
def isolated_env(tmp_path, monkeypatch) -> dict:
    """Environment for CLI subprocesses: a private cache and working directory."""
    env = dict(os.environ)
    env["EMS_LIGHTNING_CACHE"] = str(tmp_path / "cache")
    env["PYTHONPATH"] = os.pathsep.join(filter(None, [str(REPO / "src"), env.get("PYTHONPATH", "")]))
    return env


def run_cli(args: list[str], env: dict | None = None, cwd: Path | None = None, timeout: int = 300):
    """Run ``python -m ems_lightning`` and return the completed process (text output)."""
    return subprocess.run(
        [sys.executable, "-m", "ems_lightning", *args],
        capture_output=True, text=True, env=env, cwd=cwd, timeout=timeout,
    )


@pytest.fixture()
def cli_check(tmp_path, monkeypatch, capsys):
    """Run the CLI's checks in this process: ``cli_check(args, cwd=None)`` composes and validates like
    ``python -m ems_lightning`` (no interpreter start-up, ~50x faster than :func:`run_cli`) and returns
    ``(returncode, stderr)``. Only for commands that must stop before the task runs: one that passes
    every check fails the test instead of running (its task would start in this process)."""
    import ems_lightning.__main__ as cli

    def passed(*_args, **_kwargs):
        raise AssertionError("the command passed every check: test it with run_cli")

    monkeypatch.setattr(cli, "_run_with_hydra", passed)
    monkeypatch.setenv("EMS_LIGHTNING_CACHE", str(tmp_path / "cache"))

    def check(args: list[str], cwd: Path | None = None) -> tuple[int, str]:
        monkeypatch.chdir(cwd or tmp_path)
        capsys.readouterr()
        try:
            code = cli.main(list(args))
        except SystemExit as exit_:
            code = exit_.code
        return code, capsys.readouterr().err

    return check


@pytest.fixture()
def one_thread():
    """Two-thread OpenMP on a shared 2-core machine can be 50x slower than one thread."""
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


@pytest.fixture(scope="module")
def batch(tiny_dataset):
    """Two training views of the tiny dataset (no augmentation) collated into one batch."""
    dm = EyebrowDataModule(root=str(tiny_dataset), batch_size=2, augment={"enabled": False})
    dm.setup("fit")
    return collate_views([dm.datasets["train"][0], dm.datasets["train"][4]])


@pytest.fixture()
def logged_images(monkeypatch):
    """Record the images a LightningModule logs: ``images = logged_images(ModuleClass)`` gives every instance
    of the class a stand-in TensorBoard logger whose ``add_images(tag, images, step)`` stores
    ``images[tag] = images``."""
    images: dict = {}

    class _Experiment:
        def add_images(self, tag, image, step):
            images[tag] = image

    class _Logger:
        experiment = _Experiment()

    def patch(module_class) -> dict:
        monkeypatch.setattr(module_class, "logger", property(lambda self: _Logger()))
        return images

    return patch
