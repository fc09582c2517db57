"""2D → 3D root lifting through dense brow-region samples (``ems_lightning.strategies.lifting``).

Accuracy figures (procedural head, 50k samples, spacing s = sqrt(area / M) ≈ 0.0056 world
units, 384×160, focal 731.4, camera 4 units from the brows as in the dataset): a root's
nearest projected sample is ~s/2 away (median 3D error ≈ 0.0028, median pixel distance
≈ 0.4 px). The tail is that of a Poisson process of density 1/s²: the nearest sample is
further than r with probability exp(−π r² / s²), so over ~1000 roots the worst is ≈ 1.5 s
≈ 0.0085 on skin seen within 45° of its normal — under the 0.01 bound tested. On screen the
samples are ~1 px apart, so ~5 % of roots have no sample within 1 px (the worst is ≈ 1.7 px);
we test the 95th percentile against 1 px. Obliquely seen skin stretches the error by
1/cos(view angle) along the foreshortened direction, hence the 95th-percentile bound for all
visible roots.
"""

import math

import numpy as np
import pytest
import trimesh

from ems_lightning.errors import DataError
from ems_lightning.geometry.camera import Camera, project
from ems_lightning.geometry.head import Head, procedural_head
from ems_lightning.strategies.lifting import RootLifter, pixels_per_unit, zbuffer_keep

TARGET = np.array([0.0, 0.35, 0.95])
FOCAL, WIDTH, HEIGHT = 731.4, 384, 160  # SynthConfig defaults: 384 * 4 / (2 * 1.05)


def dataset_camera(azimuth_deg: float, polar_deg: float, target=TARGET, radius: float = 4.0) -> Camera:
    """A view placed like ``data.generate._view_cameras`` does it."""
    a, p = math.radians(azimuth_deg), math.radians(polar_deg)
    eye = target + radius * np.array([math.sin(a) * math.cos(p), math.sin(p), math.cos(a) * math.cos(p)])
    return Camera.from_look_at(eye, target, FOCAL, WIDTH, HEIGHT)


@pytest.fixture(scope="module")
def head() -> Head:
    return procedural_head()


@pytest.fixture(scope="module")
def lifter(head) -> RootLifter:
    return RootLifter(head, num_samples=50_000, seed=0)


def visible_test_roots(head: Head, camera: Camera, count: int = 2000, seed: int = 1):
    """Random brow points (another seed than the lifter's) the camera truly sees: facing, in the image,
    and not occluded by the mesh (ray cast toward the camera). Returns points, pixels, view cosines."""
    points, normals = head.sample_brow_region(count, seed=seed)
    uv, _ = project(points, camera.P)
    to_cam = camera.center - points
    to_cam /= np.linalg.norm(to_cam, axis=1, keepdims=True)
    cos = (to_cam * normals).sum(1)
    inside = (uv[:, 0] >= 0) & (uv[:, 0] <= WIDTH - 1) & (uv[:, 1] >= 0) & (uv[:, 1] <= HEIGHT - 1)
    sel = inside & (cos > 0)
    occluded = head.mesh.ray.intersects_any(points[sel] + 1e-4 * normals[sel], to_cam[sel])
    sel[np.nonzero(sel)[0][occluded]] = False
    return points[sel], uv[sel], cos[sel]


