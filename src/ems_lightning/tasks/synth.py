"""``synth`` task: generate the procedural dataset (``out=DIR data.num_identities=K seed=S``)."""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from ..data.format import read_dataset_index
from ..data.generate import check_dataset_destination, generate_dataset, synth_dataset, synth_dataset_path
from ..data.synth_config import SynthConfig
from ..plugins import load_config_plugins
from ..utils.checks import check_output_folder, config_int, config_path_key, config_seed


def _check_synth_paths(cfg) -> str | None:
    """``data.cache_dir`` and ``out`` (or null: the cache) as paths, written back as strings when Hydra
    parsed them as ints (``out=123``); returns ``out``. Run by the validator and again by the task."""
    if "cache_dir" in cfg.data:  # as train and evaluate: a data config without a cache has nothing to check
        config_path_key(cfg, "data.cache_dir")
    return config_path_key(cfg, "out", optional=True)


def validate_synth(cfg) -> None:
    if "seed" in cfg:  # data.seed follows it (${seed}): name the key the user set
        config_seed(cfg.seed)
    SynthConfig.from_cfg(cfg.data, prefix="data")
    out = _check_synth_paths(cfg)
    if out is not None:
        check_output_folder(out, "out")
        check_dataset_destination(out, bool(cfg.get("overwrite", False)))  # before the progress bar
    config_int(cfg.data.get("generation_workers", 1), "data.generation_workers", minimum=1)


def run_synth(cfg) -> dict:
    from tqdm.auto import tqdm

    load_config_plugins(cfg.get("plugins"))
    synth = SynthConfig.from_cfg(cfg.data, prefix="data")
    given = _check_synth_paths(cfg)
    to_cache = given is None
    out = synth_dataset_path(synth, cfg.data.cache_dir) if to_cache else Path(given)
    workers = int(cfg.data.get("generation_workers", 1))
    start = time.perf_counter()
    if to_cache and (out / "dataset.json").is_file() and not cfg.get("overwrite", False):
        index = read_dataset_index(synth_dataset(synth, cfg.data.cache_dir))  # cached: checks the hash
        print(f"reusing the cached dataset {out}")
    else:
        with tqdm(total=synth.num_identities, desc="synth", unit="identity") as bar:
            index = generate_dataset(
                synth, out, overwrite=bool(cfg.get("overwrite", False)), workers=workers,
                progress=lambda done, total: bar.update(done - bar.n),
            )
    seconds = time.perf_counter() - start
    stats = dataset_statistics(out, index)
    if cfg.get("preview", True):
        from ..data.preview import write_preview

        write_preview(out, out / "preview.png")
    print(f"{out} ({seconds:.1f} s): {stats['num_models']} models, {stats['num_views']} views, "
          f"{stats['fibers_per_model']:.1f} fibers/model, mean length {stats['mean_length']:.4f}, "
          f"length-level TV distance to the paper {stats['length_tv']:.4f}")
    return stats


def dataset_statistics(root: Path, index: dict) -> dict:
    """Fiber counts and the length-level distance to the paper's table over all models.

    Raises:
        DataError: a model's ``fibers.npy`` is missing or damaged, naming the file.
    """
    from ..data.format import read_fibers
    from ..data.lengths import level_histogram, total_variation
    from ..geometry.fibers import fiber_lengths, length_levels

    lengths, counts = [], []
    models = [m for split in index["splits"].values() for m in split]
    for model in models:
        f = read_fibers(Path(root) / "models" / model / "fibers.npy")
        lengths.append(fiber_lengths(f))
        counts.append(len(f))
    lengths = np.concatenate(lengths)
    shares = level_histogram(length_levels(lengths))
    return {
        "num_models": len(models),
        "num_views": len(models) * index["views_per_model"],
        "fibers_per_model": float(np.mean(counts)),
        "fibers_min": int(min(counts)),
        "fibers_max": int(max(counts)),
        "mean_length": float(lengths.mean()),
        "length_shares": shares.tolist(),
        "length_tv": total_variation(shares),
    }
