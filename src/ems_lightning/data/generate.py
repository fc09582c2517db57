"""The procedural EBStore-like dataset generator ("synth").

For each identity: a procedural head (shape varied per identity), a style, two
brows (+ optional glabella fibers), the mirrored model (the head is symmetric
about x = 0, so the flip grows on the same head), and ``views_per_model`` views
per model on a sphere around the eyebrow centre. Every random draw comes from
``SeedSequence([seed, identity])``, so identities are independent of each other
and of the number of workers, and the same seed and config give byte-identical
files. The whole folder is built under a temporary name and moved into place
when complete (:func:`~ems_lightning.utils.atomic.atomic_directory`).
"""

from __future__ import annotations

import math
import multiprocessing
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .. import __version__
from ..errors import DataError
from ..geometry.camera import Camera
from ..geometry.head import HeadShape, procedural_head
from ..registry import DATASETS
from ..utils.atomic import atomic_directory
from .brows import generate_eyebrow, sample_identity_style
from .format import (
    FORMAT_NAME,
    FORMAT_VERSION,
    ContentWriter,
    json_bytes,
    npy_bytes,
    png_bytes,
    read_dataset_index,
)
from .photo import render_photo
from .render import encode_orientation, project_roots, rasterize_fibers
from .synth_config import GENERATOR_VERSION, SynthConfig


@dataclass
class GeneratedFile:
    rel: str
    data: bytes


def identity_splits(cfg: SynthConfig) -> dict[int, str]:
    """Split of every identity: a seeded permutation, test first, then val, the rest train."""
    order = np.random.default_rng(np.random.SeedSequence([cfg.seed, 0x5EED])).permutation(cfg.num_identities)
    split = {}
    for rank, ident in enumerate(order.tolist()):
        split[ident] = (
            "test" if rank < cfg.test_identities
            else "val" if rank < cfg.test_identities + cfg.val_identities
            else "train"
        )
    return split


def identity_name(identity: int) -> str:
    return f"id{identity:04d}"


def _head_shape(rng: np.random.Generator) -> HeadShape:
    return HeadShape(
        radius_z=rng.uniform(1.05, 1.2),
        ridge_height=rng.uniform(0.035, 0.075),
        ridge_y=0.34 + rng.uniform(-0.02, 0.02),
        ridge_width=rng.uniform(0.09, 0.13),
        socket_depth=rng.uniform(0.04, 0.09),
    )


def _view_cameras(rng: np.random.Generator, cfg: SynthConfig, center: np.ndarray) -> list[Camera]:
    """``cfg.views_per_model`` cameras on the sphere of radius ``cfg.camera_radius`` around ``center``, each
    at a uniform azimuth and polar angle within the configured ranges and looking at ``center``. The paper
    aims each camera ray at "the center point of the 3D eyebrow model"; the caller passes the centroid of
    the fibers' roots, the centre of the brow region they grow from."""
    cams = []
    for _ in range(cfg.views_per_model):
        az = math.radians(rng.uniform(-cfg.azimuth_range_deg, cfg.azimuth_range_deg))
        po = math.radians(rng.uniform(-cfg.polar_range_deg, cfg.polar_range_deg))
        eye = center + cfg.camera_radius * np.array(
            [math.sin(az) * math.cos(po), math.sin(po), math.cos(az) * math.cos(po)]
        )
        cams.append(Camera.from_look_at(eye, center, cfg.focal, cfg.image_width, cfg.image_height))
    return cams


def generate_identity(cfg: SynthConfig, identity: int, split: str) -> list[GeneratedFile]:
    """All files of one identity (head, both models, their views), in memory."""
    ss = np.random.SeedSequence([cfg.seed, identity])
    head_rng, style_rng, *model_seeds = (np.random.default_rng(s) for s in ss.spawn(4))
    head = procedural_head(_head_shape(head_rng))
    samples = head.brow_samples(cfg.head_samples, seed=int(head_rng.integers(2**31)))
    style = sample_identity_style(style_rng, cfg.mean_fibers, cfg.between_brows_prob)
    fibers, _ = generate_eyebrow(style_rng, head, samples, style, cfg.min_clearance)

    name = identity_name(identity)
    head_rel = f"heads/{name}.ply"
    files = [
        GeneratedFile(head_rel, head.mesh.export(file_type="ply")),
        GeneratedFile(f"heads/{name}.brow.npy", npy_bytes(head.brow_mask)),
    ]
    skin = (head.mesh.vertices, head.mesh.vertex_normals)
    width_px = cfg.fiber_width_px * cfg.image_width / 384.0
    variants = [(False, fibers)] + ([(True, fibers * np.array([-1.0, 1.0, 1.0], np.float32))] if cfg.flip else [])
    for (flipped, model_fibers), rng in zip(variants, model_seeds, strict=False):
        model = f"{name}_{'flip' if flipped else 'orig'}"
        base = f"models/{model}"
        files.append(GeneratedFile(f"{base}/fibers.npy", npy_bytes(np.ascontiguousarray(model_fibers))))
        meta = {
            "identity": identity,
            "model": model,
            "split": split,
            "flip": flipped,
            "style": style.to_json(),
            "head": head_rel,
            "num_fibers": int(len(model_fibers)),
        }
        files.append(GeneratedFile(f"{base}/meta.json", json_bytes(meta)))
        roots = model_fibers[:, 0].astype(np.float64)
        _, root_normals, _ = samples.closest(roots)
        center = roots.mean(0)
        seg = np.diff(model_fibers.astype(np.float64), axis=1)
        tangents = seg / np.maximum(np.linalg.norm(seg, axis=-1, keepdims=True), 1e-12)
        for k, cam in enumerate(_view_cameras(rng, cfg, center)):
            raster = rasterize_fibers(model_fibers.astype(np.float64), cam)
            if not raster.mask.any():
                raise DataError(f"{base}/views/{k}: no fiber is visible (check the camera settings)")
            vdir = f"{base}/views/{k}"
            files += [
                GeneratedFile(f"{vdir}/camera.json", json_bytes(cam.to_json())),
                GeneratedFile(
                    f"{vdir}/orientation.png", png_bytes(encode_orientation(raster.mask, raster.theta), rgb=True)
                ),
                GeneratedFile(f"{vdir}/mask.png", png_bytes(raster.mask.astype(np.uint8) * 255)),
                GeneratedFile(
                    f"{vdir}/photo.png",
                    png_bytes(render_photo(rng, cam, raster, *skin, style.fiber_darkness, width_px, tangents)),
                ),
                GeneratedFile(f"{vdir}/roots2d.npy", npy_bytes(project_roots(roots, root_normals, cam, raster))),
            ]
    return files


