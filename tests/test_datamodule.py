"""EyebrowDataModule: splits, collation, Gabor orientation source, augmentation, bad data files."""

import json
import re
import shutil

import cv2
import numpy as np
import pytest
import torch

from ems_lightning.data.datamodule import EyebrowDataModule
from ems_lightning.data.dataset import EyebrowViews, collate_views
from ems_lightning.data.gabor import GaborOrientationFilter, angular_error_deg
from ems_lightning.data.generate import synth_dataset_path
from ems_lightning.data.synth_config import SynthConfig
from ems_lightning.errors import ConfigError, DataError
from ems_lightning.geometry import project


def test_loaders_serve_each_split_with_padded_fibers(tiny_dataset):
    dm = EyebrowDataModule(root=str(tiny_dataset), batch_size=3)
    dm.prepare_data()
    dm.setup("fit")
    batch = next(iter(dm.train_dataloader()))
    b, n = batch["fibers"].shape[:2]
    h, w = batch["orientation"].shape[-2:]
    assert (h, w) == (160, 384) and b == 3
    assert batch["orientation"].shape == (3, 3, h, w) and batch["density"].shape == (3, 1, h, w)
    assert batch["P"].shape == (3, 3, 4) and batch["roots2d"].shape == (3, n, 3)
    assert n == int(batch["num_fibers"].max())
    assert batch["root_valid"].sum(1).tolist() == batch["num_fibers"].tolist()
    dm.setup("test")
    assert len(dm.datasets["train"]) == 2 * 1 * 3 and len(dm.datasets["val"]) == 6 and len(dm.datasets["test"]) == 6


def test_collate_pads_with_zeros():
    a = {"roots2d": torch.ones(2, 3), "fibers": torch.ones(2, 20, 3), "num_fibers": torch.tensor(2), "m": "a"}
    b = {"roots2d": torch.ones(4, 3), "fibers": torch.ones(4, 20, 3), "num_fibers": torch.tensor(4), "m": "b"}
    out = collate_views([a, b])
    assert out["fibers"].shape == (2, 4, 20, 3) and out["fibers"][0, 2:].abs().sum() == 0
    assert out["root_valid"].tolist() == [[True, True, False, False], [True] * 4] and out["m"] == ["a", "b"]


def test_collate_of_views_of_two_sizes_names_them(tiny_dataset):
    """A hand-made dataset may mix image sizes; a batch of two sizes is a DataError naming both views."""
    first, second = EyebrowViews(tiny_dataset, "train")[0], dict(EyebrowViews(tiny_dataset, "train")[1])
    second["orientation"] = second["orientation"][..., :320]
    with pytest.raises(DataError, match=rf"views {first['model']}/0 \(384x160\) and {second['model']}/1 "
                                        r"\(320x160\) differ in size"):
        collate_views([first, second])


def test_gabor_from_photo_is_within_10_degrees_on_fiber_pixels(tiny_dataset):
    items = [it for split in ("train", "val", "test") for it in EyebrowViews(tiny_dataset, split, load_photo=True)]
    batch = collate_views(items)
    field = GaborOrientationFilter()(batch["photo"])
    fiber = batch["orientation"][:, 0] > 0.5
    rendered = torch.remainder(torch.atan2(batch["orientation"][:, 2], batch["orientation"][:, 1]) / 2, np.pi)
    err = angular_error_deg(field.theta[:, 0][fiber], rendered[fiber])
    assert float(err.median()) <= 10.0


def test_orientation_source_gabor_replaces_the_map_on_device(tiny_dataset):
    dm = EyebrowDataModule(root=str(tiny_dataset), batch_size=2, orientation_source="gabor",
                           augment={"enabled": False})
    dm.setup("fit")
    batch = next(iter(dm.val_dataloader()))
    rendered = batch["orientation"].clone()
    out = dm.on_after_batch_transfer(batch, 0)
    assert torch.equal(out["orientation"][:, 0], rendered[:, 0])  # mask channel kept
    off = out["orientation"][:, 0] == 0
    assert out["orientation"][:, 1:][off.unsqueeze(1).expand(-1, 2, -1, -1)].abs().max() == 0
    assert not torch.allclose(out["orientation"], rendered)
    # it is the Gabor estimate from the photo: the filter's own double angle on the mask ...
    expected = GaborOrientationFilter()(out["photo"]).double_angle() * out["mask"]
    torch.testing.assert_close(out["orientation"][:, 1:], expected)
    # ... which follows the rendered fibers (median error on fiber pixels within 10°)
    fiber = rendered[:, 0] > 0.5
    theta = torch.remainder(torch.atan2(out["orientation"][:, 2], out["orientation"][:, 1]) / 2, np.pi)
    truth = torch.remainder(torch.atan2(rendered[:, 2], rendered[:, 1]) / 2, np.pi)
    assert float(angular_error_deg(theta[fiber], truth[fiber]).median()) <= 10.0


