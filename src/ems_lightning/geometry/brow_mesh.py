"""Eyebrow meshes from fibers: the surface-from-particles implicit function of Zhu & Bridson 2005.

The EMS paper (§6.2, §6.3) converts fiber-level eyebrows to meshes "via the method in Zhu & Bridson 2005
(Animating sand as a fluid)" for the IoU metric and for the "cut by ground-truth mesh" ender. That method
defines, for particles ``x_i`` with radii ``r_i``::

    φ(x) = ‖x − x̄(x)‖ − r̄(x),    x̄ = Σ w_i x_i / Σ w_i,    r̄ = Σ w_i r_i / Σ w_i,
    w_i = k(‖x − x_i‖ / R),        k(s) = max(0, 1 − s²)³,

and the surface is ``φ = 0`` (inside ``φ < 0``). For one isolated particle it is the sphere of radius ``r_i``;
for a line of particles a tube of radius ``r``; for a sheet of fibers a slab of half-thickness ``r`` — gaps
between fibers narrower than about ``R`` are bridged (``x̄`` falls between the fibers).

Our choices (the paper gives no parameters; all in world units, face width 2):

* Particles (:func:`fibers_to_particles`): every valid point of every fiber plus points inserted on each
  segment so that consecutive particles are at most ``particle_spacing`` apart (default
  ``grid_spacing / 2 = 0.002``: the tube radius and the grid are both resolved). A one-point fiber is a single
  particle. All particles share one radius ``particle_radius``.
* Defaults ``grid_spacing = 0.004``, ``kernel_radius = 0.01`` (2.5 × spacing, above the typical root spacing of
  ~0.006 so neighbouring fibers merge into one sheet), ``particle_radius = 0.004`` (one grid spacing: an isolated
  fiber is a tube 2 voxels across, a single particle still covers the grid point nearest to it, which is at most
  ``√3/2·h ≈ 0.0035`` away).
* Points with no particle within ``R`` (``Σ w_i = 0``) are outside: ``φ = +R`` there (:data:`far value <FAR>`;
  positive and about the largest ``φ`` reached inside the support, so marching cubes places vertices sensibly).
* Grid (:class:`VoxelGrid`): axis-aligned, grid points at integer multiples of the spacing (the origin is
  snapped to the lattice), so two eyebrows' grids are sub-grids of one lattice and their :meth:`VoxelGrid.union`
  samples both exactly where each own grid did. :func:`brow_mesh` uses the particles' bounding box plus a margin
  of ``R + 2h``, so the outer layer of the grid is always outside.
* Vectorised: candidate grid points are those within a (cube) dilation of the particles' nearest grid points;
  their particle neighbours within ``R`` come from :meth:`scipy.spatial.cKDTree.sparse_distance_matrix` in
  chunks, and the sums from :func:`numpy.bincount` — no Python loop over grid cells or particles.
* Mesh: :func:`skimage.measure.marching_cubes` at level 0 on ``φ`` padded by one voxel of ``+R``, so the
  surface is closed; faces are oriented outward (positive volume). The result is watertight.

Inputs: fibers as an object with ``points (n, T, 3)`` and ``counts (n,)`` (e.g.
:class:`~ems_lightning.geometry.fibers.PaddedFibers`), or a ``points`` array plus optional ``counts`` (all ``T``
points valid when omitted); numpy, torch or nested sequences. Everything runs in float64 numpy.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
import trimesh
from scipy import ndimage
from scipy.spatial import cKDTree

from ..utils.checks import positive_finite
from .fibers import as_fiber_arrays, to_numpy

__all__ = [
    "DEFAULT_GRID_SPACING",
    "DEFAULT_KERNEL_RADIUS",
    "DEFAULT_PARTICLE_RADIUS",
    "ParticleField",
    "VoxelGrid",
    "brow_mesh",
    "fibers_to_particles",
    "implicit_field",
    "mesh_from_field",
    "occupancy",
    "shared_grid",
]

DEFAULT_GRID_SPACING = 0.004
"""Voxel size ``h`` of the grid (world units)."""
DEFAULT_KERNEL_RADIUS = 0.01
"""Kernel support ``R`` (2.5 × the default spacing)."""
DEFAULT_PARTICLE_RADIUS = 0.004
"""Particle radius ``r`` (one default spacing)."""

_CHUNK_PAIRS = 4_000_000
"""Rough upper bound on (grid point, particle) pairs held at once by :meth:`ParticleField.phi`."""


# ------------------------------------------------------------------------------------------ particles
def fibers_to_particles(fibers: Any, spacing: float = DEFAULT_GRID_SPACING / 2, counts: Any = None) -> np.ndarray:
    """Dense particles along fibers: all valid points plus points on each segment, at most ``spacing`` apart.

    A segment of length ``L`` from ``p`` to ``q`` contributes ``p + (m/k)(q − p)`` for ``m = 0 … k−1`` with
    ``k = max(1, ceil(L / spacing))``; each fiber's tip is added once. A one-point fiber gives its one point.

    Args:
        fibers: ``points (n, T, 3)`` with ``counts (n,)`` (a :class:`PaddedFibers`-like object), or an array.
        spacing: the largest distance between consecutive particles (> 0, world units).
        counts: ``(n,)`` valid points per fiber when ``fibers`` is a bare array (default: all ``T``).

    Returns:
        ``(P, 3)`` float64 particles (``P = 0`` for no fibers).

    Raises:
        ValueError: bad fibers/counts or a non-positive ``spacing``.
    """
    pts, cnt = as_fiber_arrays(fibers, counts)
    h = positive_finite(spacing, "spacing")
    n, t, _ = pts.shape
    if n == 0:
        return np.zeros((0, 3))
    seg_valid = (np.arange(t - 1)[None, :] < (cnt - 1)[:, None]).reshape(-1)
    start = pts[:, :-1].reshape(-1, 3)[seg_valid]
    vec = (pts[:, 1:] - pts[:, :-1]).reshape(-1, 3)[seg_valid]
    k = np.maximum(1, np.ceil(np.linalg.norm(vec, axis=-1) / h)).astype(np.int64)
    seg = np.repeat(np.arange(len(k)), k)
    first = np.cumsum(k) - k
    frac = (np.arange(k.sum()) - first[seg]) / k[seg]
    inner = start[seg] + frac[:, None] * vec[seg]
    tips = pts[np.arange(n), cnt - 1]
    return np.concatenate([inner, tips], axis=0)


class ParticleField:
    """The Zhu–Bridson implicit function ``φ`` of a particle set, evaluated exactly at any points.

    Args:
        particles: ``(P, 3)`` particle centres (``P = 0``: ``φ = +R`` everywhere).
        particle_radius: ``r`` for all particles (float) or ``(P,)`` per-particle radii (> 0).
        kernel_radius: kernel support ``R`` (> 0); a point with no particle within ``R`` is outside, ``φ = +R``.
    """

    def __init__(self, particles: Any, particle_radius: Any = DEFAULT_PARTICLE_RADIUS,
                 kernel_radius: float = DEFAULT_KERNEL_RADIUS) -> None:
        p = np.asarray(to_numpy(particles), dtype=np.float64)
        if p.size == 0:
            p = p.reshape(0, 3)
        if p.ndim != 2 or p.shape[1] != 3:
            raise ValueError(f"particles must have shape (P, 3), got {tuple(p.shape)}")
        if not np.isfinite(p).all():
            raise ValueError("particles contains non-finite (NaN or inf) coordinates")
        r = np.asarray(to_numpy(particle_radius), dtype=np.float64)
        if r.ndim == 0:
            positive_finite(r, "particle_radius")
            r = np.full(len(p), float(r))
        elif r.shape != (len(p),) or not (np.isfinite(r).all() and (r > 0).all()):
            raise ValueError(f"particle_radius must be a positive number or ({len(p)},) positive radii")
        self.particles, self.radii = p, r
        self.kernel_radius = positive_finite(kernel_radius, "kernel_radius")
        self.far = self.kernel_radius
        self.tree = cKDTree(p) if len(p) else None

    def phi(self, points: Any) -> np.ndarray:
        """``(m,)`` float64 ``φ`` at ``points (m, 3)`` (``+R`` where no particle lies within ``R``)."""
        q = np.asarray(to_numpy(points), dtype=np.float64).reshape(-1, 3)
        out = np.full(len(q), self.far)
        if self.tree is None or len(q) == 0:
            return out
        R = self.kernel_radius
        # bound the pairs per chunk by the densest particle neighbourhood
        per_point = max(1, int(self.tree.query_ball_point(q[:: max(1, len(q) // 64)], R, return_length=True).max()))
        chunk = max(1024, _CHUNK_PAIRS // per_point)
        for s in range(0, len(q), chunk):
            qc = q[s : s + chunk]
            pairs = cKDTree(qc).sparse_distance_matrix(self.tree, R, output_type="ndarray")
            i, j, d = pairs["i"], pairs["j"], pairs["v"]
            w = (1.0 - (d / R) ** 2) ** 3
            keep = w > 0
            i, j, w = i[keep], j[keep], w[keep]
            wsum = np.bincount(i, w, minlength=len(qc))
            has = wsum > 0
            xbar = np.stack([np.bincount(i, w * self.particles[j, a], minlength=len(qc)) for a in range(3)], -1)
            rbar = np.bincount(i, w * self.radii[j], minlength=len(qc))
            xbar = xbar[has] / wsum[has, None]
            rbar = rbar[has] / wsum[has]
            out[s : s + chunk][has] = np.linalg.norm(qc[has] - xbar, axis=-1) - rbar
        return out

    def inside(self, points: Any) -> np.ndarray:
        """``(m,)`` bool, ``φ < 0``."""
        return self.phi(points) < 0


# ----------------------------------------------------------------------------------------------- grid
@dataclass(frozen=True)
class VoxelGrid:
    """An axis-aligned grid of ``shape = (nx, ny, nz)`` points ``origin + (i, j, k)·spacing``.

    Attributes:
        origin: ``(3,)`` world position of grid point ``(0, 0, 0)``.
        spacing: distance ``h`` between neighbouring grid points (> 0).
        shape: ``(nx, ny, nz)`` number of grid points per axis (each ≥ 1).
    """

    origin: tuple[float, float, float]
    spacing: float
    shape: tuple[int, int, int]

    def __post_init__(self) -> None:
        o = tuple(float(v) for v in np.asarray(self.origin, dtype=np.float64).reshape(-1))
        if len(o) != 3 or not all(math.isfinite(v) for v in o):
            raise ValueError(f"origin must be 3 finite numbers, got {self.origin!r}")
        s = tuple(int(v) for v in self.shape)
        if len(s) != 3 or min(s) < 1:
            raise ValueError(f"shape must be 3 integers >= 1, got {self.shape!r}")
        object.__setattr__(self, "origin", o)
        object.__setattr__(self, "shape", s)
        object.__setattr__(self, "spacing", positive_finite(self.spacing, "spacing"))

    @classmethod
    def from_bounds(cls, lo: Any, hi: Any, spacing: float = DEFAULT_GRID_SPACING, margin: float = 0.0) -> VoxelGrid:
        """The lattice-aligned grid covering ``[lo − margin, hi + margin]`` (grid points at multiples of ``h``).

        Args:
            lo, hi: ``(3,)`` box corners (``lo ≤ hi``).
            spacing: grid spacing ``h`` (> 0).
            margin: extra space on every side (≥ 0).
        """
        h = positive_finite(spacing, "spacing")
        m = float(margin)
        if not (math.isfinite(m) and m >= 0):
            raise ValueError(f"margin must be a finite number >= 0, got {margin!r}")
        lo = np.asarray(lo, dtype=np.float64).reshape(3) - m
        hi = np.asarray(hi, dtype=np.float64).reshape(3) + m
        if not (np.isfinite(lo).all() and np.isfinite(hi).all()) or (hi < lo).any():
            raise ValueError(f"bounds must be finite with lo <= hi, got lo={lo + m}, hi={hi - m}")
        i0 = np.floor(lo / h).astype(np.int64)
        i1 = np.ceil(hi / h).astype(np.int64)
        return cls(tuple(i0 * h), h, tuple(i1 - i0 + 1))

    @property
    def upper(self) -> np.ndarray:
        """``(3,)`` world position of the last grid point."""
        return np.asarray(self.origin) + (np.asarray(self.shape) - 1) * self.spacing

    def union(self, *others: VoxelGrid) -> VoxelGrid:
        """The smallest grid on this grid's lattice covering this and ``others`` (same spacing, aligned lattices).

        Raises:
            ValueError: a grid of another spacing, or whose points are not on this grid's lattice.
        """
        h = self.spacing
        base = np.asarray(self.origin)
        lo, hi = np.zeros(3, dtype=np.int64), np.asarray(self.shape, dtype=np.int64) - 1
        for g in others:
            if not math.isclose(g.spacing, h, rel_tol=1e-9):
                raise ValueError(f"union: grids have spacings {h} and {g.spacing}")
            off = (np.asarray(g.origin) - base) / h
            k = np.round(off)
            if np.abs(off - k).max() > 1e-6:
                raise ValueError("union: the grids' points are not on one lattice")
            k = k.astype(np.int64)
            lo = np.minimum(lo, k)
            hi = np.maximum(hi, k + np.asarray(g.shape) - 1)
        return VoxelGrid(tuple(base + lo * h), h, tuple(hi - lo + 1))

    def axes(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The grid's x, y and z coordinates (``(nx,)``, ``(ny,)``, ``(nz,)``)."""
        return tuple(self.origin[a] + np.arange(self.shape[a]) * self.spacing for a in range(3))

    def points(self) -> np.ndarray:
        """``(nx·ny·nz, 3)`` world positions in C order (``x`` slowest): row ``(i·ny + j)·nz + k`` is ``(i, j, k)``."""
        x, y, z = self.axes()
        return np.stack(np.meshgrid(x, y, z, indexing="ij"), -1).reshape(-1, 3)


