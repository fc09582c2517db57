"""``reconstruct``: a real portrait → fibers on disk, with the bundled default weights."""

import json
from pathlib import Path

import cv2
import numpy as np
import pytest
import skimage.data
import torch
import trimesh

from conftest import run_cli
from ems_lightning.errors import ConfigError
from ems_lightning.export.hair import read_hair
from ems_lightning.export.npz import read_npz
from ems_lightning.geometry.camera import Camera, project
from ems_lightning.prepare import Preparation
from ems_lightning.weights import WEIGHT_NAMES, default_weight, load_manifest, sha256_file, weights_dir

pytestmark = pytest.mark.skipif(not (weights_dir() / "manifest.json").is_file(), reason="no bundled weights")


def _env(isolated_env):
    return {**isolated_env, "OMP_NUM_THREADS": "1"}


def _write(path, image_rgb_or_grey):
    img = image_rgb_or_grey
    if img.ndim == 3:
        img = cv2.cvtColor(img, cv2.COLOR_RGB2BGR)
    assert cv2.imwrite(str(path), img)
    return path


@pytest.fixture(scope="module")
def astronaut_run(tmp_path_factory):
    import os

    from conftest import REPO

    tmp = tmp_path_factory.mktemp("astronaut")
    photo = _write(tmp / "astronaut.png", skimage.data.astronaut())
    env = dict(os.environ, OMP_NUM_THREADS="1", EMS_LIGHTNING_CACHE=str(tmp / "cache"),
               PYTHONPATH=str(REPO / "src"))
    out = tmp / "out"
    res = run_cli(["reconstruct", f"input={photo}", f"out={out}"], env=env, cwd=tmp)
    return res, out


def test_astronaut_reconstructs_fibers_inside_the_brow_region(astronaut_run):
    res, out = astronaut_run
    assert res.returncode == 0, res.stderr[-3000:]
    info = json.loads((out / "info.json").read_text())
    assert info["pipeline"] == {"roots": "density_count", "orienter": "learned", "ender": "rnn"}
    # the bundled RootFinder's density integral on this photo: 260 roots (README), within 10 %
    assert 234 <= info["num_fibers"] <= 286, info["num_fibers"]
    assert all(str(weights_dir()) in p for p in info["checkpoints"].values())  # the bundled weights
    # the photo networks: OriPredictor and FiberEnder trained on Gabor maps, the reproduction's RootFinder
    assert {k: Path(p).name for k, p in info["checkpoints"].items()} == {
        "rootfinder": "rootfinder.ckpt", "oripredictor": "oripredictor_photo.ckpt",
        "fiberender": "fiberender_photo.ckpt",
    }
    points, counts, _ = read_npz(out / "eyebrow.npz")
    assert len(counts) == info["num_fibers"] and counts.sum() == info["num_points"]
    valid = np.arange(points.shape[1])[None] < counts[:, None]
    prepared = json.loads((out / "prepared/prepared.json").read_text())
    camera = Camera.from_json(prepared["camera"])
    uv, depth = project(points[valid].astype(np.float64), camera.P)
    assert (depth > 0).all()
    inside_crop = (uv[:, 0] >= -0.5) & (uv[:, 0] <= camera.width - 0.5) & (uv[:, 1] >= -0.5)
    inside_crop &= uv[:, 1] <= camera.height - 0.5
    assert inside_crop.all() and info["inside_region_fraction"] == 1.0
    # the same points in photo pixels lie in the detected brow region (the crop's quadrilateral)
    to_photo = np.asarray(prepared["crop_to_photo"])
    in_photo = uv @ to_photo[:, :2].T + to_photo[:, 2]
    polygon = np.asarray(prepared["polygon"], np.float32)
    dist = np.array([cv2.pointPolygonTest(polygon, (float(x), float(y)), True) for x, y in in_photo[::25]])
    assert (dist >= -0.5).all()
    # The crop is the brow region by construction, so also hold the roots to hand-drawn boxes around the
    # astronaut's two eyebrows (photo pixels, drawn on the 512x512 image). All of them lie there with the
    # bundled weights (49 % left, 51 % right); before the mask's forehead rule 6.5 % grew from a lock of the
    # hair fringe above the glabella.
    roots_uv, _ = project(points[:, 0].astype(np.float64), camera.P)
    roots_photo = roots_uv @ to_photo[:, :2].T + to_photo[:, 2]
    x, y = roots_photo.T
    left = (x >= 184) & (x <= 218) & (y >= 81) & (y <= 97)
    right = (x >= 234) & (x <= 268) & (y >= 84) & (y <= 101)
    assert (left | right).mean() >= 0.99 and left.mean() >= 0.4 and right.mean() >= 0.4


