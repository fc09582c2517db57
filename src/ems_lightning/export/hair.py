"""Cem Yuksel's HAIR file format (http://www.cemyuksel.com/research/hairmodels/): writer and reader.

Layout, all little-endian:

* a 128-byte header: ``b"HAIR"``; uint32 hair (strand) count; uint32 total point count; uint32
  bit flags (bit 0 segments array, bit 1 points array, bit 2 thickness array, bit 3 transparency
  array, bit 4 colour array; bits 5-31 must be 0); uint32 default segments; float32 default
  thickness; float32 default transparency; 3 float32 default colour; an 88-byte ASCII info string;
* then, in this order, the arrays whose bits are set: segments (uint16 per strand, points - 1),
  points (float32 xyz per point), thickness (float32 per point), transparency (float32 per point),
  colour (float32 rgb per point). An attribute without its array takes the header default for
  every point; without a segments array every strand has ``default segments`` segments.

This writer always writes the segments and points arrays; a fiber with a single valid point is a
legal 0-segment strand. Points are the fibers' valid points, root first, in the project's world
frame as they are: right-handed, +y up, +z out of the face, face width 2 (Yuksel's sample models
are z-up, so a viewer made for them may show the brow lying on its back). Thickness is a diameter
in the same world units.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..errors import ConfigError, DataError
from ..utils.atomic import atomic_path
from ._common import DEFAULT_THICKNESS, fiber_arrays, flat_points, pad_flat, per_point

MAGIC = b"HAIR"
HEADER_SIZE = 128
INFO_SIZE = 88
SEGMENTS_BIT, POINTS_BIT, THICKNESS_BIT, TRANSPARENCY_BIT, COLOR_BIT = 1, 2, 4, 8, 16
DEFAULT_COLOR = (0.17, 0.11, 0.07)
"""Dark brown, the header colour when none is given."""

HEADER_DTYPE = np.dtype(
    [
        ("magic", "S4"),
        ("hair_count", "<u4"),
        ("point_count", "<u4"),
        ("flags", "<u4"),
        ("default_segments", "<u4"),
        ("default_thickness", "<f4"),
        ("default_transparency", "<f4"),
        ("default_color", "<f4", (3,)),
        ("info", "S88"),
    ]
)
assert HEADER_DTYPE.itemsize == HEADER_SIZE


def write_hair(
    path: str | Path,
    fibers,
    counts=None,
    thickness=None,
    color=None,
    info: str = "ems_lightning",
    transparency=None,
) -> Path:
    """Write fibers to a HAIR file atomically and return its path.

    Args:
        path: target file (``.hair``).
        fibers: a :class:`~ems_lightning.geometry.fibers.PaddedFibers` or an ``(n, T, 3)`` array.
        counts: ``(n,)`` valid points per fiber when ``fibers`` is an array (all ``T`` when omitted).
        thickness: None (header default :data:`DEFAULT_THICKNESS`), a scalar (header default, no
            array), a per-fiber ``(n,)`` or per-point ``(n, T)`` array (written as the thickness array).
        color: None (header default :data:`DEFAULT_COLOR`), an rgb ``(3,)`` (header default), or a
            per-fiber ``(n, 3)`` / per-point ``(n, T, 3)`` array (written as the colour array).
        info: ASCII text of at most 88 bytes for the header's info field.
        transparency: like ``thickness`` (header default 0).
    """
    path = Path(path)
    points, counts = fiber_arrays(path, fibers, counts)
    if len(counts) and counts.max() - 1 > np.iinfo(np.uint16).max:
        raise ConfigError(f"cannot write {path}: HAIR strands have at most 65535 segments, got {counts.max() - 1}")
    try:
        info_bytes = info.encode("ascii")
    except UnicodeEncodeError:
        raise ConfigError(f"cannot write {path}: info must be ASCII, got {info!r}") from None
    if len(info_bytes) > INFO_SIZE:
        raise ConfigError(f"cannot write {path}: info is {len(info_bytes)} bytes, the HAIR header holds {INFO_SIZE}")
    thick, d_thick = per_point(path, "thickness", thickness, points, counts, 1)
    alpha, d_alpha = per_point(path, "transparency", transparency, points, counts, 1)
    rgb, d_rgb = per_point(path, "color", color, points, counts, 3)

    segments = (counts - 1).astype("<u2")
    flags = SEGMENTS_BIT | POINTS_BIT
    arrays = [segments, flat_points(points, counts).astype("<f4")]
    for arr, bit in ((thick, THICKNESS_BIT), (alpha, TRANSPARENCY_BIT), (rgb, COLOR_BIT)):
        if arr is not None:
            flags |= bit
            arrays.append(arr.astype("<f4"))
    header = np.zeros((), dtype=HEADER_DTYPE)
    header["magic"] = MAGIC
    header["hair_count"] = len(counts)
    header["point_count"] = int(counts.sum())
    header["flags"] = flags
    header["default_segments"] = int(segments.max()) if len(segments) else 0
    header["default_thickness"] = DEFAULT_THICKNESS if d_thick is None else d_thick
    header["default_transparency"] = 0.0 if d_alpha is None else d_alpha
    header["default_color"] = DEFAULT_COLOR if d_rgb is None else d_rgb
    header["info"] = info_bytes
    with atomic_path(path) as tmp, open(tmp, "wb") as fh:
        fh.write(header.tobytes())
        _write_arrays(fh, arrays)
    return path


def _write_arrays(fh, arrays) -> None:
    for arr in arrays:
        fh.write(np.ascontiguousarray(arr).tobytes())


def read_hair(path: str | Path) -> tuple[np.ndarray, np.ndarray, dict]:
    """Read a HAIR file.

    Returns:
        ``points (n, T, 3)`` float32 zero-padded to the longest strand (``T >= 1``), ``counts (n,)``
        int64 points per strand, and ``extras``: ``info`` (str), ``flags`` (int), ``default_segments``
        (int), and ``thickness`` / ``transparency`` (``(n, T)`` float32 when the file has the array,
        else the header's float) and ``color`` (``(n, T, 3)`` float32, else the header's ``(3,)``).

    Raises:
        DataError: naming the file when it is missing, not a HAIR file, or its sizes are inconsistent.
    """
    path = Path(path)
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise DataError(f"cannot read HAIR file {path}: {exc.strerror or exc}") from None
    if len(data) < HEADER_SIZE:
        raise DataError(f"{path} is not a HAIR file: {len(data)} bytes, shorter than the {HEADER_SIZE}-byte header")
    head = np.frombuffer(data, dtype=HEADER_DTYPE, count=1)[0]
    if bytes(head["magic"]) != MAGIC:
        raise DataError(f"{path} is not a HAIR file: magic {data[:4]!r}, expected {MAGIC!r}")
    n, total, flags = int(head["hair_count"]), int(head["point_count"]), int(head["flags"])
    if flags >> 5:
        raise DataError(f"{path} is not a valid HAIR file: reserved flag bits set (flags={flags:#x})")
    if not flags & POINTS_BIT:
        raise DataError(f"{path} has no points array (flags={flags:#x})")
    has_seg = bool(flags & SEGMENTS_BIT)
    per_pt = 12 + 4 * bool(flags & THICKNESS_BIT) + 4 * bool(flags & TRANSPARENCY_BIT) + 12 * bool(flags & COLOR_BIT)
    expected = HEADER_SIZE + 2 * n * has_seg + per_pt * total
    if len(data) != expected:
        what = "truncated" if len(data) < expected else "has trailing bytes"
        raise DataError(
            f"{path} is {what}: {len(data)} bytes, but {n} strands and {total} points with flags {flags:#x} "
            f"need {expected}"
        )
    offset = HEADER_SIZE

    def take(dtype, count: int) -> np.ndarray:
        nonlocal offset
        arr = np.frombuffer(data, dtype=dtype, count=count, offset=offset)
        offset += arr.nbytes
        return arr

    if has_seg:
        counts = take("<u2", n).astype(np.int64) + 1
    else:  # every strand has default_segments + 1 points: check the sum before allocating n of them
        per_strand = int(head["default_segments"]) + 1
        if n * per_strand != total:
            raise DataError(f"{path} is inconsistent: its {n} strands of {per_strand} points hold {n * per_strand} "
                            f"points, the header says {total}")
        counts = np.full(n, per_strand, dtype=np.int64)
    if int(counts.sum()) != total:
        raise DataError(f"{path} is inconsistent: its strands hold {int(counts.sum())} points, the header says {total}")
    flat = take("<f4", 3 * total).reshape(total, 3)
    if not np.isfinite(flat).all():
        raise DataError(f"{path} contains non-finite point coordinates")
    extras: dict = {
        "info": bytes(head["info"]).split(b"\0")[0].decode("ascii", errors="replace"),
        "flags": flags,
        "default_segments": int(head["default_segments"]),
        "thickness": float(head["default_thickness"]),
        "transparency": float(head["default_transparency"]),
        "color": np.array(head["default_color"], dtype=np.float32),
    }
    if flags & THICKNESS_BIT:
        extras["thickness"] = pad_flat(take("<f4", total).astype(np.float32), counts)
    if flags & TRANSPARENCY_BIT:
        extras["transparency"] = pad_flat(take("<f4", total).astype(np.float32), counts)
    if flags & COLOR_BIT:
        extras["color"] = pad_flat(take("<f4", 3 * total).reshape(total, 3).astype(np.float32), counts)
    return pad_flat(flat.astype(np.float32), counts), counts, extras
