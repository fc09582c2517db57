"""OriPredictor: exact pixel-aligned sampling, training queries, losses on every stack, CLI, checkpoints."""

import json
import warnings

import lightning.pytorch as pl
import numpy as np
import pytest
import torch
import torch.nn.functional as F

from conftest import run_cli
from ems_lightning.data.datamodule import EyebrowDataModule
from ems_lightning.errors import ConfigError, DataError
from ems_lightning.modules.checkpoints import load_module_checkpoint
from ems_lightning.modules.oripredictor import (
    OriPredictorModule,
    direction_image,
    fiber_segment_midpoints,
    sample_fiber_points,
)
from ems_lightning.nets.pixel_aligned import pixels_to_feature_coords, sample_pixel_aligned

TINY = {"num_stacks": 2, "depth": 2, "width": 16, "out_channels": 16, "num_groups": 4, "mlp_channels": [37, 64, 3]}


# --- pixel-aligned sampling ----------------------------------------------------------------------


def _coordinate_map(h: int, w: int) -> torch.Tensor:
    """(1, 2, h, w) float64: channel 0 holds the cell's column j, channel 1 its row i."""
    rows, cols = torch.meshgrid(torch.arange(h, dtype=torch.float64), torch.arange(w, dtype=torch.float64),
                                indexing="ij")
    return torch.stack([cols, rows])[None]


