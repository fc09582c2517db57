"""Atomic writes: a file or a folder appears complete or not at all."""

from __future__ import annotations

import contextlib
import errno
import json
import math
import os
import shutil
import tempfile
from collections.abc import Iterator
from pathlib import Path

from .interrupts import raise_if_interrupted


def _umask() -> int:
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


def _usual_mode(path: Path, base: int) -> None:
    """Give a temporary (``mkstemp``/``mkdtemp``: owner-only) the mode a plain ``open``/``mkdir`` would."""
    with contextlib.suppress(OSError):
        os.chmod(path, base & ~_umask())


@contextlib.contextmanager
def naming(path: str | Path, staging: Path | None = None) -> Iterator[None]:
    """Re-raise an :class:`OSError` that names no file as one that names ``path``.

    A write that fails on a full disk or a quota (``ENOSPC``, ``EDQUOT``) raises an error without a
    file name; the CLI's one-line message would then not say what could not be written. An error that
    names a file inside ``staging`` (the temporary folder being built as ``path``) names it by where it
    was going to be, ``path/<relative>``.
    """
    try:
        yield
    except OSError as err:
        name = err.filename
        if name is not None and staging is not None and Path(str(name)).is_relative_to(staging):
            name = Path(path) / Path(str(name)).relative_to(staging)
        elif name is not None:
            raise
        raise OSError(err.errno, err.strerror or str(err) or type(err).__name__, str(name or path)) from err


def _make_parents(path: Path) -> list[Path]:
    """Make ``path``'s missing ancestors; return the ones made, deepest first (for :func:`_remove_if_empty`)."""
    made = [parent for parent in path.absolute().parents if not parent.exists()]
    path.parent.mkdir(parents=True, exist_ok=True)
    return made


def _remove_if_empty(folders: list[Path]) -> None:
    """Remove the folders a failed write made for its target, deepest first, while they are empty."""
    for folder in folders:
        try:
            folder.rmdir()
        except OSError:  # not empty (another writer's), or gone: leave it and the ones above
            return


@contextlib.contextmanager
def atomic_path(path: str | Path, suffix: str = "") -> Iterator[Path]:
    """Yield a temporary path beside ``path``; on success sync it to disk and rename it over ``path``.

    On any exception the temporary file is removed and ``path`` is untouched. The sync comes before the
    rename, so after a crash or power loss ``path`` holds the old or the new content, never an empty or
    partial file (and a write error that the file system reports only at the sync is raised here); the
    folder is synced after the rename, so the new name itself survives a power loss.
    """
    path = Path(path)
    made = _make_parents(path)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=suffix or path.suffix, dir=path.parent)
    os.close(fd)
    tmp_path = Path(tmp)
    try:
        with naming(path):
            yield tmp_path
            _fsync(tmp_path)
        _usual_mode(tmp_path, 0o666)
        raise_if_interrupted()  # a Ctrl-C / SIGTERM that some library swallowed: commit nothing after it
        os.replace(tmp_path, path)
    except BaseException:
        tmp_path.unlink(missing_ok=True)
        _remove_if_empty(made)
        raise
    _fsync_folder(path.parent)


def _fsync(path: Path) -> None:
    """Flush a closed file's data to disk."""
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def _fsync_folder(folder: Path) -> None:
    """Flush a folder's entries (the names created or renamed in it) to disk; POSIX only.

    Best effort: the rename has already happened, and a file system that cannot sync a folder
    (some network mounts answer ``EINVAL``) loses only the power-loss guarantee.
    """
    if os.name != "posix":
        return
    with contextlib.suppress(OSError):
        _fsync(folder)


def _fsync_tree(root: Path) -> None:
    """Flush every file under ``root`` and then every folder (deepest first) to disk."""
    folders = []
    for here, _, files in os.walk(root):
        for name in files:
            if not os.path.islink(os.path.join(here, name)):
                _fsync(Path(here) / name)
        folders.append(Path(here))
    for folder in reversed(folders):
        _fsync_folder(folder)


def write_json_atomic(path: str | Path, data, indent: int = 2) -> None:
    """Write ``data`` as strict JSON (RFC 8259), atomically (:func:`atomic_path`).

    A NaN or infinite float (e.g. the DCD of a run whose views gave no roots) is written as ``null``:
    Python's ``json`` would write a bare ``NaN``, which other JSON readers refuse.
    """
    with atomic_path(path) as tmp:
        tmp.write_text(json.dumps(_finite_or_null(data), indent=indent, sort_keys=False, allow_nan=False) + "\n")


