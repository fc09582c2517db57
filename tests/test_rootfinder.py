"""RootFinder: the module trains through the CLI, checkpoints load safely, density → 2D roots."""

import json
import pickle
import re
from pathlib import Path

import lightning.pytorch as pl
import numpy as np
import pytest
import torch

from conftest import run_cli
from ems_lightning.data.datamodule import EyebrowDataModule
from ems_lightning.data.density import density_map
from ems_lightning.errors import ConfigError, DataError
from ems_lightning.modules.checkpoints import checkpoint_module_type, load_module_checkpoint
from ems_lightning.modules.rootfinder import RootFinderModule
from ems_lightning.registry import ROOTS
from ems_lightning.strategies.root_extraction import (
    count_from_integral,
    dbscan_count,
    extract_roots_2d,
    kmeans_centres,
    responding_pixels,
    supersampled_pixels,
)


def test_train_rootfinder_fast_dev_run(tiny_dataset, isolated_env, tmp_path):
    res = run_cli(["train", "module=rootfinder", f"data.root={tiny_dataset}", "trainer.fast_dev_run=true"],
                  env=isolated_env, cwd=tmp_path)
    assert res.returncode == 0, res.stderr[-3000:]
    metrics = json.loads(next((tmp_path / "outputs/train/runs").glob("*/metrics.json")).read_text())
    assert np.isfinite(metrics["train/loss"]) and np.isfinite(metrics["val/loss"])


@pytest.fixture(scope="module")
def trained_checkpoint(tiny_dataset, tmp_path_factory):
    pl.seed_everything(0)
    module = RootFinderModule(base_channels=4, depth=2, max_epochs=1)
    dm = EyebrowDataModule(root=str(tiny_dataset), batch_size=2, augment={"enabled": False})
    trainer = pl.Trainer(max_epochs=1, limit_train_batches=2, limit_val_batches=1, logger=False,
                         enable_checkpointing=False, enable_progress_bar=False, accelerator="cpu")
    trainer.fit(module, datamodule=dm)
    path = tmp_path_factory.mktemp("ckpt") / "rootfinder.ckpt"
    trainer.save_checkpoint(path)
    return path, module


def test_checkpoint_round_trip_with_weights_only(trained_checkpoint):
    path, module = trained_checkpoint
    loaded = load_module_checkpoint(path, "rootfinder")
    x = torch.randn(1, 3, 32, 48)
    module.eval()
    assert torch.allclose(loaded(x), module(x), atol=1e-6)
    assert loaded.hparams.base_channels == 4


def test_checkpoint_of_another_type_is_refused(trained_checkpoint, tmp_path):
    path, _ = trained_checkpoint
    ckpt = torch.load(path, weights_only=True)
    ckpt["ems_module_type"] = "fiberender"
    other = tmp_path / "other.ckpt"
    torch.save(ckpt, other)
    with pytest.raises(DataError, match="has module type fiberender, expected rootfinder"):
        load_module_checkpoint(other, "rootfinder")


def test_checkpoint_whose_weights_or_hparams_do_not_fit_is_a_data_error(trained_checkpoint, tmp_path):
    path, _ = trained_checkpoint
    ckpt = torch.load(path, weights_only=True)
    wider = {**ckpt, "hyper_parameters": {**ckpt["hyper_parameters"], "base_channels": 8}}
    torch.save(wider, tmp_path / "wider.ckpt")
    with pytest.raises(DataError, match=re.escape("wider.ckpt: its hyper-parameters build a rootfinder module that "
                                                  "does not fit its weights (net.inc.0.weight: shape (4, 3, 3, 3) "
                                                  "stored, shape (8, 3, 3, 3) built)")):
        load_module_checkpoint(tmp_path / "wider.ckpt", "rootfinder")
    # hyper-parameters whose network would need terabytes (or get the process killed) are compared with the
    # weights on the meta device, before anything is allocated
    for name, change, reason in (("huge", {"base_channels": 10**6}, "net.inc.0.weight: shape (4, 3, 3, 3) stored"),
                                 ("deep", {"depth": 50}, "do not build a rootfinder module (Storage size")):
        torch.save({**ckpt, "hyper_parameters": {**ckpt["hyper_parameters"], **change}}, tmp_path / f"{name}.ckpt")
        with pytest.raises(DataError, match=re.escape(reason)):
            load_module_checkpoint(tmp_path / f"{name}.ckpt", "rootfinder")
    alien = {**ckpt, "hyper_parameters": {**ckpt["hyper_parameters"], "no_such_param": 1}}
    torch.save(alien, tmp_path / "alien.ckpt")
    with pytest.raises(DataError, match=r"alien\.ckpt: its hyper-parameters do not build a rootfinder module"):
        load_module_checkpoint(tmp_path / "alien.ckpt", "rootfinder")


