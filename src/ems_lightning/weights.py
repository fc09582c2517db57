"""The default weights: slim, weights-only checkpoints of the three EMS networks.

``weights/`` (the repository's top-level folder; ``ems_lightning/weights`` in a wheel;
``EMS_LIGHTNING_WEIGHTS_DIR`` overrides both) holds ``rootfinder.ckpt``, ``oripredictor.ckpt`` and
``fiberender.ckpt`` (:data:`WEIGHT_NAMES`, from a reproduction), ``oripredictor_photo.ckpt`` and
``fiberender_photo.ckpt`` (the OriPredictor and FiberEnder trained on Gabor orientation maps, which
``reconstruct`` uses; each manifest entry names its own training command), plus ``manifest.json`` with
each file's SHA-256, size, source checkpoint, and the command and commit that trained them. The files
are Lightning-style dicts of tensors and plain containers only (``state_dict``, ``hyper_parameters``,
the module type key), so :func:`~ems_lightning.modules.checkpoints.load_module_checkpoint` reads them
with ``torch.load(weights_only=True)``; no optimizer state, no pickled objects.

``reconstruct`` uses them for every ``ckpt.*`` left null (``${ems_weights:<name>}`` in its config).
:func:`slim_checkpoint` writes them from training checkpoints (``tools/export_weights.py``).
"""

from __future__ import annotations

import io
import json
import os
from pathlib import Path

import torch

from .errors import DataError
from .modules.checkpoints import MODULE_TYPE_KEY, read_checkpoint
from .utils.atomic import atomic_path, write_json_atomic
from .utils.hashing import sha256_file

WEIGHT_NAMES = ("rootfinder", "oripredictor", "fiberender")
"""The bundled networks, by ``ckpt.*`` key."""

# hyper-parameters that name training-time files (not needed, and not present, where the weights go)
_TRAINING_ONLY = {"init_from": None, "pseudo_oripredictor": None}

_PACKAGE_DIR = Path(__file__).resolve().parent


WEIGHTS_DIR_VARIABLE = "EMS_LIGHTNING_WEIGHTS_DIR"
"""The environment variable that points the default weights at another folder."""


def weights_dir() -> Path:
    """The folder of the default weights (may not exist in a checkout without them)."""
    env = os.environ.get(WEIGHTS_DIR_VARIABLE)
    if env:
        return Path(env)
    for cand in (_PACKAGE_DIR / "weights", _PACKAGE_DIR.parent.parent / "weights"):
        if (cand / "manifest.json").is_file():
            return cand
    return _PACKAGE_DIR.parent.parent / "weights"


def load_manifest(folder: str | Path | None = None) -> dict:
    folder = Path(folder) if folder is not None else weights_dir()
    path = folder / "manifest.json"
    if not path.is_file():
        env = os.environ.get(WEIGHTS_DIR_VARIABLE)
        if env and folder == Path(env):  # asked for another folder: name the variable that asked
            raise DataError(f"{WEIGHTS_DIR_VARIABLE}={env}: no manifest.json there (a folder of weights "
                            "written by tools/export_weights.py)")
        raise DataError(f"{path}: no default weights here (give ckpt.rootfinder/oripredictor/fiberender)")
    try:
        manifest = json.loads(path.read_text())
    except ValueError as err:
        raise DataError(f"{path}: unreadable manifest ({err})") from None
    files = manifest.get("files") if isinstance(manifest, dict) else None
    if not isinstance(files, dict):
        raise DataError(f"{path}: not a weights manifest (a JSON object with a 'files' mapping)")
    for name, entry in files.items():
        if not (isinstance(entry, dict) and all(isinstance(entry.get(key), str) for key in ("file", "sha256"))):
            raise DataError(f"{path}: the entry of '{name}' needs the strings 'file' and 'sha256'")
    return manifest


def default_weight(name: str, verify: bool = True) -> str:
    """Path of the bundled weights of ``name`` (one of :data:`WEIGHT_NAMES`), checked against the manifest.

    Raises:
        DataError: no bundled weights, an unknown name, or a file whose SHA-256 differs from the manifest.
    """
    folder = weights_dir()
    manifest = load_manifest(folder)
    entry = manifest.get("files", {}).get(name)
    if entry is None:
        raise DataError(f"{folder / 'manifest.json'}: no default weights for '{name}' (give the checkpoint as "
                        f"ckpt.<network>=PATH, or add it with tools/export_weights.py --add {name}=CKPT)")
    path = folder / entry["file"]
    if not path.is_file():
        raise DataError(f"{path}: default weights missing (listed in {folder / 'manifest.json'})")
    if verify and sha256_file(path) != entry["sha256"]:
        raise DataError(f"{path}: SHA-256 differs from {folder / 'manifest.json'} (corrupt or replaced weights)")
    return str(path)


def slim_checkpoint(source: str | Path, dest: str | Path) -> dict:
    """Write the weights-only part of a training checkpoint ``source`` to ``dest`` (atomically).

    Keeps ``state_dict``, ``hyper_parameters`` (training-time file paths set to None, ``labels`` to ``gt``:
    they only matter while fitting) and the module type key; drops optimizer and loop state.
    Returns the manifest entry ``{file, sha256, bytes, module_type, source, epoch}``.
    """
    source = Path(source)
    ckpt = read_checkpoint(source)
    if MODULE_TYPE_KEY not in ckpt:
        raise DataError(f"{source}: not a checkpoint of this project")
    hparams = dict(ckpt.get("hyper_parameters") or {})
    for key, value in _TRAINING_ONLY.items():
        if key in hparams:
            hparams[key] = value
    if hparams.get("labels") == "pseudo":
        hparams["labels"] = "gt"
    slim = {
        "state_dict": {k: v.detach().clone().contiguous() for k, v in ckpt["state_dict"].items()},
        "hyper_parameters": hparams,
        MODULE_TYPE_KEY: ckpt[MODULE_TYPE_KEY],
        "epoch": ckpt.get("epoch"),
    }
    dest = Path(dest)
    buffer = io.BytesIO()  # not the temporary's path: torch.save names the archive after its file
    torch.save(slim, buffer)
    with atomic_path(dest) as tmp:
        tmp.write_bytes(buffer.getvalue())
    return {
        "file": dest.name,
        "sha256": sha256_file(dest),
        "bytes": dest.stat().st_size,
        "module_type": ckpt[MODULE_TYPE_KEY],
        "source": str(source),
        "epoch": ckpt.get("epoch"),
    }


def write_manifest(folder: str | Path, files: dict, provenance: dict) -> Path:
    path = Path(folder) / "manifest.json"
    write_json_atomic(path, {"files": files, **provenance})
    return path
