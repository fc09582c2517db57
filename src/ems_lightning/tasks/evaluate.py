"""``evaluate`` task: run a pipeline stage over a split and write ``metrics.json`` + a per-view CSV.

Stages (``stage=``), each in :mod:`ems_lightning.evaluation`:

* ``roots``: the root strategy ``pipeline/roots`` against the ground-truth roots; NDE and DCD at each
  radius (keys ``dcd@0.04``, ``nde@0.04``, …), the count source and the mean number of roots.
* ``orientation``: the orienter ``pipeline/orienter``; ``ori_l2`` and ``ori_reversed`` on the ground-truth
  fiber points and ``fdo`` of fibers grown from the ground-truth roots, ended at the ground-truth lengths.
* ``length``: the ender ``pipeline/ender`` growing the ground-truth roots with ``pipeline/orienter``;
  ``mle`` (×10⁻², as the paper prints it), ``iou`` and ``fdo``.
* ``full``: the whole pipeline from the view alone; ``iou``, ``fdo``, ``dcd@φ``/``nde@φ`` of its roots,
  ``ori_l2``, ``num_fibers`` and ``seconds_per_view``, plus PNG renders of the first views.

``metrics.json`` holds the means over views of the stage's keys plus ``num_views``, ``seconds_per_view`` and
``torch_threads`` (the CPU threads torch ran with: ``threads=`` sets them, and float32 sums, so the fourth
decimal of a metric, depend on them); ``per_view.csv`` one row per view. A stage may name keys that are means
over fibers (``POOLED_KEYS``, key → the row key with the view's fiber count): those are pooled over all fibers
of the split, i.e. the per-view values weighted by their fiber counts. The paper's MLE is such a pooled mean
(``Σ_i Σ_j s̄·|l − l*| / Σ_i n_i``), not a mean of per-eyebrow means. Both files are written atomically in the
run folder, ``metrics.json`` last: a run killed halfway leaves no ``metrics.json``, not even the one an
earlier config left in the folder (a recomputing run removes it before its first view).

**Resuming.** ``metrics.json`` also records ``config_sha256``, the hash of the run's resolved config
(everything but ``resume`` and Hydra's own node, and of ``pipeline`` only the stages ``stage`` builds), of
the bytes of every file those name (checkpoints, a cut mesh) and of the
dataset it reads (:func:`dataset_identity`: the bytes of its files as they are now, so a dataset
regenerated or edited at the same ``data.root`` is not mistaken for the old one). With
``resume=true`` (default) a run whose folder already holds a ``metrics.json`` with the same hash returns
it without recomputing, so re-running an interrupted sweep in the same folder (the paper-table
experiments use fixed folders) completes only the rows that have none. A folder with a ``metrics.json``
of another config, or of a checkpoint since retrained at the same path, is recomputed and overwritten.
Only evaluate's own folders are (:func:`check_run_folder_is_evaluates`): a folder whose ``metrics.json``,
``per_view.csv``, ``renders/`` or ``tensorboard/`` another task wrote (a training run's) stops the run first.

**Checkpoints** named by the selected stages are checked (type key only, weights-only read) by the
validator, before Hydra creates any folder or the dataset is touched.
"""

from __future__ import annotations

import csv
import hashlib
import importlib
import io
import json
import os
import shutil
from pathlib import Path

import numpy as np

from ..errors import ConfigError, DataError, did_you_mean
from ..plugins import load_config_plugins
from ..utils.atomic import atomic_path, write_json_atomic
from ..utils.checks import check_paths_and_devices, config_int, config_radii, config_seed
from ..utils.hashing import combined_sha256, sha256_file

STAGES = ("roots", "orientation", "length", "full")
STAGE_KEYS = {"roots": ("roots",), "orientation": ("orienter",), "length": ("orienter", "ender"),
              "full": ("roots", "orienter", "ender")}
"""The pipeline stages each evaluate stage builds."""


def _check_paths_and_devices(cfg) -> None:
    """:func:`~ems_lightning.utils.checks.check_paths_and_devices` of ``data.root``, ``data.cache_dir``,
    ``ckpt.*``, ``device`` and the selected stage's pipeline parameters."""
    cache = ("data.cache_dir",) if "cache_dir" in cfg.data else ()
    check_paths_and_devices(cfg, paths=cache, optional_paths=("data.root",), stages=STAGE_KEYS[cfg.stage])


