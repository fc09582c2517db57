"""The procedural dataset: realism invariants, determinism, atomicity, splits."""

import json

import numpy as np
import pytest
import trimesh

from ems_lightning.data.brows import _tangent_frames, generate_eyebrow, sample_identity_style
from ems_lightning.data.density import density_map
from ems_lightning.data.format import read_dataset_index, read_fibers, read_view
from ems_lightning.data.generate import generate_dataset, identity_splits
from ems_lightning.data.lengths import PAPER_LEVEL_SHARES, length_quantile, level_histogram, total_variation
from ems_lightning.data.render import decode_orientation, project_roots, rasterize_fibers
from ems_lightning.data.synth_config import SynthConfig
from ems_lightning.errors import ConfigError, DataError
from ems_lightning.geometry import Camera, fiber_lengths, length_levels, procedural_head, project
from ems_lightning.geometry.head import EYE_INNER_X, EYE_WIDTH, Head


@pytest.fixture(scope="module")
def brow():
    head = procedural_head()
    samples = head.brow_samples(20_000, seed=0)
    rng = np.random.default_rng(11)
    style = sample_identity_style(rng, 973.6, 1.0)
    fibers, info = generate_eyebrow(rng, head, samples, style, 0.0008)
    return head, samples, style, fibers, info


def test_length_quantile_reproduces_the_paper_table():
    u = np.random.default_rng(0).random(400_000)
    shares = level_histogram(length_levels(length_quantile(u)))
    assert total_variation(shares) < 0.005
    assert PAPER_LEVEL_SHARES.sum() == pytest.approx(1.0)


def test_total_variation_hand_computed():
    assert total_variation(np.array([0.5, 0.5]), np.array([1.0, 0.0])) == pytest.approx(0.5)


def test_fibers_have_20_points_roots_on_the_brow_bone_and_stay_outside(brow):
    head, _, _, fibers, _ = brow
    assert fibers.shape[1:] == (20, 3) and fibers.dtype == np.float32
    _, dist, _ = trimesh.proximity.closest_point(head.mesh, fibers[:, 0].astype(np.float64))
    assert dist.max() <= 1e-3
    body = fibers[:, 1:].reshape(-1, 3)[::3].astype(np.float64)
    assert trimesh.proximity.signed_distance(head.mesh, body).max() < 0  # trimesh: > 0 is inside
    seg = np.linalg.norm(np.diff(fibers, axis=1), axis=-1)
    assert (seg.std(1) / seg.mean(1)).max() < 0.05  # arc-length resampled


def _initial_angles(fibers, normals, side):
    lateral_sign = np.where(side == 0, np.sign(fibers[:, 0, 0]), side).astype(np.float64)
    lateral, up, normal = _tangent_frames(normals, lateral_sign)
    d = fibers[:, 1] - fibers[:, 0]
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    in_plane = np.degrees(np.arctan2((d * up).sum(1), (d * lateral).sum(1)))
    elevation = np.degrees(np.arcsin(np.clip((d * normal).sum(1), -1, 1)))
    return in_plane, elevation


def test_growth_directions_by_region(brow):
    _, samples, style, fibers, info = brow
    _, normals, _ = samples.closest(fibers[:, 0].astype(np.float64))
    angle, elevation = _initial_angles(fibers.astype(np.float64), normals, info["side"])
    t, w, side = info["t"], info["w"], info["side"]
    brow_fibers = side != 0
    head_region = brow_fibers & (t < 0.06)
    lower_body = brow_fibers & (t > 0.3) & (t < 0.6) & (w < -0.2)
    upper_body = brow_fibers & (t > 0.3) & (t < 0.6) & (w > 0.2)
    tail = brow_fibers & (t > 0.9)
    # medians inside the specified ranges (a step's bending and lifting blur single fibers a little)
    assert 60 <= np.median(angle[head_region]) <= 90
    assert 15 <= np.median(angle[lower_body]) <= 30
    assert -25 <= np.median(angle[upper_body]) <= -10
    assert -30 <= np.median(angle[tail]) <= -10
    assert np.median(angle[side == 0]) > 70  # glabella fibers point up
    lo, hi = style.elevation_range
    assert 5 <= lo and hi <= 20
    assert np.percentile(elevation, 5) >= 2 and np.percentile(elevation, 95) <= 21