def test_training_augmentation_keeps_camera_consistency(tiny_dataset):
    torch.manual_seed(0)
    dm = EyebrowDataModule(root=str(tiny_dataset), batch_size=2,
                           augment={"rotation_deg": 10.0, "p_geometric": 1.0, "translate_frac": 0.05})
    dm.setup("fit")
    batch = next(iter(dm.train_dataloader()))
    dm.augment.train(True)
    out = dm.augment(batch)
    assert not torch.allclose(out["P"], batch["P"])
    for i in range(2):
        n = int(out["num_fibers"][i])
        uv, _ = project(out["fibers"][i, :n, 0].double(), out["P"][i].double())
        assert (uv - out["roots2d"][i, :n, :2].double()).abs().max() < 0.5
    inside = lambda r, h, w: ((r[..., 0] > 1) & (r[..., 0] < w - 2) & (r[..., 1] > 1) & (r[..., 1] < h - 2))  # noqa: E731
    h, w = out["density"].shape[-2:]
    for i in range(2):
        n = int(out["num_fibers"][i])
        expected = float(inside(out["roots2d"][i, :n], h, w).sum())
        assert float(out["density"][i].sum()) == pytest.approx(expected, rel=0.05, abs=2.0)


def test_cached_dataset_is_generated_once_and_keyed_by_config(tmp_path):
    cfg = SynthConfig(num_identities=2, val_identities=0, test_identities=1, views_per_model=1,
                      image_width=96, image_height=48, head_samples=5000)
    dm = EyebrowDataModule(synth=cfg, cache_dir=str(tmp_path))
    dm.prepare_data()
    path = synth_dataset_path(cfg, tmp_path)
    stamp = (path / "dataset.json").stat().st_mtime_ns
    EyebrowDataModule(synth=cfg, cache_dir=str(tmp_path)).prepare_data()
    assert (path / "dataset.json").stat().st_mtime_ns == stamp  # reused
    other = SynthConfig(**{**cfg.to_json(), "seed": 1})
    assert synth_dataset_path(other, tmp_path) != path  # a different config never reuses it
    index = json.loads((path / "dataset.json").read_text())
    index["config_hash"] = "0" * 64
    (path / "dataset.json").write_text(json.dumps(index))
    with pytest.raises(DataError, match="different config"):
        EyebrowDataModule(synth=cfg, cache_dir=str(tmp_path)).prepare_data()


@pytest.fixture()
def broken(tiny_dataset, tmp_path):
    root = tmp_path / "broken"
    shutil.copytree(tiny_dataset, root)
    index = json.loads((root / "dataset.json").read_text())
    model = index["splits"]["train"][0]
    return root, root / "models" / model


def _first_item(root):
    return EyebrowViews(root, "train")[0]


def test_wrong_shaped_fibers_name_the_file(broken):
    root, mdir = broken
    np.save(mdir / "fibers.npy", np.zeros((5, 19, 3), np.float32))
    with pytest.raises(DataError, match=r"fibers\.npy: expected shape \(N, 20, 3\)"):
        _first_item(root)


def test_camera_with_nan_names_the_file(broken):
    root, mdir = broken
    cam = json.loads((mdir / "views/0/camera.json").read_text())
    cam["P"][0][0] = float("nan")
    (mdir / "views/0/camera.json").write_text(json.dumps(cam))
    with pytest.raises(DataError, match=r"camera\.json: P contains NaN"):
        _first_item(root)


def test_empty_mask_names_the_file(broken):
    root, mdir = broken
    cv2.imwrite(str(mdir / "views/0/mask.png"), np.zeros((160, 384), np.uint8))
    with pytest.raises(DataError, match=r"mask\.png: the fiber mask is empty"):
        _first_item(root)


def test_corrupt_files_name_the_file(broken):
    root, mdir = broken
    (mdir / "views/0/orientation.png").write_bytes(b"not a png")
    with pytest.raises(DataError, match=r"orientation\.png: cannot decode image"):
        _first_item(root)
    (root / "dataset.json").write_text("{ truncated")
    with pytest.raises(DataError, match=r"dataset\.json: not valid JSON"):
        EyebrowViews(root, "train")


