"""Geometry conventions: frames, projection, image transforms, encoding, fibers, head."""

import numpy as np
import pytest
import torch
import trimesh

from ems_lightning.errors import ConfigError, DataError
from ems_lightning.geometry import (
    Camera,
    compose_image_transform,
    fiber_lengths,
    length_levels,
    look_at,
    pixels_to_grid,
    positional_encoding,
    positional_encoding_dim,
    procedural_head,
    project,
    resample_arclength,
    views_on_sphere,
)
from ems_lightning.geometry.head import Head


@pytest.fixture(scope="module")
def head():
    return procedural_head()


def frontal(width=101, height=51, focal=100.0):
    return Camera.from_look_at([0, 0, 5], [0, 0, 0], focal, width, height)


def test_world_and_image_axes():
    cam = frontal()
    uv, depth = project(np.array([[0.0, 0, 0], [0.1, 0, 0], [0, 0.1, 0]]), cam.P)
    centre, right, up = uv
    assert centre == pytest.approx([50.0, 25.0])  # principal point at ((W-1)/2, (H-1)/2)
    assert right[0] > centre[0] and right[1] == pytest.approx(centre[1])  # +x world -> +u
    assert up[1] < centre[1]  # +y world (up) -> smaller v: image v points down
    assert depth == pytest.approx([5.0, 5.0, 5.0])
    assert cam.center == pytest.approx([0, 0, 5])


def test_look_at_is_a_rotation_facing_the_target():
    ext = look_at([1.0, 2.0, 3.0], [0.0, 0.5, 0.0])
    rot = ext[:, :3]
    assert rot @ rot.T == pytest.approx(np.eye(3), abs=1e-12)
    assert np.linalg.det(rot) == pytest.approx(1.0)
    cam_target = rot @ np.array([0.0, 0.5, 0.0]) + ext[:, 3]
    assert cam_target[:2] == pytest.approx([0, 0], abs=1e-12) and cam_target[2] > 0


def test_views_on_sphere_radius_and_aim():
    target = np.array([0.1, 0.4, 0.9])
    cams = views_on_sphere(target, 4.0, [-10, 0, 7], [15, 0, -12], 500.0, 384, 160)
    for cam in cams:
        assert np.linalg.norm(cam.center - target) == pytest.approx(4.0)
        uv, _ = project(target[None], cam.P)
        assert uv[0] == pytest.approx([191.5, 79.5])
    assert cams[1].center == pytest.approx(target + [0, 0, 4])


def test_projection_composes_with_image_transforms():
    cam = frontal()
    pts = np.random.default_rng(0).normal(0, 0.2, (50, 3))
    uv, _ = project(pts, cam.P)
    ang = np.radians(20.0)
    A = np.array([[np.cos(ang), -np.sin(ang), 3.0], [np.sin(ang), np.cos(ang), -2.0], [0, 0, 1]]) @ np.diag(
        [1.3, 1.3, 1.0]
    )
    uv_t, _ = project(pts, compose_image_transform(cam.P, A))
    expected = (np.c_[uv, np.ones(len(uv))] @ A.T)[:, :2]
    assert uv_t == pytest.approx(expected, abs=1e-9)
    # torch path agrees with numpy
    uv_torch, _ = project(torch.from_numpy(pts), torch.from_numpy(cam.P))
    assert uv_torch.numpy() == pytest.approx(uv, abs=1e-9)


def test_grid_sample_convention_hits_pixel_centres():
    img = torch.arange(12.0).reshape(1, 1, 3, 4)
    uv = torch.tensor([[[[2.0, 1.0], [0.0, 0.0], [3.0, 2.0]]]])
    grid = pixels_to_grid(uv, width=4, height=3)
    out = torch.nn.functional.grid_sample(img, grid, align_corners=True)
    assert out.flatten().tolist() == [6.0, 0.0, 11.0]  # row v, column u


def test_camera_rejects_nan_and_bad_shapes():
    with pytest.raises(DataError, match="NaN"):
        Camera(np.full((3, 4), np.nan), 10, 10)
    with pytest.raises(DataError, match="3x4"):
        Camera(np.eye(3), 10, 10)
    with pytest.raises(DataError, match="cam.json"):
        Camera.from_json({"P": [[0] * 4] * 3, "width": 0, "height": 5}, source="cam.json")
    # json.loads reads Infinity, 1e999 and 383.7 as floats and true as a bool: none is a pixel count
    for key, value in (("width", float("inf")), ("height", 383.7), ("width", True), ("height", "160")):
        data = {"P": np.eye(3, 4).tolist(), "width": 384, "height": 160, key: value}
        with pytest.raises(DataError, match=f"^cam.json: {key} must be a whole number of pixels, got ") as err:
            Camera.from_json(data, source="cam.json")
        assert "\n" not in str(err.value)
    assert Camera.from_json({"P": np.eye(3, 4).tolist(), "width": 384, "height": 160}).width == 384


