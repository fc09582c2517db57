"""The head surface and its brow-bone region.

:class:`Head` wraps a triangle mesh (OBJ/PLY through trimesh) plus a
per-vertex boolean mask of the brow-bone region (both brows and the glabella
between them). The mesh need not be closed: nothing here needs one (no
inside/outside test; root lifting's visibility is a z-buffer of its own samples), so
an open face scan such as a FaceScape head works. Its faces must be wound so that the
normals point out of the head, which :class:`Head` checks on the brow region.
It draws dense, seeded surface samples with normals from that region and
answers nearest-surface queries through a KD-tree over those samples: from their
tangent planes (height error on the default head with 50k samples: median 2e-5,
99th percentile 3.4e-4, largest 1.1e-3), and exactly near the skin.

:func:`procedural_head` builds the embedded default: a smooth closed head in the
paper's normalisation (face width x ∈ [-1, 1], +y up, +z out of the face) with a
brow ridge above eye sockets, varied per identity by a few shape parameters.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path

import numpy as np
import trimesh
from scipy.spatial import cKDTree

from ..errors import DataError

# Anatomical anchors of the procedural head (world units, the right brow has x > 0).
EYE_INNER_X = 0.20
"""|x| of the inner eye corner."""
EYE_WIDTH = 0.44
"""Inner-to-outer eye-corner distance."""
EYE_Y = 0.12
"""Height of the eye corners."""


@dataclass
class HeadShape:
    """Shape parameters of :func:`procedural_head` (defaults: the template head)."""

    radius_x: float = 1.0
    radius_y: float = 1.35
    radius_z: float = 1.12
    ridge_height: float = 0.055
    ridge_y: float = 0.34
    ridge_width: float = 0.11
    socket_depth: float = 0.07
    subdivisions: int = 5

    def to_json(self) -> dict:
        return dict(self.__dict__)


@dataclass
class SurfaceSamples:
    """Dense surface samples: ``points (M, 3)``, unit outward ``normals (M, 3)``.

    With ``mesh`` and ``faces`` (the face each sample lies on) :meth:`closest` is exact near the
    skin, given at least about one sample per two faces of the sampled region (``region_faces``,
    the number of faces the samples were drawn from; default: the faces that hold a sample);
    without them it uses the samples' tangent planes only.
    """

    DENSE_SAMPLES_PER_FACE = 4.0
    """At this many samples per region face or more, the exact step of :meth:`closest` searches the faces
    around the nearest sample's face only; below it, around each of the ``SPARSE_RINGS`` nearest ones
    (exact against a brute force over all faces down to 0.56 samples per face, measured; at 0.16 per
    face, 5k samples on a 4x finer head, off by up to 1e-2, hence ``SPARSE_WARNING``)."""
    SPARSE_RINGS = 8
    SPARSE_WARNING = 0.5
    """Below this many samples per region face :meth:`closest` warns that its exact step may miss."""

    points: np.ndarray
    normals: np.ndarray
    faces: np.ndarray | None = None
    mesh: trimesh.Trimesh | None = field(default=None, repr=False)
    region_faces: int | None = None
    tree: cKDTree = field(init=False, repr=False)

    def __post_init__(self) -> None:
        self.tree = cKDTree(self.points)

    @cached_property
    def _rings(self) -> tuple[np.ndarray, np.ndarray, int]:
        """The vertex rings of the sampled faces: ``(row (F,), ring (S, R), rings per query)``. ``ring[row[f]]``
        lists the faces sharing a vertex with face ``f`` (itself included), padded by repeating ``f`` (a
        repeated candidate changes no minimum). Only the S faces that hold samples get a row, so a
        high-valence vertex elsewhere (a fan closing a scan's neck) does not widen every ring."""
        sampled = np.unique(self.faces)
        row = np.full(len(self.mesh.faces), -1, dtype=np.int64)
        row[sampled] = np.arange(len(sampled))
        around = self.mesh.vertex_faces[self.mesh.faces[sampled]].reshape(len(sampled), -1)  # -1 = padding
        around = np.where(around < 0, sampled[:, None], around)
        around.sort(axis=1)
        repeated = np.zeros_like(around, dtype=bool)
        repeated[:, 1:] = around[:, 1:] == around[:, :-1]
        around = np.where(repeated, sampled[:, None], around)
        width = int((~repeated).sum(1).max())
        order = np.argsort(repeated, axis=1, kind="stable")  # the distinct faces first
        region = int(self.region_faces) if self.region_faces is not None else len(sampled)
        per_face = len(self.points) / max(region, 1)
        if per_face < self.SPARSE_WARNING:
            warnings.warn(f"{len(self.points)} surface samples on {region} faces ({per_face:.2f} per face): "
                          "heights near the skin may miss the closest face; draw more samples", stacklevel=4)
        rings = 1 if per_face >= self.DENSE_SAMPLES_PER_FACE else self.SPARSE_RINGS
        return row, np.take_along_axis(around, order, axis=1)[:, :width], rings

    def closest(
        self, query: np.ndarray, k: int = 3, exact_below: float = 0.01, sample_faces: int | None = None
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Nearest surface point of each query point.

        First the tangent planes of the ``k`` nearest samples (error ~ spacing²·curvature);
        then, for queries closer than ``exact_below`` to the skin and when the mesh is known,
        the exact closest point (vectorised point-triangle distance; the sign comes from the
        closest face's normal) over the candidate faces: the face of the nearest sample and
        every face sharing a vertex with it (with fewer than ``DENSE_SAMPLES_PER_FACE`` samples
        per face, the same around each of the 8 nearest samples). Against a brute-force minimum
        over all faces this is exact: 400 queries within ~0.005 of the brow skin of the procedural
        head (28 samples per face; ``trimesh.proximity.closest_point`` errs by up to 2e-5 there),
        and 150 each on that head with 0.56 samples per face and on a 4x finer one with 1.3 and 0.65.

        Args:
            query: (N, 3) points.
            sample_faces: instead of that vertex ring, the faces of this many nearest samples
                (the candidates before the ring; ~28 samples lie on each face of the procedural
                head, so they often all lie on one face and the closest face, its neighbour, is
                missed: height errors up to 5.5e-3 measured). Only the dataset generator passes it
                (8), so that a config keeps generating the bytes of :data:`GENERATOR_VERSION` 3.

        Returns:
            ``(foot (N, 3), normal (N, 3), height (N,))`` where ``height`` is the signed
            distance along the outward normal (negative = inside the head).
        """
        query = np.asarray(query, dtype=np.float64)
        if query.size == 0:  # no points: empty answers (the reshape below cannot infer a width from 0 rows)
            return np.zeros((0, 3)), np.zeros((0, 3)), np.zeros(0)
        if sample_faces is not None and int(sample_faces) < 1:
            raise ValueError(f"sample_faces must be >= 1 or None, got {sample_faces!r}")
        exact = self.mesh is not None and self.faces is not None
        rings = self._rings[2] if exact and sample_faces is None else 1
        dist, idx = self.tree.query(query, k=max(k, rings, sample_faces or 1))
        dist, idx = dist.reshape(len(query), -1), idx.reshape(len(query), -1)
        weights = 1.0 / np.maximum(dist[:, :k], 1e-9)
        weights /= weights.sum(1, keepdims=True)
        normal = (self.normals[idx[:, :k]] * weights[..., None]).sum(1)
        normal /= np.linalg.norm(normal, axis=1, keepdims=True)
        height = (((query[:, None] - self.points[idx[:, :k]]) * normal[:, None]).sum(-1) * weights).sum(1)
        foot = query - height[:, None] * normal
        if not exact:
            return foot, normal, height
        near = np.nonzero(np.abs(height) < exact_below)[0]
        if len(near):
            if sample_faces is None:  # (n, rings·R) the faces around the nearest samples' faces
                row, ring, _ = self._rings
                cand = ring[row[self.faces[idx[near, :rings]]]].reshape(len(near), -1)
            else:
                cand = self.faces[idx[near, :sample_faces]]  # (n, c) the nearest samples' own faces
            tri = self.mesh.triangles[cand.reshape(-1)]
            pts = np.repeat(query[near], cand.shape[1], axis=0)
            on_tri = trimesh.triangles.closest_point(tri, pts).reshape(len(near), -1, 3)
            d2 = ((query[near, None] - on_tri) ** 2).sum(-1)
            best = d2.argmin(1)
            rows = np.arange(len(near))
            c = on_tri[rows, best]
            n_face = self.mesh.face_normals[cand[rows, best]]
            offset = query[near] - c
            sign = np.where((offset * n_face).sum(1) >= 0, 1.0, -1.0)
            height[near] = sign * np.sqrt(d2[rows, best])
            foot[near] = c
        return foot, normal, height


def _boolean_mask(values, label: str) -> np.ndarray:
    """``values`` as a bool array; booleans or exact 0/1 numbers only (a float 0.3 is not a mask).

    Raises:
        DataError: ``"<label> must be boolean (or 0/1), got dtype float64"``.
    """
    raw = np.asarray(values)
    if raw.dtype != bool and not (raw.dtype.kind in "fiu" and np.isin(raw, (0, 1)).all()):
        raise DataError(f"{label} must be boolean (or 0/1), got dtype {raw.dtype}")
    return raw.astype(bool)


def _check_outward(mesh: trimesh.Trimesh, brow_mask: np.ndarray, name: str) -> None:
    """Refuse a head whose brow region faces -z, i.e. whose faces are wound inward (see :class:`Head`)."""
    faces = np.nonzero(brow_mask[mesh.faces].all(1))[0]
    if len(faces) == 0:
        return  # sample_brow_region names this case
    area = mesh.area_faces[faces]
    if not area.sum() > 0.0:
        raise DataError(f"{name}: the brow region's faces have no area (degenerate triangles)")
    mean_z = float((mesh.face_normals[faces, 2] * area).sum() / area.sum())
    if mean_z < 0:
        raise DataError(
            f"{name}: the brow region's normals point into the head (mean normal z = {mean_z:.2f}, the face looks "
            "toward +z): its faces are wound inward; reverse their winding (trimesh: mesh.invert())"
        )


class Head:
    """A head mesh with a brow-bone vertex mask.

    Args:
        mesh: a ``trimesh.Trimesh`` in the paper's normalisation (+z out of the face), closed or open,
            wound so that its normals point outward.
        brow_mask: (V,) bool, True on brow-bone region vertices.
        name: a label for error messages (usually the file path).

    Raises:
        DataError: non-finite vertices; a mask of the wrong length, kind or empty; a brow region whose
            area-weighted mean face normal points to -z (faces wound inward: every brow sample would face
            away from the cameras, and root lifting would find no visible skin).
    """

    def __init__(self, mesh: trimesh.Trimesh, brow_mask: np.ndarray, name: str = "head") -> None:
        brow_mask = _boolean_mask(brow_mask, f"{name}: the brow mask")
        if not np.isfinite(np.asarray(mesh.vertices)).all():
            raise DataError(f"{name}: the head mesh's vertices contain NaN or infinite values")
        if brow_mask.shape != (len(mesh.vertices),):
            raise DataError(
                f"{name}: brow mask has {brow_mask.shape} entries for {len(mesh.vertices)} vertices"
            )
        if not brow_mask.any():
            raise DataError(f"{name}: the brow-region vertex mask is empty")
        _check_outward(mesh, brow_mask, name)
        self.mesh = mesh
        self.brow_mask = brow_mask
        self.name = name
        self._samples: dict[tuple[int, int], SurfaceSamples] = {}

    # ------------------------------------------------------------------ io
    @classmethod
    def load(cls, path: str | Path, brow_mask: np.ndarray | str | Path | None = None) -> Head:
        """Load an OBJ/PLY head; the mask defaults to ``<path without suffix>.brow.npy``."""
        path = Path(path)
        if not path.is_file():
            raise DataError(f"{path}: head mesh not found")
        try:
            mesh = trimesh.load(path, force="mesh", process=False)
        except Exception as err:  # trimesh raises many types on corrupt files
            raise DataError(f"{path}: cannot read head mesh ({err})") from None
        if not isinstance(mesh, trimesh.Trimesh) or len(mesh.faces) == 0:
            raise DataError(f"{path}: not a triangle mesh")
        if brow_mask is None:
            brow_mask = path.with_suffix(".brow.npy")
        if isinstance(brow_mask, str | Path):
            mask_path = Path(brow_mask)
            if not mask_path.is_file():
                raise DataError(f"{mask_path}: brow-region vertex mask not found (needed for {path})")
            try:
                brow_mask = np.load(mask_path, allow_pickle=False)
            except Exception as err:
                raise DataError(f"{mask_path}: cannot read brow mask ({err})") from None
            brow_mask = _boolean_mask(brow_mask, f"{mask_path}: the brow-region vertex mask")
        return cls(mesh, brow_mask, name=str(path))

    def save(self, path: str | Path, brow_mask: bool = True) -> None:
        """Write ``path`` (PLY/OBJ) and, with ``brow_mask``, the mask beside it as ``<stem>.brow.npy`` (what
        :meth:`load` reads back), each atomically."""
        from ..utils.atomic import atomic_path

        path = Path(path)
        with atomic_path(path) as tmp:
            self.mesh.export(tmp, file_type=path.suffix.lstrip(".").lower())
        if not brow_mask:
            return
        with atomic_path(path.with_suffix(".brow.npy")) as tmp:
            with open(tmp, "wb") as fh:
                np.save(fh, self.brow_mask, allow_pickle=False)

    # ------------------------------------------------------------ sampling
    @cached_property
    def brow_faces(self) -> np.ndarray:
        """Indices of faces whose three vertices are all in the brow region."""
        return np.nonzero(self.brow_mask[self.mesh.faces].all(1))[0]

    def sample_brow_region(
        self, count: int, seed: int = 0, return_faces: bool = False
    ) -> tuple[np.ndarray, np.ndarray] | tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Area-uniform samples of the brow-bone region.

        Returns:
            ``points (count, 3)`` on the surface and ``normals (count, 3)``
            (barycentric interpolation of vertex normals, unit, outward), and with
            ``return_faces`` the mesh face index of each sample ``(count,)``.
        """
        rng = np.random.default_rng(seed)
        faces = self.mesh.faces[self.brow_faces]
        if len(faces) == 0:
            raise DataError(f"{self.name}: no face lies entirely in the brow region")
        area = self.mesh.area_faces[self.brow_faces]
        chosen = rng.choice(len(faces), size=count, p=area / area.sum())
        r1, r2 = rng.random(count), rng.random(count)
        s = np.sqrt(r1)
        bary = np.stack([1 - s, s * (1 - r2), s * r2], axis=1)
        tri = faces[chosen]
        verts, vnormals = self.mesh.vertices, self.mesh.vertex_normals
        points = (verts[tri] * bary[..., None]).sum(1)
        normals = (vnormals[tri] * bary[..., None]).sum(1)
        normals /= np.linalg.norm(normals, axis=1, keepdims=True)
        if return_faces:
            return points, normals, self.brow_faces[chosen]
        return points, normals

    def brow_samples(self, count: int = 50_000, seed: int = 0) -> SurfaceSamples:
        """Cached dense brow-region samples with a KD-tree (see :class:`SurfaceSamples`)."""
        key = (count, seed)
        if key not in self._samples:
            points, normals, faces = self.sample_brow_region(count, seed, return_faces=True)
            self._samples[key] = SurfaceSamples(points, normals, faces, self.mesh, region_faces=len(self.brow_faces))
        return self._samples[key]

    @cached_property
    def _front_lookup(self) -> tuple[np.ndarray, cKDTree]:
        """Front-facing brow faces and a 2D KD-tree over their (x, y) centroids."""
        faces = self.brow_faces[self.mesh.face_normals[self.brow_faces, 2] > 0.05]
        tri = self.mesh.vertices[self.mesh.faces[faces]]
        return faces, cKDTree(tri[:, :, :2].mean(1))

    def front_points(self, xy: np.ndarray, candidates: int = 12) -> tuple[np.ndarray, np.ndarray]:
        """Points of the brow region seen from the front (+z) at world (x, y), exactly on the mesh.

        Finds the front-facing brow face whose (x, y) projection contains each query
        (among the ``candidates`` nearest by centroid) and interpolates it
        barycentrically.

        Args:
            xy: (N, 2) world x, y.

        Returns:
            ``points (N, 3)`` on the mesh and ``normals (N, 3)`` (interpolated vertex normals).

        Raises:
            DataError: if a query lies outside the front of the brow region.
        """
        xy = np.asarray(xy, dtype=np.float64)
        faces, tree = self._front_lookup
        k = min(candidates, len(faces))
        _, cand = tree.query(xy, k=k)
        cand = cand.reshape(len(xy), k)
        tri_idx = self.mesh.faces[faces[cand]]  # (N, k, 3)
        tri = self.mesh.vertices[tri_idx]  # (N, k, 3, 3)
        bary = barycentric_xy(tri, xy[:, None])  # (N, k, 3)
        inside = bary.min(-1)
        best = inside.argmax(1)
        rows = np.arange(len(xy))
        if (inside[rows, best] < -1e-6).any():
            bad = xy[inside[rows, best] < -1e-6][0]
            raise DataError(f"{self.name}: point (x={bad[0]:.3f}, y={bad[1]:.3f}) is outside the brow region")
        w = bary[rows, best]
        verts = tri[rows, best]
        points = (verts * w[..., None]).sum(1)
        normals = (self.mesh.vertex_normals[tri_idx[rows, best]] * w[..., None]).sum(1)
        normals /= np.linalg.norm(normals, axis=1, keepdims=True)
        return points, normals


def barycentric_xy(triangles: np.ndarray, xy: np.ndarray) -> np.ndarray:
    """Barycentric coordinates of points in the (x, y) projection of triangles (a vertical ray cast).

    Args:
        triangles: ``(..., 3, D)`` vertices (D >= 2; only x and y are read).
        xy: ``(..., 2)`` points, broadcast against ``triangles[..., 0, :2]``.

    Returns:
        ``(..., 3)`` weights of the three vertices, summing to 1; all >= 0 iff the point lies in the
        projected triangle. A degenerate (zero-area) projection gives huge weights off its line (the
        callers pass front-facing faces only, whose projections have an area).
    """
    a, b, c = triangles[..., 0, :2], triangles[..., 1, :2], triangles[..., 2, :2]
    v0, v1, v2 = b - a, c - a, xy - a
    den = v0[..., 0] * v1[..., 1] - v1[..., 0] * v0[..., 1]
    den = np.where(np.abs(den) < 1e-15, 1e-15, den)
    l1 = (v2[..., 0] * v1[..., 1] - v1[..., 0] * v2[..., 1]) / den
    l2 = (v0[..., 0] * v2[..., 1] - v2[..., 0] * v0[..., 1]) / den
    return np.stack([1.0 - l1 - l2, l1, l2], -1)


def _smoothstep(x: np.ndarray) -> np.ndarray:
    x = np.clip(x, 0.0, 1.0)
    return x * x * (3 - 2 * x)


def procedural_head(shape: HeadShape | None = None) -> Head:
    """A smooth, closed procedural head with a marked brow-bone region.

    An ellipsoid (radii ``radius_x/y/z``) whose front is pushed along +z by a brow
    ridge (a Gaussian band at height ``ridge_y``) and pulled in by two eye sockets
    below it. The displacement is a smooth height field on the front, so the
    surface stays closed, smooth and a graph over (x, y) there. Deterministic.
    """
    shape = shape or HeadShape()
    sphere = trimesh.creation.icosphere(subdivisions=shape.subdivisions)
    d = sphere.vertices
    v = d * np.array([shape.radius_x, shape.radius_y, shape.radius_z])
    x, y = v[:, 0], v[:, 1]
    front = _smoothstep(d[:, 2] / 0.6)
    ridge = shape.ridge_height * np.exp(-(((y - shape.ridge_y) / shape.ridge_width) ** 2))
    ridge *= 1.0 - _smoothstep((np.abs(x) - 0.75) / 0.3)
    eye_x = EYE_INNER_X + EYE_WIDTH / 2
    socket = shape.socket_depth * np.exp(
        -(((np.abs(x) - eye_x) / 0.22) ** 2) - ((y - EYE_Y) / 0.12) ** 2
    )
    v = v.copy()
    v[:, 2] += front * (ridge - socket)
    mesh = trimesh.Trimesh(v, sphere.faces, process=False)
    brow = (
        (d[:, 2] > 0.3)
        & (y > shape.ridge_y - 0.30)
        & (y < shape.ridge_y + 0.34)
        & (np.abs(x) < 0.97)
    )
    return Head(mesh, brow, name="procedural_head")