def test_files_that_load_but_hold_no_valid_data_name_the_file(broken):
    """Each of these used to load and train or evaluate on damaged data (or crash later with a traceback)."""
    from ems_lightning.geometry.head import Head

    root, mdir = broken
    view = mdir / "views/0"
    cam = json.loads((view / "camera.json").read_text())
    (view / "camera.json").write_text(json.dumps({**cam, "P": [[0.0] * 4] * 3}))
    with pytest.raises(DataError, match=r"camera\.json: the left 3x3 block of P is singular"):
        _first_item(root)
    (view / "camera.json").write_text(json.dumps(cam))
    rgb = cv2.imread(str(view / "orientation.png"))
    cv2.imwrite(str(view / "orientation.png"), rgb[..., 1])  # one channel: mask and angles indistinguishable
    with pytest.raises(DataError, match=r"orientation\.png: a grey PNG; expected RGB"):
        _first_item(root)
    cv2.imwrite(str(view / "orientation.png"), rgb)
    head = next((root / "heads").glob("*.ply"))
    brow = head.with_suffix(".brow.npy")
    np.save(brow, np.full(len(np.load(brow)), 0.3))
    with pytest.raises(DataError, match=r"brow\.npy: the brow-region vertex mask must be boolean \(or 0/1\)"):
        Head.load(head)
    index = json.loads((root / "dataset.json").read_text())
    for change, needle in (({"splits": {**index["splits"], "test": index["splits"]["train"][:1]}},
                            f"model '{index['splits']['train'][0]}' is listed in both 'test' and 'train'"),
                           ({"format_version": 99}, "format_version 99; this version of ems_lightning reads")):
        (root / "dataset.json").write_text(json.dumps({**index, **change}))
        with pytest.raises(DataError, match=re.escape(needle)):
            EyebrowViews(root, "train")
    # validation on training models is allowed (the paper validates on training views)
    (root / "dataset.json").write_text(json.dumps({**index, "splits": {**index["splits"],
                                                                        "val": index["splits"]["train"][:1]}}))
    assert len(EyebrowViews(root, "val")) > 0


def test_missing_files_name_the_file(broken):
    root, mdir = broken
    (mdir / "views/0/roots2d.npy").unlink()
    with pytest.raises(DataError, match=r"roots2d\.npy: file not found"):
        _first_item(root)
    with pytest.raises(DataError, match="dataset folder not found"):
        EyebrowViews(root / "nowhere", "train")


def test_a_deleted_view_is_refused(broken):
    """A view folder removed from a generated dataset (``views_per_model`` in dataset.json) is an error, not
    a silently smaller split; a hand-made dataset without ``views_per_model`` may number its views freely."""
    root, mdir = broken
    before = len(EyebrowViews(root, "train"))
    shutil.rmtree(mdir / "views/1")
    with pytest.raises(DataError, match=re.escape(f"{mdir / 'views'}: view 1 is missing, but dataset.json has "
                                                  "views_per_model 3 (views 0..2)")):
        EyebrowViews(root, "train")
    shutil.copytree(mdir / "views/0", mdir / "views/1")
    shutil.copytree(mdir / "views/0", mdir / "views/3")
    with pytest.raises(DataError, match=re.escape("holds views [0, 1, 2, 3], but dataset.json has views_per_model 3")):
        EyebrowViews(root, "train")
    shutil.rmtree(mdir / "views/1")
    index = json.loads((root / "dataset.json").read_text())
    (root / "dataset.json").write_text(json.dumps({k: v for k, v in index.items() if k != "views_per_model"}))
    assert len(EyebrowViews(root, "train")) == before  # views 0, 2, 3 of a hand-made dataset
    (root / "dataset.json").write_text(json.dumps({**index, "views_per_model": "3"}))
    with pytest.raises(DataError, match="dataset.json: views_per_model must be a positive integer, got '3'"):
        EyebrowViews(root, "train")


@pytest.mark.parametrize(
    "kwargs,match",
    [({"orientation_source": "video"}, "data.orientation_source"), ({"batch_size": 0}, "data.batch_size"),
     ({"num_workers": -1}, "data.num_workers"), ({"augment": {"rotation_deg": -1}}, "data.augment.rotation_deg"),
     ({"augment": {"spin": 1}}, "data.augment.spin")],
)
def test_invalid_datamodule_values_name_the_key(kwargs, match):
    with pytest.raises(ConfigError, match=match):
        EyebrowDataModule(**kwargs)


def test_non_numeric_arrays_name_the_file(broken):
    root, mdir = broken
    np.save(mdir / "views/0/roots2d.npy", np.array([["a", "b", "c"]]))
    with pytest.raises(DataError, match=r"roots2d\.npy: expected a numeric array, got dtype <U1"):
        _first_item(root)
    np.save(mdir / "fibers.npy", np.full((5, 20, 3), "x"))
    with pytest.raises(DataError, match=r"fibers\.npy: expected a numeric array"):
        _first_item(root)


@pytest.mark.parametrize("entries", [[1, 2], ["../elsewhere"], ["a/b"], [""], [None]])
def test_split_entries_must_be_model_folder_names(broken, entries):
    root, _ = broken
    index = json.loads((root / "dataset.json").read_text())
    index["splits"]["test"] = entries
    (root / "dataset.json").write_text(json.dumps(index))
    with pytest.raises(DataError, match=r"dataset\.json: 'splits' must map split names to lists of model folder"):
        EyebrowViews(root, "train")