def test_a_checkpoint_damaged_on_disk_or_with_nan_weights_or_odd_containers_is_refused(trained_checkpoint,
                                                                                       tmp_path):
    """Bytes flipped inside a tensor load fine with torch (its zip's CRC-32 is not checked) and would give
    wrong metrics; NaN weights would give NaN roots. Both, and containers of the wrong kind, are DataErrors
    naming the file."""
    import struct
    import zipfile

    path, _ = trained_checkpoint
    data = bytearray(Path(path).read_bytes())
    with zipfile.ZipFile(path) as archive:
        entry = max((info for info in archive.infolist() if "/data/" in info.filename), key=lambda i: i.file_size)
    name_len, extra_len = struct.unpack("<HH", data[entry.header_offset + 26:entry.header_offset + 30])
    start = entry.header_offset + 30 + name_len + extra_len
    data[start + 8:start + 40] = bytes(b ^ 0xFF for b in data[start + 8:start + 40])
    flipped = tmp_path / "flipped.ckpt"
    flipped.write_bytes(bytes(data))
    assert torch.load(flipped, weights_only=True)["ems_module_type"] == "rootfinder"  # torch does not notice
    with pytest.raises(DataError, match=re.escape(f"{flipped}: damaged checkpoint (the bytes of ")):
        checkpoint_module_type(flipped)  # the validators' type check reads the whole file for it too
    ckpt = torch.load(path, weights_only=True)
    cases = {
        "nan": ({**ckpt, "state_dict": {k: v * float("nan") if v.is_floating_point() else v
                                         for k, v in ckpt["state_dict"].items()}},
                "its weights hold NaN or infinite values (first: "),
        "hparams": ({**ckpt, "hyper_parameters": [1, 2]}, "its hyper_parameters are a list, not a mapping"),
        "state": ({**ckpt, "state_dict": [1, 2]}, "its state_dict is a list, not a mapping of tensors"),
        # load_state_dict would silently keep the real part
        "complex": ({**ckpt, "state_dict": {k: v.to(torch.complex64) if k == "net.inc.0.weight" else v
                                             for k, v in ckpt["state_dict"].items()}},
                    "net.inc.0.weight holds torch.complex64 values where the rootfinder module has torch.float32"),
    }
    for name, (content, reason) in cases.items():
        torch.save(content, tmp_path / f"{name}.ckpt")
        with pytest.raises(DataError, match=re.escape(f"{tmp_path / name}.ckpt: {reason}")):
            load_module_checkpoint(tmp_path / f"{name}.ckpt", "rootfinder")


class _Payload:
    def __reduce__(self):
        return (print, ("code from the checkpoint ran",))


def test_loading_never_executes_code_from_the_file(tmp_path, capsys):
    evil = tmp_path / "evil.ckpt"
    with open(evil, "wb") as fh:
        pickle.dump({"state_dict": {}, "ems_module_type": "rootfinder", "x": _Payload()}, fh)
    with pytest.raises(DataError, match="cannot load checkpoint safely") as err:
        load_module_checkpoint(evil, "rootfinder")
    assert "code from the checkpoint ran" not in capsys.readouterr().out
    assert "weights-only read refused it" in str(err.value) and "weights_only" not in str(err.value)  # no unsafe advice
    with pytest.raises(DataError, match="checkpoint not found"):
        load_module_checkpoint(tmp_path / "missing.ckpt", "rootfinder")


def test_density_to_roots_on_separated_roots():
    rng = np.random.default_rng(0)
    grid = np.stack(np.meshgrid(np.arange(10, 120, 12.0), np.arange(10, 60, 12.0)), -1).reshape(-1, 2)
    roots = grid + rng.uniform(-1, 1, grid.shape)
    dens = density_map(roots, 70, 130, sigma_min=1.0, sigma_max=2.0)
    assert count_from_integral(dens) == len(roots)
    for mode in ("dbscan", "integral"):
        for factor in (1, 2, 3):
            found, info = extract_roots_2d(dens, threshold=0.01, count=mode, supersample=factor)
            assert info["count"] == len(roots) and info["count_source"] == mode
            d = np.linalg.norm(found[:, None] - roots[None], axis=-1).min(1)
            assert d.max() < 0.5
    assert dbscan_count(np.zeros((0, 2))) == 0


@pytest.mark.parametrize(("power", "expected"), [(1.0, 2.0), (2.0, 4.0)])
def test_kmeans_centres_follow_density_to_the_power_half_of_their_weights(power, expected):
    # Two equal halves, density 4:1. A 2D K-Means quantiser puts centres at density ∝ w^(1/2) (Gersho),
    # so density weights (power 1) split the roots 2:1 and squared weights (power 2) split them 4:1.
    dens = np.full((40, 80), 0.05)
    dens[:, :40] = 0.2
    roots, info = extract_roots_2d(dens, threshold=0.01, count="integral", weight_power=power)
    assert info["count"] == 400
    left = int((roots[:, 0] < 39.5).sum())
    assert left / (len(roots) - left) == pytest.approx(expected, rel=0.15)