def test_brow_shape_arch_and_profiles(brow):
    _, _, style, fibers, info = brow
    shape = style.shape
    arch_fraction = (shape.x_arch - EYE_INNER_X) / EYE_WIDTH
    assert 0.93 <= arch_fraction <= 0.98
    # the template's centre line peaks at the arch ...
    t = np.linspace(0.0, 1.0, 2001)
    x = shape.x_head + t * (shape.x_tail - shape.x_head)
    assert x[shape.centerline(t).argmax()] == pytest.approx(shape.x_arch, abs=1e-3)
    # ... and the right brow's roots lie on the template: |x| along the brow, y across its band
    right = info["side"] == 1
    roots, t_root, w_root = fibers[right, 0].astype(np.float64), info["t"][right], info["w"][right]
    np.testing.assert_allclose(roots[:, 0], shape.x_head + t_root * (shape.x_tail - shape.x_head), atol=1e-6)
    np.testing.assert_allclose(roots[:, 1], shape.centerline(t_root) + w_root * shape.thickness(t_root), atol=1e-6)
    t = info["t"][info["side"] != 0]
    hist, _ = np.histogram(t, bins=10, range=(0, 1))
    assert hist[3:7].mean() > 1.5 * hist[0] and hist[3:7].mean() > 2 * hist[9]  # dense body, sparse ends
    right, left = fibers[info["side"] == 1], fibers[info["side"] == -1]
    assert abs(len(right) - len(left)) < 0.15 * len(fibers)
    assert right[:, 0, 1].mean() == pytest.approx(left[:, 0, 1].mean(), abs=0.03)  # correlated, mild asymmetry


def test_styles_span_short_sparse_to_long_bushy():
    head = procedural_head()
    samples = head.brow_samples(20_000, seed=0)
    stats = []
    for seed in range(12):
        rng = np.random.default_rng(seed)
        style = sample_identity_style(rng, 973.6, 0.35)
        fibers, _ = generate_eyebrow(rng, head, samples, style, 0.0008)
        stats.append((style.style, len(fibers), fiber_lengths(fibers).mean()))
    stats = np.array(sorted(stats))
    assert stats[-3:, 1].mean() > 1.8 * stats[:3, 1].mean()  # bushy styles have more fibers
    assert stats[-3:, 2].mean() > stats[:3, 2].mean()  # ... and longer ones
    assert 400 < stats[:, 1].mean() < 1600


def test_few_fibers_leave_each_brow_at_least_one():
    """The smallest valid ``mean_fibers`` can draw fewer fibers than glabella ones, or round a brow's
    share to none: each brow still gets a fiber and the style's glabella count is the one generated."""
    head = procedural_head()
    samples = head.brow_samples(5_000, seed=0)
    for seed in range(30):
        rng = np.random.default_rng(seed)
        style = sample_identity_style(rng, 10.0, 1.0)
        fibers, info = generate_eyebrow(rng, head, samples, style, 0.0008)
        assert len(fibers) == style.num_fibers
        assert (info["side"] == 0).sum() == style.between_brows <= style.num_fibers - 2
        assert (info["side"] == 1).sum() >= 1 and (info["side"] == -1).sum() >= 1


def test_dataset_layout_and_views(tiny_dataset, tiny_config):
    index = read_dataset_index(tiny_dataset)
    assert index["config_hash"] == tiny_config.config_hash()
    models = [m for split in index["splits"].values() for m in split]
    assert len(models) == 2 * tiny_config.num_identities
    for model in models:
        mdir = tiny_dataset / "models" / model
        meta = json.loads((mdir / "meta.json").read_text())
        assert meta["flip"] == model.endswith("_flip")
        fibers = read_fibers(mdir / "fibers.npy")
        head = Head.load(tiny_dataset / meta["head"])
        centre = fibers[:, 0].mean(0)
        for k in range(tiny_config.views_per_model):
            view = read_view(mdir / "views" / str(k), len(fibers))
            cam = view.camera
            assert np.linalg.norm(cam.center - centre) == pytest.approx(tiny_config.camera_radius, rel=1e-5)
            off = cam.center - centre
            azimuth = np.degrees(np.arctan2(off[0], off[2]))
            polar = np.degrees(np.arcsin(off[1] / np.linalg.norm(off)))
            assert abs(azimuth) <= 10 + 1e-6 and abs(polar) <= 15 + 1e-6
            uv, _ = project(centre[None].astype(np.float64), cam.P)  # the ray passes through the centre
            assert uv[0] == pytest.approx([(cam.width - 1) / 2, (cam.height - 1) / 2], abs=1e-3)
            assert view.roots2d[:, :2] == pytest.approx(project(fibers[:, 0], cam.P)[0], abs=1e-3)
            assert 0.0 < view.roots2d[:, 2].mean() < 0.9  # roots are partly occluded by fibers
        assert len(head.mesh.vertices) > 1000


