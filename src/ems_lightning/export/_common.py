"""Helpers shared by the fiber exporters: input validation and flattening to one point list.

Every exporter writes the valid points of all fibers as one ``(P, 3)`` float32 list, fiber after
fiber, root first, in the project's world frame (right-handed, +y up, +z out of the face, face
width 2); no axis or unit conversion is applied.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..errors import ConfigError
from ..geometry.fibers import as_fiber_arrays

DEFAULT_THICKNESS = 0.0015
"""Default fiber thickness (diameter) in world units: face width 2 ≈ 14 cm, so ≈ 0.1 mm, an eyebrow hair."""


def fiber_arrays(path: str | Path, fibers, counts=None) -> tuple[np.ndarray, np.ndarray]:
    """Validate ``fibers`` (a PaddedFibers or an (n, T, 3) array + counts) for writing to ``path``.

    Returns ``points (n, T, 3)`` float32 and ``counts (n,)`` int64; padding is zeroed. Raises
    :class:`ConfigError` naming ``path`` on bad input.
    """
    try:
        pts, cnt = as_fiber_arrays(fibers, counts)
    except ValueError as exc:
        raise ConfigError(f"cannot write {path}: {exc}") from None
    valid = np.arange(pts.shape[1])[None, :] < cnt[:, None]
    out = np.where(valid[..., None], pts, 0.0).astype(np.float32)
    if not np.isfinite(out).all():
        raise ConfigError(f"cannot write {path}: fiber coordinates overflow float32")
    return out, cnt


def valid_mask(points: np.ndarray, counts: np.ndarray) -> np.ndarray:
    """(n, T) bool mask of the valid points."""
    return np.arange(points.shape[1])[None, :] < counts[:, None]


def flat_points(points: np.ndarray, counts: np.ndarray) -> np.ndarray:
    """The valid points of all fibers as one contiguous ``(P, 3)`` float32 array, root first per fiber."""
    return np.ascontiguousarray(points[valid_mask(points, counts)], dtype=np.float32)


def offsets(counts: np.ndarray) -> np.ndarray:
    """(n,) index of each fiber's root in the flat point list."""
    return np.concatenate([[0], np.cumsum(counts)[:-1]]).astype(np.int64) if len(counts) else np.zeros(0, np.int64)


def segment_edges(counts: np.ndarray) -> np.ndarray:
    """(E, 2) int64 flat-index pairs ``(k, k + 1)`` of every segment; no edge joins two fibers."""
    total = int(np.sum(counts))
    fiber = np.repeat(np.arange(len(counts)), counts)
    last = offsets(counts) + counts - 1
    start = np.arange(total)[np.arange(total) != last[fiber]] if total else np.zeros(0, np.int64)
    return np.stack([start, start + 1], axis=1).astype(np.int64)


def pad_flat(flat: np.ndarray, counts: np.ndarray) -> np.ndarray:
    """Inverse of :func:`flat_points` for any per-point array: ``(P, ...)`` → ``(n, max(counts), ...)``, zero padded."""
    n = len(counts)
    t = int(counts.max()) if n else 1
    out = np.zeros((n, max(t, 1), *flat.shape[1:]), dtype=flat.dtype)
    fiber = np.repeat(np.arange(n), counts)
    within = np.arange(len(flat)) - np.repeat(offsets(counts), counts)
    out[fiber, within] = flat
    return out


def per_point(path: str | Path, name: str, value, points: np.ndarray, counts: np.ndarray, width: int):
    """Normalise an optional per-fiber or per-point attribute for writing.

    ``value`` is None or a default (a scalar, or a ``(width,)`` vector when ``width > 1``): returned
    as ``(None, default)``; a per-fiber ``(n,)`` / ``(n, width)`` or per-point ``(n, T)`` /
    ``(n, T, width)`` array is returned as ``(flat (P,) or (P, width) float32, None)``.
    """
    if value is None:
        return None, None
    tail = () if width == 1 else (width,)
    n, t = points.shape[:2]
    arr = np.asarray(value.detach().cpu().numpy() if hasattr(value, "detach") else value, dtype=np.float64)
    if arr.shape == tail:
        flat, default = None, arr.astype(np.float32)
    elif arr.shape == (n, *tail):
        flat, default = np.repeat(arr, counts, axis=0).astype(np.float32), None
    elif arr.shape == (n, t, *tail):
        flat, default = arr[valid_mask(points, counts)].astype(np.float32), None
    else:
        shapes = " or ".join(str(s) for s in ((n, *tail), (n, t, *tail)))
        default = f"shape {tail}" if tail else "a scalar"
        raise ConfigError(f"cannot write {path}: {name} must be {default} or have shape {shapes}, got {arr.shape}")
    check = default if flat is None else flat
    if not np.isfinite(check).all() or (check < 0).any():
        raise ConfigError(f"cannot write {path}: {name} must be finite and >= 0")
    return flat, default