def test_kmeans_centres_start_lloyd_from_given_seeds():
    """Without ``init`` the centres are scikit-learn's (k-means++ seeds, then Lloyd); with ``init`` Lloyd
    starts from the given seeds and stops in the local optimum next to them. Three clusters and k = 2 have
    several such optima, so two different seedings must land in two different ones (an ignored ``init``
    would land both in one); a wrong number of seeds is refused."""
    rng = np.random.default_rng(5)
    points = np.concatenate([rng.normal([x, 0], 0.3, (200, 2)) for x in (0, 10, 20)])
    weights = np.ones(len(points))
    converged = kmeans_centres(points, weights, 2, seed=1)
    assert np.allclose(kmeans_centres(points, weights, 2, seed=1), converged)  # seeded: repeatable
    assert np.allclose(kmeans_centres(points, weights, 2, seed=7, init=converged), converged)  # stays put
    left = kmeans_centres(points, weights, 2, init=np.array([[0.0, 0.0], [15.0, 0.0]]))
    right = kmeans_centres(points, weights, 2, init=np.array([[5.0, 0.0], [20.0, 0.0]]))
    assert np.allclose(np.sort(left[:, 0]), [0, 15], atol=0.1)
    assert np.allclose(np.sort(right[:, 0]), [5, 20], atol=0.1)
    with pytest.raises(ValueError, match="init must hold 2 centres"):
        kmeans_centres(points, weights, 2, init=np.zeros((3, 2)))


def test_supersampled_pixels_sit_inside_their_pixels_and_keep_the_layout():
    """Factor 1 is the responding pixels themselves. At factor f each pixel of a flat map splits into f²
    sub-pixel centres at offsets (i + 0.5)/f − 0.5 around its centre, with the pixel's density; the
    weighted mean position of a smooth map's sub-pixels is the map's centroid."""
    dens = density_map(np.array([[20.3, 11.6], [41.0, 17.2]]), 30, 60, sigma_min=3.0, sigma_max=3.0)
    for threshold in (0.001, 0.01):
        one, w_one = supersampled_pixels(dens, threshold, 1)
        ref, w_ref = responding_pixels(dens, threshold)
        assert np.array_equal(one, ref) and np.array_equal(w_one, w_ref)
    flat = np.full((4, 6), 0.2)
    centres, weights = supersampled_pixels(flat, 0.01, 2)
    assert len(centres) == 4 * 4 * 6 and np.allclose(weights, 0.2)
    assert np.allclose(np.unique(centres[:, 0]), np.arange(-0.25, 5.5, 0.5))
    assert np.allclose(np.unique(centres[:, 1]), np.arange(-0.25, 3.5, 0.5))
    pixels, w_pixels = responding_pixels(dens, 1e-6)
    fine, w_fine = supersampled_pixels(dens, 1e-6, 3)
    assert np.allclose(np.average(fine, axis=0, weights=w_fine), np.average(pixels, axis=0, weights=w_pixels),
                       atol=0.02)


def test_supersampling_keeps_the_count_and_frees_the_centres_from_the_pixel_grid():
    """~0.3 roots per pixel, as in a brow at 384×160. The count is the map's at every factor; on the pixels
    themselves many centres coincide with a pixel centre (a one-pixel cluster), on the resampled map fewer."""
    rng = np.random.default_rng(3)
    roots = rng.uniform([10, 10], [70, 30], (360, 2))
    dens = density_map(roots, 40, 80)
    counts = {}
    for factor in (1, 2):
        found, info = extract_roots_2d(dens, threshold=0.01, count="integral", supersample=factor)
        assert info["count"] == count_from_integral(dens) == len(found)
        counts[factor] = int((np.abs(found - np.round(found)).max(1) < 1e-9).sum())
    assert counts[2] < counts[1]
    with pytest.raises(ConfigError, match="supersample must be an integer >= 1"):
        extract_roots_2d(dens, count="integral", supersample=0)


def test_strategy_defaults_match_the_configs():
    """The class defaults match conf/pipeline/roots/*.yaml, so strategies built without a config (the
    training callback's) and the validation panel place roots the way `evaluate` does: density_count
    resamples twice finer and the paper's rule does not; every gate is MASK_DILATE_PX."""
    from omegaconf import OmegaConf

    from conftest import REPO
    from ems_lightning.strategies.roots import MASK_DILATE_PX

    conf = REPO / "conf" / "pipeline" / "roots"
    for name, factor in (("density", 1), ("density_count", 2)):
        assert OmegaConf.load(conf / f"{name}.yaml").params.supersample == factor
        strategy = ROOTS.get(name)(module=torch.nn.Identity())
        assert strategy.supersample == factor and strategy.mask_dilate_px == MASK_DILATE_PX
    assert ROOTS.get("density_count")(module=torch.nn.Identity(), supersample=1).supersample == 1
    for name in ("density", "random"):
        assert OmegaConf.load(conf / f"{name}.yaml").params.mask_dilate_px == MASK_DILATE_PX
    assert ROOTS.get("random")().mask_dilate_px == MASK_DILATE_PX


def test_negative_weight_power_is_an_error():
    with pytest.raises(ValueError, match="weight_power"):
        extract_roots_2d(np.full((10, 10), 0.5), count="integral", weight_power=-1.0)
    for bad in (float("nan"), "two", True):
        with pytest.raises(ConfigError, match="pipeline.roots.params.weight_power"):
            ROOTS.get("density_count")(module=torch.nn.Identity(), weight_power=bad)


