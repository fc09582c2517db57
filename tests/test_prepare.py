"""Photo preparation (ems_lightning.prepare): detection, region rule, mask, orientation, image loading."""

from __future__ import annotations

import dataclasses
import math
import re
import warnings

import cv2
import numpy as np
import pytest
import skimage.data
import torch

from ems_lightning.data.dataset import EyebrowViews
from ems_lightning.errors import ConfigError, DataError, RegistryError
from ems_lightning.geometry.camera import project
from ems_lightning.prepare import (
    Preparation,
    load_image,
    load_prepare_config,
    template_eye_points,
)
from ems_lightning.prepare.detect import HaarFaceDetector
from ems_lightning.prepare.image import to_gray
from ems_lightning.prepare.mask import DarknessBrowMasker
from ems_lightning.prepare.prepare import mask_sides
from ems_lightning.prepare.region import (
    EyeSimilarityRegion,
    apply_affine,
    canonical_frontal_camera,
    region_window,
)
from ems_lightning.registry import BROW_MASKERS, BROW_REGIONS, FACE_DETECTORS, PREPARE_REGISTRIES

# Mean mask IoU against the rendered masks measured on the conftest tiny dataset (seed 7): 0.76
# (per view 0.67-0.84); on the default dataset 0.82 (train) / 0.82 (test), tools/measure_prep_mask.py.
TINY_MEAN_IOU = 0.70
TINY_MIN_IOU = 0.55


@pytest.fixture(scope="module")
def astronaut() -> np.ndarray:
    return skimage.data.astronaut()  # (512, 512, 3) uint8 RGB


@pytest.fixture(scope="module")
def prep() -> Preparation:
    return Preparation.from_config(load_prepare_config("default"))


@pytest.fixture(scope="module")
def prepared(prep, astronaut):
    return prep.prepare(astronaut, "astronaut")


def test_registries_hold_the_stages():
    assert "haar" in FACE_DETECTORS and "eye_similarity" in BROW_REGIONS and "darkness" in BROW_MASKERS
    assert set(PREPARE_REGISTRIES) == {"face_detectors", "brow_regions", "brow_maskers"}


def test_astronaut_face_and_eyes_are_found_in_plausible_places(prepared):
    det = prepared.detection
    x, y, w, h = det.face
    assert det.eyes_from == "cascade" and det.num_faces == 1
    assert 60 < w < 160 and 0.8 < w / h < 1.25  # the face is ~95 px wide in the 512 px photo
    assert det.left_eye[0] < det.right_eye[0]
    for u, v in det.eyes:
        assert x < u < x + w and y < v < y + h / 2  # inside the box, upper half
    assert det.left_eye[0] < x + w / 2 < det.right_eye[0]
    assert 0.3 * w < det.interocular < 0.65 * w
    d = det.right_eye - det.left_eye
    assert abs(math.degrees(math.atan2(d[1], d[0]))) < 10


def test_crop_has_the_configured_size_and_camera(prepared):
    assert prepared.crop.shape == (160, 384) and prepared.crop.dtype == np.float32
    assert 0.0 <= prepared.crop.min() and prepared.crop.max() <= 1.0
    assert (prepared.camera.width, prepared.camera.height) == (384, 160)
    small = EyeSimilarityRegion(crop_width=192, crop_height=80)(prepared.photo, prepared.detection)
    assert small.crop.shape == (80, 192) and (small.camera.width, small.camera.height) == (192, 80)


@pytest.mark.parametrize("size", [(384, 160), (192, 80), (500, 200)])
def test_warp_is_consistent_with_the_camera_and_the_template_eyes(prepared, size):
    det = prepared.detection
    rule = EyeSimilarityRegion(crop_width=size[0], crop_height=size[1])
    region = rule(prepared.photo, det)
    sim, photo_to_crop, crop_to_photo = rule.affines(det.eyes)
    _, _, canon_eyes = canonical_frontal_camera()
    # the similarity maps the canonical eye pixels onto the detected eyes
    np.testing.assert_allclose(apply_affine(sim, canon_eyes), det.eyes, atol=1e-6)
    assert abs(sim[0, 0] - sim[1, 1]) < 1e-12 and abs(sim[0, 1] + sim[1, 0]) < 1e-12  # a similarity
    # the template eyes projected with the returned camera land where the detected eyes warp to
    uv, depth = project(template_eye_points(region.head), region.camera.P)
    assert (depth > 0).all()
    np.testing.assert_allclose(uv, apply_affine(region.photo_to_crop, det.eyes), atol=1e-6)
    np.testing.assert_allclose(uv, region.eyes_crop, atol=1e-6)
    # inverse pair and polygon = the crop rectangle in the photo
    np.testing.assert_allclose(apply_affine(region.crop_to_photo, apply_affine(region.photo_to_crop, det.eyes)),
                               det.eyes, atol=1e-9)
    w, h = size
    corners = np.array([[-0.5, -0.5], [w - 0.5, -0.5], [w - 0.5, h - 0.5], [-0.5, h - 0.5]])
    np.testing.assert_allclose(apply_affine(region.crop_to_photo, corners), region.polygon, atol=1e-6)
    np.testing.assert_allclose(region.photo_to_crop, photo_to_crop)
    np.testing.assert_allclose(region.crop_to_photo, crop_to_photo)