def test_flipped_model_mirrors_the_original(tiny_dataset):
    index = read_dataset_index(tiny_dataset)
    orig = next(m for m in index["splits"]["train"] if m.endswith("_orig"))
    a = read_fibers(tiny_dataset / "models" / orig / "fibers.npy")
    b = read_fibers(tiny_dataset / "models" / orig.replace("_orig", "_flip") / "fibers.npy")
    assert b == pytest.approx(a * np.array([-1, 1, 1], np.float32))


def test_rasterizer_orientation_and_occlusion():
    cam = Camera.from_look_at([0, 0, 5], [0, 0, 0], 200.0, 101, 101)
    t = np.linspace(-0.2, 0.2, 20)[:, None]
    front = np.hstack([t, 0.5 * t, np.full_like(t, 0.05)])  # nearer the camera
    back = np.hstack([t, -t, np.zeros_like(t)])
    raster = rasterize_fibers(np.stack([front, back]), cam)
    # the crossing pixel (image centre) shows the front fiber; v points down so +y slopes give -θ
    assert raster.nearest_fiber.reshape(101, 101)[50, 50] == 0
    theta_front = np.mod(np.arctan2(-0.5, 1.0), np.pi)
    assert raster.theta[50, 50] == pytest.approx(theta_front, abs=0.02)
    theta_back = np.mod(np.arctan2(1.0, 1.0), np.pi)
    far_from_crossing = raster.theta[44, 44]  # on the back fiber only: x = -0.15 -> u = v = 44
    assert raster.mask[44, 44] and far_from_crossing == pytest.approx(theta_back, abs=0.02)
    # a root under the front fiber is hidden; the front fiber's own root is visible
    roots = np.array([[0.0, 0.0, -0.01], front[0]])
    normals = np.array([[0.0, 0.0, 1.0], [0.0, 0.0, 1.0]])
    vis = project_roots(roots, normals, cam, raster)[:, 2]
    assert vis.tolist() == [0.0, 1.0]


def test_stored_orientation_map_equals_rendering(tiny_dataset):
    index = read_dataset_index(tiny_dataset)
    mdir = tiny_dataset / "models" / index["splits"]["train"][0]
    fibers = read_fibers(mdir / "fibers.npy").astype(np.float64)
    view = read_view(mdir / "views" / "0", len(fibers))
    raster = rasterize_fibers(fibers, view.camera)
    stored = decode_orientation(view.orientation_rgb)
    assert np.array_equal(stored[0] > 0.5, raster.mask)
    m = raster.mask
    err = np.degrees(np.abs(np.angle(np.exp(1j * (np.arctan2(stored[2], stored[1])[m] - 2 * raster.theta[m]))))) / 2
    assert err.max() < 1.0  # 8-bit quantisation only
    assert np.array_equal(stored[0] > 0.5, view.mask > 127)


def test_adaptive_kernels_follow_the_formula_where_no_clamp_applies():
    """σ_i = β · mean distance to the k nearest roots (the crowd-counting geometry-adaptive kernel), each
    kernel a Gaussian truncated at 3σ and normalised to one root. Roots 6-9 px apart give σ between the
    clamps; a loop over every pixel of the image is the reference."""
    roots = np.array([[20.3, 20.0], [27.0, 21.1], [19.6, 28.4], [30.2, 29.0]])
    beta, k = 0.3, 2
    dist = np.linalg.norm(roots[:, None] - roots[None], axis=-1)
    sigma = beta * np.sort(dist, 1)[:, 1:k + 1].mean(1)
    assert (sigma > 1.0).all() and (sigma < 4.0).all()  # the formula, not a clamp, sets every width
    height, width = 48, 56
    v, u = np.mgrid[0:height, 0:width]
    expected = np.zeros((height, width))
    for (ru, rv), s in zip(roots, sigma, strict=True):
        d2 = (u - ru) ** 2 + (v - rv) ** 2
        kernel = np.exp(-d2 / (2 * s**2)) * (d2 <= (3 * s) ** 2)
        expected += kernel / kernel.sum()
    got = density_map(roots, height, width, k=k, beta=beta, sigma_min=1.0, sigma_max=4.0)
    np.testing.assert_allclose(got, expected, atol=1e-6)