def _check_lengths_ender(cfg) -> None:
    """``pipeline/ender=lengths`` ends each fiber at its ground-truth length: only ``stage=length`` grows the
    ground-truth roots, and its views each have their own number of roots, so ``steps`` must stay null."""
    if cfg.stage == "full":
        raise ConfigError("pipeline/ender=lengths ends fibers at their ground-truth lengths, which the predicted "
                          "roots of stage=full do not have: use it with stage=length")
    if (cfg.pipeline.ender.get("params") or {}).get("steps") is not None:
        raise ConfigError("pipeline.ender.params.steps fixes the steps of one set of roots (the Python API); "
                          "evaluate's views each have their own roots: leave it null (the ground-truth lengths)")


def validate_evaluate(cfg) -> None:
    if cfg.stage not in STAGES:
        raise ConfigError(f"stage must be one of {list(STAGES)}, got {cfg.stage!r}{did_you_mean(cfg.stage, STAGES)}")
    _check_paths_and_devices(cfg)
    if cfg.get("max_views") is not None:
        config_int(cfg.max_views, "max_views (or null)", minimum=1)
    config_radii(cfg.radii, "radii")
    config_seed(cfg.get("seed", 0))
    config_int(cfg.get("render_views", 3), "render_views", minimum=0)
    if cfg.get("threads") is not None:
        config_int(cfg.threads, "threads (or null)", minimum=1)
    from ..data.datamodule import EyebrowDataModule
    from ..data.format import read_dataset_index
    from ..pipeline import check_stage_checkpoints
    from ..synthesis import synthesis_settings

    if cfg.stage != "roots":
        synthesis_settings(cfg.get("synthesis"))
    if cfg.stage in ("length", "full"):
        from ..evaluation.length import iou_settings

        iou_settings(cfg.get("iou"))
    if "ender" in STAGE_KEYS[cfg.stage] and cfg.pipeline.ender.name == "lengths":
        _check_lengths_ender(cfg)

    datamodule = EyebrowDataModule.from_config(cfg.data)
    if datamodule.root is not None:  # a missing data.root stops here, before Hydra makes a run folder
        read_dataset_index(datamodule.root)
    load_config_plugins(cfg.get("plugins"))
    if datamodule.orientation_source == "gabor":
        datamodule.orientation_filter()
    check_stage_checkpoints(cfg.pipeline, STAGE_KEYS[cfg.stage])


FILE_KEYS = ("checkpoint", "mesh")
"""Stage parameters that name an input file (besides every ``ckpt.*``), hashed into the run's identity."""


def input_files(data) -> dict[str, str]:
    """``{path: SHA-256 of its bytes}`` of every existing input file a resolved config names.

    Those are the string values of ``ckpt.*`` and of the stage parameters in :data:`FILE_KEYS` (a stage's
    ``checkpoint``; the ``mesh`` of ``pipeline/ender=mesh_cut`` unless ``gt``), so that a file replaced at
    the same path makes a new run identity. Other strings are not paths, even where a file of that name
    happens to exist (``split: test``). Folders (``data.root``) are not hashed here: the dataset has
    :func:`dataset_identity`.
    """
    paths: set[str] = set()

    def walk(node, in_ckpt: bool = False) -> None:
        if isinstance(node, dict):
            for key, value in node.items():
                if isinstance(value, str) and (in_ckpt or key in FILE_KEYS) and not (key == "mesh" and value == "gt"):
                    paths.add(value)
                else:
                    walk(value, in_ckpt or key == "ckpt")
        elif isinstance(node, list):
            for value in node:
                walk(value, in_ckpt)

    walk(data)
    return {p: sha256_file(p) for p in sorted(paths) if Path(p).is_file()}


METRICS_FORMAT = 2
"""Version of what a stored ``metrics.json`` means, part of every run's identity: bump it when a stored
metric changes meaning, so that resuming recomputes runs made before. 2: ``mle`` and ``mean_level`` are
pooled over fibers (before: means of per-view values)."""


DATASET_PARTS = ("dataset.json", "heads", "models")
"""What the loaders read of a dataset folder (its ``preview.png`` is not data)."""


