"""Fibers as a NumPy ``.npz`` archive: padded arrays that load without pickle.

Keys: ``points`` ``(n, T, 3)`` float32 (entries past ``counts[i]`` are zero), ``counts`` ``(n,)``
int32 valid points per fiber (root first), and any extra per-fiber arrays ``(n, ...)`` of a
numeric or bool dtype under their own names. Points are in the project's world frame as they
are: right-handed, +y up, +z out of the face, face width 2. The archive is compressed and holds
no object arrays, so ``np.load(path, allow_pickle=False)`` reads it.
"""

from __future__ import annotations

import zipfile
import zlib
from pathlib import Path

import numpy as np

from ..errors import ConfigError, DataError
from ..utils.atomic import atomic_path
from ._common import fiber_arrays

RESERVED_KEYS = ("points", "counts")


def write_npz(path: str | Path, fibers, counts=None, **meta_arrays) -> Path:
    """Write fibers (and per-fiber ``meta_arrays``) to a compressed ``.npz`` atomically; return its path.

    Args:
        path: target file; written as given (no ``.npz`` is appended).
        fibers: a :class:`~ems_lightning.geometry.fibers.PaddedFibers` or an ``(n, T, 3)`` array.
        counts: ``(n,)`` valid points per fiber when ``fibers`` is an array (all ``T`` when omitted).
        **meta_arrays: per-fiber arrays or tensors with first dimension ``n`` and a numeric or bool dtype.
    """
    path = Path(path)
    points, counts = fiber_arrays(path, fibers, counts)
    arrays = {"points": points.astype(np.float32), "counts": counts.astype(np.int32)}
    for key, value in meta_arrays.items():
        if key in RESERVED_KEYS:
            raise ConfigError(f"cannot write {path}: meta array name {key!r} is reserved")
        arr = np.asarray(value.detach().cpu().numpy() if hasattr(value, "detach") else value)
        if arr.ndim == 0 or arr.shape[0] != len(counts):
            raise ConfigError(f"cannot write {path}: meta array {key!r} must be per-fiber ({len(counts)}, ...), "
                              f"got shape {arr.shape}")
        if arr.dtype.kind not in "biuf":
            raise ConfigError(f"cannot write {path}: meta array {key!r} must be numeric or bool, got {arr.dtype}")
        arrays[key] = arr
    with atomic_path(path) as tmp, open(tmp, "wb") as fh:
        np.savez_compressed(fh, **arrays)
    return path


def read_npz(path: str | Path) -> tuple[np.ndarray, np.ndarray, dict[str, np.ndarray]]:
    """Read a fiber ``.npz``: ``points (n, T, 3)`` float32, ``counts (n,)`` int64 and the other arrays by name.

    Raises:
        DataError: naming the file when it is missing, not an npz, needs pickle, or its arrays disagree.
    """
    path = Path(path)
    try:
        with open(path, "rb") as fh:
            if fh.read(2) != b"PK":
                raise DataError(f"{path} is not an npz archive (no zip signature)")
        archive = np.load(path, allow_pickle=False)
        with archive:
            arrays = {key: archive[key] for key in archive.files}
    except DataError:
        raise
    except OSError as exc:
        raise DataError(f"cannot read fiber npz {path}: {exc.strerror or exc}") from None
    except (ValueError, zipfile.BadZipFile, zlib.error, EOFError) as exc:
        raise DataError(f"{path} is not a readable fiber npz: {exc}") from None
    missing = [key for key in RESERVED_KEYS if key not in arrays]
    if missing:
        raise DataError(f"{path} lacks the array(s) {', '.join(missing)}")
    points, counts = arrays.pop("points"), arrays.pop("counts")
    if points.ndim != 3 or points.shape[2] != 3 or points.shape[1] == 0 or points.dtype.kind != "f":
        raise DataError(f"{path}: points must be a float (n, T, 3) array, got {points.dtype} {points.shape}")
    n, t = points.shape[:2]
    if counts.shape != (n,) or counts.dtype.kind not in "iu" or (n and (counts.min() < 1 or counts.max() > t)):
        raise DataError(f"{path}: counts must be ({n},) integers in [1, {t}], got {counts.dtype} {counts.shape}")
    for key, arr in arrays.items():
        if arr.ndim == 0 or arr.shape[0] != n:
            raise DataError(f"{path}: per-fiber array {key!r} has shape {arr.shape}, expected ({n}, ...)")
    return points.astype(np.float32), counts.astype(np.int64), arrays