def test_astronaut_fibers_stay_out_of_the_head(astronaut_run):
    """Without ``synthesis.skin_clearance`` (the paper's Syn) 74 % of this photo's fibers enter the template
    head with the reproduction's OriPredictor and 7.9 % with ``oripredictor_photo`` (README); with the
    default 0.0008 every grown point lies above the skin."""
    from ems_lightning.prepare.region import template_head

    _, out = astronaut_run
    points, counts, _ = read_npz(out / "eyebrow.npz")
    grown = (np.arange(points.shape[1])[None] < counts[:, None]) & (np.arange(points.shape[1])[None] > 0)
    heights = template_head().brow_samples().closest(points[grown].astype(np.float64))[2]
    assert heights.min() > 0.0


def test_astronaut_brow_fibers_grow_away_from_the_midline(astronaut_run):
    """Brow fibers grow laterally (root → tip away from x = 0). The reproduction's OriPredictor, trained on
    rendered maps, grew 59 of the image-right brow's 129 fibers toward the nose on this photo; the bundled
    ``oripredictor_photo`` (trained on Gabor maps) grows all 261 brow fibers laterally (README)."""
    _, out = astronaut_run
    points, counts, _ = read_npz(out / "eyebrow.npz")
    roots, tips = points[:, 0], points[np.arange(len(counts)), counts - 1]
    brow = (np.abs(roots[:, 0]) >= 0.15) & (roots[:, 1] < 0.5) & (counts > 1)  # not the glabella or a fringe
    for side in (-1.0, 1.0):
        on_side = brow & (np.sign(roots[:, 0]) == side)
        lateral = side * (tips[on_side, 0] - roots[on_side, 0]) > 0
        assert on_side.sum() >= 50 and lateral.mean() >= 0.95, (side, int(on_side.sum()), lateral.mean())


def test_astronaut_exports_reload(astronaut_run):
    res, out = astronaut_run
    assert res.returncode == 0, res.stderr[-3000:]
    points, counts, _ = read_npz(out / "eyebrow.npz")
    total = int(counts.sum())
    hair_points, hair_counts, _ = read_hair(out / "eyebrow.hair")
    assert np.array_equal(hair_counts, counts)
    valid = np.arange(points.shape[1])[None] < counts[:, None]
    assert np.array_equal(hair_points[valid], points[valid])
    ply = trimesh.load(out / "eyebrow.ply", process=False)
    assert len(ply.vertices) == total and np.allclose(ply.vertices, points[valid])
    obj = trimesh.load(out / "eyebrow.obj", process=False)
    assert len(obj.vertices) == total and np.allclose(obj.vertices, points[valid])
    assert sum(1 for line in (out / "eyebrow.obj").read_text().splitlines() if line[:2] in ("l ", "p ")) == len(counts)
    preview = cv2.imread(str(out / "preview.png"))
    assert preview.shape == (800, 480, 3)
    for name in ("crop", "mask", "orientation", "region"):
        assert cv2.imread(str(out / "prepared" / f"{name}.png")) is not None
    info = json.loads((out / "info.json").read_text())
    assert info["seconds"]["total"] > 0 and "eyebrow.hair" in info["files"] and "head.obj" in info["files"]


def test_astronaut_head_mesh_is_the_surface_the_roots_sit_on(astronaut_run):
    """``head.obj`` is the template head in the fibers' frame: the same mesh, and every root on its skin."""
    from ems_lightning.geometry.head import Head
    from ems_lightning.prepare.region import template_head

    _, out = astronaut_run
    head = trimesh.load(out / "head.obj", process=False)
    template = template_head()
    assert np.array_equal(head.faces, template.mesh.faces)
    assert np.allclose(head.vertices, template.mesh.vertices, atol=1e-7)
    points, _, _ = read_npz(out / "eyebrow.npz")
    loaded = Head(head, template.brow_mask, name="head.obj")
    heights = loaded.brow_samples().closest(points[:, 0].astype(np.float64))[2]
    assert np.abs(heights).max() < 1e-5


