"""2D → 3D root lifting by nearest projected brow-surface sample (the paper's root lifting).

"We first sample dense 3D points on the brow bone surface region of the face mesh and
project them onto the image. For each extracted 2D root, we find its nearest projected
2D sampling point and take the corresponding 3D sampling point as the 3D root."

:class:`RootLifter` draws the dense samples once per head. Per view it keeps only the
samples the camera can see, projects them, and answers nearest-neighbour queries with a
2D KD-tree over their pixels. A sample is seen when

* it **faces** the camera: its outward normal points toward the camera centre,
  ``n · (camera.center − p) > 0`` (the rule :func:`ems_lightning.data.render.project_roots`
  applies to roots), it projects in front of the camera and into the image (± ``margin_px``);
* it is **not hidden by the head itself**, decided by a z-buffer of the projected samples
  themselves (:func:`zbuffer_keep`, vectorised: sort by cell, then depth). Samples are
  rounded to square cells of ``cell_px`` pixels. A sample's *front* sample is the nearest
  one in its cell and the 8 cells around it (``radius=1``). The sample is kept when its
  depth is within ``depth_tolerance`` of the front one's (default 0.01 world units ≈ 2
  sample spacings at 50k samples, ≈ 1/5 of the brow ridge's relief), **or** when it lies
  no more than the tolerance behind the front sample's tangent plane. Skin hidden behind
  the front sample lies inside that plane and is dropped.

Why the two additions to "keep, per pixel, the samples within a depth tolerance of the
nearest": measured on the procedural head at the dataset's 384×160 and on two parallel
plates (a hidden patch of ~5,600 samples):

* The **plane test** keeps skin seen at an angle, whose depth spreads over
  ``cell size × tan(view angle)`` inside one cell. With a depth-only test, 1 px cells
  dropped ~12 % of the visible samples (at the sides of the brows) and about tripled the
  number of roots lifted more than 0.01 off.
* The **3×3 neighbourhood** exists because a z-buffer of points only covers cells where
  the occluding surface left a sample. At 50k samples and 384×160 the samples are ~1 px
  apart on screen, so ~40 % of 1 px cells hold none, and a hidden sample alone in such a
  cell survives. Of the 5,572 hidden plate samples, a literal per-pixel z-buffer kept
  3,059 at 384×160 and 5,344 at 1536×640. This one keeps 11 and 4, all within 2 px of
  the front plate's edge, and drops < 1 % of the visible ones (330 / 285, along that edge).

The default ``cell_px=None`` sets the cell to ``max(1, projected sample spacing)``
(≈ 1 px at 384×160, ≈ 4 px at 1536×640), so the neighbourhood holds ~9 samples whatever
the image size. Known limits:

* Visible samples within ~2 cells of an occluding step edge, or at grazing angles
  (cos < 0.06 measured), may be dropped.
* Samples hidden by less than the tolerance (right behind a silhouette) survive.
* Occluders outside the brow region (the nose, hair) are unknown. In the paper's
  near-frontal views nothing else covers the brows.

Accuracy is set by the sample spacing ``s = sqrt(region area / M)`` (0.0056 world units
for the procedural head at 50k): the nearest projected sample is typically ~s/2 away, in
3D, along the skin, and up to ``1/cos(view angle)`` times more along the foreshortened
direction. ``lift(..., refine=True)`` (not in the paper) intersects the root's viewing ray
with the chosen sample's tangent plane instead, which is exact to O(s² · curvature).
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from ..geometry.camera import Camera, project
from ..geometry.head import Head


def zbuffer_keep(
    uv: np.ndarray,
    depth: np.ndarray,
    cell_px: float = 1.0,
    tolerance: float = 0.01,
    points: np.ndarray | None = None,
    normals: np.ndarray | None = None,
    radius: int = 0,
) -> np.ndarray:
    """Mask (N,) of the points a z-buffer of the points themselves keeps as visible.

    Points are binned into square cells, ``round(uv / cell_px)``. The *front* point of a
    cell is the nearest one (smallest depth) in it and the cells up to ``radius`` cells
    around it (``radius=1``: its 3×3 block, so that a cell the occluder left without a
    sample is still covered by its neighbours). A point is kept when its depth is within
    ``tolerance`` of its cell's front point, or — with ``points`` and ``normals`` — when it
    lies no more than ``tolerance`` behind the front point's tangent plane,
    ``(p − p₀) · n₀ ≥ −tolerance`` (obliquely seen skin spreads in depth across a cell but
    stays on that plane; skin hidden behind it lies inside).

    Args:
        uv: (N, 2) pixel positions.
        depth: (N,) depths along the optical axis (smaller = nearer), in world units.
        cell_px: cell side in pixels.
        tolerance: margin in world units.
        points, normals: optional (N, 3) positions and unit outward normals.
        radius: neighbourhood of the front point, in cells.
    """
    n = len(uv)
    if n == 0:
        return np.zeros(0, dtype=bool)
    r = int(radius)
    cell = np.rint(np.asarray(uv, dtype=np.float64) / cell_px).astype(np.int64)
    cell -= cell.min(0) - r  # an empty border of r cells, so np.roll below wraps in only empty cells
    rows, cols = int(cell[:, 1].max()) + 1 + r, int(cell[:, 0].max()) + 1 + r
    key = cell[:, 1] * cols + cell[:, 0]
    order = np.lexsort((depth, key))
    key_sorted = key[order]
    first = np.ones(n, dtype=bool)
    first[1:] = key_sorted[1:] != key_sorted[:-1]
    cell_depth = np.full(rows * cols, np.inf)
    cell_front = np.full(rows * cols, -1, dtype=np.int64)
    cell_depth[key_sorted[first]] = depth[order[first]]
    cell_front[key_sorted[first]] = order[first]
    cell_depth, cell_front = cell_depth.reshape(rows, cols), cell_front.reshape(rows, cols)
    best_depth, best_front = cell_depth.copy(), cell_front.copy()
    for dy in range(-r, r + 1):
        for dx in range(-r, r + 1):
            if dy == 0 and dx == 0:
                continue
            shifted = np.roll(cell_depth, (-dy, -dx), axis=(0, 1))
            better = shifted < best_depth
            best_depth = np.where(better, shifted, best_depth)
            best_front = np.where(better, np.roll(cell_front, (-dy, -dx), axis=(0, 1)), best_front)
    front = best_front.reshape(-1)[key]
    keep = depth <= best_depth.reshape(-1)[key] + tolerance
    if points is not None and normals is not None:
        keep |= ((points - points[front]) * normals[front]).sum(1) >= -tolerance
    return keep


def pixels_per_unit(camera: Camera, point: np.ndarray, delta: float = 1e-3) -> float:
    """Linear image scale (pixels per world unit) of a small patch at ``point`` facing the camera."""
    point = np.asarray(point, dtype=np.float64)
    ray = camera.center - point
    ray /= np.linalg.norm(ray)
    helper = np.array([1.0, 0.0, 0.0]) if abs(ray[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    e1 = np.cross(ray, helper)
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(ray, e1)
    uv, _ = project(np.stack([point, point + delta * e1, point + delta * e2]), camera.P)
    d1, d2 = uv[1] - uv[0], uv[2] - uv[0]
    return float(np.sqrt(abs(d1[0] * d2[1] - d1[1] * d2[0])) / delta)


class RootLifter:
    """Lift 2D roots to the 3D brow surface through dense, seeded brow-region samples.

    Args:
        head: the head (see :class:`ems_lightning.geometry.head.Head`).
        num_samples: dense samples drawn once by ``head.sample_brow_region(num_samples, seed)``.
        seed: their seed (same head + seed → same samples → same lifts).
        depth_tolerance: z-buffer depth margin in world units (see the module docstring).
        cell_px: z-buffer cell side in pixels; ``None`` = ``max(1, projected sample spacing)``.
        margin_px: samples projecting further than this outside the image are ignored.
        radius: the z-buffer's neighbourhood in cells (1 = 3×3; 0 = per cell only).

    Attributes:
        points: (M, 3) samples; ``normals``: (M, 3) unit outward normals.
        spacing: mean sample spacing on the surface, ``sqrt(region area / M)`` (world units).
    """

    AUTO_CELL_SPACINGS = 1.0
    """``cell_px=None`` uses cells of this many projected sample spacings (at least 1 px)."""

    def __init__(
        self,
        head: Head,
        num_samples: int = 50_000,
        seed: int = 0,
        depth_tolerance: float = 0.01,
        cell_px: float | None = None,
        margin_px: float = 4.0,
        radius: int = 1,
    ) -> None:
        if int(num_samples) < 1:
            raise ValueError(f"num_samples must be >= 1, got {num_samples!r}")
        if depth_tolerance < 0:
            raise ValueError(f"depth_tolerance must be >= 0, got {depth_tolerance!r}")
        if cell_px is not None and cell_px <= 0:
            raise ValueError(f"cell_px must be > 0 or None, got {cell_px!r}")
        if int(radius) < 0:
            raise ValueError(f"radius must be >= 0, got {radius!r}")
        self.head = head
        self.num_samples, self.seed = int(num_samples), int(seed)
        self.depth_tolerance = float(depth_tolerance)
        self.cell_px = None if cell_px is None else float(cell_px)
        self.margin_px = float(margin_px)
        self.radius = int(radius)
        self.points, self.normals = head.sample_brow_region(self.num_samples, self.seed)
        area = float(head.mesh.area_faces[head.brow_faces].sum())
        self.spacing = float(np.sqrt(area / self.num_samples))
        self._centroid = self.points.mean(0)
        self._cache_key: tuple | None = None
        self._cache: tuple[np.ndarray, np.ndarray, cKDTree | None] | None = None

    # ------------------------------------------------------------------ views
    def cell_size(self, camera: Camera) -> float:
        """The z-buffer cell side (pixels) used for ``camera``."""
        if self.cell_px is not None:
            return self.cell_px
        return max(1.0, self.AUTO_CELL_SPACINGS * self.spacing * pixels_per_unit(camera, self._centroid))

    def forget_view(self) -> None:
        """Drop the cached last view, so the next lift recomputes its visibility (benchmarks time it)."""
        self._cache_key = self._cache = None

    def _view(self, camera: Camera) -> tuple[np.ndarray, np.ndarray, cKDTree | None]:
        """Indices of the samples ``camera`` sees, their pixels and a KD-tree on them (last view cached)."""
        key = (camera.P.tobytes(), camera.width, camera.height)
        if self._cache_key == key and self._cache is not None:
            return self._cache
        uv, depth = project(self.points, camera.P)
        depth = depth / np.linalg.norm(camera.P[2, :3])  # world units whatever the scale of P
        facing = ((camera.center[None] - self.points) * self.normals).sum(1) > 0
        m = self.margin_px
        inside = (
            (depth > 0)
            & (uv[:, 0] >= -0.5 - m)
            & (uv[:, 0] <= camera.width - 0.5 + m)
            & (uv[:, 1] >= -0.5 - m)
            & (uv[:, 1] <= camera.height - 0.5 + m)
        )
        cand = np.nonzero(facing & inside)[0]
        keep = zbuffer_keep(
            uv[cand],
            depth[cand],
            self.cell_size(camera),
            self.depth_tolerance,
            self.points[cand],
            self.normals[cand],
            radius=self.radius,
        )
        idx = cand[keep]
        # an unbalanced, non-compact tree builds ~2.5x faster here and answers the same exact queries
        tree = cKDTree(uv[idx], balanced_tree=False, compact_nodes=False) if len(idx) else None
        view = (idx, uv[idx], tree)
        self._cache_key, self._cache = key, view
        return view

    def visible_samples(self, camera: Camera) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The samples ``camera`` sees: ``points (K, 3)``, ``normals (K, 3)``, pixels ``uv (K, 2)``."""
        idx, uv, _ = self._view(camera)
        return self.points[idx], self.normals[idx], uv.copy()

    # ------------------------------------------------------------------ lift
    def lift(
        self, roots_uv: np.ndarray, camera: Camera, return_normals: bool = False, refine: bool = False
    ) -> tuple[np.ndarray, np.ndarray] | tuple[np.ndarray, np.ndarray, np.ndarray]:
        """3D roots for 2D roots: the visible sample whose projection is nearest each root.

        Args:
            roots_uv: (n, 2) pixel positions (u right, v down; pixel centres on integers).
            camera: the view the roots were found in.
            return_normals: also return the chosen samples' normals.
            refine: instead of the sample itself, return where the root's viewing ray meets
                the sample's tangent plane (kept only within 3 sample spacings of the sample;
                not in the paper).

        Returns:
            ``points (n, 3)`` and ``distance_px (n,)`` (pixel distance from each root to the
            chosen sample's projection), plus ``normals (n, 3)`` with ``return_normals``.
            Empty input gives empty arrays; if the camera sees no sample at all, points and
            normals are NaN and distances ``inf``.

        Example:
            >>> from ems_lightning.geometry.head import procedural_head
            >>> lifter = RootLifter(procedural_head(), num_samples=20_000)
            >>> cam = Camera.from_look_at([0, 0.35, 4.95], [0, 0.35, 0.95], 731.4, 384, 160)
            >>> points, dist = lifter.lift(np.array([[191.5, 79.5]]), cam)
            >>> points.shape, bool(dist[0] < 2.0)
            ((1, 3), True)
        """
        roots_uv = np.asarray(roots_uv, dtype=np.float64)
        if roots_uv.size == 0:
            roots_uv = roots_uv.reshape(0, 2)
        if roots_uv.ndim != 2 or roots_uv.shape[1] != 2:
            raise ValueError(f"roots_uv must be (n, 2), got shape {roots_uv.shape}")
        n = len(roots_uv)
        tree = None if n == 0 else self._view(camera)[2]
        if tree is None:
            points = np.full((n, 3), np.nan)
            out = (points, np.full(n, np.inf))
            return (*out, points.copy()) if return_normals else out
        idx = self._cache[0]
        dist, nn = tree.query(roots_uv, k=1)
        chosen = idx[nn]
        points, normals = self.points[chosen], self.normals[chosen]
        if refine:
            points = self._refine(points, normals, roots_uv, camera)
        out = (points, np.asarray(dist, dtype=np.float64))
        return (*out, normals) if return_normals else out

    def _refine(self, points: np.ndarray, normals: np.ndarray, roots_uv: np.ndarray, camera: Camera) -> np.ndarray:
        """Intersect each root's viewing ray with its sample's tangent plane (kept within 3 spacings)."""
        rays = np.linalg.solve(camera.P[:, :3], np.concatenate([roots_uv, np.ones((len(roots_uv), 1))], 1).T).T
        centre = camera.center
        denom = (rays * normals).sum(1)
        ok = np.abs(denom) > 1e-12
        t = ((points - centre) * normals).sum(1) / np.where(ok, denom, 1.0)
        hit = centre + t[:, None] * rays
        ok &= np.linalg.norm(hit - points, axis=1) <= 3.0 * self.spacing
        return np.where(ok[:, None], hit, points)