def dataset_identity(dataset_dir: Path) -> str:
    """SHA-256 of the dataset in ``dataset_dir`` as it is now (:func:`combined_sha256`, the formula of its
    ``content_hash``): the relative path and bytes of every file under :data:`DATASET_PARTS` (following
    symbolic links) and of every head a ``meta.json`` names outside ``heads/``. The ``content_hash`` that
    ``dataset.json`` stores is not trusted: it is written at generation and never checked, so a file
    edited in place (real data fixed by hand) would keep it. A byte-identical copy, or the deterministic
    generator's output made again, keeps the identity. About 0.3 s for the default dataset (83 MB)."""
    files: dict[str, Path] = {}
    for part in DATASET_PARTS:
        top = dataset_dir / part
        if top.is_file():
            files[part] = top
        for folder, subfolders, names in os.walk(top, followlinks=True):
            subfolders.sort()
            for name in names:
                path = Path(folder) / name
                files[path.relative_to(dataset_dir).as_posix()] = path
    inside = {path.resolve() for path in files.values()}
    for key in [k for k in files if k.endswith("/meta.json")]:
        try:
            head = json.loads(files[key].read_text()).get("head")
        except (OSError, ValueError, AttributeError):
            continue  # the loader reports it
        if isinstance(head, str) and head:
            for path in (dataset_dir / head, (dataset_dir / head).with_suffix(".brow.npy")):
                if path.is_file() and path.resolve() not in inside:  # a head kept outside the dataset
                    inside.add(path.resolve())
                    files[str(path.resolve())] = path
    return combined_sha256({key: sha256_file(path) for key, path in files.items()})


def config_sha256(cfg, dataset: str | None = None) -> str:
    """SHA-256 of the run's identity: the resolved task config without ``resume`` (and Hydra's node), plus
    the SHA-256 of every file it names (:func:`input_files`: checkpoints, meshes), so that a checkpoint
    retrained in place is not mistaken for the one a stored ``metrics.json`` was computed with, ``dataset`` (its
    :func:`dataset_identity`) and :data:`METRICS_FORMAT`. Of ``pipeline`` only the stages that ``stage``
    builds (:data:`STAGE_KEYS`) count, with the checkpoints their params name: retraining a network that a
    row does not use (the FiberEnder, for a ``stage=roots`` row) leaves that row's identity alone."""
    from omegaconf import OmegaConf

    data = OmegaConf.to_container(cfg, resolve=True)
    data.pop("resume", None)
    data.pop("hydra", None)
    used = STAGE_KEYS.get(data.get("stage"))
    if used is not None and isinstance(data.get("pipeline"), dict):
        # only the pipeline stages this stage builds; they name their own checkpoints in their params, so
        # the ``ckpt`` node (which also lists checkpoints this stage never reads) is left out
        data["pipeline"] = {key: value for key, value in data["pipeline"].items() if key in used}
        data.pop("ckpt", None)
        for key, stage in data["pipeline"].items():
            _drop_unread_checkpoint(key, stage)
    if data.get("threads") is None:  # torch's default: the same run as a config without the key
        data.pop("threads", None)
    identity = {"config": data, "checkpoint_sha256": input_files(data), "dataset": dataset,
                "metrics_format": METRICS_FORMAT}
    plugins = plugin_sources(data.get("pipeline"))
    if plugins:  # only then, so that the identity of a run of built-in strategies stays what it was
        identity["plugin_sources"] = plugins
    return hashlib.sha256(json.dumps(identity, sort_keys=True, default=str).encode()).hexdigest()


def plugin_sources(pipeline) -> dict[str, str]:
    """``{"<stage>": SHA-256 of its source file}`` for each pipeline stage whose strategy is defined outside
    ``ems_lightning`` (a plugin's): a plugin's strategy edited in place then counts as another run. Only the
    file of the module that defines the registered object is hashed, not the modules it imports; the project's
    own strategies are covered by :data:`METRICS_FORMAT` instead. A module without a source file is skipped."""
    import sys

    from ..errors import RegistryError
    from ..pipeline import STAGE_REGISTRIES

    sources = {}
    for key, stage in (pipeline or {}).items():
        if key not in STAGE_REGISTRIES or not isinstance(stage, dict):
            continue
        try:
            entry = STAGE_REGISTRIES[key].entry(stage.get("name"))
        except RegistryError:
            continue
        source = getattr(sys.modules.get(entry.module), "__file__", None)
        if entry.module.split(".")[0] != "ems_lightning" and source and Path(source).is_file():
            sources[key] = sha256_file(source)
    return sources


