"""Write the default weights (``weights/``) from the checkpoints of a reproduction.

    python tools/export_weights.py outputs/reproduce/cpu [--to weights] [--command "tools/reproduce.sh cpu"]

Takes ``<run>/train/{rootfinder,oripredictor,fiberender}/checkpoints/best.ckpt``, keeps their weights and
hyper-parameters only (:func:`ems_lightning.weights.slim_checkpoint`) and writes ``manifest.json`` with
each file's SHA-256, the commit that trained it (``<run>/train/<name>/DONE``, which ``reproduce.sh`` writes)
and the command and commit of the reproduction (read from ``<run>/header.md`` when present). Refuses to write
more than 30 MB in all; a refused or failed export leaves ``--to`` as it was (built beside it, moved at once).

    python tools/export_weights.py --add NAME=CHECKPOINT --command "python -m ems_lightning train ..." [--to weights]

adds (or replaces) one further network that is not part of the reproduction, e.g. ``oripredictor_photo``
(the OriPredictor trained on Gabor orientation maps that ``reconstruct`` uses), with its own command and
commit (``--commit``, default HEAD) in its manifest entry; the reproduction's entries stay as they are, and a
later export of a reproduction keeps the added ones.
"""

from __future__ import annotations

import argparse
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

from ems_lightning.errors import EMSUserError
from ems_lightning.weights import WEIGHT_NAMES, slim_checkpoint, write_manifest

LIMIT_BYTES = 30 * 1024 * 1024
MADE_BY = re.compile(r"Made by `([^`]*)` (?:started )?at commit\s+`([0-9a-f]+(?:\+dirty)?)`")
"""The provenance line of ``reproduce.sh``'s ``header.md``: its command and the commit the run started at."""


def reproduction_provenance(header_text: str) -> tuple[str, str] | None:
    """``(command, commit)`` from the text of a reproduction's ``header.md``, or None without that line."""
    made_by = MADE_BY.search(header_text)
    return (made_by.group(1), made_by.group(2)) if made_by else None


class ExportRefused(Exception):
    """The export stops, and ``--to`` stays as it was."""


def export(run: Path, to: Path, command: str, commit: str) -> dict:
    """Slim the three checkpoints of ``run`` and write them with ``manifest.json`` to ``to``, all at once.

    Every source is checked first, then the new folder is built beside ``to`` (with a copy of everything
    else it holds: files, folders, links) and moved into place only when complete and within
    :data:`LIMIT_BYTES`, so a refused or failed export leaves the weights and the manifest of ``to`` as
    they were, never one without the other.

    Raises:
        ExportRefused: a missing checkpoint, or more than 30 MB in all.
    """
    from ems_lightning.utils.atomic import atomic_directory

    sources = {name: run / "train" / name / "checkpoints" / "best.ckpt" for name in WEIGHT_NAMES}
    for src in sources.values():
        if not src.is_file():
            raise ExportRefused(f"{src}: checkpoint not found")
    ours = {"manifest.json", *(f"{name}.ckpt" for name in WEIGHT_NAMES)}
    added = _added_entries(to)
    with atomic_directory(to, overwrite=True) as staging:
        _copy_others(to, staging, ours)
        files = {}
        for name, src in sources.items():
            files[name] = slim_checkpoint(src, staging / f"{name}.ckpt")
            files[name]["source"] = str(src.relative_to(run))  # inside the reproduction folder
            done = run / "train" / name / "DONE"
            files[name]["trained_at_commit"] = (done.read_text().strip() if done.is_file() else "") or "unknown"
        total = _total_within_limit({**files, **added})
        provenance = {"command": command, "commit": commit, "total_bytes": total, "reproduction_folder": str(run),
                      "note": "FiberEnder trained with pseudo-labels from the OriPredictor above (labels reset to "
                              "gt in the hyper-parameters: training-only)."}
        write_manifest(staging, {**files, **added}, provenance)
    return files