def test_crop_samples_the_photo_where_the_affine_says(prepared):
    """A bright dot drawn in the photo appears at photo_to_crop(dot) in the crop."""
    region = prepared.region
    photo = np.full((512, 512), 0.5, np.float32)
    dot = region.polygon.mean(0)  # the region centre, photo pixels
    cv2.circle(photo, (int(round(dot[0])), int(round(dot[1]))), 3, 1.0, -1)
    rule = EyeSimilarityRegion(antialias=False)
    crop = rule(photo, prepared.detection).crop
    target = apply_affine(region.photo_to_crop, np.round(dot))
    v, u = np.unravel_index(np.argmax(cv2.GaussianBlur(crop, (0, 0), 3.0)), crop.shape)
    assert np.hypot(u - target[0], v - target[1]) < 1.5


def test_a_large_photo_is_cropped_from_its_window_exactly_as_from_the_whole_photo(prepared):
    """The region converts and blurs only the window the crop samples: same crop and validity as the
    whole-photo low-pass and warp, here for a photo 8x the astronaut (shrink > 1, so it is blurred)."""
    big = cv2.resize(to_gray(prepared.photo), (4096, 4096), interpolation=cv2.INTER_CUBIC).clip(0, 1)
    up = lambda p: (np.asarray(p) + 0.5) * 8 - 0.5  # noqa: E731  (pixel centres on integers)
    detection = dataclasses.replace(prepared.detection, left_eye=up(prepared.detection.left_eye),
                                    right_eye=up(prepared.detection.right_eye), image_size=(4096, 4096))
    region = EyeSimilarityRegion()(big, detection)
    shrink = region.photo_px_per_crop_px
    assert shrink > 1.5
    blurred = cv2.GaussianBlur(big, (0, 0), 0.5 * math.sqrt(shrink**2 - 1), borderType=cv2.BORDER_REPLICATE)
    flags = cv2.WARP_INVERSE_MAP
    whole = cv2.warpAffine(blurred, region.crop_to_photo, (384, 160), flags=cv2.INTER_LINEAR | flags,
                           borderMode=cv2.BORDER_REPLICATE).clip(0, 1)
    valid = cv2.warpAffine(np.ones(big.shape, np.uint8), region.crop_to_photo, (384, 160),
                           flags=cv2.INTER_NEAREST | flags, borderMode=cv2.BORDER_CONSTANT) > 0
    np.testing.assert_array_equal(region.crop, whole)
    np.testing.assert_array_equal(region.valid, valid)
    x0, y0, x1, y1 = region_window(region.polygon, 3, big.shape)
    assert 0 < (x1 - x0) * (y1 - y0) < 0.5 * big.size  # the window is a part of the photo


def test_an_integer_photo_is_prepared_as_its_float_copy_without_one(prep, astronaut, prepared):
    """uint8 pixels stay uint8 (as_photo): the crop, mask and orientation equal the float photo's exactly
    (the region converts its window the same way), and no float copy of the whole photo is made."""
    as_float = prep.prepare(astronaut.astype(np.float32) / np.float32(255.0), "astronaut")
    assert prepared.photo is astronaut or np.shares_memory(prepared.photo, astronaut)
    assert prepared.photo.dtype == np.uint8 and as_float.photo.dtype == np.float32
    np.testing.assert_array_equal(prepared.crop, as_float.crop)
    np.testing.assert_array_equal(prepared.mask, as_float.mask)
    assert torch.equal(prepared.orientation, as_float.orientation)
    np.testing.assert_array_equal(prepared.detection.eyes, as_float.detection.eyes)
    np.testing.assert_array_equal(prepared.region_image(), as_float.region_image())

    import tracemalloc

    big = cv2.resize(astronaut, (2048, 2048), interpolation=cv2.INTER_CUBIC)  # shrunk for detection
    float_copy = big.size * 4
    tracemalloc.start()
    try:
        large = prep.prepare(big, "big")
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert peak < 0.5 * float_copy, (peak, float_copy)  # was > float_copy: the whole photo as float32
    reference = prep.prepare(big.astype(np.float32) / np.float32(255.0), "big")
    # detection shrinks uint8 with uint8 rounding: the same face, eyes within a fraction of a pixel
    assert np.abs(large.detection.eyes - reference.detection.eyes).max() < 1.0
    assert abs(int(large.mask.sum()) - int(reference.mask.sum())) <= 0.05 * reference.mask.sum()


