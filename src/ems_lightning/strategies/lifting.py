"""2D → 3D root lifting by nearest projected brow-surface sample (the paper's root lifting).

"We first sample dense 3D points on the brow bone surface region of the face mesh and
project them onto the image. For each extracted 2D root, we find its nearest projected
2D sampling point and take the corresponding 3D sampling point as the 3D root."

:class:`RootLifter` draws the dense samples once per head. Per view it keeps only the
samples the camera can see, projects them and answers nearest-neighbour queries with a
2D KD-tree over their pixels:

* **Facing**: the sample's outward normal points toward the camera,
  ``n · (camera.center − p) > 0`` (as :func:`ems_lightning.data.render.project_roots`
  decides the skin side of a root).
* **Not self-occluded**: a z-buffer of the projected samples themselves. Samples are
  rounded to z-buffer cells of ``cell_px`` pixels (1 = the image's pixels); per cell the
  nearest depth is found (sort by cell, then depth) and the samples within
  ``depth_tolerance`` of it are kept. The tolerance (default 0.01 world units, ~2 sample
  spacings at 50k samples and ~1/5 of the brow ridge's relief) must exceed the depth
  spread of the *visible* surface inside one cell — ``cell size × tan(view angle)``, so it
  keeps everything up to ~60° from the normal at 1 px = 0.0055 units — while a sample
  hidden behind the brow ridge lies further back. Samples hidden by less than the
  tolerance (right behind a silhouette) survive; lifting to them errs by < the tolerance
  in depth. Cells hold ~1 sample each at the dataset's 384×160 and 50k samples; at larger
  images (or fewer samples) a hidden sample can sit alone in its cell and survive, so
  ``cell_px=None`` picks the cell from the projected sample spacing
  (``max(1, 2 · spacing_px)``) instead.

The z-buffer does not know occluders outside the brow region (e.g. the nose); in the
paper's frontal-ish views nothing else covers the brows.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from ..geometry.camera import Camera, project
from ..geometry.head import Head


def zbuffer_keep(uv: np.ndarray, depth: np.ndarray, cell_px: float = 1.0, tolerance: float = 0.01) -> np.ndarray:
    """Mask (N,) of points within ``tolerance`` of the nearest depth of their z-buffer cell.

    Args:
        uv: (N, 2) pixel positions.
        depth: (N,) depths along the optical axis (smaller = nearer).
        cell_px: cell side in pixels; points are binned by ``round(uv / cell_px)``.
        tolerance: depth margin (world units) behind the nearest point that still counts as visible.
    """
    n = len(uv)
    if n == 0:
        return np.zeros(0, dtype=bool)
    cell = np.rint(uv / cell_px).astype(np.int64)
    cell -= cell.min(0)
    key = cell[:, 1] * (int(cell[:, 0].max()) + 1) + cell[:, 0]
    order = np.lexsort((depth, key))
    key_sorted = key[order]
    first = np.ones(n, dtype=bool)
    first[1:] = key_sorted[1:] != key_sorted[:-1]
    group = np.cumsum(first) - 1  # cell ordinal of each sorted point
    nearest = depth[order][first][group]
    keep = np.empty(n, dtype=bool)
    keep[order] = depth[order] <= nearest + tolerance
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
        cell_px: z-buffer cell side in pixels; ``None`` = ``max(1, 2 · projected sample spacing)``.
        margin_px: samples projecting further than this outside the image are ignored.

    Attributes:
        points: (M, 3) samples; ``normals``: (M, 3) unit outward normals.
        spacing: mean sample spacing on the surface, ``sqrt(region area / M)`` (world units).
    """

    def __init__(
        self,
        head: Head,
        num_samples: int = 50_000,
        seed: int = 0,
        depth_tolerance: float = 0.01,
        cell_px: float | None = 1.0,
        margin_px: float = 4.0,
    ) -> None:
        if int(num_samples) < 1:
            raise ValueError(f"num_samples must be >= 1, got {num_samples!r}")
        if depth_tolerance < 0:
            raise ValueError(f"depth_tolerance must be >= 0, got {depth_tolerance!r}")
        if cell_px is not None and cell_px <= 0:
            raise ValueError(f"cell_px must be > 0 or None, got {cell_px!r}")
        self.head = head
        self.num_samples, self.seed = int(num_samples), int(seed)
        self.depth_tolerance = float(depth_tolerance)
        self.cell_px = None if cell_px is None else float(cell_px)
        self.margin_px = float(margin_px)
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
        return max(1.0, 2.0 * self.spacing * pixels_per_unit(camera, self._centroid))

    def _visible_index(self, camera: Camera) -> tuple[np.ndarray, np.ndarray]:
        """Indices of the visible samples and their pixels, cached for the last camera."""
        key = (camera.P.tobytes(), camera.width, camera.height)
        if self._cache_key == key and self._cache is not None:
            return self._cache[0], self._cache[1]
        uv, depth = project(self.points, camera.P)
        facing = ((camera.center[None] - self.points) * self.normals).sum(1) > 0
        m = self.margin_px
        inside = (
            (depth > 0)
            & (uv[:, 0] >= -m - 0.5)
            & (uv[:, 0] <= camera.width - 0.5 + m)
            & (uv[:, 1] >= -m - 0.5)
            & (uv[:, 1] <= camera.height - 0.5 + m)
        )
        cand = np.nonzero(facing & inside)[0]
        keep = zbuffer_keep(uv[cand], depth[cand], self.cell_size(camera), self.depth_tolerance)
        idx = cand[keep]
        tree = cKDTree(uv[idx]) if len(idx) else None
        self._cache_key, self._cache = key, (idx, uv[idx], tree)
        return idx, uv[idx]

    def visible_samples(self, camera: Camera) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The samples ``camera`` sees: ``points (K, 3)``, ``normals (K, 3)``, pixels ``uv (K, 2)``."""
        idx, uv = self._visible_index(camera)
        return self.points[idx], self.normals[idx], uv.copy()

    # ------------------------------------------------------------------ lift
    def lift(
        self, roots_uv: np.ndarray, camera: Camera, return_normals: bool = False
    ) -> tuple[np.ndarray, np.ndarray] | tuple[np.ndarray, np.ndarray, np.ndarray]:
        """3D roots for 2D roots: the visible sample whose projection is nearest each root.

        Args:
            roots_uv: (n, 2) pixel positions (u right, v down; pixel centres on integers).
            camera: the view the roots were found in.
            return_normals: also return the samples' normals.

        Returns:
            ``points (n, 3)`` and ``distance_px (n,)`` (pixel distance from each root to the
            chosen sample's projection), plus ``normals (n, 3)`` with ``return_normals``.
            Empty input gives empty arrays; if the camera sees no sample at all, points and
            normals are NaN and distances ``inf``.
        """
        roots_uv = np.asarray(roots_uv, dtype=np.float64)
        if roots_uv.size == 0:
            roots_uv = roots_uv.reshape(0, 2)
        if roots_uv.ndim != 2 or roots_uv.shape[1] != 2:
            raise ValueError(f"roots_uv must be (n, 2), got shape {roots_uv.shape}")
        n = len(roots_uv)
        idx, _ = self._visible_index(camera)
        tree = self._cache[2] if self._cache is not None else None
        if n == 0 or tree is None:
            points = np.full((n, 3), np.nan)
            out = (points, np.full(n, np.inf))
            return (*out, points.copy()) if return_normals else out
        dist, nn = tree.query(roots_uv, k=1)
        chosen = idx[nn]
        out = (self.points[chosen], np.asarray(dist, dtype=np.float64))
        return (*out, self.normals[chosen]) if return_normals else out