def test_stage_seeds_are_checked_where_they_go():
    """Every root strategy's seed is a non-negative integer (numpy generators take any); the density ones
    also seed K-Means, whose random_state stops at 2**32 - 1."""
    ROOTS.get("random")(seed=2**40)  # numpy only
    with pytest.raises(ConfigError, match=r"pipeline.roots.params.seed must be an integer >= 0, got -1"):
        ROOTS.get("random")(seed=-1)
    for name in ("density", "density_count"):
        with pytest.raises(ConfigError, match=r"pipeline.roots.params.seed must be an integer in \[0, 4294967295\]"):
            ROOTS.get(name)(module=torch.nn.Identity(), seed=2**32)


@pytest.mark.parametrize(
    ("key", "value", "message"),
    [
        ("density_scale", 0, "module.params.density_scale must be a finite number > 0, got 0"),
        ("density_scale", float("nan"), "module.params.density_scale must be a finite number > 0"),
        ("image_log_every", -1, "module.params.image_log_every must be an integer >= 0, got -1"),
        ("base_channels", 16.5, "module.params.base_channels must be an integer >= 1, got 16.5"),
    ],
)
def test_rootfinder_settings_are_checked_when_built(key, value, message):
    """density_scale divides every prediction (0 made the first validation batch crash)."""
    with pytest.raises(ConfigError, match=re.escape(message)):
        RootFinderModule(**{key: value})


def test_all_zero_density_gives_zero_roots_and_a_warning():
    with pytest.warns(RuntimeWarning, match="zero roots"):
        roots, info = extract_roots_2d(np.zeros((40, 60)))
    assert roots.shape == (0, 2) and info["count"] == 0


def test_evaluate_roots_writes_metrics_and_csv(tiny_dataset, isolated_env, tmp_path):
    res = run_cli(["evaluate", "stage=roots", "pipeline/roots=random", f"data.root={tiny_dataset}", "max_views=2"],
                  env=isolated_env, cwd=tmp_path)
    assert res.returncode == 0, res.stderr[-3000:]
    run = next((tmp_path / "outputs/evaluate/runs").iterdir())
    metrics = json.loads((run / "metrics.json").read_text())
    for r in ("0.04", "0.02", "0.01"):
        assert metrics[f"dcd@{r}"] > 0 and metrics[f"nde@{r}"] >= 0
    assert metrics["count_source"] == "gt" and metrics["num_roots"] == metrics["num_gt_roots"]
    assert len((run / "per_view.csv").read_text().strip().splitlines()) == 3  # header + 2 views


def test_a_camera_that_sees_no_brow_stops_with_the_view_named(tiny_dataset, isolated_env, tmp_path):
    """RootLifter gives NaN points when the camera sees no brow sample; the run names the view's folder
    in one line, exits 2 and leaves no run folder, instead of a metric's traceback on NaN roots."""
    import shutil

    from ems_lightning.geometry.camera import Camera

    data = tmp_path / "data"
    shutil.copytree(tiny_dataset, data)
    model = json.loads((data / "dataset.json").read_text())["splits"]["test"][0]
    view = data / "models" / model / "views" / "0"
    behind = Camera.from_look_at([0, 0.35, -4.0], [0, 0.35, 0.95], 731.4, 384, 160)  # looks at the back
    (view / "camera.json").write_text(json.dumps(behind.to_json()))
    res = run_cli(["evaluate", "stage=roots", "pipeline/roots=random", f"data.root={data}", "max_views=1",
                   "hydra.run.dir=out"], env=isolated_env, cwd=tmp_path)
    assert res.returncode == 2, res.stderr[-3000:]
    last = res.stderr.strip().splitlines()[-1]
    assert last.startswith(f"ems_lightning: error: {view}: the camera sees none of the head's brow-region samples")
    assert "Traceback" not in res.stderr and not (tmp_path / "out").exists()


def test_dense_uniform_num_roots_must_be_a_whole_number():
    with pytest.raises(ConfigError, match=r"pipeline.roots.params.num_roots must be an integer >= 1, got 2.5"):
        ROOTS.get("dense_uniform")(num_roots=2.5)
    with pytest.raises(ConfigError, match="num_roots must be an integer >= 1, got True"):
        ROOTS.get("dense_uniform")(num_roots=True)
    with pytest.raises(ConfigError, match="num_roots must be an integer >= 1, got 'abc'"):
        ROOTS.get("dense_uniform")(num_roots="abc")


def test_density_roots_need_a_checkpoint_before_any_work(cli_check, tmp_path):
    """The default (generated) dataset: the missing checkpoint stops the run before it is generated."""
    code, stderr = cli_check(["evaluate", "stage=roots", "pipeline/roots=density"])
    assert code == 2
    assert stderr.strip().splitlines()[-1] == (
        "ems_lightning: error: pipeline/roots=density needs a checkpoint: give ckpt.rootfinder=PATH"
    )
    assert not (tmp_path / "cache").exists() and not (tmp_path / "outputs").exists()


def test_random_roots_need_a_checkpoint_only_for_the_density_count():
    from ems_lightning.modules.checkpoints import check_stage_checkpoint
    from ems_lightning.strategies.roots import RandomRoots

    check_stage_checkpoint(RandomRoots, "pipeline/roots=random", {"count_source": "gt", "checkpoint": None})
    with pytest.raises(ConfigError, match="give ckpt.rootfinder=PATH"):
        check_stage_checkpoint(RandomRoots, "pipeline/roots=random", {"count_source": "density", "checkpoint": None})


