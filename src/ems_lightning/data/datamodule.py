"""``EyebrowDataModule``: the splits of a dataset folder as Lightning loaders.

The default dataset is generated into a cache folder named by its config hash on
first use (``prepare_data``) and reused afterwards; ``data.root`` points at any other
folder in the on-disk format instead (real EBStore-style data). After a batch
reaches its device, ``on_after_batch_transfer`` optionally replaces the rendered
orientation by a Gabor estimate from the photo (``orientation_source=gabor``) and
applies the Kornia batch augmentation during training.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import lightning.pytorch as pl
import torch
from omegaconf import OmegaConf
from torch.utils.data import DataLoader

from ..errors import ConfigError, DataError, EMSUserError, RegistryError
from ..registry import DATASETS, ORIENTATION_FILTERS
from ..utils.checks import config_float, config_int, config_mapping
from .dataset import DensityParams, EyebrowViews, collate_views
from .format import read_dataset_index
from .synth_config import SynthConfig

ORIENTATION_SOURCES = ("rendered", "gabor")


def _plain(node: Any) -> Any:
    """A resolved plain container of an OmegaConf node (other values pass through)."""
    return OmegaConf.to_container(node, resolve=True) if OmegaConf.is_config(node) else node


def _density_params(density: dict | None) -> DensityParams:
    """The ``data.density`` node as :class:`DensityParams`, validated (the kernels must be well defined)."""
    try:
        params = DensityParams(**(density or {}))
    except TypeError as err:
        raise ConfigError(f"data.density: {err}") from None
    config_int(params.k, "data.density.k", minimum=1)
    for name in ("beta", "sigma_min", "sigma_max"):
        config_float(getattr(params, name), f"data.density.{name}", positive=True)
    if params.sigma_max < params.sigma_min:
        raise ConfigError(
            f"data.density.sigma_max must be >= sigma_min ({params.sigma_min!r}), got {params.sigma_max!r}"
        )
    return params


class EyebrowDataModule(pl.LightningDataModule):
    """Train/val/test loaders over a dataset folder (see :class:`~.dataset.EyebrowViews` for items).

    Args:
        name: the ``datasets`` registry entry that names and generates the cached dataset.
        synth: generator settings of the default (cached) dataset.
        root: an explicit dataset folder; when set, nothing is generated.
        cache_dir: where generated datasets are cached.
        orientation_source: ``rendered`` (the dataset's orientation maps) or ``gabor``
            (estimated from the photo on the batch's device, masked by the fiber mask).
        batch_size, num_workers: loader settings.
        splits: names of the train/val/test splits in ``dataset.json``.
        density: ground-truth density kernel settings.
        augment: keyword arguments of :class:`~.augment.BatchAugment` (training only).
        gabor: ``{"name": registry name, "params": {...}}`` of the orientation filter.
        generation_workers: processes used when the dataset must be generated.
    """

    def __init__(
        self,
        name: str = "synth",
        synth: SynthConfig | None = None,
        root: str | None = None,
        cache_dir: str = ".cache/ems_lightning/datasets",
        orientation_source: str = "rendered",
        batch_size: int = 4,
        num_workers: int = 0,
        splits: dict | None = None,
        density: dict | None = None,
        augment: dict | None = None,
        gabor: dict | None = None,
        generation_workers: int = 1,
    ) -> None:
        super().__init__()
        if orientation_source not in ORIENTATION_SOURCES:
            raise ConfigError(
                f"data.orientation_source must be one of {list(ORIENTATION_SOURCES)}, got {orientation_source!r}"
            )
        batch_size = config_int(batch_size, "data.batch_size", minimum=1)
        num_workers = config_int(num_workers, "data.num_workers", minimum=0)
        generation_workers = config_int(generation_workers, "data.generation_workers", minimum=1)
        self.name = name
        self.source = DATASETS.get(name)
        self.synth = synth or SynthConfig()
        self.root = Path(root) if root else None
        self.cache_dir = Path(cache_dir)
        self.orientation_source = orientation_source
        self.batch_size = batch_size
        self.num_workers = num_workers
        self.splits = {"train": "train", "val": "val", "test": "test", **(splits or {})}
        self.density = _density_params(density)
        self.augment_kwargs = dict(augment or {})
        self.gabor_cfg = {"name": "gabor", "params": {}, **(gabor or {})}
        self.generation_workers = generation_workers
        self._augment: torch.nn.Module | None = None
        _ = self.augment  # validate data.augment now, not at the first batch
        self._orientation_filter: torch.nn.Module | None = None
        self.datasets: dict[str, EyebrowViews] = {}

    @classmethod
    def from_config(cls, cfg: Any) -> EyebrowDataModule:
        """Build from the ``data`` config node (``conf/data/*.yaml``)."""
        cfg = _plain(cfg)
        return cls(
            name=cfg.get("name", "synth"),
            synth=SynthConfig.from_cfg(cfg, prefix="data"),
            root=cfg.get("root"),
            cache_dir=cfg.get("cache_dir", ".cache/ems_lightning/datasets"),
            orientation_source=cfg.get("orientation_source", "rendered"),
            batch_size=cfg.get("batch_size", 4),
            num_workers=cfg.get("num_workers", 0),
            splits=config_mapping(cfg.get("splits"), "data.splits"),
            density=config_mapping(cfg.get("density"), "data.density"),
            augment=config_mapping(cfg.get("augment"), "data.augment"),
            gabor=config_mapping(cfg.get("gabor"), "data.gabor"),
            generation_workers=cfg.get("generation_workers", 1),
        )

    # ------------------------------------------------------------------ data
    @property
    def dataset_dir(self) -> Path:
        if self.root is not None:
            return self.root
        return self.source(self.synth, self.cache_dir, generate=False)

    def prepare_data(self) -> None:
        """Generate the cached default dataset if it is missing (rank 0 only, atomic)."""
        if self.root is not None:
            read_dataset_index(self.root)
            return
        if (self.dataset_dir / "dataset.json").is_file():  # cached: only check its config hash
            self.source(self.synth, self.cache_dir, generate=True)
            return
        from tqdm.auto import tqdm

        with tqdm(total=self.synth.num_identities, desc=f"generating {self.dataset_dir.name}", unit="identity") as bar:
            self.source(
                self.synth, self.cache_dir, generate=True, workers=self.generation_workers,
                progress=lambda done, total: bar.update(done - bar.n),
            )

    def setup(self, stage: str | None = None) -> None:
        need_photo = self.orientation_source == "gabor"
        wanted = {"fit": ("train", "val"), "validate": ("val",), "test": ("test",), "predict": ("test",)}
        for role in wanted.get(stage, ("train", "val", "test")) if stage else ("train", "val", "test"):
            if role not in self.datasets:
                self.datasets[role] = EyebrowViews(
                    self.dataset_dir, self.splits[role], load_photo=need_photo, density=self.density
                )

    def _loader(self, role: str, shuffle: bool) -> DataLoader:
        if role not in self.datasets:
            self.setup(None)
        ds = self.datasets[role]
        if len(ds) == 0:
            raise DataError(f"{self.dataset_dir}: split '{self.splits[role]}' is empty")
        return DataLoader(
            ds,
            batch_size=self.batch_size,
            shuffle=shuffle,
            num_workers=self.num_workers,
            collate_fn=collate_views,
            persistent_workers=self.num_workers > 0,
        )

    def train_dataloader(self) -> DataLoader:
        return self._loader("train", shuffle=True)

    def val_dataloader(self) -> DataLoader:
        return self._loader("val", shuffle=False)

    def test_dataloader(self) -> DataLoader:
        return self._loader("test", shuffle=False)

    # ------------------------------------------------------------- on device
    @property
    def augment(self) -> torch.nn.Module:
        if self._augment is None:
            from .augment import BatchAugment

            self._augment = BatchAugment.from_config(self.augment_kwargs, key_prefix="data.augment")
        return self._augment

    def orientation_filter(self) -> torch.nn.Module:
        """The ``data.gabor`` orientation filter (built once). The validators call it for
        ``orientation_source=gabor``, after loading plugins, so that a bad name or parameter stops the task
        before any run starts.

        Raises:
            ConfigError: an unknown ``data.gabor.name`` (listing the known ones), or parameters its class
                refuses, naming ``data.gabor.params``.
        """
        if self._orientation_filter is None:
            try:
                cls = ORIENTATION_FILTERS.get(self.gabor_cfg["name"])
            except RegistryError as err:
                raise ConfigError(f"data.gabor.name: {err}") from None
            try:
                self._orientation_filter = cls(**(self.gabor_cfg.get("params") or {}))
            except EMSUserError:
                raise
            except (TypeError, ValueError) as err:
                raise ConfigError(f"data.gabor.params: {err}") from None
        return self._orientation_filter

    def orientation_from_photo(self, batch: dict) -> dict:
        """Replace ``orientation`` by the Gabor estimate from ``photo`` (masked by ``mask``)."""
        photo = batch["photo"]
        filt = self.orientation_filter().to(photo.device)
        with torch.no_grad():
            field = filt(photo)
        mask = batch["mask"]
        batch["orientation"] = torch.cat([mask, field.double_angle() * mask], dim=1)
        return batch

    def on_after_batch_transfer(self, batch: dict, dataloader_idx: int) -> dict:
        if self.orientation_source == "gabor":
            batch = self.orientation_from_photo(batch)
        trainer = getattr(self, "trainer", None)
        training = bool(trainer is not None and trainer.training)
        aug = self.augment
        aug.train(training)
        return aug(batch)