def shared_grid(*particle_sets: np.ndarray, spacing: float = DEFAULT_GRID_SPACING,
                kernel_radius: float = DEFAULT_KERNEL_RADIUS) -> VoxelGrid | None:
    """One lattice-aligned grid covering every non-empty ``(P, 3)`` particle set, margin ``R + 2h``.

    ``None`` when every set is empty. The grid depends only on the union of the sets' bounding boxes, so it is
    the same whatever order the sets come in.
    """
    sets = [np.asarray(p, dtype=np.float64).reshape(-1, 3) for p in particle_sets]
    sets = [p for p in sets if len(p)]
    if not sets:
        return None
    lo = np.min([p.min(0) for p in sets], axis=0)
    hi = np.max([p.max(0) for p in sets], axis=0)
    h = positive_finite(spacing, "grid_spacing")
    return VoxelGrid.from_bounds(lo, hi, h, margin=positive_finite(kernel_radius, "kernel_radius") + 2 * h)


# ---------------------------------------------------------------------------------------------- field
def implicit_field(points: Any, grid: VoxelGrid, particle_radius: Any = DEFAULT_PARTICLE_RADIUS,
                   kernel_radius: float = DEFAULT_KERNEL_RADIUS) -> np.ndarray:
    """``φ`` of the particles ``points (P, 3)`` at every point of ``grid``: ``(nx, ny, nz)`` float64.

    Exactly the module docstring's formula at each grid point; grid points with no particle within ``R`` get
    ``+R``. Only grid points near particles are evaluated (a cube dilation of the particles' nearest grid points
    by ``ceil(R/h + 0.5)`` contains every grid point within ``R`` of a particle). Particles outside the grid
    still count for the grid points within ``R`` of them.

    Raises:
        ValueError: bad particles, radii or grid.
    """
    field = ParticleField(points, particle_radius, kernel_radius)
    if not isinstance(grid, VoxelGrid):
        raise ValueError(f"grid must be a VoxelGrid, got {type(grid).__name__}")
    shape = np.asarray(grid.shape)
    out = np.full(grid.shape, field.far)
    p = field.particles
    if len(p) == 0:
        return out
    R, h = field.kernel_radius, grid.spacing
    rel = (p - np.asarray(grid.origin)) / h
    near = ((rel >= -R / h) & (rel <= shape - 1 + R / h)).all(-1)  # particles that can reach a grid point
    if not near.any():
        return out
    idx = np.clip(np.rint(rel[near]).astype(np.int64), 0, shape - 1)
    mask = np.zeros(grid.shape, dtype=np.uint8)
    mask[idx[:, 0], idx[:, 1], idx[:, 2]] = 1
    half = int(math.ceil(R / h + 0.5))
    mask = ndimage.maximum_filter(mask, size=2 * half + 1, mode="constant", cval=0)
    cand = np.flatnonzero(mask)
    ijk = np.stack(np.unravel_index(cand, grid.shape), -1)
    world = np.asarray(grid.origin) + ijk * h
    out.reshape(-1)[cand] = field.phi(world)
    return out