def test_load_image_keeps_integer_pixels_on_request(tmp_path):
    rgb = (np.arange(70 * 90 * 3) * 7 % 256).astype(np.uint8).reshape(70, 90, 3)
    cv2.imwrite(str(tmp_path / "c.png"), rgb[..., ::-1])  # BGR on disk
    kept = load_image(tmp_path / "c.png", keep_integer=True)
    assert kept.dtype == np.uint8 and kept.flags.c_contiguous
    np.testing.assert_array_equal(kept, rgb)  # RGB order, values as decoded
    np.testing.assert_array_equal(load_image(tmp_path / "c.png"), rgb / np.float32(255.0))
    deep = (np.arange(70 * 90) * 37 % 65536).astype(np.uint16).reshape(70, 90)
    cv2.imwrite(str(tmp_path / "d.png"), deep)
    assert load_image(tmp_path / "d.png", keep_integer=True).dtype == np.uint16
    rgba = np.full((64, 64, 4), 255, np.uint8)
    rgba[:, 32:, 3] = 0
    cv2.imwrite(str(tmp_path / "a.png"), rgba)
    out = load_image(tmp_path / "a.png", keep_integer=True)  # alpha: composited, so float all the same
    assert out.dtype == np.float32 and out.shape == (64, 64, 3)


def test_region_window_covers_the_polygon_with_its_margin_and_stays_in_the_photo():
    polygon = np.array([[10.2, -5.0], [30.7, 4.0], [25.0, 12.5]])
    assert region_window(polygon, 2, (100, 200)) == (8, 0, 34, 16)
    assert region_window(polygon + 500, 2, (100, 200)) == (199, 99, 200, 100)  # outside: one clipped pixel


def test_region_image_of_a_large_photo_is_shrunk_with_its_drawing(prepared):
    assert prepared.region_image().shape == (512, 512, 3)  # below the limit: the photo's own size
    small = prepared.region_image(max_side=256)
    assert small.shape == (256, 256, 3)
    green = (small[..., 1] > 180) & (small[..., 0] < 120) & (small[..., 2] < 120)
    rows, cols = np.nonzero(green)
    corners = (prepared.polygon + 0.5) / 2 - 0.5  # the polygon in the shrunk image
    inside = (corners[:, 0] >= 0) & (corners[:, 0] < 256) & (corners[:, 1] >= 0) & (corners[:, 1] < 256)
    assert green.sum() > 100 and inside.any()
    for u, v in corners[inside]:
        assert np.hypot(cols - u, rows - v).min() < 3


def test_rotated_photo_gives_a_level_crop(astronaut, prep):
    h, w = astronaut.shape[:2]
    rot = cv2.getRotationMatrix2D((w / 2, h / 2), 12.0, 1.0)  # counter-clockwise on screen
    turned = cv2.warpAffine(astronaut, rot, (w, h), borderMode=cv2.BORDER_REFLECT)
    det = prep.detector(turned, "turned")
    d = det.right_eye - det.left_eye
    angle = math.degrees(math.atan2(d[1], d[0]))
    base = prep.detector(astronaut, "astronaut")
    d0 = base.right_eye - base.left_eye
    assert abs((angle - math.degrees(math.atan2(d0[1], d0[0]))) - (-12.0)) < 4.0
    # the crop undoes the turn: it matches the upright photo's crop (correlation 0.988 measured), better
    # than that crop turned by 3° does (0.93 at 4°, 0.976 at 2°), and 12° off would give 0.74
    level, upright = prep.prepare(turned, "turned").crop, prep.prepare(astronaut, "astronaut").crop
    tilted = cv2.warpAffine(upright, cv2.getRotationMatrix2D((192, 80), 3.0, 1.0), (384, 160),
                            borderMode=cv2.BORDER_REFLECT)
    correlation = np.corrcoef(level.ravel(), upright.ravel())[0, 1]
    assert correlation > 0.97 and correlation > np.corrcoef(tilted.ravel(), upright.ravel())[0, 1]


