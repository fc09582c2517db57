"""Torch dataset over the on-disk format: one item per (model, view).

An item is a dict (tensor shapes without the batch dimension; N = fibers of the model):

============== ============== ===================================================
key            shape          meaning
============== ============== ===================================================
orientation    (3, H, W)      [mask, cos 2θ, sin 2θ]·mask, rendered (see format)
mask           (1, H, W)      fiber mask in {0, 1}
photo          (1, H, W)      grey photo in [0, 1] (absent when not loaded)
density        (1, H, W)      ground-truth root density; sums to the roots in view
P              (3, 4)         camera projection, world → pixels
roots2d        (N, 3)         u, v, visible
fibers         (N, 20, 3)     ground-truth fibers, root first
num_fibers     ()             N
index          ()             item index in this dataset
============== ============== ===================================================

plus ``model`` (str), ``view`` (int) and ``head`` (absolute path of the head mesh).
:func:`collate_views` pads the per-fiber tensors to the largest N of a batch and
adds ``root_valid (B, N)``.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import numpy as np
import torch
from torch.utils.data import Dataset

from ..errors import DataError
from .density import density_map
from .format import read_dataset_index, read_fibers, read_json, read_view
from .render import decode_orientation


@dataclass(frozen=True)
class DensityParams:
    """Adaptive-kernel settings of the ground-truth density (see :func:`density_map`)."""

    k: int = 3
    beta: float = 0.3
    sigma_min: float = 0.8
    sigma_max: float = 4.0


class EyebrowViews(Dataset):
    """All views of one split of a dataset folder.

    Args:
        root: dataset folder (holding ``dataset.json``).
        split: a key of ``dataset.json``'s ``splits``.
        load_photo: read ``photo.png`` (needed for ``orientation_source=gabor``).
        density: ground-truth density settings.
    """

    def __init__(self, root: str | Path, split: str, load_photo: bool = True, density: DensityParams | None = None):
        self.root = Path(root)
        index = read_dataset_index(self.root)
        if split not in index["splits"]:
            raise DataError(f"{self.root / 'dataset.json'}: no split '{split}' (has {sorted(index['splits'])})")
        self.split = split
        self.load_photo = load_photo
        self.density = density or DensityParams()
        self.items: list[tuple[str, int]] = []
        # generated datasets record their views per model; a hand-made one may leave it out (any view numbers)
        per_model = index.get("views_per_model")
        for model in index["splits"][split]:
            views = self.root / "models" / model / "views"
            if not views.is_dir():
                raise DataError(f"{views}: missing views folder")
            ks = sorted(int(p.name) for p in views.iterdir() if p.is_dir() and p.name.isdigit())
            if not ks:
                raise DataError(f"{views}: no views")
            if per_model is not None and ks != list(range(per_model)):  # a view deleted or half-copied
                missing = sorted(set(range(per_model)) - set(ks))
                what = f"view {missing[0]} is missing" if missing else f"holds views {ks}"
                raise DataError(f"{views}: {what}, but dataset.json has views_per_model {per_model} "
                                f"(views 0..{per_model - 1})")
            self.items += [(model, k) for k in ks]

    def __len__(self) -> int:
        return len(self.items)

    @property
    def models(self) -> list[str]:
        """The split's model names, in order, each once."""
        return list(dict.fromkeys(model for model, _ in self.items))

    def model_fibers(self, model: str) -> np.ndarray:
        """Ground-truth fibers ``(N, 20, 3)`` of one model (root first)."""
        return self._model(model)[0]

    @lru_cache(maxsize=64)  # noqa: B019 (a dataset lives as long as its loaders)
    def _model(self, model: str) -> tuple[np.ndarray, str]:
        mdir = self.root / "models" / model
        fibers = read_fibers(mdir / "fibers.npy")
        meta = read_json(mdir / "meta.json")
        head = meta.get("head")
        if not isinstance(head, str):
            raise DataError(f"{mdir / 'meta.json'}: missing 'head' (the head mesh file, relative to the dataset)")
        return fibers, str((self.root / head).resolve())

    def __getitem__(self, index: int) -> dict:
        model, k = self.items[index]
        fibers, head = self._model(model)
        view = read_view(self.root / "models" / model / "views" / str(k), len(fibers), need_photo=self.load_photo)
        h, w = view.camera.height, view.camera.width
        dens = density_map(view.roots2d[:, :2], h, w, **self.density.__dict__)
        item = {
            "orientation": torch.from_numpy(decode_orientation(view.orientation_rgb)),
            "mask": torch.from_numpy((view.mask > 127).astype(np.float32))[None],
            "density": torch.from_numpy(dens)[None],
            "P": torch.from_numpy(view.camera.P.astype(np.float32)),
            "roots2d": torch.from_numpy(view.roots2d),
            "fibers": torch.from_numpy(fibers),
            "num_fibers": torch.tensor(len(fibers)),
            "index": torch.tensor(index),
            "model": model,
            "view": k,
            "head": head,
        }
        if view.photo is not None:
            item["photo"] = torch.from_numpy(view.photo.astype(np.float32) / 255.0)[None]
        return item


_PER_FIBER = ("roots2d", "fibers")


def collate_views(items: list[dict]) -> dict:
    """Stack images, pad per-fiber tensors to the batch's largest N, add ``root_valid (B, N)``.

    Raises:
        DataError: the views of the batch have images of different sizes (a hand-made dataset may mix
            them; batching needs one size), naming the first view that differs.
    """
    sizes = [tuple(it["orientation"].shape[-2:]) if "orientation" in it else None for it in items]
    for it, size in zip(items, sizes, strict=True):
        if size != sizes[0]:
            first, other = items[0], it
            raise DataError(
                f"views {first['model']}/{first['view']} ({sizes[0][1]}x{sizes[0][0]}) and {other['model']}/"
                f"{other['view']} ({size[1]}x{size[0]}) differ in size: batching needs one image size "
                "(resize the dataset's views to one size)"
            )
    out: dict = {}
    n_max = max(int(it["num_fibers"]) for it in items)
    for key in items[0]:
        values = [it[key] for it in items]
        if key in _PER_FIBER:
            padded = values[0].new_zeros((len(values), n_max, *values[0].shape[1:]))
            for i, v in enumerate(values):
                padded[i, : len(v)] = v
            out[key] = padded
        elif isinstance(values[0], torch.Tensor):
            out[key] = torch.stack(values)
        else:
            out[key] = values
    counts = out["num_fibers"]
    out["root_valid"] = torch.arange(n_max)[None, :] < counts[:, None]
    return out