def occupancy(fibers: Any, grid: VoxelGrid, counts: Any = None, *,
              particle_radius: Any = DEFAULT_PARTICLE_RADIUS, kernel_radius: float = DEFAULT_KERNEL_RADIUS,
              particle_spacing: float | None = None) -> np.ndarray:
    """``(nx, ny, nz)`` bool: grid points inside the fibers' eyebrow (``φ < 0``).

    Args:
        fibers: ``points (n, T, 3)`` + ``counts`` (:class:`PaddedFibers`-like) or an array (``n = 0``: all False).
        grid: the :class:`VoxelGrid` to sample.
        counts: ``(n,)`` valid points when ``fibers`` is a bare array.
        particle_radius: ``r`` (> 0).
        kernel_radius: ``R`` (> 0).
        particle_spacing: particle spacing along the fibers (default ``grid.spacing / 2``).
    """
    spacing = grid.spacing / 2 if particle_spacing is None else particle_spacing
    particles = fibers_to_particles(fibers, spacing, counts)
    return implicit_field(particles, grid, particle_radius, kernel_radius) < 0


# ----------------------------------------------------------------------------------------------- mesh
def brow_mesh(fibers: Any, counts: Any = None, *, grid_spacing: float = DEFAULT_GRID_SPACING,
              kernel_radius: float = DEFAULT_KERNEL_RADIUS, particle_radius: Any = DEFAULT_PARTICLE_RADIUS,
              particle_spacing: float | None = None, grid: VoxelGrid | None = None) -> trimesh.Trimesh:
    """The watertight eyebrow mesh ``φ = 0`` of fibers (marching cubes on the implicit function).

    Args:
        fibers: ``points (n, T, 3)`` + ``counts`` (:class:`PaddedFibers`-like) or an array.
        counts: ``(n,)`` valid points when ``fibers`` is a bare array.
        grid_spacing: voxel size ``h`` (> 0; ignored when ``grid`` is given).
        kernel_radius: ``R`` (> 0).
        particle_radius: ``r`` (> 0).
        particle_spacing: particle spacing along the fibers (default ``h / 2``).
        grid: an explicit grid (default: the particles' bounding box + ``R + 2h``, lattice-aligned).

    Returns:
        A :class:`trimesh.Trimesh` (world units, outward faces, watertight); an empty mesh (no vertices, no
        faces) when there are no fibers or no grid point is inside.
    """
    h = grid.spacing if grid is not None else positive_finite(grid_spacing, "grid_spacing")
    particles = fibers_to_particles(fibers, h / 2 if particle_spacing is None else particle_spacing, counts)
    if grid is None:
        grid = shared_grid(particles, spacing=h, kernel_radius=kernel_radius)
    if grid is None:
        return trimesh.Trimesh(np.zeros((0, 3)), np.zeros((0, 3), dtype=np.int64), process=False)
    phi = implicit_field(particles, grid, particle_radius, kernel_radius)
    return mesh_from_field(phi, grid, far=positive_finite(kernel_radius, "kernel_radius"))