def test_temple_strands_are_elongated_tilted_components_beside_both_eyes():
    """A vertical strand lateral of both eyes is temple hair; a brow tail there (horizontal) and upright
    hairs between the eyes (the glabella) are kept."""
    labels = np.zeros((160, 384), np.int32)
    labels[50:62, 10:70] = 1      # a brow tail beside the image-left eye: horizontal
    labels[20:140, 78:85] = 2     # a strand of hair at the temple: vertical, beside the eye
    labels[40:90, 188:195] = 3    # upright glabella hairs: vertical, but between the eyes
    labels[100:108, 350:358] = 4  # a small round blob beside the right eye: not elongated
    eyes = np.array([[110.0, 95.0], [275.0, 95.0]])
    strands = DarknessBrowMasker(max_lateral_tilt_deg=45.0).temple_strands(labels, 5, eyes)
    assert strands.tolist() == [False, False, True, False, False]
    with pytest.raises(ConfigError, match="max_lateral_tilt_deg must be null or in"):
        DarknessBrowMasker(max_lateral_tilt_deg=120.0)


def test_forehead_strands_are_components_centred_high_above_the_eyes():
    """The rule measures a component's centroid rise above the eyes' mean height in eye distances:
    a brow (0.2-0.35) is kept, fringe hair hanging onto the forehead (0.5) is dropped."""
    eyes = np.array([[110.0, 120.0], [260.0, 120.0]])  # eye distance 150 px
    centroids = np.array([[0.0, 0.0],      # the background's row: never a strand
                          [110.0, 80.0],   # a brow: 40 px = 0.27 eye distances up
                          [185.0, 45.0],   # the astronaut's fringe: 75 px = 0.5 up
                          [185.0, 53.0],   # 67 px = 0.447 up: just under 0.45
                          [300.0, 130.0]]) # below the eyes
    strands = DarknessBrowMasker(max_rise_iod=0.45).forehead_strands(centroids, eyes)
    assert strands.tolist() == [False, False, True, False, False]
    assert DarknessBrowMasker(max_rise_iod=0.25).forehead_strands(centroids, eyes).tolist() == [
        False, True, True, True, False]
    with pytest.raises(ConfigError, match="max_rise_iod must be null or > 0"):
        DarknessBrowMasker(max_rise_iod=0.0)


def test_astronaut_fringe_is_dropped_by_the_forehead_rule(prepared):
    """A lock of the astronaut's fringe hangs between the brows onto the forehead, 0.53 eye distances
    above the eyes (measured): without the rule it is a third mask component."""

    def components(masker):
        mask = masker(prepared.crop, "astronaut", eyes=prepared.region.eyes_crop).mask
        return cv2.connectedComponentsWithStats(mask.astype(np.uint8), connectivity=8)[0] - 1

    assert components(DarknessBrowMasker(max_rise_iod=None)) == 3
    assert components(DarknessBrowMasker()) == 2


def test_astronaut_mask_is_two_brows_above_the_eyes(prepared):
    mask = prepared.mask
    assert mask.shape == (160, 384) and mask.dtype == bool
    assert 0.005 < mask.mean() < 0.08
    v, u = np.nonzero(mask)
    eye_v = prepared.region.eyes_crop[:, 1].min()
    assert v.max() < eye_v and v.min() >= 0.2 * 160  # upper band, above the eyes
    n, lab, stats, _ = cv2.connectedComponentsWithStats(mask.astype(np.uint8))
    big = stats[1:, cv2.CC_STAT_AREA] >= 200
    centres = stats[1:, cv2.CC_STAT_LEFT][big] + stats[1:, cv2.CC_STAT_WIDTH][big] / 2
    assert (centres < 192).any() and (centres > 192).any()  # one brow on each side


def test_mask_sides_split_the_mask_between_the_eyes():
    mask = np.zeros((10, 20), bool)
    mask[2, 1:4] = True                          # u = 1, 2, 3
    mask[5, 12:15] = True                        # u = 12, 13, 14
    mask[6, 8] = True                            # u = 8: left of both the eyes' midpoint 8.5 and the centre 9.5
    assert mask_sides(mask, np.array([[5.0, 7.0], [12.0, 7.0]])) == pytest.approx((4 / 7, 3 / 7))
    assert mask_sides(mask, None) == pytest.approx((4 / 7, 3 / 7))  # the centre column, 9.5
    assert mask_sides(mask, np.array([[0.0, 7.0], [4.0, 7.0]])) == pytest.approx((1 / 7, 6 / 7))  # at u = 2: u = 1 left
    assert mask_sides(np.zeros((4, 4), bool), None) == (0.0, 0.0)


