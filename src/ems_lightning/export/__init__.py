"""Fiber exporters: HAIR, PLY, OBJ, NPZ and (with the optional ``usd`` extra) USD, binary or text.

Every file holds the valid points of each fiber, root first, in the project's world frame as they
are: right-handed, +y up, +z out of the face, face width 2 (no axis or unit conversion). Each
writer writes atomically (a complete file or none). :func:`export_fibers` writes one fiber set in
several formats, as ``<out_dir>/<stem><suffix>``.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from pathlib import Path

import numpy as np

from ..errors import ConfigError
from ..geometry.fibers import PaddedFibers
from ._common import DEFAULT_THICKNESS, fiber_arrays
from .hair import read_hair, write_hair
from .npz import RESERVED_KEYS, read_npz, write_npz
from .polylines import write_obj, write_ply
from .usd import INSTALL_HINT, usd_available, write_usd

AUTO_FORMATS = ("hair", "ply", "obj", "npz", "usd")
"""What ``formats="auto"`` writes (less ``usd`` without ``pxr``)."""

FORMATS = (*AUTO_FORMATS, "usda")
"""Every format name; ``"auto"`` writes in this order, a list in its own. ``usd`` is USD's binary
crate, ``usda`` the same stage as text (to read or diff); ``usda`` is written only when asked for,
not by ``"auto"``."""

USD_FORMATS = ("usd", "usda")
"""The formats that need ``pxr`` (the ``usd`` extra)."""

SUFFIXES = {name: f".{name}" for name in FORMATS}
"""Each format's file suffix: its name."""

__all__ = [
    "AUTO_FORMATS",
    "DEFAULT_THICKNESS",
    "FORMATS",
    "SUFFIXES",
    "USD_FORMATS",
    "available_formats",
    "export_fibers",
    "read_hair",
    "read_npz",
    "resolve_formats",
    "usd_available",
    "write_hair",
    "write_npz",
    "write_obj",
    "write_ply",
    "write_usd",
]


def available_formats() -> tuple[str, ...]:
    """What ``"auto"`` writes here: :data:`AUTO_FORMATS`, less ``usd`` without ``pxr``."""
    return tuple(f for f in AUTO_FORMATS if f not in USD_FORMATS or usd_available())


def resolve_formats(formats: str | Iterable[str]) -> tuple[str, ...]:
    """``"auto"`` (every available format), one name, ``"a,b"`` or a sequence → validated format names.

    Raises:
        ConfigError: an unknown format (naming the valid ones), or ``usd`` / ``usda`` without ``pxr``.
    """
    if isinstance(formats, str):
        if formats == "auto":
            return available_formats()
        formats = [part.strip() for part in formats.split(",")]
    if isinstance(formats, Mapping) or not isinstance(formats, Iterable):  # formats=1, formats=true
        raise ConfigError(f"formats must be a format name, 'a,b', a list of names or 'auto', got {formats!r}")
    chosen = [str(f).strip().lower() for f in formats]
    for name in chosen:
        if name not in FORMATS:
            raise ConfigError(f"unknown export format {name!r}; valid formats: {', '.join(FORMATS)} (or 'auto')")
    if not chosen:
        raise ConfigError(f"no export format given; valid formats: {', '.join(FORMATS)} (or 'auto')")
    for name in USD_FORMATS:
        if name in chosen and not usd_available():
            raise ConfigError(f"export format {name!r} needs pxr; {INSTALL_HINT}")
    return tuple(dict.fromkeys(chosen))


def _per_fiber_meta(fibers, n: int) -> dict:
    out = {}
    for key, value in (getattr(fibers, "meta", None) or {}).items():
        arr = np.asarray(value.detach().cpu().numpy() if hasattr(value, "detach") else value)
        if isinstance(key, str) and key.isidentifier() and key not in RESERVED_KEYS and arr.ndim >= 1 \
                and arr.shape[0] == n and arr.dtype.kind in "biuf":
            out[key] = arr
    return out


def _check_thickness(target: Path, thickness, n: int) -> None:
    """The one rule HAIR and USD share: a scalar or ``(n,)`` of finite values >= 0 (before any file is written)."""
    arr = np.asarray(thickness.detach().cpu().numpy() if hasattr(thickness, "detach") else thickness)
    if arr.dtype.kind not in "iuf" or arr.shape not in ((), (n,)) or not np.isfinite(arr).all() or (arr < 0).any():
        raise ConfigError(f"cannot export {target}.*: thickness must be a scalar or ({n},) of finite values >= 0, "
                          f"got {thickness!r}")


def export_fibers(
    fibers: PaddedFibers,
    out_dir: str | Path,
    stem: str = "eyebrow",
    formats: str | Iterable[str] = "auto",
    thickness: float = DEFAULT_THICKNESS,
) -> dict[str, Path]:
    """Write ``fibers`` to ``<out_dir>/<stem>.<suffix>`` in each of ``formats``; return ``{format: path}``.

    Args:
        fibers: the fibers (a :class:`PaddedFibers`, or anything with ``points`` and ``counts``).
        out_dir: folder to write into (created if missing).
        stem: file name without suffix.
        formats: ``"auto"`` (:data:`AUTO_FORMATS`: usd only when ``pxr`` is installed), one name,
            a comma-separated string or a sequence of names from :data:`FORMATS` (``usda``: text USD).
        thickness: fiber diameter in world units for HAIR (header default) and USD (curve width): a
            scalar, or one per fiber ``(n,)``.

    The npz also stores each per-fiber entry of ``fibers.meta`` (a numeric or bool ``(n, ...)``
    array or tensor, e.g. the synthesis' ``stopped_nonfinite`` flags) under its own key.

    Raises:
        ConfigError: an unknown format (the message lists the valid ones), usd / usda asked for without
            ``pxr``, a bad stem, a bad thickness, or invalid fibers; checked before any file is written.
    """
    chosen = resolve_formats(formats)
    if not stem or Path(stem).name != stem:
        raise ConfigError(f"export stem must be a plain file name, got {stem!r}")
    out_dir = Path(out_dir)
    points, counts = fiber_arrays(out_dir / stem, fibers)
    _check_thickness(out_dir / stem, thickness, len(counts))
    writers = {
        "hair": lambda p: write_hair(p, points, counts, thickness=thickness),
        "ply": lambda p: write_ply(p, points, counts),
        "obj": lambda p: write_obj(p, points, counts),
        "npz": lambda p: write_npz(p, points, counts, **_per_fiber_meta(fibers, len(counts))),
        "usd": lambda p: write_usd(p, points, counts, width=thickness),
    }
    writers["usda"] = writers["usd"]  # write_usd picks binary or text from the suffix
    out_dir.mkdir(parents=True, exist_ok=True)
    return {name: writers[name](out_dir / f"{stem}{SUFFIXES[name]}") for name in chosen}