def mesh_from_field(phi: np.ndarray, grid: VoxelGrid, far: float = DEFAULT_KERNEL_RADIUS) -> trimesh.Trimesh:
    """Marching cubes of ``φ (nx, ny, nz)`` at level 0 (inside ``φ < 0``), padded by one voxel of ``far`` (> 0).

    Exact zeros are nudged to a tiny positive value (``φ = 0`` counts as outside, as in :func:`occupancy`), so no
    vertex sits on a grid point. Faces are flipped if needed so the volume is positive.
    """
    from skimage.measure import marching_cubes

    phi = np.asarray(phi, dtype=np.float64)
    if phi.shape != grid.shape:
        raise ValueError(f"phi has shape {phi.shape}, the grid {grid.shape}")
    if not (phi < 0).any():
        return trimesh.Trimesh(np.zeros((0, 3)), np.zeros((0, 3), dtype=np.int64), process=False)
    h = grid.spacing
    vol = np.pad(np.where(phi == 0, 1e-9 * h, phi), 1, mode="constant", constant_values=float(far))
    verts, faces, _, _ = marching_cubes(vol, level=0.0, spacing=(h, h, h), allow_degenerate=True)
    verts = verts + (np.asarray(grid.origin) - h)
    mesh = trimesh.Trimesh(verts, faces, process=False)
    if mesh.volume < 0:
        mesh.invert()
    return mesh