def _bad(tmp_path, isolated_env, photo, needle):
    out = tmp_path / "out"
    res = run_cli(["reconstruct", f"input={photo}", f"out={out}"], env=_env(isolated_env), cwd=tmp_path)
    assert res.returncode == 2, res.stderr[-2000:]
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and needle in lines[0], lines
    assert not out.exists() and not list(tmp_path.glob(".out*"))  # nothing half-written


def test_not_an_image_empty_and_tiny_files_are_one_line_errors(tmp_path, isolated_env):
    text = tmp_path / "notes.png"
    text.write_text("not a picture")
    _bad(tmp_path, isolated_env, text, f"{text}: not an image")
    empty = tmp_path / "empty.jpg"
    empty.write_bytes(b"")
    _bad(tmp_path, isolated_env, empty, f"{empty}: empty file")
    tiny = _write(tmp_path / "tiny.png", np.zeros((1, 1), np.uint8))
    _bad(tmp_path, isolated_env, tiny, f"{tiny}: image too small (1x1 px")


def test_no_face_and_hidden_eyebrows_are_one_line_errors(tmp_path, isolated_env):
    blank = _write(tmp_path / "wall.png", np.full((300, 400, 3), 150, np.uint8))
    _bad(tmp_path, isolated_env, blank, f"no face found in {blank}")
    photo = skimage.data.astronaut()
    prepared = Preparation.from_config().prepare(photo, "astronaut")
    band = np.zeros((160, 384), np.uint8)
    band[int(0.15 * 160): int(0.62 * 160), int(0.05 * 384): int(0.95 * 384)] = 1
    h, w = photo.shape[:2]
    in_photo = cv2.warpAffine(band, prepared.region.photo_to_crop, (w, h),
                              flags=cv2.INTER_NEAREST | cv2.WARP_INVERSE_MAP)
    painted = _write(tmp_path / "no_brows.png", cv2.inpaint(np.ascontiguousarray(photo), in_photo, 5,
                                                              cv2.INPAINT_TELEA))
    _bad(tmp_path, isolated_env, painted, f"no eyebrow fibers visible in the brow region of {painted}")


def test_grey_and_16bit_photos_are_handled(tmp_path, isolated_env):
    grey = cv2.cvtColor(skimage.data.astronaut(), cv2.COLOR_RGB2GRAY)
    folder = tmp_path / "photos"
    folder.mkdir()
    _write(folder / "grey.png", grey)
    _write(folder / "deep.png", skimage.data.astronaut().astype(np.uint16) * 257)
    (folder / "readme.txt").write_text("not an image suffix: ignored")
    out = tmp_path / "out"
    res = run_cli(["reconstruct", f"input={folder}", f"out={out}", "formats=[npz]", "head_mesh=false"],
                  env=_env(isolated_env), cwd=tmp_path)
    assert res.returncode == 0, res.stderr[-2000:]
    for name in ("grey", "deep"):
        info = json.loads((out / name / "info.json").read_text())
        assert info["num_fibers"] >= 100 and info["files"] == ["eyebrow.npz"]  # one format, no head.obj
        assert not (out / name / "head.obj").exists()
    summary = json.loads((out / "summary.json").read_text())
    assert len(summary["done"]) == 2 and summary["failed"] == []


def test_folder_with_a_bad_image_writes_the_good_ones_and_exits_2(tmp_path, isolated_env):
    folder = tmp_path / "photos"
    folder.mkdir()
    _write(folder / "a_astronaut.jpg", skimage.data.astronaut())
    _write(folder / "b_wall.png", np.full((200, 200), 90, np.uint8))
    out = tmp_path / "out"
    res = run_cli(["reconstruct", f"input={folder}", f"out={out}", "formats=[hair]"], env=_env(isolated_env),
                  cwd=tmp_path)
    assert res.returncode == 2
    assert res.stderr.strip().splitlines()[-1].startswith("ems_lightning: error: 1 of 2 images failed")
    assert (out / "a_astronaut/eyebrow.hair").is_file() and not (out / "b_wall").exists()
    # Replacing the output: an image that now fails leaves none of the earlier run's files behind.
    (folder / "a_astronaut.jpg").write_text("no longer an image")
    _write(folder / "c_astronaut.png", skimage.data.astronaut())
    res = run_cli(["reconstruct", f"input={folder}", f"out={out}", "formats=[hair]", "overwrite=true"],
                  env=_env(isolated_env), cwd=tmp_path)
    assert res.returncode == 2 and "2 of 3 images failed" in res.stderr.strip().splitlines()[-1]
    assert sorted(p.name for p in out.iterdir()) == ["c_astronaut", "summary.json"]
    assert json.loads((out / "summary.json").read_text())["done"] == [str(folder / "c_astronaut.png")]
    assert not [p for p in tmp_path.iterdir() if ".partial-" in p.name or ".old-" in p.name]


