"""PNG renders of a reconstruction beside its ground truth, from three viewpoints.

Fibers are drawn as anti-aliased polylines (OpenCV) on a white canvas, coloured by arc length (light =
short, dark = the longest fiber; a comparison sheet shares one scale between its columns). Viewpoints
look at the brow centre from the front and from 35° to either side (azimuth about the world y axis,
radius 4, focal scaled to the canvas), so a wrong depth shows in the side views. Each row:
reconstruction | ground truth; one row per viewpoint.

A comparison sheet aims at the ground truth's mean point with the fixed focal, so its scale is the same
from view to view. The three viewpoints of one reconstruction (``render_viewpoints``, ``reconstruct``'s
preview) aim at the centre of the fibers' bounding box and shrink the focal, for all three views alike,
just enough to keep every point on the canvas: a photo's fibers can be lopsided (one sparse brow, a
stray lock of hair beside the eyes), and the mean point would then push a brow off the canvas.
"""

from __future__ import annotations

import math
from pathlib import Path

import cv2
import numpy as np

from ..geometry.camera import Camera, project
from ..geometry.fibers import PaddedFibers, fiber_lengths
from ..utils.atomic import atomic_path

AZIMUTHS_DEG = (0.0, -35.0, 35.0)


FOCAL_PER_WIDTH = 2.2
"""The viewpoints' focal length in canvas widths (at radius 4 the canvas spans 1.8 world units)."""

FIT_MARGIN = 0.05
"""Share of the half-canvas kept free around the fibers when the framing shrinks the focal."""


def _cameras(target: np.ndarray, width: int, height: int, zoom: float = 1.0) -> list[Camera]:
    """The three viewpoints at radius 4 around ``target (3,)``, focal ``zoom × FOCAL_PER_WIDTH × width``."""
    cams = []
    for az in AZIMUTHS_DEG:
        a = math.radians(az)
        eye = target + 4.0 * np.array([math.sin(a), 0.0, math.cos(a)])
        cams.append(Camera.from_look_at(eye, target, zoom * FOCAL_PER_WIDTH * width, width, height))
    return cams


def _finite_points(fibers: PaddedFibers) -> np.ndarray:
    """``(m, 3)`` float64: the finite valid points of ``fibers``."""
    pts = fibers.points.detach().cpu().double().numpy()
    return pts[fibers.valid.cpu().numpy() & np.isfinite(pts).all(-1)]


def _centre(fibers: PaddedFibers) -> np.ndarray:
    """``(3,)`` mean of the finite valid points, the comparison's target (the origin when there are none)."""
    pts = _finite_points(fibers)
    return pts.mean(0) if len(pts) else np.zeros(3)


def _framed_cameras(fibers: PaddedFibers, width: int, height: int) -> list[Camera]:
    """The three viewpoints aimed at the centre of the finite valid points' bounding box, with one zoom
    ``<= 1`` for all three: the largest that keeps every point in front of a camera within the canvas,
    ``FIT_MARGIN`` of the half-canvas inside its edges (pixel offsets from the principal point scale with
    the focal). Points behind a camera are left to the drawing, which skips their fibers."""
    pts = _finite_points(fibers)
    if not len(pts):
        return _cameras(np.zeros(3), width, height)
    target = (pts.min(0) + pts.max(0)) / 2
    half = np.array([width, height], np.float64) / 2
    reach = 0.0  # the largest offset from the principal point, in half-canvases, at zoom 1
    for cam in _cameras(target, width, height):
        uv, depth = project(pts, cam.P)
        ahead = depth > 0
        if ahead.any():
            reach = max(reach, float(np.abs((uv[ahead] + 0.5 - half) / half).max()))
    zoom = min(1.0, (1.0 - FIT_MARGIN) / reach) if reach > 0 else 1.0
    return _cameras(target, width, height, zoom)


def _polylines(fibers: PaddedFibers, camera: Camera) -> tuple[list[np.ndarray], np.ndarray]:
    """The drawable fibers as OpenCV polylines (pixels × 4: 2 fractional bits) and their indices ``(k,)``.

    A fiber is drawable when it has ≥ 2 points, all finite and in front of the camera.
    """
    pts = fibers.points.detach().cpu().double().numpy()
    counts = fibers.counts.cpu().numpy()
    uv, depth = project(pts.reshape(-1, 3), camera.P)
    uv = uv.reshape(pts.shape[0], pts.shape[1], 2)
    valid = np.arange(pts.shape[1])[None] < counts[:, None]
    ok = np.isfinite(uv).all(-1) & (depth.reshape(pts.shape[:2]) > 0)
    keep = np.flatnonzero((counts >= 2) & (ok | ~valid).all(1))
    if not len(keep):
        return [], keep
    # the valid points of the kept fibers, root to tip and fiber after fiber, split back into fibers
    flat = np.round(uv[keep][valid[keep]] * 4).astype(np.int32)
    return np.split(flat, np.cumsum(counts[keep])[:-1]), keep


