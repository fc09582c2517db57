"""Iterate the views of a split with their head and camera, for evaluation.

:func:`evaluate_config_and_data` gives scripts (``tools/``) the ``evaluate`` config and its prepared dataset;
:func:`comma_floats` parses their list options.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass

import torch

from ..data.dataset import EyebrowViews
from ..errors import DataError, EMSUserError, user_error_cause
from ..geometry.camera import Camera
from ..geometry.head import Head
from ..utils.checks import positive_finite


@dataclass
class EvalView:
    """One test view.

    Attributes:
        item: the dataset item (see :mod:`ems_lightning.data.dataset`; ``fibers (N, 20, 3)`` root first).
        orientation: ``(3, H, W)`` [mask, cos 2θ, sin 2θ] map the strategies see (rendered or Gabor).
        camera: the view's camera.
        head: its head mesh (loaded once per path).
    """

    item: dict
    orientation: torch.Tensor
    camera: Camera
    head: Head


def iter_views(datamodule, split: str, max_views: int | None) -> Iterator[EvalView]:
    """The first ``max_views`` views (all when None) of ``split`` of a prepared datamodule.

    The orientation map is the one training used: ``datamodule.orientation_source=gabor`` estimates
    it from the photo (through the datamodule's ``on_after_batch_transfer``, without augmentation).
    An empty split raises :class:`DataError` at the call, before any view is read.
    """
    gabor = datamodule.orientation_source == "gabor"
    views = EyebrowViews(datamodule.dataset_dir, split, load_photo=gabor, density=datamodule.density)
    if not len(views):
        raise DataError(f"{datamodule.dataset_dir}: split '{split}' is empty")
    count = len(views) if max_views is None else min(len(views), int(max_views))
    return _eval_views(views, count, datamodule, gabor)


def _eval_views(views: EyebrowViews, count: int, datamodule, gabor: bool) -> Iterator[EvalView]:
    heads: dict[str, Head] = {}
    for i in range(count):
        item = views[i]
        if item["head"] not in heads:
            heads[item["head"]] = Head.load(item["head"])
        orientation = item["orientation"]
        if gabor:
            batch = {"photo": item["photo"][None], "mask": item["mask"][None], "orientation": orientation[None]}
            orientation = datamodule.orientation_from_photo(batch)["orientation"][0]
        h, w = orientation.shape[-2:]
        yield EvalView(item, orientation, Camera(item["P"].double().numpy(), w, h), heads[item["head"]])


def fit_on_training_split(strategy, datamodule) -> None:
    """Call ``strategy.fit(train_views)`` when the strategy has a ``fit`` (statistics of the training split).

    Baselines such as the constant mean direction or the mean fiber length are fitted on the training
    split of the evaluated dataset, never on the split they are scored on.
    """
    fit = getattr(strategy, "fit", None)
    if callable(fit):
        fit(EyebrowViews(datamodule.dataset_dir, datamodule.splits["train"], load_photo=False))


def evaluate_config_and_data(overrides: Iterable[str] = ()):
    """The ``evaluate`` config with Hydra ``overrides`` applied, and its dataset prepared (generated on first use).

    For scripts and notebooks (the measurement tools under ``tools/``) that score strategies outside
    the ``evaluate`` task.

    Returns:
        ``(cfg, datamodule)``: the composed ``DictConfig`` and a prepared
        :class:`~ems_lightning.data.datamodule.EyebrowDataModule`.
    """
    from ..config_paths import load_config
    from ..data.datamodule import EyebrowDataModule

    cfg = load_config("evaluate", overrides)
    datamodule = EyebrowDataModule.from_config(cfg.data)
    datamodule.prepare_data()
    return cfg, datamodule


def view_tool_parser(description: str, views: int = 12, split: str = "val") -> argparse.ArgumentParser:
    """The argument parser of a measurement script under ``tools/`` that scores the first ``--views`` views
    of ``--split`` (the validation split by default: the test split is for the tables), with the Hydra
    overrides of the ``evaluate`` config as positional arguments (``args.overrides``). Scripts add their
    own options to it."""
    parser = argparse.ArgumentParser(description=description)
    parser.add_argument("--views", type=int, default=views, help="how many views of the split to score")
    parser.add_argument("--split", default=split, help="the split to score (train, val or test)")
    parser.add_argument("overrides", nargs="*", help="Hydra overrides of the evaluate config (ckpt.*=..., data=...)")
    return parser


def run_tool(main: Callable[[], object], name: str) -> int:
    """Run a measurement script's ``main`` and turn the project's own errors into one line and exit code 2
    (``<name>: error: <message>``), as the CLI does, instead of a traceback. Hydra's config errors that
    wrap one of them (e.g. a resolver's ``DataError``) are unwrapped the same way. Returns the exit code."""
    from hydra.errors import HydraException
    from omegaconf.errors import OmegaConfBaseException

    try:
        code = main()
    except (EMSUserError, HydraException, OmegaConfBaseException) as err:
        print(f"{name}: error: {' '.join(str(user_error_cause(err) or err).split())}", file=sys.stderr)
        return 2
    return int(code or 0)


def comma_floats(text: str) -> list[float]:
    """``"0,1,1.5"`` → ``[0.0, 1.0, 1.5]``: a list option of a script, comma-separated so that it cannot
    swallow the Hydra overrides that follow it (as ``nargs="+"`` would)."""
    return [float(part) for part in text.split(",") if part.strip()]


def comma_positive_floats(text: str) -> list[float]:
    """:func:`comma_floats` for an option whose values must be positive finite numbers (a blur in
    pixels, a count factor): at least one value, each checked by
    :func:`~ems_lightning.utils.checks.positive_finite`; argparse turns a refusal into one line and exit 2."""
    values = comma_floats(text)
    if not values:
        raise argparse.ArgumentTypeError(f"expected comma-separated positive numbers, got {text!r}")
    try:
        return [positive_finite(value, "each value") for value in values]
    except ValueError as err:
        raise argparse.ArgumentTypeError(str(err)) from None