def test_folder_whose_images_all_fail_writes_nothing(tmp_path, isolated_env):
    folder = tmp_path / "photos"
    folder.mkdir()
    (folder / "a.jpg").write_text("not an image")
    (folder / "b.png").write_bytes(b"")
    res = run_cli(["reconstruct", f"input={folder}", f"out={tmp_path / 'out'}"], env=_env(isolated_env), cwd=tmp_path)
    assert res.returncode == 2
    assert res.stderr.strip().splitlines()[-1].startswith("ems_lightning: error: all 2 images failed (first: ")
    left = [p.name for p in tmp_path.iterdir() if p.name not in ("photos", "cache")]  # cache: isolated_env's
    assert left == []  # no out, no .partial-* folder


def test_existing_output_and_unknown_format_stop_before_any_work(tmp_path, cli_check):
    photo = _write(tmp_path / "p.png", skimage.data.astronaut())
    (tmp_path / "taken").mkdir()
    code, stderr = cli_check(["reconstruct", f"input={photo}", f"out={tmp_path / 'taken'}"])
    assert code == 2 and "already exists (overwrite=true replaces it)" in stderr
    code, stderr = cli_check(["reconstruct", f"input={photo}", f"out={tmp_path / 'o'}", "formats=[gltf]"])
    assert code == 2 and "unknown export format 'gltf'" in stderr and not (tmp_path / "o").exists()
    (tmp_path / "afile").write_text("x")
    for out, needle in ((tmp_path / "afile", f"out={tmp_path / 'afile'} is a file, not a folder"),
                        (tmp_path / "afile" / "sub",
                         f"out={tmp_path / 'afile' / 'sub'}: {tmp_path / 'afile'} is a file, not a folder")):
        code, stderr = cli_check(["reconstruct", f"input={photo}", f"out={out}", "overwrite=true"])
        assert code == 2 and stderr.strip().splitlines() == [f"ems_lightning: error: {needle}"]


@pytest.mark.parametrize(("override", "needle"), [
    ("pipeline/ender=mesh_cut", "reconstruct: pipeline/ender=mesh_cut needs the ground truth of a dataset view"),
    ("prepare.region.params.crop_width=abc", "prepare.region.params.crop_width must be an integer >= 16, got 'abc'"),
])
def test_stages_that_need_ground_truth_or_bad_prepare_values_are_one_line_errors(override, needle, tmp_path,
                                                                                 isolated_env):
    photo = _write(tmp_path / "p.png", skimage.data.astronaut())
    res = run_cli(["reconstruct", f"input={photo}", f"out={tmp_path / 'o'}", override], env=_env(isolated_env),
                  cwd=tmp_path)
    assert res.returncode == 2 and len(res.stderr.strip().splitlines()) == 1, res.stderr[-2000:]
    assert needle in res.stderr and not (tmp_path / "o").exists()


def test_out_that_is_or_holds_the_input_is_refused_and_the_photos_survive(tmp_path, cli_check):
    """``overwrite=true`` replaces ``out`` as a whole: an ``out`` that is the input folder, or holds the input
    image, would delete the user's photos. It is refused; an ``out`` inside the input folder is fine."""
    from ems_lightning.tasks.reconstruct import check_out_spares_input

    photos = tmp_path / "photos"
    photos.mkdir()
    photo = _write(photos / "me.png", skimage.data.astronaut())
    for source, out, what in ((photos, photos, "is the input"), (photo, photos, "holds the input"),
                              (photo, tmp_path, "holds the input"), (photo, photo, "is the input")):
        with pytest.raises(ConfigError, match=f"out={out} {what} {source.resolve()}: writing it would delete"):
            check_out_spares_input(source, out)
    check_out_spares_input(photos, photos / "results")
    check_out_spares_input(photo, tmp_path / "elsewhere")
    code, stderr = cli_check(["reconstruct", f"input={photos}", f"out={photos}", "overwrite=true"])
    assert code == 2 and "writing it would delete the input" in stderr
    assert sorted(p.name for p in photos.iterdir()) == ["me.png"]