class _FixedDensity(torch.nn.Module):
    """Stands in for a RootFinder: ``predict_density`` returns a fixed map (1, 1, H, W)."""

    def __init__(self, density: np.ndarray) -> None:
        super().__init__()
        self.anchor = torch.nn.Parameter(torch.zeros(1))
        self.density = torch.as_tensor(density, dtype=torch.float32)[None, None]

    def predict_density(self, orientation: torch.Tensor) -> torch.Tensor:
        return self.density


@pytest.mark.parametrize("name", ["density", "density_count", "random"])
def test_empty_mask_gives_zero_roots_and_a_warning(name):
    from ems_lightning.geometry.camera import Camera
    from ems_lightning.geometry.head import procedural_head
    from ems_lightning.registry import ROOTS
    from ems_lightning.strategies.roots import RootView

    dens = density_map(np.array([[30.0, 20.0], [40.0, 22.0]]), 40, 64)
    params = {"count_source": "fixed", "fixed_count": 10} if name == "random" else {"module": _FixedDensity(dens)}
    strategy = ROOTS.get(name)(lift_samples=2000, **params)
    cam = Camera.from_look_at([0, 0.35, 4.95], [0, 0.35, 0.95], 120.0, 64, 40)
    view = RootView(torch.zeros(3, 40, 64), cam, procedural_head(), gt_count=5)
    with pytest.warns(RuntimeWarning, match="mask .* empty: zero roots"):
        result = strategy(view)
    assert result.points.shape == (0, 3) and result.uv.shape == (0, 2) and result.info["count"] == 0


def test_density_outside_the_dilated_mask_is_dropped():
    from ems_lightning.strategies.roots import mask_gate

    dens = np.ones((10, 10))
    mask = np.zeros((10, 10), bool)
    mask[5, 5] = True
    assert mask_gate(dens, mask, 0).sum() == 1
    assert mask_gate(dens, mask, 1).sum() == 9 and mask_gate(dens, mask, 1)[4:7, 4:7].all()
    assert mask_gate(dens, mask, -1).sum() == 100


def test_training_logs_validation_root_metrics(tiny_dataset, isolated_env, tmp_path):
    """The RootMetricsCallback of module=rootfinder logs both density strategies from the CLI.

    A one-batch model may find no roots; then only ``num_roots`` (0) is logged, else NDE/DCD at every
    radius too (their values: ``test_validation_root_metrics_of_a_perfect_density``)."""
    res = run_cli(["train", "module=rootfinder", f"data.root={tiny_dataset}", "trainer.fast_dev_run=true",
                   "module.callbacks.root_metrics.num_views=1", "module.callbacks.root_metrics.lift_samples=5000",
                   "trainer.enable_progress_bar=false"], env=isolated_env, cwd=tmp_path)
    assert res.returncode == 0, res.stderr[-3000:]
    metrics = json.loads(next((tmp_path / "outputs/train/runs").glob("*/metrics.json")).read_text())
    for name in ("density", "density_count"):
        assert f"val/{name}/num_roots" in metrics
        scored = {f"val/{name}/{m}@{r}" for m in ("nde", "dcd") for r in (0.04, 0.02, 0.01)}
        assert scored <= set(metrics) if metrics[f"val/{name}/num_roots"] > 0 else not scored & set(metrics)


def test_validation_root_metrics_of_a_perfect_density(tiny_dataset):
    """With the ground-truth density as the prediction, the integral count is the true count in the mask."""
    from ems_lightning.callbacks.root_metrics import RootMetricsCallback
    from ems_lightning.strategies.roots import mask_gate

    dm = EyebrowDataModule(root=str(tiny_dataset), batch_size=2, augment={"enabled": False})
    dm.setup("validate")
    item = dm.datasets["val"][0]
    callback = RootMetricsCallback(num_views=1, lift_samples=20_000)
    values = callback.compute(_FixedDensity(item["density"][0].numpy()), dm)
    in_mask = mask_gate(item["density"][0].numpy(), item["mask"][0].numpy() > 0.5, 2).sum()
    assert in_mask > 0.95 * float(item["density"].sum())
    assert values["density_count/num_roots"] == round(float(in_mask))
    for r in ("0.04", "0.02", "0.01"):
        assert values[f"density_count/dcd@{r}"] > 0 and np.isfinite(values[f"density_count/nde@{r}"])
    # against the true roots (0.011 measured); against the fibers' tips it would be 0.096
    assert values["density_count/dcd@0.04"] < 0.03
    # the paper's DBSCAN count finds only a few clusters even on a perfect density at 384x160 (README, RootFinder)
    assert 1 <= values["density/num_roots"] < 0.1 * values["density_count/num_roots"]
    # random roots, the baseline, get each view's ground-truth count and score worse than the perfect density
    baseline = RootMetricsCallback(num_views=1, lift_samples=20_000, strategies=["random"])
    random_values = baseline.compute(_FixedDensity(item["density"][0].numpy()), dm)
    assert random_values["random/num_roots"] == len(item["fibers"])
    assert random_values["random/dcd@0.04"] > values["density_count/dcd@0.04"]