def _one_sided_warnings(prep, image, name) -> list[str]:
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        prep.prepare(image, name)
    return [str(w.message) for w in caught if "eyebrow mask lies on" in str(w.message)]


def test_a_brow_missing_on_one_side_is_warned_about(prep, astronaut, prepared):
    """Both brows of the astronaut: no warning. Her image-right brow inpainted away: the warning names it."""
    assert _one_sided_warnings(prep, astronaut, "astronaut") == []
    assert min(prepared.to_json()["mask_sides"]) > 0.4
    h, w = astronaut.shape[:2]
    band = np.zeros((160, 384), np.uint8)
    band[int(0.15 * 160): int(0.62 * 160), 200: int(0.95 * 384)] = 1
    in_photo = cv2.warpAffine(band, prepared.region.photo_to_crop, (w, h),
                              flags=cv2.INTER_NEAREST | cv2.WARP_INVERSE_MAP)
    painted = cv2.inpaint(np.ascontiguousarray(astronaut), in_photo, 5, cv2.INPAINT_TELEA)
    assert _one_sided_warnings(prep, painted, "painted") == [
        "painted: the eyebrow mask lies on the image-left side (100% of it); the image-right brow was not found "
        "(glasses, hair or a shadow over it?): check the mask (reconstruct's prepared/mask.png)"]


def test_glasses_over_the_brows_are_warned_about(prep):
    """matplotlib's Grace Hopper portrait: the darkness masker takes the dark top frame of her glasses on
    the image-left for a brow and finds nothing on the right (the border rule drops that frame)."""
    import matplotlib.cbook

    photo = load_image(matplotlib.cbook.get_sample_data("grace_hopper.jpg", asfileobj=False))
    found = _one_sided_warnings(prep, photo, "grace_hopper.jpg")
    assert len(found) == 1 and "image-right brow was not found" in found[0]


def test_orientation_map_is_the_masked_double_angle(prepared, prep):
    o = prepared.orientation
    assert isinstance(o, torch.Tensor) and o.shape == (3, 160, 384) and o.dtype == torch.float32
    m = torch.from_numpy(prepared.mask.astype(np.float32))
    assert torch.equal(o[0], m)
    torch.testing.assert_close(o[1] ** 2 + o[2] ** 2, m, atol=1e-5, rtol=0)
    assert prep.orientation.filter.refine_passes == 3
    # astronaut's brows are nearly horizontal: mean double-angle vector points to θ ≈ 0
    c, s = o[1][m > 0].mean(), o[2][m > 0].mean()
    assert c > 0.4 and abs(0.5 * math.degrees(math.atan2(s, c))) < 20


def test_save_writes_the_images(prepared, tmp_path):
    written = prepared.save(tmp_path / "out")
    for name in ("crop", "mask", "orientation", "region"):
        img = cv2.imread(str(written[name]), cv2.IMREAD_UNCHANGED)
        assert img is not None
    assert cv2.imread(str(written["crop"]), 0).shape == (160, 384)
    assert cv2.imread(str(written["region"])).shape == (512, 512, 3)
    assert not list((tmp_path / "out").glob(".*"))  # no temporary files left behind
    assert set(prepared.timings) >= {"detect", "region", "mask", "orientation", "total"}


def test_mask_matches_the_rendered_masks_of_synthetic_photos(tiny_dataset):
    masker = DarknessBrowMasker(**load_prepare_config()["mask"]["params"])
    eyes = project(template_eye_points(), EyeSimilarityRegion().camera().P)[0]
    ious = []
    for split in ("train", "val", "test"):
        for item in EyebrowViews(tiny_dataset, split, load_photo=True):
            pred = masker(item["photo"][0].numpy(), item["model"], eyes=eyes).mask
            truth = item["mask"][0].numpy() > 0.5
            ious.append((pred & truth).sum() / (pred | truth).sum())
    assert np.mean(ious) > TINY_MEAN_IOU and min(ious) > TINY_MIN_IOU, ious


def test_blank_image_has_no_face(prep):
    with pytest.raises(DataError, match="no face found in blank.png"):
        prep.prepare(np.full((300, 400), 0.6, np.float32), "blank.png")