def _drop_unread_checkpoint(key: str, stage) -> None:
    """Remove a stage's ``checkpoint`` from its identity where its strategy says it is not read with these
    params (``checkpoint_required``, e.g. ``random`` roots with the oracle count): a retrained RootFinder
    leaves the ``random`` row alone."""
    from ..errors import RegistryError
    from ..pipeline import STAGE_REGISTRIES

    if not isinstance(stage, dict) or not isinstance(stage.get("params"), dict):
        return
    try:
        strategy = STAGE_REGISTRIES[key].get(stage.get("name"))
    except RegistryError:  # an unknown name: the validator has said so; hash the stage as it is
        return
    required = getattr(strategy, "checkpoint_required", None)
    if callable(required) and not required(stage["params"]):
        stage["params"].pop("checkpoint", None)


def _stored_metrics(out: Path) -> dict | None:
    """The ``metrics.json`` in ``out`` as a dict; None when there is none or it is not a JSON object."""
    try:
        stored = json.loads((out / "metrics.json").read_text())
    except (OSError, ValueError):
        return None
    return stored if isinstance(stored, dict) else None


def _finished(out: Path, digest: str) -> dict | None:
    """The stored metrics of a finished run of the same config in ``out``, else None."""
    stored = _stored_metrics(out)
    return stored if stored is not None and stored.get("config_sha256") == digest else None


RUN_MARKER = ".ems_evaluate"
"""Written in a run folder before a recomputing run removes anything there: the folder's outputs are evaluate's."""

_OUTPUT_FILES = ("metrics.json", "per_view.csv")
_OUTPUT_FOLDERS = ("renders", "tensorboard")
_OUTPUTS = (*_OUTPUT_FILES, *_OUTPUT_FOLDERS)
"""What a run writes in its folder, and so what a recomputing run removes first (``metrics.json`` first)."""


def check_run_folder_is_evaluates(out: Path) -> None:
    """A recomputing run removes ``metrics.json``, ``per_view.csv``, ``renders/`` and ``tensorboard/`` from
    ``out`` before its first view; it may only do so where an earlier ``evaluate`` wrote them.

    ``out`` is evaluate's when it holds none of them, holds the :data:`RUN_MARKER` of an earlier (perhaps
    interrupted) run, or holds a ``metrics.json`` that evaluate wrote (from before the marker existed).
    Hydra's ``.hydra/`` does not count: in a multirun job's folder Hydra writes it before the job starts.
    Anything else, e.g. a training run's folder (its ``tensorboard/`` logs and ``metrics.json``) given as
    ``hydra.run.dir`` or the current folder under ``hydra=quiet``, is left as it is.

    Raises:
        ConfigError: naming the folder and what in it evaluate did not write.
    """
    stored = _stored_metrics(out)
    if (out / RUN_MARKER).is_file() or (stored is not None and {"config_sha256", "stage"} <= stored.keys()):
        return
    foreign = [name for name in _OUTPUTS if (out / name).exists()]
    if foreign:
        raise ConfigError(
            f"{out}: holds {', '.join(foreign)} that evaluate did not write (a training run's folder, or hydra=quiet "
            f"in a folder of your own), which this run would replace: give it a folder of its own (hydra.run.dir=...)"
        )


def view_mean(rows: list[dict], key: str, weight: str | None = None) -> float:
    """Mean of ``key`` over the per-view rows that have it (NaN when none does).

    With ``weight`` (a row key, e.g. ``"num_fibers"``) each view counts with that weight, so a per-view
    mean over fibers becomes the mean over all fibers of the split (the paper's pooled MLE).
    """
    rows = [r for r in rows if key in r]
    if not rows:
        return float("nan")
    values = np.array([r[key] for r in rows], dtype=np.float64)
    if weight is None:
        return float(values.mean())
    weights = np.array([r[weight] for r in rows], dtype=np.float64)
    return float((values * weights).sum() / weights.sum()) if weights.sum() > 0 else float("nan")


_DEFAULT_THREADS: int | None = None
"""torch's thread count when this process first ran an evaluation (``threads=null`` restores it)."""