@pytest.mark.parametrize(
    ("setting", "message"),
    [
        ({"strategies": ["densty"]}, "strategies: unknown roots 'densty'; known: .*did you mean 'density'\\?"),
        ({"strategies": ["dense_uniform"]}, "strategies: pipeline/roots=dense_uniform takes no module="),
        ({"strategies": "density"}, "strategies must be a list of roots strategy names"),
        ({"num_views": -1}, "num_views must be an integer >= 0, got -1"),
        ({"every_n_epochs": 0}, "every_n_epochs must be an integer >= 1, got 0"),
        ({"radii": [0.04, 0.0]}, "radii must be a finite number > 0, got 0.0"),
        ({"lift_samples": 2.5}, "lift_samples must be an integer >= 1, got 2.5"),
    ],
)
def test_root_metrics_settings_are_checked_before_training(setting, message, cli_check):
    """A typo in the callback's strategies used to surface after the first training epoch; the checks run
    when the config is validated, before any folder is made, and name the key."""
    from ems_lightning.callbacks.root_metrics import RootMetricsCallback

    with pytest.raises(ConfigError, match="^module\\.callbacks\\.root_metrics\\." + message):
        RootMetricsCallback(**setting)
    key, value = next(iter(setting.items()))
    value = f"[{','.join(value)}]" if isinstance(value, list) and isinstance(value[0], str) else value
    value = f"[{','.join(map(str, value))}]" if isinstance(value, list) else value
    code, err = cli_check(["train", "module=rootfinder", f"module.callbacks.root_metrics.{key}={value}"])
    assert code == 2 and err.strip().splitlines()[-1].startswith("ems_lightning: error: module.callbacks.root_metrics.")


def test_random_mask_points_lie_in_mask_pixels_and_repeat_with_the_seed():
    from ems_lightning.strategies.roots import random_mask_points

    mask = np.zeros((16, 24), bool)
    mask[3:7, 5:9] = True
    mask[12, 20] = True
    points = random_mask_points(mask, 500, np.random.default_rng(3))
    assert points.shape == (500, 2)
    cols, rows = np.rint(points[:, 0]).astype(int), np.rint(points[:, 1]).astype(int)
    assert mask[rows, cols].all()                           # every point falls in a mask pixel
    offsets = points - np.rint(points)  # jittered uniformly within its pixel: U(-0.5, 0.5) has std 1/sqrt(12)
    assert np.abs(offsets).max() <= 0.5 and abs(offsets.std() - 12 ** -0.5) < 0.02
    assert 0.4 < (np.abs(offsets) > 0.25).mean() < 0.6
    assert len(set(zip(rows.tolist(), cols.tolist(), strict=True))) == 17  # all 17 mask pixels are drawn
    np.testing.assert_array_equal(points, random_mask_points(mask, 500, np.random.default_rng(3)))
    assert random_mask_points(mask, 0, np.random.default_rng(0)).shape == (0, 2)
    assert random_mask_points(np.zeros((4, 4), bool), 5, np.random.default_rng(0)).shape == (0, 2)


def test_roots_panel_draws_extracted_roots_red_over_ground_truth_green():
    from ems_lightning.modules.rootfinder import roots_panel

    gt = np.array([[20.0, 10.0], [60.0, 25.0]])
    dens = density_map(gt, 40, 80, sigma_min=1.0, sigma_max=1.5)
    mask = torch.zeros(40, 80)
    mask[5:35, 10:70] = 1
    image = roots_panel(mask, torch.as_tensor(dens), torch.as_tensor(gt))
    assert image.shape == (3, 40, 80) and 0 <= image.min() and image.max() <= 1
    both = (image[0] == 1) & (image[1] == 1)  # yellow: an extracted root on a ground-truth pixel
    assert both.sum() == 2 and both[10, 20] and both[25, 60]
    assert image[2].max() == pytest.approx(0.25) and image[2, 0, 0] == 0  # blue: only the grey mask
    empty = roots_panel(mask, torch.zeros(40, 80), torch.as_tensor(gt))  # no density: green only
    assert (empty[0] == 1).sum() == 0 and (empty[1] == 1).sum() == 2
    # as density_count: a root's worth of density beyond the mask's 2-px dilation places no root there
    outside = dens + density_map(np.array([[75.0, 2.0]]), 40, 80, sigma_min=1.0, sigma_max=1.0)
    gated = roots_panel(mask, torch.as_tensor(outside), torch.as_tensor(gt))
    assert torch.equal(gated, image)
    ungated = roots_panel(mask, torch.as_tensor(outside), torch.as_tensor(gt), mask_dilate_px=-1)
    assert (ungated[0] == 1).sum() == 3 and ungated[0, 2, 75] == 1


def test_validation_logs_orientation_density_and_roots_grid(batch, monkeypatch, one_thread, logged_images):
    logged = logged_images(RootFinderModule)
    # Seeded: with the generator state earlier tests leave, an untrained U-Net can predict ~2000 roots per
    # view, and placing them (K-Means on the x2 grid) took 100 s of this test instead of 0.1 s.
    torch.manual_seed(0)
    module = RootFinderModule(base_channels=4, depth=2).eval()
    monkeypatch.setattr(module, "log", lambda *a, **k: None)
    with torch.no_grad():
        module.validation_step(batch, 0)
    b, _, h, w = batch["orientation"].shape
    grid = logged["val/orientation_pred_gt_roots"]
    assert grid.shape == (b, 3, 4 * h, w) and 0 <= grid.min() and grid.max() <= 1
    roots = grid[:, :, 3 * h:]
    green = (roots[:, 1] == 1).flatten(1).sum(1)
    assert (green > 0).all()  # every sample shows its ground-truth roots