SHADES = 32
"""Shade levels of the length colouring (one ``cv2.polylines`` call per level)."""


def _arc_lengths(fibers: PaddedFibers) -> np.ndarray:
    """``(n,)`` polyline length of each fiber in world units (:func:`fiber_lengths`, in float64)."""
    return fiber_lengths(fibers.points.detach().cpu().double(), fibers.counts.cpu()).numpy()


def _longest(*sets: PaddedFibers) -> float:
    """The longest finite fiber of ``sets``: the length drawn darkest (1 when there is none)."""
    lengths = np.concatenate([_arc_lengths(f) for f in sets])
    lengths = lengths[np.isfinite(lengths)]
    return float(lengths.max()) if len(lengths) and lengths.max() > 0 else 1.0


def _draw(fibers: PaddedFibers, camera: Camera, longest: float) -> np.ndarray:
    """RGB ``(H, W, 3)``: the drawable fibers, shaded by arc length on the scale ``[0, longest]``."""
    img = np.full((camera.height, camera.width, 3), 255, np.uint8)
    lines, keep = _polylines(fibers, camera)
    if not len(lines):
        return img
    level = np.rint((SHADES - 1) * np.clip(_arc_lengths(fibers)[keep] / longest, 0.0, 1.0)).astype(np.int64)
    order = np.argsort(-level, kind="stable")  # long fibers first, short ones on top; fiber order within
    by_level = level[order]
    starts = np.flatnonzero(np.r_[True, by_level[1:] != by_level[:-1]])  # first fiber of each level
    for start, same in zip(starts, np.split(order, starts[1:]), strict=True):  # one call per level
        shade = int(200 - 170 * by_level[start] / (SHADES - 1))
        cv2.polylines(img, [lines[i] for i in same], False, (shade, shade // 2, 40), 1, cv2.LINE_AA, shift=2)
    return img


def render_viewpoints(fibers: PaddedFibers, width: int = 480, height: int = 200) -> np.ndarray:
    """RGB ``(3·height, width, 3)``: ``fibers`` from the three viewpoints (front, 35° to either side),
    framed to keep every fiber on the canvas (see the module docstring)."""
    longest = _longest(fibers)
    return np.concatenate([_draw(fibers, cam, longest) for cam in _framed_cameras(fibers, width, height)], 0)


def overlay_fibers(fibers: PaddedFibers, camera: Camera, image: np.ndarray) -> np.ndarray:
    """RGB ``(H, W, 3)``: ``fibers`` projected with ``camera`` over ``image`` (grey ``(H, W)`` in [0, 1])."""
    base = np.clip(np.rint(np.asarray(image, dtype=np.float64) * 255.0), 0, 255).astype(np.uint8)
    canvas = cv2.cvtColor(base, cv2.COLOR_GRAY2RGB) if base.ndim == 2 else base.copy()
    lines, _ = _polylines(fibers, camera)
    if lines:
        cv2.polylines(canvas, lines, False, (255, 80, 0), 1, cv2.LINE_AA, shift=2)
    return canvas


def render_comparison(
    pred: PaddedFibers, gt: PaddedFibers, out: str | Path, width: int = 480, height: int = 200
) -> np.ndarray:
    """Write (atomically) and return an RGB sheet ``(3·height, 2·width, 3)``: rows = viewpoints."""
    target, longest = _centre(gt), _longest(pred, gt)  # one length scale for both columns
    rows = []
    for cam in _cameras(target, width, height):
        rows.append(np.concatenate([_draw(pred, cam, longest), _draw(gt, cam, longest)], 1))
    sheet = np.concatenate(rows, 0)
    cv2.putText(sheet, "reconstruction", (6, 16), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (0, 0, 0), 1, cv2.LINE_AA)
    cv2.putText(sheet, "ground truth", (width + 6, 16), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (0, 0, 0), 1, cv2.LINE_AA)
    with atomic_path(Path(out)) as tmp:  # the temporary keeps the .png suffix
        if not cv2.imwrite(str(tmp), cv2.cvtColor(sheet, cv2.COLOR_RGB2BGR)):
            raise OSError(f"{out}: cannot write PNG")
    return sheet