def run_evaluate(cfg) -> dict:
    import torch
    from hydra.core.hydra_config import HydraConfig

    from ..data.datamodule import EyebrowDataModule
    from ..evaluation.views import iter_views

    global _DEFAULT_THREADS
    if _DEFAULT_THREADS is None:  # torch's own count, before any run of this process set one
        _DEFAULT_THREADS = torch.get_num_threads()
    # process-wide: a sequential multirun's threads=null job after a threads=1 job gets torch's default back
    threads = cfg.get("threads")
    torch.set_num_threads(_DEFAULT_THREADS if threads is None else config_int(threads, "threads (or null)", minimum=1))
    load_config_plugins(cfg.get("plugins"))
    _check_paths_and_devices(cfg)  # an int path (ckpt.rootfinder=123) becomes the string the run reads
    out = Path(HydraConfig.get().runtime.output_dir)
    check_run_folder_is_evaluates(out)  # before the dataset is generated or anything is removed
    dm = EyebrowDataModule.from_config(cfg.data)
    dm.prepare_data()  # generates the embedded dataset on first use; a cached one is only checked
    digest = config_sha256(cfg, dataset_identity(dm.dataset_dir))
    if cfg.get("resume", True) and (done := _finished(out, digest)) is not None:
        print(f"{out / 'metrics.json'}: already complete for this config (resume=true), not recomputed")
        return done
    # Recomputing: what this folder holds is another config's (or an interrupted run's), so it goes before
    # the first view, metrics.json first; a run that then fails leaves no stale metrics beside its config.
    with atomic_path(out / RUN_MARKER) as tmp:
        tmp.write_text(f"evaluate run folder: its {', '.join(_OUTPUTS)} are evaluate's to replace\n")
    for stale in _OUTPUT_FILES:
        (out / stale).unlink(missing_ok=True)
    for partial in _OUTPUT_FOLDERS:
        shutil.rmtree(out / partial, ignore_errors=True)
    split = dm.splits.get(cfg.split, cfg.split)
    views = iter_views(dm, split, cfg.get("max_views"))  # an empty split stops here
    stage = importlib.import_module(f"..evaluation.{cfg.stage}", __package__)
    built = stage.build(cfg, dm)
    rows = []
    for view in views:
        row = {"model": view.item["model"], "view": view.item["view"]}
        try:
            row.update(stage.evaluate_view(built, view, cfg))
        except DataError as err:  # name the view the data failed in
            folder = dm.dataset_dir / "models" / str(row["model"]) / "views" / str(row["view"])
            raise DataError(f"{folder}: {err}") from None
        rows.append(row)
    keys = stage.metric_keys(cfg)
    metrics: dict = {"stage": cfg.stage, "split": split, "num_views": len(rows)}
    if cfg.get("table"):
        metrics.update(table=str(cfg.table), table_row=str(cfg.table_row))
    if cfg.stage in ("roots", "full"):
        metrics["roots"] = cfg.pipeline.roots.name
    if cfg.stage in ("orientation", "length", "full"):
        metrics["orienter"] = cfg.pipeline.orienter.name
    if cfg.stage in ("length", "full"):
        metrics["ender"] = cfg.pipeline.ender.name
    pooled = getattr(stage, "POOLED_KEYS", {})
    metrics.update({key: view_mean(rows, key, pooled.get(key)) for key in keys})
    extra = [k for k in ("num_roots", "num_gt_roots", "integral_count", "num_fibers", "num_stopped_nonfinite")
             if k in rows[0]]
    metrics.update({k: view_mean(rows, k) for k in extra})
    if cfg.stage in ("roots", "full"):
        metrics["count_source"] = rows[0]["count_source"]
        metrics["views_without_roots"] = sum(1 for r in rows if "dcd@" + f"{float(cfg.radii[0]):g}" not in r)
    metrics["seconds_per_view"] = view_mean(rows, "seconds")
    metrics["torch_threads"] = torch.get_num_threads()
    metrics["config_sha256"] = digest
    buf = io.StringIO()
    fields = ["model", "view", *extra, *(["count_source"] if cfg.stage in ("roots", "full") else []), "seconds", *keys]
    writer = csv.DictWriter(buf, fieldnames=fields, extrasaction="ignore")
    writer.writeheader()
    writer.writerows(rows)
    with atomic_path(out / "per_view.csv") as tmp:
        tmp.write_text(buf.getvalue())
    write_json_atomic(out / "metrics.json", metrics)
    print(" ".join(f"{k}={metrics[k]:.4f}" for k in keys), f"-> {out / 'metrics.json'}")
    return metrics