def _finite_or_null(value):
    """``value`` with every non-finite float inside dicts, lists and tuples replaced by None."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {key: _finite_or_null(item) for key, item in value.items()}
    if isinstance(value, list | tuple):
        return [_finite_or_null(item) for item in value]
    return value


@contextlib.contextmanager
def atomic_directory(path: str | Path, overwrite: bool = False) -> Iterator[Path]:
    """Build a folder under a temporary name beside ``path``, then move it into place.

    An interrupted build leaves only a ``.<name>.partial-*`` folder, which never looks
    like a finished one and is removed by the next build of the same ``path``. Replacing an
    existing ``path`` (``overwrite``) takes two renames, the old folder to ``.<name>.old-<pid>``
    and the new one into place; an exception between them (Ctrl-C, SIGTERM) moves the old folder
    back at once, and a process killed outright there leaves no ``path``, so the next build of it
    first moves that previous folder back (nothing is lost), or removes it when a newer ``path`` is
    already there. A Ctrl-C or SIGTERM that a library swallowed earlier
    (:func:`~ems_lightning.utils.interrupts.raise_if_interrupted`) is raised before the move, as it is
    by :func:`atomic_path`. Every file and folder of the build is synced to disk before the
    move, and the parent folder after it, so a power loss leaves the old state or the complete new one.

    A ``path`` that is a symbolic link to a folder stands for that folder: the build replaces the
    folder it points to, beside it, and the link is kept (renaming the link itself would put a real
    folder in its place and leave the old results where it pointed).

    Raises:
        FileExistsError: ``path`` exists and ``overwrite`` is False (checked before and after the build).
    """
    path = Path(path)
    if path.is_symlink() and path.exists():
        path = path.resolve()
    made = _make_parents(path)
    for stale in _orphans(path, ".partial-"):
        shutil.rmtree(stale, ignore_errors=True)
    for previous in _orphans(path, ".old-"):
        with contextlib.suppress(OSError):
            if path.exists():
                shutil.rmtree(previous, ignore_errors=True)
            else:
                os.replace(previous, path)
    if path.exists() and not overwrite:
        raise _exists(path)
    tmp = Path(tempfile.mkdtemp(prefix=f".{path.name}.partial-{os.getpid()}-", dir=path.parent))
    old: Path | None = None
    try:
        with naming(path, staging=tmp):
            yield tmp
            _fsync_tree(tmp)
        _usual_mode(tmp, 0o777)
        raise_if_interrupted()  # a Ctrl-C / SIGTERM that some library swallowed: commit nothing after it
        if path.exists():
            if not overwrite:
                raise _exists(path)
            old = path.with_name(f".{path.name}.old-{os.getpid()}")
            os.replace(path, old)
            os.replace(tmp, path)
            shutil.rmtree(old, ignore_errors=True)
        else:
            os.replace(tmp, path)
    except BaseException:
        if old is not None and old.exists() and not path.exists():  # stopped between the two renames
            os.replace(old, path)
        shutil.rmtree(tmp, ignore_errors=True)
        _remove_if_empty(made)  # a failed build leaves no trace, not even the parents it made
        raise
    _fsync_folder(path.parent)


def _exists(path: Path) -> FileExistsError:
    return FileExistsError(errno.EEXIST, "already exists (pass overwrite=true to replace it)", str(path))


def _orphans(path: Path, marker: str) -> list[Path]:
    """The ``.<name><marker><pid>[-…]`` folders beside ``path`` (``.partial-``, ``.old-``) whose process is gone."""
    return [p for p in sorted(path.parent.glob(f".{path.name}{marker}*")) if not _owner_alive(p, marker)]


def _owner_alive(stale: Path, marker: str) -> bool:
    """True if the process that owns a ``<marker><pid>[-…]`` folder is still running."""
    try:
        pid = int(stale.name.split(marker)[1].split("-")[0])
    except (IndexError, ValueError):
        return False
    if pid == os.getpid():
        return True
    try:
        os.kill(pid, 0)
    except OSError:
        return False
    return True