# ----------------------------------------------------------------------------- (a) accuracy
@pytest.mark.parametrize(("azimuth", "polar"), [(5.0, 10.0), (-8.0, -12.0)])
def test_lift_recovers_projected_brow_points(head, lifter, azimuth, polar):
    cam = dataset_camera(azimuth, polar)
    truth, uv, cos = visible_test_roots(head, cam)
    assert len(truth) > 1500
    points, dist = lifter.lift(uv, cam)
    assert points.shape == (len(uv), 3) and dist.shape == (len(uv),)
    err = np.linalg.norm(points - truth, axis=1)
    reproj = np.linalg.norm(project(points, cam.P)[0] - uv, axis=1)

    assert lifter.spacing == pytest.approx(0.0056, abs=2e-4)
    assert np.median(err) < 0.004  # measured 0.0029 ≈ spacing / 2
    assert np.percentile(err, 95) < 0.01  # all visible roots (obliquely seen skin included)
    assert err[cos > 0.7].max() < 0.01  # skin seen within 45° of its normal: measured max ≈ 0.0087
    assert np.median(reproj) < 0.5  # measured ≈ 0.34 px
    assert np.percentile(reproj, 95) <= 1.0  # measured ≈ 0.82 px
    assert reproj.max() < 2.0  # Poisson gaps: measured ≈ 1.7 px
    np.testing.assert_allclose(dist, reproj, atol=1e-9)  # distance_px is the pixel distance to the sample


def test_refine_lands_on_the_ray_and_the_skin(head, lifter):
    cam = dataset_camera(5.0, 10.0)
    truth, uv, cos = visible_test_roots(head, cam)
    points, dist = lifter.lift(uv, cam, refine=True)
    plain, dist_plain = lifter.lift(uv, cam)
    np.testing.assert_array_equal(dist, dist_plain)
    good = cos > 0.5
    err = np.linalg.norm(points - truth, axis=1)[good]
    assert err.max() < 0.002 and np.median(err) < 2e-4  # measured 0.0009 / 0.00006
    reproj = np.linalg.norm(project(points, cam.P)[0] - uv, axis=1)[good]
    assert reproj.max() < 1e-6


# ------------------------------------------------------------------ (b) only the seen side
@pytest.mark.parametrize(("azimuth", "polar"), [(0.0, 0.0), (10.0, 15.0), (60.0, 0.0), (-75.0, 20.0)])
def test_only_camera_facing_samples_are_returned(lifter, azimuth, polar):
    cam = dataset_camera(azimuth, polar)
    points, normals, uv = lifter.visible_samples(cam)
    assert len(points) > 1000
    assert (((cam.center - points) * normals).sum(1) > 0).all()
    np.testing.assert_allclose(uv, project(points, cam.P)[0])
    all_facing = ((cam.center - lifter.points) * lifter.normals).sum(1) > 0
    if azimuth >= 60 or azimuth <= -60:
        assert not all_facing.all()  # the far brow's side really is turned away in this view
    # roots anywhere in the image (also where no skin faces the camera) lift to facing samples
    rng = np.random.default_rng(0)
    roots = rng.uniform([0, 0], [WIDTH - 1, HEIGHT - 1], size=(500, 2))
    lifted, _, lifted_normals = lifter.lift(roots, cam, return_normals=True)
    assert (((cam.center - lifted) * lifted_normals).sum(1) > 0).all()


def test_camera_behind_the_head_sees_nothing(lifter):
    cam = dataset_camera(180.0, 0.0, target=np.array([0.0, 0.35, -0.5]))
    points, normals, uv = lifter.visible_samples(cam)
    assert points.shape == (0, 3) and normals.shape == (0, 3) and uv.shape == (0, 2)
    lifted, dist, lifted_normals = lifter.lift(np.array([[10.0, 20.0], [100.0, 80.0]]), cam, return_normals=True)
    assert np.isnan(lifted).all() and np.isnan(lifted_normals).all() and np.isinf(dist).all()


def _plate(x0, x1, y0, y1, z, n=8):
    xs, ys = np.meshgrid(np.linspace(x0, x1, n), np.linspace(y0, y1, n))
    verts = np.stack([xs.ravel(), ys.ravel(), np.full(n * n, z)], 1)
    a = (np.arange(n - 1)[:, None] * n + np.arange(n - 1)[None]).ravel()
    faces = np.concatenate([np.stack([a, a + 1, a + n + 1], 1), np.stack([a, a + n + 1, a + n], 1)])
    return verts, faces