def test_bundled_weights_are_small_verified_and_weights_only(tmp_path, monkeypatch, capsys):
    manifest = load_manifest()
    assert set(manifest["files"]) == {*WEIGHT_NAMES, "oripredictor_photo", "fiberender_photo"}
    assert manifest["commit"] and manifest["command"]
    for name in ("oripredictor_photo", "fiberender_photo"):  # not the reproduction's: their own training commands
        assert manifest["files"][name]["command"] and manifest["files"][name]["trained_at_commit"]
    total = 0
    for name, entry in manifest["files"].items():
        path = default_weight(name)
        assert sha256_file(path) == entry["sha256"]
        total += (weights_dir() / entry["file"]).stat().st_size
        ckpt = torch.load(path, map_location="cpu", weights_only=True)  # tensors and plain containers only
        assert ckpt["ems_module_type"] == entry["module_type"] and "optimizer_states" not in ckpt
    assert total <= 30 * 1024 * 1024
    # a replaced file is refused
    import shutil

    copy = tmp_path / "weights"
    shutil.copytree(weights_dir(), copy)
    data = bytearray((copy / "rootfinder.ckpt").read_bytes())
    data[-1] ^= 0xFF
    (copy / "rootfinder.ckpt").write_bytes(bytes(data))
    monkeypatch.setenv("EMS_LIGHTNING_WEIGHTS_DIR", str(copy))
    from ems_lightning.errors import DataError

    with pytest.raises(DataError, match="SHA-256 differs"):
        default_weight("rootfinder")
    # the CLI reports it as the one line, not as OmegaConf's "DataError raised while resolving interpolation"
    from ems_lightning.__main__ import TASKS, compose_config

    photo = _write(tmp_path / "p.png", skimage.data.astronaut())
    with pytest.raises(SystemExit) as err:
        compose_config(TASKS["reconstruct"], [f"input={photo}", f"out={tmp_path / 'o'}"])
    assert err.value.code == 2
    assert capsys.readouterr().err == (f"ems_lightning: error: {copy / 'rootfinder.ckpt'}: SHA-256 differs from "
                                       f"{copy / 'manifest.json'} (corrupt or replaced weights)\n")


def test_images_of_a_folder_that_share_a_stem_get_their_own_output_folders():
    from pathlib import Path

    from ems_lightning.tasks.reconstruct import output_names

    inputs = [Path("in/a.JPG"), Path("in/a.png"), Path("in/b.png")]
    assert output_names(inputs) == {inputs[0]: "a_jpg", inputs[1]: "a_png", inputs[2]: "b"}
    with pytest.raises(ConfigError, match="would share an output folder"):
        output_names([*inputs, Path("in/a_png.bmp")])


@pytest.mark.parametrize(("overrides", "expected"), [
    (["pipeline/orienter=oracle"], ["pipeline/orienter=oracle"]),
    (["pipeline/roots=random"], ["pipeline/roots=random"]),  # the oracle count
    (["pipeline/roots=random", "pipeline.roots.params.count_source=fixed"], []),
    (["pipeline/ender=lengths"], ["pipeline/ender=lengths"]),
    (["pipeline/ender=mesh_cut", "pipeline/orienter=oracle"], ["pipeline/orienter=oracle", "pipeline/ender=mesh_cut"]),
    ([], []),
])
def test_pipeline_names_the_stages_that_need_a_views_ground_truth(overrides, expected):
    """``reconstruct`` refuses these before any photo is prepared (``ground_truth_stages``)."""
    from hydra import compose, initialize_config_dir

    from ems_lightning.config_paths import config_dir
    from ems_lightning.pipeline import EyebrowPipeline

    with initialize_config_dir(config_dir=str(config_dir()), version_base=None):
        cfg = compose("evaluate", overrides=["pipeline/roots=dense_uniform", "pipeline/orienter=image_lift",
                                             "pipeline/ender=max_steps", *overrides])
    assert EyebrowPipeline.from_config(cfg.pipeline, cfg.synthesis).ground_truth_stages == expected


def test_every_ender_answers_needs_ground_truth():
    """The base class says False; only the stages that read a view's ground truth say True."""
    from ems_lightning.strategies.enders import FixedLengthEnder, MaxStepsEnder

    assert MaxStepsEnder(5).needs_ground_truth is False
    assert FixedLengthEnder().needs_ground_truth is True and FixedLengthEnder([1, 2]).needs_ground_truth is False
