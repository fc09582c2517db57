"""Behavioural tests of :class:`ems_lightning.data.augment.BatchAugment`.

The synthetic batches are rendered from 3D points and segments seen by a real camera,
so every check compares the augmented images with the augmented camera ``A @ P``.
"""

from __future__ import annotations

import cv2
import numpy as np
import pytest
import torch

from ems_lightning.data.augment import BatchAugment, affine_about_centre
from ems_lightning.errors import ConfigError
from ems_lightning.geometry.camera import Camera, project

H, W = 64, 96


def make_camera() -> Camera:
    return Camera.from_look_at(eye=[0, 0, 4], target=[0, 0, 0], focal=80, width=W, height=H)


def batch_P(cam: Camera, b: int) -> torch.Tensor:
    return torch.as_tensor(cam.P, dtype=torch.float32).expand(b, 3, 4).clone()


def separated_points(rng: np.random.Generator, cam: Camera, k: int, min_px: float) -> np.ndarray:
    """k world points near the origin whose projections are at least min_px apart."""
    pts: list[np.ndarray] = []
    while len(pts) < k:
        p = rng.uniform([-0.6, -0.6, -0.3], [0.6, 0.6, 0.3])
        uv = project(p[None], cam.P)[0][0]
        if all(np.linalg.norm(uv - project(q[None], cam.P)[0][0]) >= min_px for q in pts):
            pts.append(p)
    return np.stack(pts)


def gaussians(uv: np.ndarray, sigma: float, normalise: bool) -> np.ndarray:
    """(K, 2) pixel centres → (H, W) image: max of unit-peak blobs, or a sum of unit-mass ones."""
    vv, uu = np.mgrid[0:H, 0:W].astype(np.float64)
    g = np.exp(-((uu[None] - uv[:, 0, None, None]) ** 2 + (vv[None] - uv[:, 1, None, None]) ** 2) / (2 * sigma**2))
    if normalise:
        return (g / g.sum(axis=(1, 2), keepdims=True)).sum(0)
    return g.max(0)


def encode(theta: np.ndarray, mask: np.ndarray) -> np.ndarray:
    return np.stack([mask, np.cos(2 * theta) * mask, np.sin(2 * theta) * mask])


def full_batch(seed: int = 0, b: int = 4, n: int = 5) -> dict:
    g = torch.Generator().manual_seed(seed)
    mask = (torch.rand(b, 1, H, W, generator=g) > 0.6).float()
    theta = torch.rand(b, 1, H, W, generator=g) * torch.pi
    return {
        "orientation": torch.cat([mask, torch.cos(2 * theta) * mask, torch.sin(2 * theta) * mask], 1),
        "mask": mask,
        "photo": torch.rand(b, 1, H, W, generator=g),
        "density": torch.rand(b, 1, H, W, generator=g) * 1e-3,
        "P": batch_P(make_camera(), b),
        "roots2d": torch.cat([torch.rand(b, n, 2, generator=g) * 50, torch.ones(b, n, 1)], -1),
        "root_valid": torch.ones(b, n, dtype=torch.bool),
        "fibers": torch.randn(b, n, 20, 3, generator=g),
        "fiber_counts": torch.full((b,), n),
        "index": torch.arange(b),
    }


