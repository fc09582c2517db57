"""``reconstruct`` task: portrait(s) → 3D eyebrow files for graphics tools.

Per image: :class:`~ems_lightning.prepare.Preparation` (face and eyes → canonical eyebrow crop,
fiber mask, Gabor orientation map, template head and pseudo camera), then
:class:`~ems_lightning.pipeline.EyebrowPipeline` (roots, orientation field, ending; default:
RootFinder with the integral count, OriPredictor, FiberEnder, from the bundled ``weights/``), then
the exporters. The output folder of one image::

    eyebrow.hair  eyebrow.ply  eyebrow.obj  eyebrow.npz  [eyebrow.usd]   world units, +y up, face width 2
    head.obj      the template head the roots sit on, in the same frame (``head_mesh=false``: not written)
    preview.png   the fibers projected over the crop (top) and rendered from three viewpoints
    info.json     source, detection, fiber count, stage names, checkpoints, timings, inside fraction
    prepared/     crop.png, mask.png, orientation.png, region.png, prepared.json

Each image's folder is built under a temporary name and moved into place when complete, so a failure
(no face, no visible eyebrow, a file that is not an image) leaves nothing. A folder input writes
``out/<image stem>/`` per image, with a progress bar; images that fail are reported one line each and
the task exits with code 2 after the others are written.
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import cv2
import numpy as np
import torch

from ..errors import ConfigError, DataError, EMSUserError
from ..plugins import load_config_plugins
from ..utils.checks import check_output_folder, check_paths_and_devices, config_float, config_seed

IMAGE_SUFFIXES = (".jpg", ".jpeg", ".png", ".bmp", ".tif", ".tiff", ".webp", ".jp2", ".pgm", ".ppm")


def list_inputs(path: Path) -> list[Path]:
    """The image files of ``input`` (a file, or a folder's files with an image suffix, sorted)."""
    if path.is_file():
        return [path]
    if path.is_dir():
        found = sorted(p for p in path.iterdir() if p.is_file() and p.suffix.lower() in IMAGE_SUFFIXES)
        if not found:
            raise DataError(f"{path}: no images in this folder ({', '.join(IMAGE_SUFFIXES)})")
        return found
    raise ConfigError(f"input={path}: no such file or folder")


def output_names(inputs: list[Path]) -> dict[Path, str]:
    """The output subfolder of each image of a folder input: its stem, or ``<stem>_<ext>`` for the
    images whose stem another image shares (``a.jpg`` and ``a.png`` → ``a_jpg`` and ``a_png``).

    Raises:
        ConfigError: two images would still share a folder (e.g. ``a.png``, ``a.jpg`` and ``a_png.bmp``).
    """
    stems = [p.stem for p in inputs]
    names = {p: p.stem if stems.count(p.stem) == 1 else f"{p.stem}_{p.suffix.lstrip('.').lower()}" for p in inputs}
    if len(set(names.values())) < len(names):
        clash = sorted(str(p) for p, n in names.items() if list(names.values()).count(n) > 1)
        raise ConfigError(f"input: {', '.join(clash)} would share an output folder; rename one of them")
    return names


def _formats(cfg):
    from omegaconf import OmegaConf

    from ..export import resolve_formats

    value = cfg.get("formats", "auto")
    if OmegaConf.is_config(value):
        value = list(OmegaConf.to_container(value, resolve=True))
    return resolve_formats(value)


def _check_paths_and_devices(cfg) -> None:
    """:func:`~ems_lightning.utils.checks.check_paths_and_devices` of ``input``, ``out``, ``ckpt.*``,
    ``device`` and every stage's pipeline parameters."""
    from ..pipeline import STAGE_REGISTRIES

    check_paths_and_devices(cfg, paths=("input", "out"), stages=STAGE_REGISTRIES)


def check_out_spares_input(source: Path, out: Path) -> None:
    """``out`` is replaced as a whole (``overwrite=true``), so it must not be the input, nor a folder that
    holds it (``input=photos/me.jpg out=photos`` would delete the photos). ``out`` inside an input folder
    is fine: only the folder's own images are read.

    Raises:
        ConfigError: naming ``out`` and ``input``.
    """
    source, target = source.resolve(), out.resolve()
    if target == source or target in source.parents:
        what = "is the input" if target == source else "holds the input"
        raise ConfigError(f"out={out} {what} {source}: writing it would delete the input; choose another out")


def validate_reconstruct(cfg) -> None:
    from ..pipeline import check_stage_checkpoints
    from ..prepare import Preparation
    from ..synthesis import synthesis_settings

    _check_paths_and_devices(cfg)
    output_names(list_inputs(Path(str(cfg.input))))
    out = check_output_folder(cfg.out, "out")
    check_out_spares_input(Path(str(cfg.input)), out)
    if out.exists() and not cfg.get("overwrite", False):
        raise ConfigError(f"out={out} already exists (overwrite=true replaces it)")
    _formats(cfg)
    config_seed(cfg.get("seed", 0))
    config_float(cfg.get("fiber_thickness", 0.0015), "fiber_thickness", positive=True)
    synthesis_settings(cfg.get("synthesis"))
    load_config_plugins(cfg.get("plugins"))
    Preparation.from_config(cfg.prepare)
    check_stage_checkpoints(cfg.pipeline)


def inside_fraction(points: torch.Tensor, counts: torch.Tensor, camera) -> float:
    """Fraction of the fibers' valid points that project inside the camera's image (the crop)."""
    from ..geometry.camera import project

    if not len(counts):
        return 0.0
    valid = torch.arange(points.shape[1])[None] < counts[:, None]
    uv, depth = project(points[valid].double().numpy(), camera.P)
    ok = (depth > 0) & (uv[:, 0] >= -0.5) & (uv[:, 0] <= camera.width - 0.5)
    ok &= (uv[:, 1] >= -0.5) & (uv[:, 1] <= camera.height - 0.5)
    return float(np.mean(ok))


def preview_sheet(eyebrow, prepared) -> np.ndarray:
    """RGB sheet: the fibers over the crop (480×200) above the three rendered viewpoints (480×600)."""
    from ..evaluation.render import overlay_fibers, render_viewpoints

    over = overlay_fibers(eyebrow.fibers, prepared.camera, prepared.crop)
    over = cv2.resize(over, (480, 200), interpolation=cv2.INTER_AREA)
    views = render_viewpoints(eyebrow.fibers, 480, 200)
    sheet = np.concatenate([over, views], 0)
    font = cv2.FONT_HERSHEY_SIMPLEX
    cv2.putText(sheet, f"{len(eyebrow.fibers)} fibers over the crop", (6, 16), font, 0.45, (255, 255, 0), 1,
                cv2.LINE_AA)
    for i, label in enumerate(("front", "azimuth -35 deg", "azimuth +35 deg")):
        cv2.putText(sheet, label, (6, 216 + 200 * i), font, 0.45, (0, 0, 0), 1, cv2.LINE_AA)
    return sheet


def reconstruct_one(path: Path, dest: Path, prep, pipe, cfg, formats) -> dict:
    """Prepare, reconstruct and export one image into the folder ``dest`` (atomically)."""
    from ..export import export_fibers
    from ..prepare import load_image
    from ..utils.atomic import atomic_directory, atomic_path, write_json_atomic

    start = time.perf_counter()
    prepared = prep.prepare(load_image(path, keep_integer=True), source=str(path))  # converted piecewise
    eyebrow = pipe.reconstruct(prepared.orientation, prepared.camera, prepared.head)
    if len(eyebrow.fibers) == 0:
        raise DataError(f"{path}: no fibers were grown: pipeline/roots={eyebrow.info['roots_strategy']} found no "
                        "roots (the warning above says why: an empty eyebrow mask, or no density in it)")
    grown = time.perf_counter()
    with atomic_directory(dest, overwrite=bool(cfg.get("overwrite", False))) as tmp:
        files = export_fibers(eyebrow.fibers, tmp, "eyebrow", formats, thickness=float(cfg.fiber_thickness))
        if cfg.get("head_mesh", True):  # the surface the fibers are rooted on, to import beside eyebrow.obj
            prepared.head.save(tmp / "head.obj", brow_mask=False)
            files["head"] = tmp / "head.obj"
        prepared.save(tmp / "prepared")
        ok, buf = cv2.imencode(".png", cv2.cvtColor(preview_sheet(eyebrow, prepared), cv2.COLOR_RGB2BGR))
        if not ok:
            raise OSError(f"{dest / 'preview.png'}: PNG encoding failed")
        with atomic_path(tmp / "preview.png") as png:
            png.write_bytes(buf.tobytes())
        info = {
            "source": str(path),
            "num_fibers": len(eyebrow.fibers),
            "num_points": int(eyebrow.fibers.counts.sum()),  # over all fibers, roots included
            "inside_region_fraction": inside_fraction(eyebrow.fibers.points, eyebrow.fibers.counts, prepared.camera),
            "pipeline": {k: eyebrow.info[f"{k}_strategy"] for k in ("roots", "orienter", "ender")},
            "checkpoints": {k: v for k, v in cfg.ckpt.items() if v is not None},
            "detection": prepared.detection.to_json(),
            "mean_steps": float(np.mean(eyebrow.fiber_meta["steps"])),
            "files": sorted(p.name for p in files.values()),
            "seconds": {
                **{f"prepare_{k}": round(v, 4) for k, v in prepared.timings.items()},
                **{k: round(v, 4) for k, v in eyebrow.info.items() if k.startswith("seconds_")},
                "prepare_and_grow": round(grown - start, 4),
                "total": round(time.perf_counter() - start, 4),
            },
        }
        write_json_atomic(tmp / "info.json", info)
    return info


def run_reconstruct(cfg) -> dict:
    from tqdm.auto import tqdm

    from ..pipeline import EyebrowPipeline
    from ..prepare import Preparation

    load_config_plugins(cfg.get("plugins"))
    _check_paths_and_devices(cfg)  # an int path (ckpt.rootfinder=123) becomes the string the run reads
    torch.manual_seed(int(cfg.seed))
    inputs = list_inputs(Path(str(cfg.input)))
    single = Path(str(cfg.input)).is_file()
    out = Path(str(cfg.out))
    formats = _formats(cfg)
    prep = Preparation.from_config(cfg.prepare)
    pipe = EyebrowPipeline.from_config(cfg.pipeline, cfg.synthesis)
    if pipe.needs_fit:
        raise ConfigError("reconstruct: the selected pipeline stages need fitting on a dataset (e.g. mean_length); "
                          "choose stages that run from an image alone (e.g. pipeline/ender=rnn)")
    if pipe.ground_truth_stages:
        raise ConfigError(f"reconstruct: {', '.join(pipe.ground_truth_stages)} needs the ground truth of a dataset "
                          "view; choose stages that run from an image alone (the defaults do)")
    if single:
        info = reconstruct_one(inputs[0], out, prep, pipe, cfg, formats)
        print(f"{info['num_fibers']} fibers in {info['seconds']['total']:.2f} s -> {out}")
        return {"results": [info], "failed": []}
    from ..utils.atomic import atomic_directory, write_json_atomic

    results, failed = [], []
    names = output_names(inputs)
    # The whole folder is built beside ``out`` and moved into place at the end, so a replaced ``out``
    # (overwrite=true) never mixes this run's results with an earlier run's, e.g. for an image that now
    # fails; when every image fails, nothing is moved and an existing ``out`` stays as it was.
    with atomic_directory(out, overwrite=bool(cfg.get("overwrite", False))) as tmp:
        for path in tqdm(inputs, desc="reconstruct", unit="image"):
            try:
                results.append(reconstruct_one(path, tmp / names[path], prep, pipe, cfg, formats))
            except EMSUserError as err:
                failed.append(str(err))
                tqdm.write(f"ems_lightning: skipped: {err}")
        if not results:
            raise DataError(f"all {len(inputs)} images failed (first: {json.dumps(failed[0])}); {out} not written")
        write_json_atomic(tmp / "summary.json", {"done": [r["source"] for r in results], "failed": failed})
    print(f"{len(results)} of {len(inputs)} images reconstructed -> {out}")
    if failed:
        raise DataError(f"{len(failed)} of {len(inputs)} images failed (first: {json.dumps(failed[0])})")
    return {"results": results, "failed": failed}