def test_positional_encoding_matches_formula():
    x = torch.tensor([[0.3, -0.7, 1.1]])
    pe = positional_encoding(x, num_freqs=3)
    assert pe.shape == (1, 21) and positional_encoding_dim(3) == 21
    assert 256 + positional_encoding_dim(3) == 277  # the paper's MLP input
    expected = [0.3, -0.7, 1.1]
    for k in range(3):
        expected += [np.sin(2**k * v) for v in (0.3, -0.7, 1.1)] + [np.cos(2**k * v) for v in (0.3, -0.7, 1.1)]
    assert pe[0].tolist() == pytest.approx(expected, abs=1e-6)


def test_resample_arclength_equal_spacing_and_length():
    t = np.linspace(0, 1, 7) ** 2  # uneven spacing along a straight line
    line = (t[:, None] * np.array([0.3, -0.2, 0.1]))[None]
    out = resample_arclength(line, num=20)
    assert out.shape == (1, 20, 3)
    assert out[0] == pytest.approx(np.linspace(0, 1, 20)[:, None] * np.array([0.3, -0.2, 0.1]), abs=1e-12)
    # along a curved polyline the points are equally spaced in *arc length* of the input
    arc = np.stack([np.cos(t), np.sin(t), np.zeros_like(t)], -1)[None]
    out = resample_arclength(arc, num=20)
    angle = np.arctan2(out[0, :, 1], out[0, :, 0])
    assert out[0, 0] == pytest.approx(arc[0, 0]) and out[0, -1] == pytest.approx(arc[0, -1])
    assert np.all(np.diff(angle) > 0)
    assert fiber_lengths(out)[0] <= fiber_lengths(arc)[0] + 1e-12
    assert fiber_lengths(out)[0] == pytest.approx(fiber_lengths(arc)[0], rel=2e-3)


def test_resample_respects_counts_and_degenerate_fibers():
    pts = np.zeros((2, 5, 3))
    pts[0, :3, 0] = [0.0, 1.0, 2.0]
    pts[0, 3:] = 99.0  # padding must be ignored
    counts = np.array([3, 1])
    out = resample_arclength(pts, counts, num=5)
    assert out[0, :, 0] == pytest.approx([0, 0.5, 1, 1.5, 2])
    assert np.all(out[1] == 0)
    # padding is never read, so NaN or infinite padding (as_fiber_arrays allows NaN) changes nothing
    for fill in (np.nan, np.inf):
        padded = pts.copy()
        padded[0, 3:] = fill
        padded[1, 1:] = fill
        assert np.array_equal(resample_arclength(padded, counts, num=5), out)


def test_length_levels_paper_convention():
    assert length_levels(np.array([0.0714]))[0] == 5  # the paper: mean length 0.0714 is level 5
    # rounded, not floored, in both branches: 5.61 and 4.43 steps
    assert length_levels(np.array([0.0714 * 1.1, 0.062])).tolist() == [6, 4]
    assert length_levels(torch.tensor([0.0714 * 1.1, 0.062], dtype=torch.float64)).tolist() == [6, 4]
    assert length_levels(torch.tensor([0.014 * 3, 0.001])).tolist() == [3, 1]
    with pytest.raises(ConfigError, match="step must be > 0"):
        length_levels(np.array([0.1]), step=0.0)


def test_head_is_closed_and_normalised(head):
    assert head.mesh.is_watertight and head.mesh.is_winding_consistent
    lo, hi = head.mesh.bounds
    assert lo[0] == pytest.approx(-1.0, abs=0.01) and hi[0] == pytest.approx(1.0, abs=0.01)
    assert head.brow_mask.sum() > 100


def test_brow_samples_lie_on_the_surface_with_outward_normals(head):
    pts, nrm = head.sample_brow_region(2000, seed=1)
    _, dist, _ = trimesh.proximity.closest_point(head.mesh, pts)
    assert dist.max() < 1e-9
    assert (nrm[:, 2] > 0).mean() > 0.99  # the brow region faces the front (+z)
    assert np.linalg.norm(nrm, axis=1) == pytest.approx(np.ones(2000))
    inside = trimesh.proximity.signed_distance(head.mesh, pts + 0.01 * nrm)
    assert (inside < 0).all()  # trimesh: positive inside; stepping along the normal leaves the head
    again, _ = head.sample_brow_region(2000, seed=1)
    assert np.array_equal(pts, again)