def test_density_integral_counts_roots_in_the_image(tiny_dataset):
    index = read_dataset_index(tiny_dataset)
    view = read_view(tiny_dataset / "models" / index["splits"]["train"][0] / "views" / "1")
    roots = view.roots2d[:, :2]
    h, w = view.camera.height, view.camera.width
    inside = (roots[:, 0] > -0.5) & (roots[:, 0] < w - 0.5) & (roots[:, 1] > -0.5) & (roots[:, 1] < h - 0.5)
    dens = density_map(roots, h, w)
    assert dens.sum() == pytest.approx(inside.sum(), rel=1e-5)
    # adaptive kernels: σ = 0.3 × the mean distance to the k = 2 nearest roots, clamped to [0.8, 6] px.
    # The lone root (≈ 40 px from the others) gets σ = 6, a peak of ≈ 1/(2π·6²) (the 3σ window adds
    # ~1 %); the three crowded roots, 1–1.4 px apart, get σ = 0.8 and a far higher peak (a fixed σ of
    # 6 would give a ratio of 3).
    roots = np.array([[20.0, 20.0], [21.0, 20.0], [20.0, 21.0], [60.0, 20.0]])
    crowded = density_map(roots, 40, 80, k=2, sigma_max=6)
    assert crowded[20, 60] == pytest.approx(1 / (2 * np.pi * 36), rel=0.02)
    assert crowded[20, 20] > 50 * crowded[20, 60]
    lone = density_map(roots[3:], 40, 80, k=2, sigma_max=6)  # one root alone: σ = sigma_max
    np.testing.assert_allclose(crowded[:, 42:], lone[:, 42:], rtol=1e-5)


def test_a_kernel_narrower_than_a_pixel_keeps_its_root_on_the_nearest_pixel():
    """σ = 0.15 px: 3σ reaches no pixel centre of a root at (10.4, 5.4) (the nearest lies 0.57 px away),
    and the map still counts it, on that pixel."""
    roots = np.array([[10.4, 5.4], [30.0, 12.0]])
    dens = density_map(roots, 20, 40, sigma_min=0.15, sigma_max=0.15)
    assert dens.sum() == pytest.approx(2.0) and dens[5, 10] == pytest.approx(1.0)
    assert dens[12, 30] == pytest.approx(1.0)  # on a pixel centre: its own pixel, as before


def test_same_seed_same_bytes_and_different_seed_differs(tmp_path):
    cfg = SynthConfig(seed=5, num_identities=2, val_identities=0, test_identities=1, views_per_model=1,
                      image_width=128, image_height=64, head_samples=5000)
    a = generate_dataset(cfg, tmp_path / "a")
    b = generate_dataset(cfg, tmp_path / "b", workers=2)
    assert a["content_hash"] == b["content_hash"]
    for f in (tmp_path / "a").rglob("*.npy"):
        assert f.read_bytes() == (tmp_path / "b" / f.relative_to(tmp_path / "a")).read_bytes()
    c = generate_dataset(SynthConfig(**{**cfg.to_json(), "seed": 6}), tmp_path / "c")
    assert c["content_hash"] != a["content_hash"] and c["config_hash"] != a["config_hash"]


def test_generation_is_atomic(tmp_path, monkeypatch):
    import ems_lightning.data.generate as gen

    cfg = SynthConfig(num_identities=3, val_identities=0, test_identities=1, views_per_model=1,
                      image_width=96, image_height=48, head_samples=5000)
    calls = {"n": 0}
    real = gen.generate_identity

    def flaky(*args):
        calls["n"] += 1
        if calls["n"] == 2:
            raise KeyboardInterrupt  # interrupted half-way
        return real(*args)

    monkeypatch.setattr(gen, "generate_identity", flaky)
    with pytest.raises(KeyboardInterrupt):
        gen.generate_dataset(cfg, tmp_path / "ds")
    assert not (tmp_path / "ds").exists()
    assert list(tmp_path.iterdir()) == []  # no partial folder left behind
    monkeypatch.setattr(gen, "generate_identity", real)
    gen.generate_dataset(cfg, tmp_path / "ds")
    with pytest.raises(DataError, match="already exists"):
        gen.generate_dataset(cfg, tmp_path / "ds")


def test_splits_are_by_identity_with_paper_proportions():
    cfg = SynthConfig(num_identities=400, val_identities=0, test_identities=33)
    splits = identity_splits(cfg)
    assert sum(v == "test" for v in splits.values()) * 2 * 3 == 198
    assert sum(v == "train" for v in splits.values()) * 2 * 3 == 2202