def test_self_occlusion_drops_hidden_samples():
    """A small plate 0.1 in front of a large one, both all 'brow': the covered part of the back plate is hidden."""
    back_v, back_f = _plate(-1, 1, -0.5, 0.5, 0.0)
    front_v, front_f = _plate(-0.3, 0.3, -0.2, 0.2, 0.1)
    mesh = trimesh.Trimesh(np.concatenate([back_v, front_v]), np.concatenate([back_f, front_f + len(back_v)]))
    head = Head(mesh, np.ones(len(mesh.vertices), dtype=bool), name="plates")
    lifter = RootLifter(head, num_samples=50_000, seed=0)
    for scale in (1, 4):  # 384×160 and 1536×640: the cell grows with the projected sample spacing
        cam = Camera.from_look_at([0, 0, 4], [0, 0, 0], FOCAL * scale, WIDTH * scale, HEIGHT * scale)
        points, _, _ = lifter.visible_samples(cam)
        on_front = points[:, 2] > 0.05
        assert on_front.sum() == (lifter.points[:, 2] > 0.05).sum()  # the front plate is all visible
        # back samples whose view ray crosses the front plate (its shadow: |x| < 0.3·4/3.9, |y| < 0.2·4/3.9)
        covered = ~on_front & (np.abs(points[:, 0]) < 0.3077) & (np.abs(points[:, 1]) < 0.2051)
        assert covered.sum() <= 20  # of 5,572: measured 11 (384×160) and 4 (1536×640); per-pixel 3,059 / 5,344
        two_px = 2 * 4.0 / (FOCAL * scale)  # 2 px at the back plate's depth
        inner = covered & (np.abs(points[:, 0]) < 0.3077 - two_px) & (np.abs(points[:, 1]) < 0.2051 - two_px)
        assert inner.sum() <= 2  # the survivors sit at the shadow's edge (measured 0 and 2)
        literal = RootLifter(head, num_samples=50_000, seed=0, cell_px=1.0, radius=0).visible_samples(cam)[0]
        assert (
            (literal[:, 2] < 0.05) & (np.abs(literal[:, 0]) < 0.3077) & (np.abs(literal[:, 1]) < 0.2051)
        ).sum() > 1000  # why the 3×3 neighbourhood: a z-buffer of points has holes
        assert (~on_front).sum() > 30_000  # the rest of the back plate is kept
        rng = np.random.default_rng(1)
        xy = rng.uniform([-0.27, -0.17], [0.27, 0.17], size=(300, 2))
        roots, _ = project(np.concatenate([xy, np.full((300, 1), 0.1)], 1), cam.P)
        lifted, _ = lifter.lift(roots, cam)
        assert np.abs(lifted[:, 2] - 0.1).max() < 1e-9  # roots on the front plate lift onto it


def test_zbuffer_keep():
    uv = np.array([[10.2, 5.1], [9.8, 4.9], [10.0, 5.0], [30.0, 5.0]])
    depth = np.array([2.0, 2.5, 2.005, 9.0])
    np.testing.assert_array_equal(zbuffer_keep(uv, depth, 1.0, 0.01), [True, False, True, True])
    np.testing.assert_array_equal(zbuffer_keep(uv, depth, 1.0, 1.0), [True, True, True, True])
    # an oblique plane (normal n, seen at cos 0.2 by a camera on +z): along -t it recedes by ~1 per unit
    n = np.array([0.0, 0.98, 0.2]) / np.linalg.norm([0.0, 0.98, 0.2])
    t = np.array([0.0, -0.2, 0.98]) / np.linalg.norm([0.0, -0.2, 0.98])
    pts = np.stack([np.zeros(3), -0.05 * t, -0.03 * t - 0.05 * n])  # front, on the plane, 0.05 behind it
    dep = 4.0 - pts[:, 2]
    cell_uv = np.zeros((3, 2))  # all in one cell
    np.testing.assert_array_equal(zbuffer_keep(cell_uv, dep, 1.0, 0.01), [True, False, False])
    normals = np.repeat(n[None], 3, 0)
    np.testing.assert_array_equal(zbuffer_keep(cell_uv, dep, 1.0, 0.01, pts, normals), [True, True, False])
    assert zbuffer_keep(np.zeros((0, 2)), np.zeros(0)).shape == (0,)


