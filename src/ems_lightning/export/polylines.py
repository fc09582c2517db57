"""Fibers as polylines in PLY (vertex + edge elements) and Wavefront OBJ (``v`` + ``l`` lines).

Both files hold the valid points of all fibers, fiber after fiber, root first, in the project's
world frame as they are: right-handed, +y up, +z out of the face, face width 2 (no axis or unit
conversion; in Blender's importers pick Up = Y, Forward = -Z to stand the brow upright).

* PLY: ``element vertex`` with float32 ``x y z`` and ``element edge`` with int32 ``vertex1
  vertex2`` (0-based), one edge per pair of consecutive points of a fiber, so no edge joins two
  fibers; binary little-endian by default, ASCII on request. Blender imports the edges as a
  wire mesh; ``trimesh.load`` returns a ``trimesh.path.Path3D`` whose ``Line`` entities follow them.
  A single-point fiber has no edge: its root is a loose vertex, so such a file has fewer ``Line``
  entities than fibers (the other formats keep every fiber).
* OBJ: one ``v x y z`` line per point, then one ``l i1 i2 ... ik`` polyline per fiber (1-based
  indices); a single-point fiber, which a line element cannot hold, is a ``p i`` point element.
  ``trimesh.load`` ignores ``l`` and ``p`` elements and returns a ``trimesh.PointCloud`` of the vertices.

Coordinates are written with 9 significant digits in ASCII, which round-trips float32 exactly.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..utils.atomic import atomic_path
from ._common import fiber_arrays, flat_points, offsets, segment_edges


def _description(counts: np.ndarray) -> str:
    return f"ems_lightning fibers: {len(counts)} polylines, root first; +y up, +z out of the face, face width 2"


def _ascii_rows(row_format: str, values: np.ndarray) -> str:
    """Format the rows of a 2-d array with one C-level ``%`` (no Python loop per row)."""
    return (row_format * len(values)) % tuple(values.ravel().tolist())


def write_ply(path: str | Path, fibers, counts=None, binary: bool = True) -> Path:
    """Write fibers as a PLY of vertices and edges atomically and return its path.

    Args:
        path: target file (``.ply``).
        fibers: a :class:`~ems_lightning.geometry.fibers.PaddedFibers` or an ``(n, T, 3)`` array.
        counts: ``(n,)`` valid points per fiber when ``fibers`` is an array (all ``T`` when omitted).
        binary: binary little-endian (default) or ASCII.
    """
    path = Path(path)
    points, counts = fiber_arrays(path, fibers, counts)
    verts = flat_points(points, counts)
    edges = segment_edges(counts).astype("<i4")
    header = "\n".join(
        [
            "ply",
            f"format {'binary_little_endian' if binary else 'ascii'} 1.0",
            f"comment {_description(counts)}",
            f"element vertex {len(verts)}",
            "property float x",
            "property float y",
            "property float z",
            f"element edge {len(edges)}",
            "property int vertex1",
            "property int vertex2",
            "end_header",
        ]
    ) + "\n"
    with atomic_path(path) as tmp, open(tmp, "wb") as fh:
        fh.write(header.encode("ascii"))
        if binary:
            fh.write(verts.astype("<f4").tobytes())
            fh.write(edges.tobytes())
        else:
            fh.write(_ascii_rows("%.9g %.9g %.9g\n", verts).encode("ascii"))
            fh.write(_ascii_rows("%d %d\n", edges).encode("ascii"))
    return path


def write_obj(path: str | Path, fibers, counts=None) -> Path:
    """Write fibers as an OBJ of ``v`` points and one ``l`` polyline per fiber atomically; return its path.

    Args:
        path: target file (``.obj``).
        fibers: a :class:`~ems_lightning.geometry.fibers.PaddedFibers` or an ``(n, T, 3)`` array.
        counts: ``(n,)`` valid points per fiber when ``fibers`` is an array (all ``T`` when omitted).
    """
    path = Path(path)
    points, counts = fiber_arrays(path, fibers, counts)
    verts = flat_points(points, counts)
    total = len(verts)
    # one "%d" per point: the fiber's root opens its element ("l " or "p "), its tip ends the line
    first = np.zeros(total, dtype=bool)
    last = np.zeros(total, dtype=bool)
    first[offsets(counts)] = True
    last[offsets(counts) + counts - 1] = True
    single = np.repeat(counts == 1, counts)
    opener = np.where(first, np.where(single, "p ", "l "), "")
    closer = np.where(last, "\n", " ")
    index_format = "".join(np.char.add(np.char.add(opener, "%d"), closer).tolist())
    text = (
        f"# {_description(counts)}\n"
        + _ascii_rows("v %.9g %.9g %.9g\n", verts)
        + index_format % tuple(range(1, total + 1))
    )
    with atomic_path(path) as tmp:
        tmp.write_text(text, encoding="ascii")
    return path