def _generate_one(args: tuple[SynthConfig, int, str]) -> tuple[int, list[GeneratedFile]]:
    cfg, identity, split = args
    return identity, generate_identity(cfg, identity, split)


def check_dataset_destination(out: str | Path, overwrite: bool = False) -> None:
    """``out`` may receive a generated dataset: it is missing, empty, or ``overwrite`` is set.

    Raises:
        DataError: ``out`` is a file, holds a finished dataset, or holds something else.
    """
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise DataError(f"{out}: is a file, not a dataset folder")
    if (out / "dataset.json").exists() and not overwrite:
        raise DataError(f"{out}: a dataset already exists here (pass overwrite=true to replace it)")
    if out.exists() and not (out / "dataset.json").exists() and any(out.iterdir()) and not overwrite:
        raise DataError(f"{out}: folder exists and is not a dataset (pass overwrite=true to replace it)")


def generate_dataset(
    cfg: SynthConfig,
    out: str | Path,
    overwrite: bool = False,
    workers: int = 1,
    progress: Callable[[int, int], None] | None = None,
) -> dict:
    """Generate the dataset into ``out`` atomically and return its ``dataset.json`` content.

    Raises:
        DataError: if ``out`` already holds a finished dataset and ``overwrite`` is False.
    """
    out = Path(out)
    check_dataset_destination(out, overwrite)
    splits = identity_splits(cfg)
    jobs = [(cfg, i, splits[i]) for i in range(cfg.num_identities)]
    models: dict[str, list[str]] = {"train": [], "val": [], "test": []}
    with atomic_directory(out, overwrite=True) as tmp:
        writer = ContentWriter(tmp)
        # spawn, not fork: forking a process whose torch/OpenMP threads hold locks can deadlock
        pool = (
            ProcessPoolExecutor(max_workers=workers, mp_context=multiprocessing.get_context("spawn"))
            if workers > 1
            else None
        )
        try:
            results = pool.map(_generate_one, jobs, chunksize=1) if pool else map(_generate_one, jobs)
            for done, (identity, files) in enumerate(results, start=1):
                for f in files:
                    writer.write(f.rel, f.data)
                name = identity_name(identity)
                models[splits[identity]] += [f"{name}_orig"] + ([f"{name}_flip"] if cfg.flip else [])
                if progress:
                    progress(done, len(jobs))
        finally:
            if pool:
                pool.shutdown(cancel_futures=True)
        index = {
            "format": FORMAT_NAME,
            "format_version": FORMAT_VERSION,
            "generator": "synth",
            "generator_version": GENERATOR_VERSION,
            "created_with": f"ems_lightning {__version__}",
            "config": cfg.to_json(),
            "config_hash": cfg.config_hash(),
            "content_hash": writer.content_hash(),
            "splits": models,
            "num_models": sum(len(v) for v in models.values()),
            "views_per_model": cfg.views_per_model,
            "image_size": [cfg.image_width, cfg.image_height],
        }
        (tmp / "dataset.json").write_bytes(json_bytes(index))
    return index


def synth_dataset_path(cfg: SynthConfig, cache_dir: str | Path) -> Path:
    """Cache folder of the dataset that ``cfg`` generates: ``<cache_dir>/synth-<hash[:16]>``."""
    return Path(cache_dir) / f"synth-{cfg.config_hash()[:16]}"


@DATASETS.register("synth")
def synth_dataset(
    cfg: SynthConfig,
    cache_dir: str | Path,
    generate: bool = True,
    workers: int = 1,
    progress: Callable[[int, int], None] | None = None,
) -> Path:
    """The ``datasets`` entry of the procedural dataset: its cache folder, generated on demand.

    Calling contract of a ``datasets`` entry: ``(synth_config, cache_dir, generate, workers,
    progress) -> folder in the on-disk format``; with ``generate=False`` it only names the folder.

    Raises:
        DataError: if the cached folder was made with a different config (hash mismatch), or holds files
            but no ``dataset.json`` (it is left for the user to remove).
    """
    path = synth_dataset_path(cfg, cache_dir)
    if not generate:
        return path
    if (path / "dataset.json").is_file():
        index = read_dataset_index(path)
        if index.get("config_hash") != cfg.config_hash():
            raise DataError(f"{path / 'dataset.json'}: made with a different config (hash mismatch)")
        return path
    if path.is_dir() and any(path.iterdir()):  # not ours to replace: say how, not "overwrite=true" (synth's key)
        raise DataError(f"{path}: a cache folder without dataset.json, not a finished dataset; remove it and the "
                        "dataset is generated again (or run synth overwrite=true with the same data settings)")
    generate_dataset(cfg, path, workers=workers, progress=progress)
    return path