def test_blanked_brows_raise_no_eyebrow(prep, astronaut, prepared):
    """Inpaint the crop's brow band (above the eye ellipses) in the photo: face and eyes stay, fibers go."""
    h, w = astronaut.shape[:2]
    band = np.zeros((160, 384), np.uint8)
    band[int(0.15 * 160): int(0.62 * 160), int(0.05 * 384): int(0.95 * 384)] = 1
    in_photo = cv2.warpAffine(band, prepared.region.photo_to_crop, (w, h),
                              flags=cv2.INTER_NEAREST | cv2.WARP_INVERSE_MAP)
    painted = cv2.inpaint(np.ascontiguousarray(astronaut), in_photo, 5, cv2.INPAINT_TELEA)
    det = prep.detector(painted, "painted")
    assert np.abs(det.eyes - prepared.detection.eyes).max() < 6
    with pytest.raises(DataError, match="no eyebrow fibers visible in the brow region of painted"):
        prep.prepare(painted, "painted")


def test_eye_fallback_and_no_eyes_error(astronaut):
    no_eyes = HaarFaceDetector(eye_fallback=False)
    no_eyes.eye_candidates = lambda grey, face: np.zeros((0, 4))
    with pytest.raises(DataError, match="no eyes found in the face of astro"):
        no_eyes(astronaut, "astro")
    fallback = HaarFaceDetector()
    fallback.eye_candidates = lambda grey, face: np.zeros((0, 4))
    with pytest.warns(UserWarning, match=r"astro: no eye pair found in the largest of its 1 face box\(es\); the eyes"):
        det = fallback(astronaut, "astro")
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # eyes found: no warning
        real = HaarFaceDetector()(astronaut, "astro")
    assert det.eyes_from == "face_box"
    assert np.abs(det.eyes - real.eyes).max() < 0.08 * det.face[2]


@pytest.mark.parametrize("content", [b"\x89PNG not a cascade", b"<?xml version='1.0'?><opencv_storage/>"])
def test_a_file_that_is_no_haar_cascade_is_a_config_error(tmp_path, content):
    path = tmp_path / "face.xml"
    path.write_bytes(content)
    with pytest.raises(ConfigError, match=f"cannot load Haar cascade {path}"):
        HaarFaceDetector(face_cascade=str(path))


def test_load_image_grey_and_16bit(tmp_path):
    grey = (np.arange(80 * 100) % 256).astype(np.uint8).reshape(80, 100)
    cv2.imwrite(str(tmp_path / "g.png"), grey)
    out = load_image(tmp_path / "g.png")
    assert out.shape == (80, 100) and out.dtype == np.float32
    np.testing.assert_allclose(out, grey / 255.0, atol=1e-7)

    deep = (np.arange(70 * 90 * 3) * 37 % 65536).astype(np.uint16).reshape(70, 90, 3)
    cv2.imwrite(str(tmp_path / "d.png"), deep)  # BGR on disk
    out = load_image(tmp_path / "d.png")
    assert out.shape == (70, 90, 3) and out.dtype == np.float32
    np.testing.assert_allclose(out, deep[..., ::-1] / 65535.0, atol=1e-7)  # RGB order, full 16-bit scale

    rgba = np.zeros((64, 64, 4), np.uint8)
    rgba[..., 2] = 255  # red in BGRA
    rgba[:, :32, 3] = 255  # left half opaque, right half transparent
    cv2.imwrite(str(tmp_path / "a.png"), rgba)
    out = load_image(tmp_path / "a.png")
    np.testing.assert_allclose(out[0, 0], [1, 0, 0])
    np.testing.assert_allclose(out[0, 63], [1, 1, 1])  # composited over white