def add_weight(to: Path, name: str, checkpoint: Path, command: str, commit: str) -> dict:
    """Slim ``checkpoint`` into ``to/<name>.ckpt`` and list it in ``to/manifest.json`` under ``name``, with
    its own ``command`` and ``trained_at_commit``; every other file and entry of ``to`` stays as it is.
    Built beside ``to`` and moved at once, like :func:`export`.

    Raises:
        ExportRefused: ``name`` is one of the reproduction's (:data:`WEIGHT_NAMES`), not a plain identifier
            or does not start with the checkpoint's module type (``oripredictor_photo`` for an
            ``oripredictor``), ``to`` has no manifest, the checkpoint is missing, or more than 30 MB in all.
    """
    from ems_lightning.modules.checkpoints import MODULE_TYPE_KEY, read_checkpoint
    from ems_lightning.utils.atomic import atomic_directory
    from ems_lightning.weights import load_manifest

    if name in WEIGHT_NAMES or not name.isidentifier():
        raise ExportRefused(f"--add {name}=...: the name must be a new identifier, not one of "
                            f"{', '.join(WEIGHT_NAMES)} (those come from a reproduction)")
    if not checkpoint.is_file():
        raise ExportRefused(f"{checkpoint}: checkpoint not found")
    if not (to / "manifest.json").is_file():
        raise ExportRefused(f"{to}: no manifest.json (export a reproduction first)")
    manifest = load_manifest(to)
    module_type = read_checkpoint(checkpoint).get(MODULE_TYPE_KEY)
    if not (isinstance(module_type, str) and name.startswith(module_type)):
        raise ExportRefused(f"{checkpoint}: a checkpoint of module type {module_type!r}, but --add {name}=... must "
                            "start with its module type (e.g. oripredictor_photo for an oripredictor)")
    with atomic_directory(to, overwrite=True) as staging:
        _copy_others(to, staging, {"manifest.json", f"{name}.ckpt"})
        entry = slim_checkpoint(checkpoint, staging / f"{name}.ckpt")
        entry.update(source=str(checkpoint), trained_at_commit=commit, command=command)
        files = {**manifest["files"], name: entry}
        total = _total_within_limit(files)
        provenance = {k: v for k, v in manifest.items() if k != "files"}
        write_manifest(staging, files, {**provenance, "total_bytes": total})
    return entry


def _total_within_limit(files: dict) -> int:
    """The bytes of all manifest ``files`` entries; :class:`ExportRefused` above :data:`LIMIT_BYTES`."""
    total = sum(int(entry.get("bytes", 0)) for entry in files.values())
    if total > LIMIT_BYTES:
        raise ExportRefused(f"{total / 2**20:.1f} MB exceeds the 30 MB limit")
    return total


def _added_entries(to: Path) -> dict:
    """The manifest entries of ``to`` beyond the reproduction's (:func:`add_weight`), whose files still exist."""
    from ems_lightning.weights import load_manifest

    if not (to / "manifest.json").is_file():
        return {}
    files = load_manifest(to)["files"]
    return {k: v for k, v in files.items() if k not in WEIGHT_NAMES and (to / v["file"]).is_file()}


def _copy_others(to: Path, staging: Path, skip: set[str]) -> None:
    """Copy everything in ``to`` but the names in ``skip`` into ``staging``, as it is (links stay links)."""
    for other in sorted(to.iterdir()) if to.is_dir() else ():
        if other.name in skip:
            continue
        if other.is_symlink():
            os.symlink(os.readlink(other), staging / other.name)
        elif other.is_dir():
            shutil.copytree(other, staging / other.name, symlinks=True)
        else:
            shutil.copy2(other, staging / other.name)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("run", type=Path, nargs="?", help="a reproduction folder (tools/reproduce.sh's OUT)")
    parser.add_argument("--to", type=Path, default=Path("weights"))
    parser.add_argument("--command", default=None, help="the training command (default: from header.md)")
    parser.add_argument("--add", default=None, metavar="NAME=CHECKPOINT",
                        help="add one network beside the reproduction's")
    parser.add_argument("--commit", default=None, help="with --add: the commit that trained it (default: HEAD)")
    args = parser.parse_args()
    if (args.run is None) == (args.add is None):
        parser.error("give a reproduction folder or --add NAME=CHECKPOINT (one of them)")
    if args.add is not None:
        name, sep, checkpoint = args.add.partition("=")
        if not sep or not args.command:
            parser.error("--add takes NAME=CHECKPOINT and needs --command (the training command)")
        commit = args.commit or subprocess.run(["git", "rev-parse", "--short=12", "HEAD"], capture_output=True,
                                               text=True).stdout.strip() or "unknown"
        try:
            f = add_weight(args.to, name, Path(checkpoint), args.command, commit)
        except (ExportRefused, EMSUserError) as err:  # EMSUserError: e.g. a damaged checkpoint
            print(f"export_weights: error: {err} ({args.to} left as it was)", file=sys.stderr)
            return 2
        print(f"{name}: {f['file']} {f['bytes'] / 2**20:.2f} MB sha256 {f['sha256'][:16]}… (epoch {f['epoch']})")
        return 0
    header = args.run / "header.md"
    text = header.read_text() if header.is_file() else ""
    made_by = reproduction_provenance(text)
    command = args.command or (made_by[0] if made_by else "unknown")
    commit = made_by[1] if made_by else subprocess.run(
        ["git", "rev-parse", "HEAD"], capture_output=True, text=True).stdout.strip()
    try:
        files = export(args.run, args.to, command, commit)
    except (ExportRefused, EMSUserError) as err:  # EMSUserError: e.g. a damaged checkpoint
        print(f"export_weights: error: {err} ({args.to} left as it was)", file=sys.stderr)
        return 2
    for name, f in files.items():
        print(f"{name}: {f['file']} {f['bytes'] / 2**20:.2f} MB sha256 {f['sha256'][:16]}… (epoch {f['epoch']})")
    total = sum(f["bytes"] for f in files.values())
    print(f"total {total / 2**20:.2f} MB -> {args.to / 'manifest.json'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