@pytest.mark.parametrize(("key", "value"), [("threshold", 0.0), ("eps", -1.0), ("min_samples", 0),
                                            ("mask_dilate_px", -2), ("lift_samples", 0), ("supersample", 0),
                                            ("supersample", 1.5)])
def test_density_strategy_settings_are_checked(key, value):
    with pytest.raises(ConfigError, match=f"pipeline.roots.params.{key} must be"):
        ROOTS.get("density")(module=torch.nn.Identity(), **{key: value})


def test_extraction_refuses_a_zero_threshold():
    with pytest.raises(ConfigError, match="threshold must be a finite number > 0"):
        extract_roots_2d(np.zeros((10, 10)), threshold=0.0)


def test_random_density_count_is_the_gated_integral_of_density_count():
    from ems_lightning.geometry.camera import Camera
    from ems_lightning.geometry.head import procedural_head
    from ems_lightning.strategies.roots import RandomRoots, RootView

    dens = np.full((40, 64), 0.02)  # 51.2 roots over the image, 12.8 inside the mask's dilation
    orientation = torch.zeros(3, 40, 64)
    orientation[0, 10:20, 16:32] = 1  # a 10x16 mask; dilated by 2 px: 14x20 = 280 px -> 5.6 roots
    strategy = RandomRoots(count_source="density", lift_samples=2000, module=_FixedDensity(dens))
    cam = Camera.from_look_at([0, 0.35, 4.95], [0, 0.35, 0.95], 120.0, 64, 40)
    result = strategy(RootView(orientation, cam, procedural_head()))
    assert result.info == {"count_source": "density", "count": 6}


def test_checkpoint_files_of_every_kind_get_a_reason(trained_checkpoint, tmp_path):
    """The type check reads memory-mapped; torch's legacy (pickle) format cannot be, and is read whole.
    A text file, an empty file and a truncated checkpoint each get their own reason."""
    path, _ = trained_checkpoint
    legacy = tmp_path / "legacy.ckpt"
    torch.save(torch.load(path, weights_only=True), legacy, _use_new_zipfile_serialization=False)
    assert checkpoint_module_type(legacy) == "rootfinder"
    assert isinstance(load_module_checkpoint(legacy, "rootfinder"), RootFinderModule)
    (tmp_path / "pointer.ckpt").write_text("version https://git-lfs.github.com/spec/v1\noid sha256:abc\n")
    (tmp_path / "empty.ckpt").write_bytes(b"")
    (tmp_path / "cut.ckpt").write_bytes(Path(path).read_bytes()[:5000])
    for name, reason in (("pointer", "not a PyTorch checkpoint (neither a zip archive nor a pickle)"),
                         ("empty", "not a PyTorch checkpoint"),
                         ("cut", "cannot load checkpoint safely (a truncated or damaged zip archive)")):
        with pytest.raises(DataError, match=re.escape(f"{tmp_path / name}.ckpt: {reason}")):
            checkpoint_module_type(tmp_path / f"{name}.ckpt")


def test_density_strategies_record_the_integral_count_beside_their_own():
    """``integral_count`` is the gated density's integral with either count rule; evaluate's row carries it."""
    from types import SimpleNamespace

    from ems_lightning.evaluation import roots as roots_stage
    from ems_lightning.evaluation.views import EvalView
    from ems_lightning.geometry.camera import Camera
    from ems_lightning.geometry.head import procedural_head
    from ems_lightning.registry import ROOTS
    from ems_lightning.strategies.roots import RootView

    dens = np.zeros((40, 64))
    dens[12:14, 18:20] = 1.0  # a 2x2 blob: one DBSCAN cluster, 4 roots by the integral
    dens[17, 30] = 1.0  # a lone pixel: DBSCAN noise with min_samples=2, 1 more root by the integral
    orientation = torch.zeros(3, 40, 64)
    orientation[0, 10:20, 16:32] = 1
    cam = Camera.from_look_at([0, 0.35, 4.95], [0, 0.35, 0.95], 120.0, 64, 40)
    head = procedural_head()
    for name, count in (("density", 1), ("density_count", 5)):
        strategy = ROOTS.get(name)(lift_samples=2000, min_samples=2, module=_FixedDensity(dens))
        info = strategy(RootView(orientation, cam, head)).info
        assert (info["count"], info["integral_count"]) == (count, 5)
        view = EvalView({"fibers": torch.rand(7, 20, 3), "model": "m", "view": 0}, orientation, cam, head)
        row = roots_stage.evaluate_view(strategy, view, SimpleNamespace(radii=[0.04]))
        assert (row["num_roots"], row["integral_count"], row["num_gt_roots"]) == (count, 5, 7)