def test_a_truncated_jpeg_is_refused_not_filled_in_grey(tmp_path, monkeypatch):
    """libjpeg decodes the first third of a JPEG and fills the rest with grey (printing a warning only)."""
    photo = (np.random.default_rng(0).uniform(0, 255, (120, 160, 3))).astype(np.uint8)
    ok, data = cv2.imencode(".jpg", photo)
    whole, cut = tmp_path / "whole.jpg", tmp_path / "cut.jpg"
    whole.write_bytes(data.tobytes())
    cut.write_bytes(data.tobytes()[: len(data) // 3])
    assert ok and cv2.imread(str(cut)) is not None  # OpenCV alone accepts it
    assert load_image(whole).shape == (120, 160, 3)
    with pytest.raises(DataError, match=re.escape(f"{cut}: a truncated or damaged JPEG (image file is truncated")):
        load_image(cut)
    # Pillow's "decompression bomb" limit (179 MP: a 200 MP phone photo) is not ours, and the check does not
    # lift it process-wide either (another thread using Pillow meanwhile would lose its limit)
    from PIL import Image, JpegImagePlugin

    monkeypatch.setattr(Image, "MAX_IMAGE_PIXELS", 100)
    limits_seen = []
    decode = JpegImagePlugin.JpegImageFile.load

    def spying_load(self):
        limits_seen.append(Image.MAX_IMAGE_PIXELS)
        return decode(self)

    monkeypatch.setattr(JpegImagePlugin.JpegImageFile, "load", spying_load)
    assert load_image(whole).shape == (120, 160, 3)
    assert limits_seen == [100] and Image.MAX_IMAGE_PIXELS == 100


def test_load_image_rejects_bad_files(tmp_path):
    text = tmp_path / "notes.txt"
    text.write_text("not an image\n")
    empty = tmp_path / "empty.png"
    empty.write_bytes(b"")
    tiny = tmp_path / "tiny.png"
    cv2.imwrite(str(tiny), np.zeros((1, 1), np.uint8))
    for path, message in ((text, "not an image"), (empty, "empty file"), (tiny, r"too small \(1x1 px"),
                          (tmp_path / "missing.png", "file not found")):
        with pytest.raises(DataError, match=message) as err:
            load_image(path)
        assert str(path) in str(err.value) and "\n" not in str(err.value)


def _png_chunk(kind: bytes, data: bytes) -> bytes:
    import struct
    import zlib

    return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))


def test_damaged_and_oversized_images_are_one_line_with_nothing_from_the_decoders(tmp_path, capfd):
    """A header beyond OpenCV's pixel limit (cv2.imread raises), a PNG cut short (libpng prints "Read
    Error"), a PNG with a chunk that fails its CRC and a BMP cut short (OpenCV logs [ERROR] lines): each
    one DataError, nothing on stderr."""
    import struct
    import zlib

    giant = tmp_path / "giant.png"  # 370 bytes that claim 100000 x 100000 px
    header = struct.pack(">IIBBBBB", 100_000, 100_000, 8, 2, 0, 0, 0)
    giant.write_bytes(b"\x89PNG\r\n\x1a\n" + _png_chunk(b"IHDR", header)
                      + _png_chunk(b"IDAT", zlib.compress(b"\0" * 64)) + _png_chunk(b"IEND", b""))
    photo = np.random.default_rng(1).integers(0, 255, (80, 100, 3), dtype=np.uint8)
    cut_png, cut_bmp = tmp_path / "cut.png", tmp_path / "cut.bmp"
    cut_png.write_bytes(cv2.imencode(".png", photo)[1].tobytes()[:2000])
    cut_bmp.write_bytes(cv2.imencode(".bmp", photo)[1].tobytes()[:3000])
    flipped = bytearray(cv2.imencode(".png", photo)[1].tobytes())  # one flipped bit in the image data: libpng
    flipped[flipped.find(b"IDAT") + 100] ^= 0x01                    # printed "bad adaptive filter value"
    bad_crc = tmp_path / "bad_crc.png"
    bad_crc.write_bytes(bytes(flipped))
    capfd.readouterr()
    for path, message in ((giant, "image too large to decode (its header claims more pixels than OpenCV's limit"),
                          (cut_png, "a truncated PNG (no IEND chunk)"), (cut_bmp, "not an image (cannot decode)"),
                          (bad_crc, "a damaged PNG (broken PNG file")):
        with pytest.raises(DataError, match=re.escape(f"{path}: {message}")):
            load_image(path)
    assert capfd.readouterr().err == ""
    from ems_lightning.prepare.image import CV_LOG_LEVEL_SILENT, cv_log_level

    assert cv_log_level() != CV_LOG_LEVEL_SILENT  # restored after each read


def test_config_errors():
    with pytest.raises(ConfigError, match="unknown stage"):
        Preparation.from_config({"detectr": {"name": "haar"}})
    with pytest.raises(RegistryError, match="unknown brow_maskers 'darknes'.*did you mean 'darkness'"):
        Preparation.from_config({"mask": {"name": "darknes"}})
    with pytest.raises(ConfigError, match="prepare.mask.params.threshold"):
        Preparation.from_config({"mask": {"name": "darkness", "params": {"threshold": "median"}}})
    with pytest.raises(ConfigError, match="prepare.detector.params"):
        Preparation.from_config({"detector": {"name": "haar", "params": {"no_such_key": 1}}})
    for params, message in (({"crop_width": 100_000}, "crop size must be at most 4096x4096 px"),
                            ({"min_interocular_px": float("nan")}, "min_interocular_px must be a finite number"),
                            ({"synth": {"image_widht": 400}}, "synth.image_widht: not a dataset setting; did you"),
                            ({"synth": 5}, "prepare.region.params.synth must be a mapping of settings")):
        with pytest.raises(ConfigError, match=re.escape(message)):
            Preparation.from_config({"region": {"name": "eye_similarity", "params": params}})