def test_cell_size_follows_the_projected_spacing(lifter):
    cam = dataset_camera(0.0, 0.0)
    scale = pixels_per_unit(cam, TARGET)
    assert scale == pytest.approx(FOCAL / 4.0, rel=1e-3)
    spacing_px = lifter.spacing * pixels_per_unit(cam, lifter.points.mean(0))
    assert 0.9 < spacing_px < 1.1  # samples ~1 px apart on screen at the dataset's size
    assert lifter.cell_size(cam) == max(1.0, spacing_px)
    big = Camera.from_look_at(cam.center, TARGET, FOCAL * 4, WIDTH * 4, HEIGHT * 4)
    assert lifter.cell_size(big) == pytest.approx(4 * spacing_px)
    assert RootLifter(lifter.head, num_samples=2000, cell_px=1.0).cell_size(cam) == 1.0


# ----------------------------------------------------------------------------- (c) empty
@pytest.mark.parametrize("empty", [np.zeros((0, 2)), [], np.zeros(0)])
def test_empty_roots(lifter, empty):
    points, dist = lifter.lift(empty, dataset_camera(0.0, 0.0))
    assert points.shape == (0, 3) and dist.shape == (0,)
    points, dist, normals = lifter.lift(empty, dataset_camera(0.0, 0.0), return_normals=True)
    assert normals.shape == (0, 3)


def test_bad_roots_shape(lifter):
    with pytest.raises(ValueError, match=r"\(n, 2\)"):
        lifter.lift(np.zeros((3, 3)), dataset_camera(0.0, 0.0))


# ----------------------------------------------------------------------------- (d) determinism
def test_deterministic(head, lifter):
    cams = [dataset_camera(5.0, 10.0), dataset_camera(-3.0, 4.0)]
    rng = np.random.default_rng(2)
    roots = rng.uniform([40, 20], [340, 140], size=(400, 2))
    again = RootLifter(head, num_samples=50_000, seed=0)
    np.testing.assert_array_equal(again.points, lifter.points)
    for cam in cams + cams[::-1]:  # switching views (the per-view cache) changes nothing
        a, da = lifter.lift(roots, cam)
        b, db = again.lift(roots, cam)
        np.testing.assert_array_equal(a, b)
        np.testing.assert_array_equal(da, db)
    other = RootLifter(head, num_samples=50_000, seed=1)
    assert not np.array_equal(other.lift(roots, cams[0])[0], lifter.lift(roots, cams[0])[0])


def test_an_open_head_lifts_like_the_closed_one(head, lifter):
    """Nothing needs the head closed (visibility is a z-buffer of the samples): the front half of the head,
    an open face scan like FaceScape's, draws the same samples and lifts every root to the same point."""
    front = head.mesh.copy()
    front.update_faces(head.mesh.triangles_center[:, 2] > 0.0)
    assert not front.is_watertight
    open_head = Head(front, head.brow_mask, name="front half")
    camera = dataset_camera(5.0, 10.0)
    _, uv, _ = visible_test_roots(head, camera, count=500)
    closed_points, closed_dist = lifter.lift(uv, camera)
    open_points, open_dist = RootLifter(open_head, num_samples=50_000, seed=0).lift(uv, camera)
    np.testing.assert_allclose(open_points, closed_points, atol=1e-12)
    np.testing.assert_allclose(open_dist, closed_dist, atol=1e-9)


def test_a_head_wound_inward_is_refused(head):
    """Inverted winding flips every normal into the head: no brow sample would face a camera and each lift
    would come back NaN. The head is refused, naming it and the fix, before any of that."""
    inverted = head.mesh.copy()
    inverted.invert()
    expected = r"^inverted\.ply: the brow region's normals point into the head .*mesh\.invert\(\)"
    with pytest.raises(DataError, match=expected):
        Head(inverted, head.brow_mask, name="inverted.ply")