def test_identity_never_straddles_splits(tiny_dataset):
    index = read_dataset_index(tiny_dataset)
    owner = {}
    for split, models in index["splits"].items():
        for m in models:
            ident = m.split("_")[0]
            assert owner.setdefault(ident, split) == split


@pytest.mark.parametrize(
    "key,value,match",
    [
        ("num_identities", 0, "data.num_identities must be >= 1"),
        ("image_width", 0, "data.image_width"),
        ("views_per_model", -2, "data.views_per_model"),
        ("test_identities", -1, "data.test_identities"),
        ("num_identities", "many", "data.num_identities must be of type int"),
        ("flip", "yes", "data.flip must be of type bool"),
    ],
)
def test_invalid_generator_values_name_the_key(key, value, match):
    with pytest.raises(ConfigError, match=match):
        SynthConfig.from_cfg({key: value})


def test_camera_json_written_matches_camera(tiny_dataset):
    index = read_dataset_index(tiny_dataset)
    data = json.loads((tiny_dataset / "models" / index["splits"]["test"][0] / "views/0/camera.json").read_text())
    cam = Camera.from_json(data)
    assert set(data) == {"P", "width", "height"} and cam.P.shape == (3, 4)
    # the stored P is the camera the roots were drawn with: it projects the 3D roots onto roots2d
    model = tiny_dataset / "models" / index["splits"]["test"][0]
    view = read_view(model / "views" / "0")
    uv, depth = project(read_fibers(model / "fibers.npy")[:, 0], cam.P)
    assert (depth > 0).all() and (cam.width, cam.height) == (view.camera.width, view.camera.height)
    np.testing.assert_allclose(uv, view.roots2d[:, :2], atol=1e-3)


def test_preview_draws_each_root_as_cv2s_radius_one_disc():
    """The vectorised root drawing paints what one cv2.circle per root paints (visible over hidden)."""
    import cv2
    import torch

    from ems_lightning.data.preview import draw_roots

    rng = np.random.default_rng(0)
    h, w = 20, 30
    uv = rng.uniform(-1.5, [w + 0.5, h + 0.5], size=(60, 2))
    visible = rng.random(60) < 0.5
    roots2d = torch.from_numpy(np.column_stack([uv, visible]))
    base = rng.uniform(0, 90, size=(h, w, 3))
    reference = base.copy()
    for u, v, vis in sorted(roots2d.numpy(), key=lambda r: r[2]):  # hidden first, then visible on top
        cv2.circle(reference, (int(round(u)), int(round(v))), 1, (0, 255, 0) if vis else (255, 60, 60), -1)
    drawn = draw_roots(base, roots2d)
    np.testing.assert_array_equal(drawn, reference)
    assert not np.shares_memory(drawn, base) and (drawn != base).any()


def test_a_cache_folder_without_dataset_json_is_left_and_named(tmp_path):
    """train/evaluate never replace a cache folder that holds files but no finished dataset: they say how."""
    from ems_lightning.data.generate import synth_dataset, synth_dataset_path

    cfg = SynthConfig(num_identities=3, val_identities=1, test_identities=1, views_per_model=1)
    folder = synth_dataset_path(cfg, tmp_path)
    folder.mkdir(parents=True)
    (folder / "notes.txt").write_text("mine")
    with pytest.raises(DataError, match="a cache folder without dataset.json, not a finished dataset; remove it"):
        synth_dataset(cfg, tmp_path)
    assert (folder / "notes.txt").read_text() == "mine"


def test_a_damaged_fibers_file_in_the_statistics_is_a_data_error_naming_it(tiny_dataset, tmp_path):
    """``synth`` on a cached dataset reads every fibers.npy for its statistics: a damaged one names the file."""
    import shutil

    from ems_lightning.data.format import read_dataset_index
    from ems_lightning.tasks.synth import dataset_statistics

    root = tmp_path / "copy"
    shutil.copytree(tiny_dataset, root)
    index = read_dataset_index(root)
    assert dataset_statistics(root, index)["num_models"] == 6
    model = index["splits"]["train"][0]
    damaged = root / "models" / model / "fibers.npy"
    damaged.write_bytes(damaged.read_bytes()[:100])
    with pytest.raises(DataError, match=f"{damaged}: cannot read"):
        dataset_statistics(root, index)