def test_front_points_are_exactly_on_the_mesh(head):
    xy = np.random.default_rng(3).uniform([-0.8, 0.2], [0.8, 0.5], (300, 2))
    pts, _ = head.front_points(xy)
    assert pts[:, :2] == pytest.approx(xy)
    _, dist, _ = trimesh.proximity.closest_point(head.mesh, pts)
    assert dist.max() < 1e-9
    with pytest.raises(DataError, match="outside the brow region"):
        head.front_points(np.array([[0.0, -0.8]]))


@pytest.mark.parametrize("suffix", [".ply", ".obj"])
def test_user_head_mesh_round_trip(head, tmp_path, suffix):
    path = tmp_path / f"my_head{suffix}"
    head.save(path)
    loaded = Head.load(path)
    np.testing.assert_allclose(loaded.mesh.vertices, head.mesh.vertices, atol=1e-6)
    assert np.array_equal(loaded.mesh.faces, head.mesh.faces)
    assert np.array_equal(loaded.brow_mask, head.brow_mask)
    pts, _ = loaded.sample_brow_region(100, seed=0)
    assert np.isfinite(pts).all()
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted([path.name, "my_head.brow.npy"])  # no temp left


def test_user_head_errors_name_the_file(tmp_path):
    with pytest.raises(DataError, match="missing.ply"):
        Head.load(tmp_path / "missing.ply")
    mesh_path = tmp_path / "h.ply"
    trimesh.creation.icosphere(subdivisions=2).export(mesh_path)
    with pytest.raises(DataError, match="h.brow.npy"):
        Head.load(mesh_path)
    np.save(tmp_path / "h.brow.npy", np.zeros(3, bool))
    with pytest.raises(DataError, match="brow mask has"):
        Head.load(mesh_path)


def test_padded_fibers_masks_tips_and_lengths():
    from ems_lightning.geometry import PaddedFibers

    pts = torch.zeros(2, 4, 3)
    pts[0, :, 0] = torch.tensor([0.0, 1.0, 2.0, 3.0])
    pts[1, :2, 1] = torch.tensor([0.0, 0.5])
    pts[1, 2:] = 7.0  # padding
    fibers = PaddedFibers(pts, torch.tensor([4, 2]))
    assert fibers.valid.tolist() == [[True] * 4, [True, True, False, False]]
    assert fibers.tips().tolist() == [[3.0, 0.0, 0.0], [0.0, 0.5, 0.0]]
    assert fibers.lengths().tolist() == pytest.approx([3.0, 0.5])
    assert len(PaddedFibers.full(np.zeros((5, 20, 3)))) == 5
    with pytest.raises(ValueError, match=r"\(n, T, 3\)"):
        PaddedFibers(torch.zeros(2, 3), torch.tensor([1, 1]))


def test_fiber_lengths_ignore_whatever_the_padding_holds():
    """A 3-point fiber of segments 0.3 and 0.4 padded with NaN (or far-away points) has length 0.7."""
    pts = torch.tensor([[[0.0, 0, 0], [0.3, 0, 0], [0.3, 0.4, 0], [float("nan")] * 3, [9.0, 9, 9]]])
    assert float(fiber_lengths(pts, torch.tensor([3]))[0]) == pytest.approx(0.7)


def near_skin_queries(head, count: int, seed: int = 9) -> np.ndarray:
    """Points within ~0.005 of the brow skin, on both sides."""
    points, normals = head.sample_brow_region(count, seed=seed)
    rng = np.random.default_rng(2)
    return points + normals * rng.uniform(-3e-3, 3e-3, (count, 1)) + rng.normal(0.0, 2e-3, points.shape)


def assert_exact_heights(head, samples, query) -> np.ndarray:
    """``samples.closest`` against a brute-force minimum over every face of ``head``; returns its heights."""
    foot, _, height = samples.closest(query)
    triangles = head.mesh.triangles
    for i in range(len(query)):
        on_faces = trimesh.triangles.closest_point(triangles, np.repeat(query[i : i + 1], len(triangles), 0))
        distances = np.linalg.norm(on_faces - query[i], axis=1)
        best = distances.argmin()
        inside = (query[i] - on_faces[best]) @ head.mesh.face_normals[best] < 0
        assert abs(height[i]) == pytest.approx(distances[best], abs=1e-12)
        assert (height[i] < 0) == inside
        assert np.linalg.norm(foot[i] - query[i]) == pytest.approx(distances[best], abs=1e-12)
    return height


