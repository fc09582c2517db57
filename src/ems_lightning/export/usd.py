"""Fibers as an OpenUSD ``BasisCurves`` prim (linear curves), written with ``pxr`` from the optional ``usd-core``.

The stage has a default prim ``/Eyebrow`` (an Xform) holding ``/Eyebrow/fibers``: a
``UsdGeom.BasisCurves`` of type ``linear`` with ``curveVertexCounts`` (points per fiber),
``points`` (float32, fiber after fiber, root first), ``widths`` (diameters; ``constant``
interpolation for one width, ``uniform`` for one per fiber) and ``extent``. Linear curves need at
least two vertices, so a single-point fiber is written as a zero-length curve of its root twice.
The stage's up axis is Y: points are in the project's world frame as they are (right-handed, +y up,
+z out of the face, face width 2). ``metersPerUnit`` is :data:`METERS_PER_UNIT` (0.07: the nominal 14 cm face
width over 2 units), so DCC tools import the eyebrow at life size instead of USD's default centimetres.
The file format follows the suffix: ``.usd`` / ``.usdc`` binary crate, ``.usda`` text.
"""

from __future__ import annotations

import importlib.util
from pathlib import Path

import numpy as np

from ..errors import ConfigError
from ..utils.atomic import atomic_path
from ._common import DEFAULT_THICKNESS, fiber_arrays, flat_points

SUFFIXES = (".usd", ".usda", ".usdc")
METERS_PER_UNIT = 0.07
"""Metres per world unit written to the stage: a face width of 2 units is taken as 14 cm."""
INSTALL_HINT = "install the 'usd' extra (pip install 'ems_lightning[usd]')"


def usd_available() -> bool:
    """True when ``pxr`` (the ``usd-core`` package) can be imported."""
    return importlib.util.find_spec("pxr") is not None


def write_usd(path: str | Path, fibers, counts=None, width=DEFAULT_THICKNESS) -> Path:
    """Write fibers as linear BasisCurves to a USD file atomically and return its path.

    Args:
        path: target file, ``.usd``, ``.usdc`` or ``.usda``.
        fibers: a :class:`~ems_lightning.geometry.fibers.PaddedFibers` or an ``(n, T, 3)`` array.
        counts: ``(n,)`` valid points per fiber when ``fibers`` is an array (all ``T`` when omitted).
        width: curve diameter in world units, a scalar or one per fiber ``(n,)``.

    Raises:
        ConfigError: ``pxr`` is missing (install the ``usd`` extra), a bad suffix, width or fibers.
    """
    path = Path(path)
    try:
        from pxr import Usd, UsdGeom, Vt
    except ImportError:
        raise ConfigError(f"cannot write {path}: the USD exporter needs pxr; {INSTALL_HINT}") from None
    if path.suffix.lower() not in SUFFIXES:
        raise ConfigError(f"cannot write {path}: a USD file must end in {', '.join(SUFFIXES)}")
    points, counts = fiber_arrays(path, fibers, counts)
    widths = np.asarray(width.detach().cpu().numpy() if hasattr(width, "detach") else width, dtype=np.float32)
    if widths.shape not in ((), (len(counts),)) or not np.isfinite(widths).all() or (widths < 0).any():
        raise ConfigError(f"cannot write {path}: width must be a scalar or ({len(counts)},) of finite values >= 0")
    # a single-point fiber repeats its root: linear curves need >= 2 vertices
    curve_counts = np.maximum(counts, 2)
    padded = np.concatenate([points, points[:, :1]], axis=1)
    padded[counts == 1, 1] = padded[counts == 1, 0]
    flat = flat_points(padded, curve_counts)

    stage = Usd.Stage.CreateInMemory()
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.y)
    UsdGeom.SetStageMetersPerUnit(stage, METERS_PER_UNIT)
    root = UsdGeom.Xform.Define(stage, "/Eyebrow")
    stage.SetDefaultPrim(root.GetPrim())
    curves = UsdGeom.BasisCurves.Define(stage, "/Eyebrow/fibers")
    curves.CreateTypeAttr(UsdGeom.Tokens.linear)
    curves.CreateCurveVertexCountsAttr(Vt.IntArray.FromNumpy(curve_counts.astype(np.int32)))
    curves.CreatePointsAttr(Vt.Vec3fArray.FromNumpy(flat))
    curves.CreateWidthsAttr(Vt.FloatArray.FromNumpy(widths.reshape(-1)))
    curves.SetWidthsInterpolation(UsdGeom.Tokens.constant if widths.ndim == 0 else UsdGeom.Tokens.uniform)
    if len(flat):
        curves.CreateExtentAttr(UsdGeom.Boundable.ComputeExtentFromPlugins(curves, Usd.TimeCode.Default()))
    with atomic_path(path) as tmp:
        if not stage.GetRootLayer().Export(str(tmp)):
            raise ConfigError(f"cannot write {path}: USD export failed")
    return path