def undirected_deg(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    d = np.angle(np.exp(2j * (a - b))) / 2
    return np.degrees(np.abs(d))


# --------------------------------------------------------------------------- geometry


def test_affine_about_centre_convention():
    """Rotation turns +u toward +v about ((W-1)/2, (H-1)/2); a flip maps u → W-1-u."""
    one = torch.ones(1, dtype=torch.float64)
    zero = torch.zeros(1, dtype=torch.float64)
    rot = affine_about_centre(
        one * np.pi / 2, one, torch.zeros(1, 2, dtype=torch.float64), torch.zeros(1, dtype=torch.bool), H, W
    )[0].numpy()
    c = np.array([(W - 1) / 2, (H - 1) / 2, 1.0])
    np.testing.assert_allclose(rot @ c, c, atol=1e-12)
    np.testing.assert_allclose(rot @ (c + [1, 0, 0]), c + [0, 1, 0], atol=1e-12)  # +u → +v
    flip = affine_about_centre(
        zero, one, torch.zeros(1, 2, dtype=torch.float64), torch.ones(1, dtype=torch.bool), H, W
    )[0].numpy()
    np.testing.assert_allclose(flip, [[-1, 0, W - 1], [0, 1, 0], [0, 0, 1]], atol=1e-12)


def test_hflip_is_exactly_an_image_flip():
    batch = full_batch(b=8)
    torch.manual_seed(3)
    aug = BatchAugment(rotation_deg=0, scale=(1, 1), translate_frac=0, hflip=True, p_geometric=1.0)
    out = aug(batch)
    flipped = torch.linalg.det(out["image_transform"][:, :2, :2]) < 0
    assert 0 < int(flipped.sum()) < 8
    expected_A = torch.tensor([[-1.0, 0, W - 1], [0, 1, 0], [0, 0, 1]])
    torch.testing.assert_close(out["image_transform"][flipped], expected_A.expand(int(flipped.sum()), 3, 3))
    torch.testing.assert_close(out["image_transform"][~flipped], torch.eye(3).expand(int((~flipped).sum()), 3, 3))
    sign = torch.tensor([1.0, 1.0, -1.0])[:, None, None]  # a mirror negates sin 2θ
    for i in range(8):
        f = bool(flipped[i])
        ref_photo = batch["photo"][i].flip(-1) if f else batch["photo"][i]
        ref_ori = batch["orientation"][i].flip(-1) * sign if f else batch["orientation"][i]
        torch.testing.assert_close(out["photo"][i], ref_photo, atol=1e-4, rtol=0)
        torch.testing.assert_close(out["orientation"][i], ref_ori, atol=1e-4, rtol=0)
        torch.testing.assert_close(out["mask"][i], batch["mask"][i].flip(-1) if f else batch["mask"][i])


def test_projection_consistency():
    """Roots projected with the augmented P land on the augmented roots2d and on the warped blobs."""
    cam = make_camera()
    rng = np.random.default_rng(0)
    b, k, n = 8, 6, 8
    pts = np.stack([separated_points(rng, cam, k, min_px=9.0) for _ in range(b)])  # (B, K, 3)
    uv, _ = project(pts, cam.P)
    photo = np.stack([gaussians(uv[i], 1.5, normalise=False) for i in range(b)])[:, None]
    roots = np.zeros((b, n, 3))
    roots[:, :k, :2] = uv
    roots[:, :k, 2] = rng.integers(0, 2, size=(b, k))
    valid = np.zeros((b, n), dtype=bool)
    valid[:, :k] = True
    fibers = torch.randn(b, n, 20, 3)
    batch = {
        "photo": torch.as_tensor(photo, dtype=torch.float32),
        "P": batch_P(cam, b),
        "roots2d": torch.as_tensor(roots, dtype=torch.float32),
        "root_valid": torch.as_tensor(valid),
        "fibers": fibers,
        "index": torch.arange(b),
    }
    torch.manual_seed(1)
    aug = BatchAugment(rotation_deg=15, scale=(0.9, 1.1), translate_frac=0.05, hflip=True, p_geometric=1.0)
    out = aug(batch)
    A = out["image_transform"].double().numpy()
    det = np.linalg.det(A[:, :2, :2])
    assert (det < 0).any() and (det > 0).any()
    assert out["fibers"] is fibers and out["index"] is batch["index"]
    np.testing.assert_allclose(out["P"].double().numpy(), np.stack([cam.transformed(a).P for a in A]), atol=1e-4)

    uv_aug, depth = project(pts, out["P"].double().numpy())
    roots_aug = out["roots2d"].double().numpy()
    root_err = np.abs(uv_aug - roots_aug[:, :k, :2]).max()
    assert root_err < 0.5, root_err
    np.testing.assert_array_equal(roots_aug[:, :k, 2], roots[:, :k, 2])  # visibility kept
    np.testing.assert_array_equal(roots_aug[:, k:], 0.0)  # padded rows stay zero
    assert (depth > 0).all()

    img = out["photo"][:, 0].numpy()
    peak_err, offsets = 0.0, np.zeros((b, k, 2))
    for i in range(b):
        for j in range(k):
            cu, cv = np.round(uv_aug[i, j]).astype(int)
            assert 3 <= cu < W - 3 and 3 <= cv < H - 3
            win = img[i, cv - 3 : cv + 4, cu - 3 : cu + 4]
            dv, du = np.unravel_index(np.argmax(win), win.shape)
            peak = np.array([cu - 3 + du, cv - 3 + dv])
            peak_err = max(peak_err, float(np.linalg.norm(peak - uv_aug[i, j])))
            # sub-pixel peak: a parabola through the log intensities (exact for a Gaussian blob)
            lg = np.log(np.maximum(win[dv - 1 : dv + 2, du - 1 : du + 2], 1e-12))
            off_u = (lg[1, 0] - lg[1, 2]) / (2 * (lg[1, 0] - 2 * lg[1, 1] + lg[1, 2]))
            off_v = (lg[0, 1] - lg[2, 1]) / (2 * (lg[0, 1] - 2 * lg[1, 1] + lg[2, 1]))
            offsets[i, j] = peak + np.array([off_u, off_v]) - uv_aug[i, j]
    assert peak_err <= 1.0, peak_err
    # bilinear resampling "pixel-locks" a sub-pixel peak by up to ~0.1 px, with zero mean; a convention slip
    # (e.g. flipping/rotating about (W/2, H/2)) would shift every blob of a sample the same way by 0.1-1 px
    subpixel_err = float(np.linalg.norm(offsets, axis=-1).max())
    bias = float(np.linalg.norm(offsets.mean(1), axis=-1).max())
    assert subpixel_err < 0.2 and bias < 0.05, (subpixel_err, bias)
    print(
        f"projection: max |A@P roots - roots2d| = {root_err:.2e} px, max blob peak error = {peak_err:.3f} px, "
        f"sub-pixel blob error max {subpixel_err:.3f} px, per-sample bias max {bias:.3f} px"
    )


def render_segments(P: np.ndarray, segs: np.ndarray) -> np.ndarray:
    """Draw projected 3D segments (S, 2, 3) as 3-px lines and encode their double angle → (3, H, W)."""
    uv, _ = project(segs.reshape(-1, 3), P)
    uv = uv.reshape(-1, 2, 2)
    ori = np.zeros((3, H, W))
    for p0, p1 in uv:
        line = np.zeros((H, W), np.uint8)
        shift = 4  # sub-pixel end points
        q0, q1 = (tuple(int(round(c * 2**shift)) for c in p) for p in (p0, p1))
        cv2.line(line, q0, q1, 1, thickness=3, lineType=cv2.LINE_8, shift=shift)
        theta = np.arctan2(p1[1] - p0[1], p1[0] - p0[0])
        ori[:, line > 0] = encode(np.full(int(line.sum()), theta), np.ones(int(line.sum())))
    return ori


def segment_distance(pix: np.ndarray, seg: np.ndarray) -> np.ndarray:
    """Distance of pixels (M, 2) to 2D segments (S, 2, 2) → (M, S)."""
    a, d = seg[None, :, 0], seg[None, :, 1] - seg[None, :, 0]
    t = np.clip(((pix[:, None] - a) * d).sum(-1) / (d * d).sum(-1), 0, 1)
    return np.linalg.norm(pix[:, None] - (a + t[..., None] * d), axis=-1)


@pytest.mark.parametrize(
    "case",
    [
        dict(rotation_deg=15, scale=(0.9, 1.1), translate_frac=0.05, hflip=False),
        dict(rotation_deg=0, scale=(1.0, 1.0), translate_frac=0.0, hflip=True),
        dict(rotation_deg=15, scale=(0.9, 1.1), translate_frac=0.05, hflip=True),
    ],
    ids=["rotation", "hflip", "all"],
)
def test_orientation_matches_reprojected_segments(case):
    cam = make_camera()
    rng = np.random.default_rng(1)
    b = 6
    centres = np.array([[x, y, 0.0] for x in (-0.8, 0.8) for y in (-0.45, 0.45)])
    segs = []
    for _ in range(b):
        d = rng.normal(size=(4, 3)) * [1.0, 1.0, 0.4]
        d /= np.linalg.norm(d, axis=1, keepdims=True)
        c = centres + rng.uniform(-0.05, 0.05, size=centres.shape)
        segs.append(np.stack([c - 0.3 * d, c + 0.3 * d], axis=1))
    segs = np.stack(segs)  # (B, S, 2, 3)
    ori = np.stack([render_segments(cam.P, s) for s in segs])
    batch = {
        "orientation": torch.as_tensor(ori, dtype=torch.float32),
        "mask": torch.as_tensor(ori[:, :1], dtype=torch.float32),
        "P": batch_P(cam, b),
    }
    torch.manual_seed(2)
    out = BatchAugment(p_geometric=1.0, **case)(batch)
    if case["hflip"]:
        det = torch.linalg.det(out["image_transform"][:, :2, :2])
        assert (det < 0).any() and (det > 0).any()
    o = out["orientation"].double().numpy()
    m = out["mask"][:, 0].numpy() > 0.5
    np.testing.assert_array_equal(m, o[:, 0] >= 0.5)  # mask consistent with orientation channel 0
    P_aug = out["P"].double().numpy()
    errors, shifts = [], []
    for i in range(b):
        uv = project(segs[i].reshape(-1, 3), P_aug[i])[0].reshape(-1, 2, 2)
        expected = np.arctan2(uv[:, 1, 1] - uv[:, 0, 1], uv[:, 1, 0] - uv[:, 0, 0])
        uv0 = project(segs[i].reshape(-1, 3), cam.P)[0].reshape(-1, 2, 2)
        original = np.arctan2(uv0[:, 1, 1] - uv0[:, 0, 1], uv0[:, 1, 0] - uv0[:, 0, 0])
        shifts.append(undirected_deg(expected, original))
        vv, uu = np.nonzero(m[i])
        pix = np.stack([uu, vv], 1).astype(np.float64)
        dist = segment_distance(pix, uv)
        order = np.sort(dist, axis=1)
        inner = (uu >= 3) & (uu < W - 3) & (vv >= 3) & (vv < H - 3)
        keep = inner & (order[:, 0] <= 2.5) & (order[:, 1] > 5.0)
        assert keep.sum() > 50
        got = 0.5 * np.arctan2(o[i, 2, vv, uu], o[i, 1, vv, uu])
        errors.append(undirected_deg(got[keep], expected[dist[keep].argmin(1)]))
    err = np.concatenate(errors)
    med, p90 = float(np.median(err)), float(np.percentile(err, 90))
    assert med < 5.0 and p90 < 5.0, (med, p90)
    assert np.concatenate(shifts).max() > 5.0  # the transform really changed the orientations
    print(f"orientation[{case}]: median {med:.2e} deg, p90 {p90:.2e} deg, max {err.max():.2e} deg")


def test_density_integral_is_kept():
    cam = make_camera()
    rng = np.random.default_rng(3)
    b, k = 6, 5
    centre = np.array([(W - 1) / 2, (H - 1) / 2])
    dens = np.stack([gaussians(centre + rng.uniform(-12, 12, size=(k, 2)), 2.0, normalise=True) for _ in range(b)])[
        :, None
    ]
    batch = {"density": torch.as_tensor(dens, dtype=torch.float32), "P": batch_P(cam, b)}
    torch.manual_seed(4)
    out = BatchAugment(rotation_deg=15, scale=(0.8, 1.2), translate_frac=0.0, p_geometric=1.0)(batch)
    det = torch.linalg.det(out["image_transform"][:, :2, :2].double())
    assert (det - 1).abs().max() > 0.15  # the scale really changes areas
    rel = (out["density"].double().sum((1, 2, 3)) / batch["density"].double().sum((1, 2, 3)) - 1).abs()
    assert rel.max() < 0.02, rel
    print(f"density: max relative integral error {rel.max():.2e} (|det A| in [{det.min():.3f}, {det.max():.3f}])")
    # and the map moves with the image: an affine warp carries the density's centroid to A · centroid
    def centroid(maps):
        v, u = np.mgrid[0:maps.shape[-2], 0:maps.shape[-1]]
        mass = maps.sum((1, 2))
        return np.stack([(maps * u).sum((1, 2)) / mass, (maps * v).sum((1, 2)) / mass], 1)

    A = out["image_transform"].double().numpy()
    before, after = centroid(dens[:, 0]), centroid(out["density"][:, 0].double().numpy())
    expected = np.einsum("bij,bj->bi", A[:, :2, :2], before) + A[:, :2, 2]
    assert np.abs(after - expected).max() < 0.3, np.abs(after - expected).max()
    assert np.abs(expected - before).max() > 1.0  # the warp really moves it (by more than the tolerance)


# --------------------------------------------------------------------------- other behaviour


def all_features(**kw) -> BatchAugment:
    opts = dict(
        rotation_deg=15,
        scale=(0.9, 1.1),
        translate_frac=0.05,
        hflip=True,
        p_geometric=0.5,
        noise_std=0.05,
        blur_sigma=(0.5, 1.5),
        p_photometric=0.5,
        orientation_jitter_deg=5,
        mask_dropout_p=0.5,
        mask_dropout_size=(0.02, 0.1),
    )
    opts.update(kw)
    return BatchAugment(**opts)


def test_determinism_and_partial_application():
    batch = full_batch(b=8)
    aug = all_features(orientation_jitter_deg=0.0)
    torch.manual_seed(123)
    out1 = aug(batch)
    torch.manual_seed(123)
    out2 = aug(batch)
    assert out1.keys() == out2.keys() == set(batch) | {"image_transform"}
    for key in out1:
        assert torch.equal(out1[key], out2[key]), key
    torch.manual_seed(124)
    assert not torch.equal(aug(batch)["photo"], out1["photo"])
    # samples left alone by the geometric transform have the identity and keep their geometry
    identity = (out1["image_transform"] == torch.eye(3)).all(-1).all(-1)
    assert 0 < int(identity.sum()) < 8
    for key in ("P", "roots2d", "density"):
        assert torch.equal(out1[key][identity], batch[key][identity]), key
    # the batch given in is not modified, in any of its tensors
    fresh = full_batch(b=8)
    assert batch.keys() == fresh.keys()
    for key in batch:
        assert torch.equal(batch[key], fresh[key]), key


def test_eval_and_disabled_return_the_batch_unchanged():
    batch = full_batch()
    for aug in (all_features().eval(), all_features(enabled=False)):
        out = aug(batch)
        assert set(out) == set(batch) | {"image_transform"}
        for key in batch:
            assert out[key] is batch[key], key
        assert torch.equal(out["image_transform"], torch.eye(3).expand(4, 3, 3))


def test_missing_image_keys_are_fine():
    batch = full_batch()
    for key in ("photo", "density", "mask"):
        del batch[key]
    torch.manual_seed(0)
    out = all_features(p_geometric=1.0)(batch)
    assert "photo" not in out and "density" not in out and "mask" not in out
    assert out["orientation"].shape == (4, 3, H, W)
    torch.testing.assert_close(out["P"], out["image_transform"] @ batch["P"])


def test_photometric_touches_only_the_photo():
    batch = full_batch()
    torch.manual_seed(5)
    out = BatchAugment(p_geometric=0.0, noise_std=0.1, blur_sigma=(1.0, 2.0))(batch)
    assert not torch.equal(out["photo"], batch["photo"])
    assert out["photo"].min() >= 0 and out["photo"].max() <= 1
    for key in ("orientation", "mask", "density", "P", "roots2d"):
        assert out[key] is batch[key], key


def test_orientation_jitter_turns_each_sample_by_one_angle():
    batch = full_batch()
    torch.manual_seed(6)
    out = BatchAugment(p_geometric=0.0, orientation_jitter_deg=10.0)(batch)
    assert out["P"] is batch["P"] and out["mask"] is batch["mask"]
    m = batch["mask"][:, 0] > 0
    before = 0.5 * torch.atan2(batch["orientation"][:, 2], batch["orientation"][:, 1])
    after = 0.5 * torch.atan2(out["orientation"][:, 2], out["orientation"][:, 1])
    angles = []
    for i in range(4):
        turn = np.angle(np.exp(2j * (after[i][m[i]] - before[i][m[i]]).double().numpy())) / 2
        assert np.ptp(turn) < 1e-4 and abs(np.degrees(turn[0])) <= 10.0 + 1e-4
        angles.append(np.degrees(turn[0]))
    # each sample draws its own angle: all turned, no two alike
    assert sum(abs(a) > 0.5 for a in angles) >= 3 and np.ptp(angles) > 1.0
    assert len({round(a, 3) for a in angles}) == 4


def test_mask_dropout_zeroes_the_same_rectangle_in_orientation_and_mask():
    b = 6
    batch = {
        "orientation": torch.cat([torch.ones(b, 1, H, W), torch.zeros(b, 1, H, W), torch.ones(b, 1, H, W)], 1),
        "mask": torch.ones(b, 1, H, W),
        "photo": torch.full((b, 1, H, W), 0.5),
    }
    torch.manual_seed(7)
    out = BatchAugment(p_geometric=0.0, mask_dropout_p=1.0, mask_dropout_size=(0.05, 0.1))(batch)
    assert out["photo"] is batch["photo"]
    for i in range(b):
        hole = out["mask"][i, 0] == 0
        assert torch.equal(hole, (out["orientation"][i] == 0).all(0))
        rows, cols = hole.any(1).nonzero().squeeze(1), hole.any(0).nonzero().squeeze(1)
        box = (rows.max() - rows.min() + 1) * (cols.max() - cols.min() + 1)
        assert int(hole.sum()) == int(box)  # one filled rectangle
        assert 0.02 < hole.float().mean() < 0.15


@pytest.mark.parametrize(
    "key, value",
    [
        ("rotation_deg", -3),
        ("rotation_deg", "ten"),
        ("scale", (1.2, 0.8)),
        ("scale", (0.0, 1.0)),
        ("scale", 1.0),
        ("translate_frac", -0.1),
        ("hflip", "yes"),
        ("p_geometric", 1.5),
        ("photo_padding", "wrap"),
        ("noise_std", -0.01),
        ("blur_sigma", (0.0, 1.0)),
        ("p_photometric", -1),
        ("orientation_jitter_deg", -1),
        ("mask_dropout_p", 2),
        ("mask_dropout_size", (0.5, 0.1)),
        ("mask_dropout_size", (0.5, 1.5)),
        ("enabled", 1),
    ],
)
def test_invalid_values_raise_config_error(key, value):
    with pytest.raises(ConfigError, match=rf"^data\.augment\.{key} "):
        BatchAugment(**{key: value})


def test_config_errors_use_the_key_prefix():
    with pytest.raises(ConfigError, match=r"^data\.augment\.rotation_deg must be >= 0, got -3$"):
        BatchAugment(rotation_deg=-3)
    with pytest.raises(ConfigError, match=r"^train\.aug\.noise_std "):
        BatchAugment(noise_std=-1, key_prefix="train.aug")
    with pytest.raises(ConfigError, match=r"^data\.augment\.rotate "):
        BatchAugment.from_config({"rotate": 3})
    assert BatchAugment.from_config({"rotation_deg": 5, "scale": [0.9, 1.1]}).scale == (0.9, 1.1)


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA device")
def test_cuda_matches_cpu():
    batch = full_batch(b=8)
    aug = all_features(noise_std=0.0, mask_dropout_p=0.0)
    torch.manual_seed(9)
    cpu = aug(batch)
    torch.manual_seed(9)
    gpu = aug({k: v.cuda() for k, v in batch.items()})
    for key in cpu:
        assert gpu[key].device.type == "cuda", key
    for key in ("image_transform", "P", "roots2d", "density", "fibers", "index"):
        torch.testing.assert_close(gpu[key].cpu(), cpu[key], atol=1e-3, rtol=1e-4, msg=key)
    # images: bilinear/atan2 round differently on the GPU, so compare on average
    for key in ("orientation", "mask", "photo"):
        assert (gpu[key].cpu() - cpu[key]).abs().mean() < 1e-3, key