def test_the_loss_targets_the_scaled_density_and_predictions_undo_the_scale(monkeypatch):
    """Training regresses ``density_scale × density`` (pixel MSE); ``predict_density`` divides the output
    back (clamped at 0), so a network that outputs exactly the scaled target predicts the true count."""
    module = RootFinderModule(base_channels=4, depth=2, density_scale=10.0)
    monkeypatch.setattr(module, "log", lambda *args, **kwargs: None)
    density = torch.rand(2, 1, 16, 24, generator=torch.Generator().manual_seed(0)) * 0.05
    output = torch.randn(2, 1, 16, 24, generator=torch.Generator().manual_seed(1))
    module.net.forward = lambda x: output.clone()
    loss, pred = module._step({"orientation": torch.zeros(2, 3, 16, 24), "density": density}, "train")
    assert torch.allclose(loss, ((output - 10.0 * density) ** 2).mean())
    assert torch.equal(module.predict_density(torch.zeros(2, 3, 16, 24)), (output / 10.0).clamp_min(0.0))
    module.net.forward = lambda x: 10.0 * density
    predicted = module.predict_density(torch.zeros(2, 3, 16, 24))
    assert torch.allclose(predicted.sum((1, 2, 3)), density.sum((1, 2, 3)))


def test_the_roots_stage_scores_against_the_fibers_first_points():
    """A strategy that returns exactly the ground-truth roots (each fiber's first point) scores 0 at every
    radius; the same strategy returning the tips does not."""
    from types import SimpleNamespace

    from ems_lightning.evaluation import roots as roots_stage
    from ems_lightning.evaluation.views import EvalView
    from ems_lightning.geometry.camera import Camera
    from ems_lightning.geometry.head import procedural_head
    from ems_lightning.strategies.roots import RootResult

    fibers = torch.rand(40, 20, 3, generator=torch.Generator().manual_seed(0), dtype=torch.float64) * 0.1
    orientation = torch.zeros(3, 40, 64)
    cam = Camera.from_look_at([0, 0.35, 4.95], [0, 0.35, 0.95], 120.0, 64, 40)
    view = EvalView({"fibers": fibers, "model": "m", "view": 0}, orientation, cam, procedural_head())
    cfg = SimpleNamespace(radii=[0.04, 0.02, 0.01])

    def returning(points):
        return lambda _view: RootResult(points.numpy(), np.zeros((len(points), 2)))

    exact = roots_stage.evaluate_view(returning(fibers[:, 0]), view, cfg)
    assert all(exact[k] == 0 for k in roots_stage.metric_keys(cfg)) and exact["num_roots"] == 40
    tips = roots_stage.evaluate_view(returning(fibers[:, -1]), view, cfg)
    assert tips["dcd@0.04"] > 0.01


def test_random_roots_of_a_view_do_not_depend_on_the_views_before_it():
    """One strategy object over views A, B gives B the roots a fresh one gives B alone; the seed still matters."""
    from ems_lightning.geometry.camera import Camera
    from ems_lightning.geometry.head import procedural_head
    from ems_lightning.strategies.roots import RandomRoots, RootView

    cam = Camera.from_look_at([0, 0.35, 4.95], [0, 0.35, 0.95], 120.0, 64, 40)
    head = procedural_head()

    def view(rows: slice, cols: slice, count: int) -> RootView:
        orientation = torch.zeros(3, 40, 64)
        orientation[0, rows, cols] = 1
        return RootView(orientation, cam, head, gt_count=count)

    a, b = view(slice(10, 20), slice(16, 32), 9), view(slice(12, 22), slice(20, 40), 12)
    walked = RandomRoots(lift_samples=2000, seed=3)
    walked(a)
    after_a = walked(b)
    alone = RandomRoots(lift_samples=2000, seed=3)(b)
    np.testing.assert_array_equal(after_a.uv, alone.uv)
    np.testing.assert_array_equal(after_a.points, alone.points)
    b_again = view(slice(12, 22), slice(20, 40), 12)
    b_again.orientation[1:] = torch.randn(2, 40, 64)  # the draw reads the mask only
    np.testing.assert_array_equal(RandomRoots(lift_samples=2000, seed=3)(b_again).uv, alone.uv)
    assert not np.array_equal(RandomRoots(lift_samples=2000, seed=4)(b).uv, alone.uv)
    assert len(alone.uv) == 12 and (alone.uv[:, 0] >= 19.5).all() and (alone.uv[:, 1] < 21.5).all()


def test_a_checkpoint_trained_without_an_epoch_limit_still_loads(tmp_path):
    """``max_epochs`` only shapes the training schedule: a RootFinder saved with -1 (trained to max_steps)
    builds for inference; only training it refuses that setting (train checks it before any run folder)."""
    from ems_lightning.modules.checkpoints import MODULE_TYPE_KEY, load_module_checkpoint
    from ems_lightning.modules.rootfinder import RootFinderModule

    module = RootFinderModule(base_channels=4, depth=2, max_epochs=-1)
    path = tmp_path / "no_epoch_limit.ckpt"
    torch.save({"state_dict": module.state_dict(), "hyper_parameters": dict(module.hparams),
                MODULE_TYPE_KEY: "rootfinder"}, path)
    assert load_module_checkpoint(path, "rootfinder").hparams.max_epochs == -1
    with pytest.raises(ConfigError, match=r"module.params.max_epochs \(trainer.max_epochs"):
        module.configure_optimizers()