@pytest.mark.parametrize("stride", [1, 2, 4])
@pytest.mark.parametrize(("height", "width"), [(37, 53), (160, 384)])
def test_pixel_aligned_sampling_is_exact_on_a_coordinate_map(stride, height, width):
    h, w = -(-height // stride), -(-width // stride)
    feat = _coordinate_map(h, w)
    # cell centres: input pixel s·j + (s−1)/2 reads exactly cell j
    j, i = torch.meshgrid(torch.arange(w, dtype=torch.float64), torch.arange(h, dtype=torch.float64), indexing="xy")
    centres = torch.stack([stride * j + (stride - 1) / 2, stride * i + (stride - 1) / 2], -1).reshape(1, -1, 2)
    out = sample_pixel_aligned(feat, centres, stride, (height, width))
    assert out.shape == (1, 2, h * w)
    assert torch.allclose(out[0].T, torch.stack([j, i], -1).reshape(-1, 2), atol=1e-9)
    # anywhere between the outermost centres: the fractional cell coordinate, bilinearly exact
    lo = (stride - 1) / 2
    hi = torch.tensor([stride * (w - 1) + lo, stride * (h - 1) + lo], dtype=torch.float64)
    uv = lo + torch.rand(1, 500, 2, dtype=torch.float64, generator=torch.Generator().manual_seed(0)) * (hi - lo)
    out = sample_pixel_aligned(feat, uv, stride, (height, width))
    assert torch.allclose(out[0].T, pixels_to_feature_coords(uv[0], stride), atol=1e-9)
    # the hourglass docstring's recipe: align_corners=False normalised by the span s·ceil(W/s)
    span = torch.tensor([stride * w, stride * h], dtype=torch.float64)
    grid = (2 * (uv + 0.5) / span - 1)[:, :, None]
    ref = F.grid_sample(feat, grid, mode="bilinear", padding_mode="border", align_corners=False)[..., 0]
    assert torch.allclose(out, ref, atol=1e-9)


def test_pixel_aligned_sampling_checks_sizes_and_clamps_at_the_border():
    feat = _coordinate_map(10, 14)
    with pytest.raises(ValueError, match="gives 10x13 feature cells, got 10x14"):
        sample_pixel_aligned(feat, torch.zeros(1, 3, 2, dtype=torch.float64), 4, (37, 50))
    far = torch.tensor([[[-100.0, -100.0], [1e4, 1e4]]], dtype=torch.float64)
    out = sample_pixel_aligned(feat, far, 4, (37, 53))
    assert out[0].T.tolist() == [[0.0, 0.0], [13.0, 9.0]]


@pytest.mark.parametrize("padding_mode", ["border", "zeros"])
def test_the_gather_backend_matches_grid_sample_values_and_gradients(padding_mode):
    g = torch.Generator().manual_seed(0)
    feat = torch.randn(2, 5, 10, 14, dtype=torch.float64, generator=g)
    uv = torch.rand(2, 300, 2, dtype=torch.float64, generator=g) * torch.tensor([70.0, 50.0]) - 8.0  # some outside
    outs, grads = [], []
    for backend in ("grid_sample", "gather"):
        f, p = feat.clone().requires_grad_(), uv.clone().requires_grad_()
        out = sample_pixel_aligned(f, p, 4, (37, 53), padding_mode=padding_mode, backend=backend)
        (out * torch.arange(300, dtype=torch.float64)).sum().backward()
        outs.append(out.detach())
        grads.append(f.grad)
    assert torch.allclose(outs[0], outs[1], atol=1e-9)
    assert torch.allclose(grads[0], grads[1], atol=1e-9)


# --- queries -------------------------------------------------------------------------------------


def test_training_points_lie_on_valid_fibers_with_their_segment_direction(batch):
    fibers, valid_fibers = batch["fibers"], batch["root_valid"].clone()
    valid_fibers[0, ::2] = False  # padding-like fibers must never be sampled
    g = torch.Generator().manual_seed(0)
    pts, dirs, ok = sample_fiber_points(fibers, valid_fibers, 200, 0.0, g)
    assert pts.shape == dirs.shape == (2, 200, 3) and ok.all()
    assert torch.allclose(dirs.norm(dim=-1), torch.ones(2, 200))
    seg_start = fibers[:, :, :-1].reshape(2, -1, 3)
    seg_vec = (fibers[:, :, 1:] - fibers[:, :, :-1]).reshape(2, -1, 3)
    owner = valid_fibers[:, :, None].expand(-1, -1, fibers.shape[2] - 1).reshape(2, -1)
    for b in range(2):  # each point is on some valid segment, and its direction is that segment's
        a, v = seg_start[b][owner[b]], seg_vec[b][owner[b]]
        t = (((pts[b][:, None] - a[None]) * v[None]).sum(-1) / (v * v).sum(-1)[None]).clamp(0, 1)
        dist = (pts[b][:, None] - (a[None] + t[..., None] * v[None])).norm(dim=-1)
        best = dist.argmin(1)
        assert dist.min(1).values.max() < 1e-5
        assert torch.allclose(dirs[b], F.normalize(v[best], dim=-1), atol=1e-5)
    jittered, _, _ = sample_fiber_points(fibers, valid_fibers, 200, 0.002, torch.Generator().manual_seed(0))
    off = (jittered - pts).norm(dim=-1)
    assert 0.002 < off.mean() < 0.0045  # σ·E|N(0, I₃)| ≈ 1.6σ


def test_validation_points_are_all_segment_midpoints(batch):
    pts, dirs, ok = fiber_segment_midpoints(batch["fibers"], batch["root_valid"])
    n, t = batch["fibers"].shape[1:3]
    assert pts.shape == (2, n * (t - 1), 3)
    assert ok.sum() == (batch["root_valid"].sum() * (t - 1))
    f = batch["fibers"][0, 0]
    assert torch.allclose(pts[0, 0], (f[0] + f[1]) / 2) and torch.allclose(dirs[0, 0], F.normalize(f[1] - f[0], dim=0))


# --- the module ----------------------------------------------------------------------------------


def test_loss_is_the_mean_of_every_stack_and_every_stack_gets_gradient(batch, one_thread):
    torch.manual_seed(0)
    module = OriPredictorModule(**{**TINY, "num_stacks": 3})
    pts, target, valid = sample_fiber_points(batch["fibers"], batch["root_valid"], 256)
    pred = module(batch["orientation"], batch["P"], pts)
    assert pred.shape == (3, 2, 256, 3)
    assert torch.allclose(pred.norm(dim=-1), torch.ones(3, 2, 256), atol=1e-5)
    losses = module.stack_losses(pred, target, valid)
    for s in range(3):
        assert torch.allclose(losses[s], F.l1_loss(pred[s][valid], target[valid]))
    # the loss the module optimises (validation queries: every segment midpoint, no randomness)
    mids, mid_dirs, mid_ok = fiber_segment_midpoints(batch["fibers"], batch["root_valid"])
    with torch.no_grad(), warnings.catch_warnings():
        warnings.filterwarnings("ignore", message=".*self.log.*")  # no Trainer attached
        step_loss = module._step(batch, "val")[0]
        mid_pred = module(batch["orientation"], batch["P"], mids)
    expected = sum(F.l1_loss(mid_pred[s][mid_ok], mid_dirs[mid_ok]) for s in range(3)) / 3
    assert torch.allclose(step_loss, expected)
    losses.mean().backward()
    for head in module.net.encoder.heads:
        assert head.weight.grad is not None and head.weight.grad.abs().sum() > 0
    # the first stack's head is trained by its own loss too (intermediate supervision)
    module.zero_grad()
    module.stack_losses(module(batch["orientation"], batch["P"], pts), target, valid)[0].backward()
    assert module.net.encoder.heads[0].weight.grad.abs().sum() > 0
    assert module.net.encoder.heads[-1].weight.grad is None or module.net.encoder.heads[-1].weight.grad.abs().sum() == 0


def test_a_tiny_model_overfits_one_batch(batch, one_thread):
    pl.seed_everything(0)
    module = OriPredictorModule(**TINY)
    pts, target, valid = sample_fiber_points(batch["fibers"][:1], batch["root_valid"][:1], 256,
                                             generator=torch.Generator().manual_seed(0))
    opt = torch.optim.Adam(module.parameters(), lr=1e-2)
    history = []
    for _ in range(40):  # a plateau at the best constant direction (~0.4), then the image and Φ(p) kick in
        loss = module.stack_losses(module(batch["orientation"][:1], batch["P"][:1], pts), target, valid).mean()
        opt.zero_grad()
        loss.backward()
        opt.step()
        history.append(loss.item())
    assert history[-1] < 0.5 * history[0], history


def test_predict_directions_is_the_last_stack_in_eval_mode(batch, one_thread):
    module = OriPredictorModule(**TINY).train()
    pts = batch["fibers"][0, :50, 3]
    d = module.net.predict_directions(batch["orientation"][:1], batch["P"][:1], pts)
    assert d.shape == (50, 3) and d.dtype == torch.float32 and not d.requires_grad and module.training
    with torch.no_grad():
        ref = module(batch["orientation"][:1], batch["P"][:1], pts[None])[-1, 0]
    assert torch.allclose(d, ref, atol=1e-6)


def test_direction_image_colours_projected_points(batch):
    pts, dirs, ok = fiber_segment_midpoints(batch["fibers"], batch["root_valid"])
    h, w = batch["orientation"].shape[-2:]
    img = direction_image(pts[0][ok[0]], dirs[0][ok[0]], batch["P"][0], h, w)
    assert img.shape == (3, h, w) and 0 <= img.min() and img.max() <= 1
    lit = img.sum(0) > 0
    assert lit.any() and (lit & (batch["mask"][0, 0] > 0)).sum() > 0.5 * lit.sum()


def test_validation_logs_a_pred_gt_image(batch, monkeypatch, one_thread, logged_images):
    logged = logged_images(OriPredictorModule)
    module = OriPredictorModule(**TINY).eval()
    monkeypatch.setattr(module, "log", lambda *a, **k: None)
    with torch.no_grad():
        module.validation_step(batch, 0)
    h, w = batch["orientation"].shape[-2:]
    image = logged["val/directions_input_pred_gt"]
    assert image.shape == (1, 3, h, 3 * w) and image[..., w:].sum() > 0


def test_settings_are_checked():
    with pytest.raises(ConfigError, match="mlp_channels must start with out_channels \\+ PE dims = 37"):
        OriPredictorModule(**{**TINY, "mlp_channels": [36, 3]})
    with pytest.raises(ConfigError, match="set only one of lr_milestones"):
        OriPredictorModule(**TINY, lr_milestones=[3])
    m = OriPredictorModule(**TINY, max_epochs=10)
    assert m.configure_optimizers()["lr_scheduler"]["scheduler"].milestones == {6: 1}
    m = OriPredictorModule(**TINY, lr_milestones=[60], lr_milestone_fractions=None, lr=1e-4)
    sched = m.configure_optimizers()["lr_scheduler"]["scheduler"]
    assert sched.milestones == {60: 1} and sched.gamma == 0.1


def test_configs_compose():
    from hydra import compose, initialize_config_dir

    from ems_lightning.config_paths import config_dir

    with initialize_config_dir(str(config_dir()), version_base="1.3"):
        cpu = compose("train", overrides=["module=oripredictor", "trainer.max_epochs=10"])
        paper = compose("train", overrides=["module=oripredictor_paper"])
    assert cpu.module.params.max_epochs == 10 and cpu.module.monitor == "val/ori_l2"
    p = paper.module.params
    assert (p.num_stacks, p.width, list(p.mlp_channels), p.lr, list(p.lr_milestones)) == (
        4, 256, [277, 1024, 512, 256, 128, 3], 1e-4, [60])
    OriPredictorModule(**{**dict(p), "mlp_channels": list(p.mlp_channels), "lr_milestones": [60],
                          "max_epochs": 100})


# --- CLI and checkpoints -------------------------------------------------------------------------


def test_train_oripredictor_fast_dev_run(tiny_dataset, isolated_env, tmp_path):
    env = {**isolated_env, "OMP_NUM_THREADS": "1"}
    res = run_cli(["train", "module=oripredictor", f"data.root={tiny_dataset}", "trainer.fast_dev_run=true",
                   "trainer.enable_progress_bar=false"], env=env, cwd=tmp_path)
    assert res.returncode == 0, res.stderr[-3000:]
    metrics = json.loads(next((tmp_path / "outputs/train/runs").glob("*/metrics.json")).read_text())
    for key in ("train/loss", "val/loss", "val/ori_l2", "val/loss_stack0", "val/loss_stack1"):
        assert np.isfinite(metrics[key]), key
    assert 0 <= metrics["val/ori_l2"] <= 2


@pytest.fixture(scope="module")
def checkpoint(tiny_dataset, tmp_path_factory):
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        pl.seed_everything(0)
        module = OriPredictorModule(**TINY, points_per_view=256, max_epochs=1)
        dm = EyebrowDataModule(root=str(tiny_dataset), batch_size=2, augment={"enabled": False})
        trainer = pl.Trainer(max_epochs=1, limit_train_batches=1, limit_val_batches=1, logger=False,
                             enable_checkpointing=False, enable_progress_bar=False, accelerator="cpu")
        trainer.fit(module, datamodule=dm)
        path = tmp_path_factory.mktemp("ckpt") / "oripredictor.ckpt"
        trainer.save_checkpoint(path)
    finally:
        torch.set_num_threads(before)
    return path, module


def test_checkpoint_round_trip(checkpoint, batch, one_thread):
    path, module = checkpoint
    assert torch.load(path, weights_only=True)["ems_module_type"] == "oripredictor"
    loaded = load_module_checkpoint(path, "oripredictor")
    assert isinstance(loaded, OriPredictorModule) and loaded.hparams.mlp_channels == [37, 64, 3]
    pts = batch["fibers"][0, :20, 5]
    args = (batch["orientation"][:1], batch["P"][:1], pts)
    assert torch.allclose(loaded.net.predict_directions(*args), module.net.predict_directions(*args), atol=1e-6)


def test_oripredictor_checkpoint_is_not_a_rootfinder(checkpoint):
    with pytest.raises(DataError, match="has module type oripredictor, expected rootfinder"):
        load_module_checkpoint(checkpoint[0], "rootfinder")


def test_points_out_of_view_get_the_zero_feature_and_finite_directions():
    from ems_lightning.geometry.camera import Camera, project
    from ems_lightning.nets.pixel_aligned import sample_in_view

    cam = Camera.from_look_at([0, 0, 5], [0, 0, 0], focal=100.0, width=64, height=48)
    points = torch.tensor([[0.0, 0.0, 0.0],  # image centre
                           [0.0, 0.0, 6.0],  # behind the camera
                           [0.0, 0.0, 5.0],  # at the camera centre (depth 0)
                           [9.0, 0.0, 0.0],  # far right of the image
                           [float("nan"), 0.0, 0.0]])[None]
    P = torch.as_tensor(cam.P, dtype=torch.float32)[None]
    uv, depth = project(points, P)
    feats = torch.rand(1, 5, 12, 16) + 1.0  # stride 4 map of a 48x64 image, all values ≥ 1
    out = sample_in_view(feats, uv, depth, 4, (48, 64))
    assert torch.isfinite(out).all()
    assert (out[0, :, 0] >= 1).all() and (out[0, :, 1:] == 0).all()
    module = OriPredictorModule(num_stacks=1, depth=2, width=16, out_channels=16, mlp_channels=[37, 16, 3]).eval()
    d = module.net.predict_directions(torch.rand(1, 3, 48, 64), P, points[0, :4])
    assert torch.isfinite(d).all() and torch.allclose(d.norm(dim=-1), torch.ones(4), atol=1e-5)