def test_load_image_applies_exif_orientation(tmp_path):
    from PIL import Image

    img = np.zeros((100, 200, 3), np.uint8)
    img[:, :100] = 255
    pil = Image.fromarray(img)
    exif = pil.getexif()
    exif[0x0112] = 6  # "rotate 90° clockwise to display"
    pil.save(tmp_path / "phone.jpg", exif=exif)
    out = np.asarray(load_image(tmp_path / "phone.jpg"), dtype=np.float64)
    assert out.shape == (200, 100, 3)
    out /= out.max()
    # turned clockwise, the white left half is on top (counter-clockwise would put it below)
    assert out[:90].mean() > 0.95 and out[110:].mean() < 0.05


def test_prepare_config_composes_as_a_hydra_group():
    from hydra import compose, initialize_config_dir

    from ems_lightning.config_paths import config_dir

    with initialize_config_dir(str(config_dir()), version_base="1.3"):
        cfg = compose("train", overrides=["+prepare=default", "module=custom", "module.name=x"])
    prep = Preparation.from_config(cfg.prepare)
    assert prep.config["orientation"] == {"name": "gabor", "params": {"refine_passes": 3}}
    assert (prep.region.crop_width, prep.region.crop_height) == (384, 160)


def test_similarity_from_points_against_scikit_image():
    """Two eye pairs are mapped exactly; for more points the least-squares similarity equals scikit-image's."""
    from skimage.transform import SimilarityTransform

    from ems_lightning.prepare.region import invert_affine, similarity_from_points

    angle, scale, shift = 0.3, 1.7, np.array([12.0, -4.0])
    rotation = scale * np.array([[math.cos(angle), -math.sin(angle)], [math.sin(angle), math.cos(angle)]])
    eyes = np.array([[100.0, 80.0], [160.0, 84.0]])
    fit = similarity_from_points(eyes, eyes @ rotation.T + shift)
    np.testing.assert_allclose(fit, np.hstack([rotation, shift[:, None]]), atol=1e-12)
    np.testing.assert_allclose(apply_affine(invert_affine(fit), apply_affine(fit, eyes)), eyes, atol=1e-9)
    rng = np.random.default_rng(0)
    src = rng.uniform(0, 200, (7, 2))
    dst = src @ rotation.T + shift + rng.normal(0, 2.0, src.shape)
    if hasattr(SimilarityTransform, "from_estimate"):  # scikit-image >= 0.26
        reference = SimilarityTransform.from_estimate(src, dst).params
    else:
        reference = SimilarityTransform()
        reference.estimate(src, dst)
        reference = reference.params
    np.testing.assert_allclose(similarity_from_points(src, dst), reference[:2], atol=1e-9)
    with pytest.raises(ValueError, match="source points coincide"):
        similarity_from_points(np.zeros((2, 2)), eyes)


def test_eye_box_sizes_are_the_detectors_eye_size_fractions_of_the_face_width():
    """The eye cascades search boxes between ``eye_size`` = [lo, hi] face widths (lo at least 8 px)."""
    seen = []

    class _Cascade:
        def detectMultiScale(self, roi, **kwargs):  # noqa: N802 (OpenCV's name)
            seen.append((kwargs["minSize"], kwargs["maxSize"]))
            return np.zeros((0, 4))

    grey = np.zeros((400, 400), np.uint8)
    for eye_size, expected in (((0.1, 0.5), ((20, 20), (100, 100))), ((0.2, 0.3), ((40, 40), (60, 60))),
                               ((0.01, 0.5), ((8, 8), (100, 100)))):
        detector = HaarFaceDetector(eye_size=eye_size)
        detector.eye_cascades = [_Cascade()]
        seen.clear()
        detector.eye_candidates(grey, np.array([100.0, 100.0, 200.0, 200.0]))
        assert seen == [expected]
    for bad in ((0.5, 0.1), (0.1,), (0.1, 1.5)):
        with pytest.raises(ConfigError, match=re.escape("prepare.detector.params.eye_size must be [lo, hi] with 0 <")):
            HaarFaceDetector(eye_size=bad)