def test_closest_is_exact_near_the_skin(head):
    """Near the skin ``closest`` must give the exact signed distance: against a brute-force minimum over every
    face of the head. The faces of the nearest samples alone (``sample_faces=8``, kept for the dataset
    generator's bytes) miss the closest face where it is the neighbour of theirs, by up to ~2e-3 here."""
    samples = head.brow_samples(50_000, seed=0)
    query = near_skin_queries(head, 400)
    height = assert_exact_heights(head, samples, query)
    _, _, approximate = samples.closest(query, sample_faces=8)
    assert (np.abs(approximate) - np.abs(height)).max() > 1e-4  # what the ring fixes
    with pytest.raises(ValueError, match="sample_faces must be >= 1"):
        samples.closest(query, sample_faces=0)


def test_closest_stays_exact_with_fewer_samples_than_faces(head):
    """With 1000 samples on the 1794 brow faces (0.56 per face) the nearest sample's face is often not next to
    the closest one; the rings of the 8 nearest samples' faces still find it. Fewer than one sample per two
    faces is warned about."""
    sparse = head.brow_samples(1_000, seed=0)
    assert sparse._rings[2] == 8 and head.brow_samples(50_000, seed=0)._rings[2] == 1
    assert_exact_heights(head, sparse, near_skin_queries(head, 100))
    with pytest.warns(UserWarning, match=r"^400 surface samples on 1794 faces \(0\.22 per face\)"):
        head.brow_samples(400, seed=0).closest(near_skin_queries(head, 5))


def test_a_fan_far_from_the_brows_does_not_widen_the_rings(head):
    """A scan's neck closed by one vertex of valence 64 (a fan) pads trimesh's vertex_faces to 64 columns; the
    vertex rings are built for the sampled faces only, so their width stays that of the brow region."""
    mesh = head.mesh.copy()
    mesh.update_faces(mesh.triangles_center[:, 1] > -1.0)  # drop the bottom cap
    edges, counts = np.unique(mesh.edges_sorted, axis=0, return_counts=True)
    border = edges[counts == 1]
    centre = len(mesh.vertices)
    vertices = np.vstack([mesh.vertices, mesh.vertices[np.unique(border)].mean(0)])
    fan = [[a, b, centre] if np.cross(vertices[b] - vertices[a], vertices[centre] - vertices[a])[1] < 0
           else [b, a, centre] for a, b in border]
    capped = trimesh.Trimesh(vertices, np.vstack([mesh.faces, fan]), process=False)
    fanned = Head(capped, np.append(head.brow_mask, False), name="fan-capped")
    assert (capped.vertex_faces >= 0).sum(1).max() >= 64
    samples = fanned.brow_samples(50_000, seed=0)
    assert samples._rings[1].shape[1] == head.brow_samples(50_000, seed=0)._rings[1].shape[1] == 13
    assert_exact_heights(fanned, samples, near_skin_queries(fanned, 50))


def test_a_brow_region_without_area_is_refused(head):
    flat = head.mesh.copy()
    vertices = flat.vertices.copy()
    vertices[head.brow_mask] = vertices[head.brow_mask].mean(0)  # every brow face collapses to a point
    flat.vertices = vertices
    with pytest.raises(DataError, match="^collapsed: the brow region's faces have no area"):
        Head(flat, head.brow_mask, name="collapsed")


def test_barycentric_xy_by_hand():
    from ems_lightning.geometry.head import barycentric_xy

    tri = np.array([[[0.0, 0.0, 5.0], [1.0, 0.0, 6.0], [0.0, 1.0, 7.0]]])  # z is ignored
    weights = barycentric_xy(tri, np.array([[0.25, 0.25], [1.0, 1.0], [1.0, 0.0]]))
    np.testing.assert_allclose(weights, [[0.5, 0.25, 0.25], [-1.0, 1.0, 1.0], [0.0, 1.0, 0.0]])
    flat = np.array([[[0.0, 0.0], [1.0, 1.0], [2.0, 2.0]]])  # collinear: zero area; a point off its line
    assert barycentric_xy(flat, np.array([0.5, 0.0])).min() < -1e6
