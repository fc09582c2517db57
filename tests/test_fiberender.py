"""FiberEnder: stacked GRU, training pairs, incremental == full, the rnn ender, chunking, encoder init, CLI."""

import json
import math

import numpy as np
import pytest
import torch

from conftest import run_cli
from ems_lightning.errors import ConfigError, DataError
from ems_lightning.geometry.camera import Camera
from ems_lightning.geometry.fibers import STEP_LENGTH, fiber_lengths, length_levels
from ems_lightning.modules.checkpoints import MODULE_TYPE_KEY, load_module_checkpoint
from ems_lightning.modules.fiberender import (
    FiberEnderModule,
    FiberEnderNoPEModule,
    FiberEnderNoRecurrentModule,
    ThresholdGridMLE,
    extend_straight,
    fibers_at_levels,
    first_stop,
    make_pairs,
)
from ems_lightning.modules.oripredictor import OriPredictorModule
from ems_lightning.nets.stacked_gru import StackedGRU
from ems_lightning.registry import ENDERS, MODULES
from ems_lightning.strategies.orienters import OracleOrienter, OrientationView
from ems_lightning.strategies.rnn_ender import RNNEnder
from ems_lightning.synthesis import grow

TINY = {"depth": 2, "width": 16, "out_channels": 16, "num_groups": 4, "gru_hidden": 16, "gru_layers": 2}
VARIANTS = [FiberEnderModule, FiberEnderNoPEModule, FiberEnderNoRecurrentModule]
bce = torch.nn.functional.binary_cross_entropy_with_logits


def _view(batch, b=0, n=None):
    """(features input, P, GT fibers at levels) of view ``b`` (first ``n`` fibers)."""
    gt = batch["fibers"][b][batch["root_valid"][b]][:n]
    pts, counts, levels = fibers_at_levels(gt)
    return batch["orientation"][b : b + 1], batch["P"][b : b + 1], pts, counts, levels


def _save(module, path):
    """A Lightning-style checkpoint of ``module`` (what ``trainer.save_checkpoint`` writes, the parts we read)."""
    ckpt = {"state_dict": module.state_dict(), "hyper_parameters": dict(module.hparams)}
    module.on_save_checkpoint(ckpt)
    torch.save(ckpt, path)
    return path


# --- stacked GRU ---------------------------------------------------------------------------------


def test_stacked_gru_step_equals_forward_on_every_prefix():
    torch.manual_seed(0)
    gru = StackedGRU(6, hidden_size=8, num_layers=3).eval()
    seq = torch.randn(5, 7, 6)
    lengths = torch.tensor([7, 1, 4, 0, 6])
    last = gru(seq, lengths)
    outs = gru.outputs(seq, lengths)
    assert last.shape == (5, 8) and outs.shape == (5, 7, 8)
    assert torch.equal(last[3], torch.zeros(8)) and torch.equal(outs[3], torch.zeros(7, 8))
    state = None
    for t in range(7):
        h, state = gru.step(seq[:, t], state)
        assert state.shape == (3, 5, 8)
        full = gru(seq[:, : t + 1])  # the forward pass on the prefix
        assert torch.allclose(h, full, atol=1e-5)
        valid = lengths > t
        assert torch.allclose(outs[valid, t], h[valid], atol=1e-5)
        done = lengths == t + 1
        assert torch.allclose(last[done], h[done], atol=1e-5)
    with pytest.raises(ValueError, match="lengths must be"):
        gru(seq, torch.tensor([8, 1, 1, 1, 1]))
    with pytest.raises(ConfigError, match="hidden_size must be an integer >= 1, got 0"):
        StackedGRU(6, hidden_size=0)


# --- pairs and training fibers -------------------------------------------------------------------


def test_pairs_are_the_full_sequence_stop_and_a_uniform_proper_prefix_continue():
    counts = torch.tensor([1, 2, 5, 17])
    seen = {i: set() for i in range(4)}
    g = torch.Generator().manual_seed(0)
    for _ in range(300):
        pairs = make_pairs(counts, g)
        assert len(pairs) == 4 + 3  # the one-point fiber has no proper prefix
        assert pairs.fiber[:4].tolist() == [0, 1, 2, 3] and pairs.length[:4].tolist() == counts.tolist()
        assert pairs.label[:4].tolist() == [0, 0, 0, 0] and pairs.label[4:].tolist() == [1, 1, 1]
        assert pairs.fiber[4:].tolist() == [1, 2, 3]
        pos_len, pos_count = pairs.length[4:], counts[pairs.fiber[4:]]
        assert ((pos_len >= 1) & (pos_len < pos_count)).all()  # proper prefixes, the root-only one included
        for f, q in zip(pairs.fiber[4:].tolist(), pos_len.tolist(), strict=True):
            seen[f].add(q)
    assert seen[1] == {1} and seen[2] == {1, 2, 3, 4} and seen[3] == set(range(1, 17))
    # the same generator seed gives the same pairs
    a, b = make_pairs(counts, torch.Generator().manual_seed(3)), make_pairs(counts, torch.Generator().manual_seed(3))
    assert torch.equal(a.length, b.length)


def test_ground_truth_fibers_are_resampled_at_the_growing_step(batch):
    gt = batch["fibers"][0][batch["root_valid"][0]]
    pts, counts, levels = fibers_at_levels(gt)
    lengths = fiber_lengths(gt)
    assert torch.equal(levels, length_levels(lengths)) and torch.equal(counts, levels + 1)
    rows = torch.arange(len(gt))
    assert torch.allclose(pts[:, 0], gt[:, 0]) and torch.allclose(pts[rows, counts - 1], gt[:, -1], atol=1e-5)
    seg = (pts[:, 1:] - pts[:, :-1]).norm(dim=-1)
    valid = torch.arange(pts.shape[1] - 1)[None] < levels[:, None]
    # consecutive points are length / level apart: s̄ up to the rounding of the level
    spacing = seg[valid]
    assert spacing.min() > 0.6 * STEP_LENGTH and spacing.max() < 1.5 * STEP_LENGTH
    assert abs(spacing.mean().item() - STEP_LENGTH) < 0.1 * STEP_LENGTH
    # a zero-length fiber: level 1, two copies of its root
    zero = torch.zeros(1, 20, 3) + 0.3
    p, c, lv = fibers_at_levels(zero)
    assert lv.tolist() == [1] and c.tolist() == [2] and torch.allclose(p, torch.full((1, 2, 3), 0.3))


def test_extend_straight_and_first_stop():
    pts = torch.zeros(2, 3, 3)
    pts[0, 1, 0], pts[0, 2, 0] = 1.0, 2.0  # along +x, 3 points
    pts[1, 0] = torch.tensor([0.0, 5.0, 0.0])  # a one-point fiber
    out, cnt = extend_straight(pts, torch.tensor([3, 1]), 2, step=0.5)
    assert cnt.tolist() == [5, 3]
    assert out[0, :, 0].tolist() == [0.0, 1.0, 2.0, 2.5, 3.0]
    assert torch.equal(out[1, :3], torch.tensor([[0.0, 5.0, 0.0]] * 3))
    prob = torch.tensor([[0.9, 0.8, 0.2, 0.1], [0.9, 0.9, 0.9, 0.1], [0.1, 0.9, 0.9, 0.9]])
    assert first_stop(prob, torch.tensor([4, 3, 4])).tolist() == [2, 2, 0]  # capped at counts - 1


# --- the network ---------------------------------------------------------------------------------


@pytest.mark.parametrize("cls", VARIANTS)
def test_incremental_steps_equal_a_full_run_over_every_prefix(cls, batch, one_thread):
    torch.manual_seed(0)
    module = cls(**TINY).eval()
    image, P, pts, counts, _ = _view(batch, n=40)
    size = tuple(image.shape[-2:])
    with torch.no_grad():
        feats = module.net.encode(image)
        prefix = module.net.prefix_logits(feats, P, pts, counts, size)
        state = module.net.initial_state(len(pts))
        for j in range(pts.shape[1]):
            live = (counts > j).nonzero(as_tuple=True)[0]
            sub = None if state is None else state[:, live]
            step_logits, new = module.net.step(feats, P, pts[live, j], sub, size)
            if new is not None:
                state[:, live] = new
            full = module.net.fiber_logits(feats, P, pts[live], torch.full((len(live),), j + 1), size)
            assert torch.allclose(step_logits, full, atol=1e-5), j
            assert torch.allclose(step_logits, prefix[live, j], atol=1e-5), j


def test_the_variants_drop_pe_or_the_gru(batch, one_thread):
    full, nope, norec = (cls(**TINY) for cls in VARIANTS)
    assert full.feature_dim == 16 + 21 and full.net.decoder.in_channels == 16 + 21 and full.net.rnn.input_size == 37
    assert nope.feature_dim == 16 and nope.net.decoder.in_channels == 16 and nope.net.rnn.input_size == 16
    assert norec.net.rnn is None and norec.net.decoder.in_channels == 37
    # no PE: moving a point while keeping its projection (along the camera ray) keeps the answer
    image, P, pts, counts, _ = _view(batch, n=10)
    cam = torch.linalg.inv(P[0][:, :3]) @ -P[0][:, 3]  # camera centre
    moved = cam + (pts - cam) * 1.01
    size = tuple(image.shape[-2:])
    with torch.no_grad():
        for module, same in ((nope, True), (full, False)):
            f = module.net.encode(image)
            a, b = module.net.fiber_logits(f, P, pts, counts, size), module.net.fiber_logits(f, P, moved, counts, size)
            assert torch.allclose(a, b, atol=1e-4) == same
    with pytest.raises(ConfigError, match="must start with gru_hidden = 16"):
        FiberEnderNoPEModule(**TINY, mlp_channels=[37, 8, 1])
    with pytest.raises(ConfigError, match="must start with out_channels \\+ PE dims = 37"):
        FiberEnderNoRecurrentModule(**TINY, mlp_channels=[16, 8, 1])


def test_chunking_gives_the_loss_and_gradients_of_the_unchunked_batch(batch, one_thread):
    torch.manual_seed(0)
    module = FiberEnderModule(**TINY)
    image, P, pts, counts, _ = _view(batch)
    pairs = make_pairs(counts, torch.Generator().manual_seed(0))
    results = []
    for chunk in (100_000, 37):
        module.zero_grad()
        feats = module.net.encode(image)
        logits = module.pair_logits(feats, P, pts, counts, pairs, tuple(image.shape[-2:]), chunk=chunk)
        loss = bce(logits, pairs.label)
        loss.backward()
        grads = [p.grad.clone() for p in module.parameters()]
        results.append((loss.detach(), grads, logits.detach()))
    (l0, g0, s0), (l1, g1, s1) = results
    assert len(pts) > 37 * 3
    assert torch.allclose(l0, l1, atol=1e-6)
    assert torch.allclose(s0, s1, atol=1e-5)  # the same logits, in the pairs' order
    for a, b in zip(g0, g1, strict=True):
        assert torch.allclose(a, b, atol=1e-5, rtol=1e-4)


def test_a_tiny_model_overfits_one_view(batch, one_thread):
    torch.manual_seed(0)
    module = FiberEnderModule(**TINY)
    image, P, pts, counts, _ = _view(batch, n=200)
    pairs = make_pairs(counts, torch.Generator().manual_seed(0))
    size = tuple(image.shape[-2:])
    opt = torch.optim.Adam(module.parameters(), lr=1e-2)
    history = []
    for _ in range(40):
        loss = bce(module.pair_logits(module.net.encode(image), P, pts, counts, pairs, size), pairs.label)
        opt.zero_grad()
        loss.backward()
        opt.step()
        history.append(loss.item())
    assert history[0] > 0.6 and history[-1] < 0.5 * history[0], history


def test_one_point_fibers_do_not_crash(batch, one_thread):
    module = FiberEnderModule(**TINY).eval()
    image, P, pts, counts, _ = _view(batch, n=6)
    size = tuple(image.shape[-2:])
    counts = torch.tensor([1, 1, 2, 1, 3, 1])
    pairs = make_pairs(counts)
    assert len(pairs) == 6 + 2
    with torch.no_grad():
        feats = module.net.encode(image)
        logits = module.pair_logits(feats, P, pts, counts, pairs, size)
        assert torch.isfinite(logits).all() and logits.shape == pairs.label.shape
        levels = module.predicted_levels(feats, P, pts, counts, size)
        assert ((levels >= 0) & (levels < counts)).all()
        for cls in VARIANTS[1:]:
            m = cls(**TINY).eval()
            assert torch.isfinite(m.pair_logits(m.net.encode(image), P, pts, counts, pairs, size, chunk=2)).all()
    # an ender that stops every fiber at its root
    ender = RNNEnder(module=module, threshold=1 - 1e-7)
    ctx = {"orientation": image[0], "camera": Camera(P[0].double().numpy(), size[1], size[0])}
    grown = grow(pts[:, 0], lambda p: torch.ones_like(p), ender, context=ctx)
    assert grown.counts.tolist() == [1] * 6
    assert grow(pts[:0, 0], lambda p: p, ender, context=ctx).counts.numel() == 0


# --- the rnn ender ---------------------------------------------------------------------------------


class _Recording:
    """Wraps an ender, keeping (step, active, probabilities) of every question."""

    def __init__(self, ender):
        self.ender, self.calls = ender, []
        self.max_steps = ender.max_steps

    def start(self, roots, context):
        self.ender.start(roots, context)

    def should_stop(self, points, directions, step, active):
        stop = self.ender.should_stop(points, directions, step, active)
        self.calls.append((step, active.clone(), self.ender.probabilities.clone()))
        return stop


def _briefly_trained(cls, batch, steps=25):
    """A tiny model fitted for a few steps on view 0 (untrained ones answer alike at every step)."""
    torch.manual_seed(0)
    module = cls(**TINY)
    image, P, pts, counts, _ = _view(batch, n=150)
    size = tuple(image.shape[-2:])
    opt = torch.optim.Adam(module.parameters(), lr=1e-2)
    for i in range(steps):
        pairs = make_pairs(counts, torch.Generator().manual_seed(i))
        loss = bce(module.pair_logits(module.net.encode(image), P, pts, counts, pairs, size), pairs.label)
        opt.zero_grad()
        loss.backward()
        opt.step()
    return module.eval()


@pytest.mark.parametrize("cls", VARIANTS)
def test_rnn_ender_decisions_equal_a_full_rerun_over_each_prefix(cls, batch, one_thread):
    module = _briefly_trained(cls, batch)
    image, P, _, _, _ = _view(batch)
    size = tuple(image.shape[-2:])
    gt = batch["fibers"][0][batch["root_valid"][0]][:150]
    ctx = {"orientation": image[0], "camera": Camera(P[0].double().numpy(), size[1], size[0])}
    field = OracleOrienter().bind(OrientationView(image[0], ctx["camera"], None, gt))
    rec = _Recording(RNNEnder(module=module, max_steps=12))
    grown = grow(gt[:, 0], field, rec, context=ctx)
    assert len(set(grown.counts.tolist())) >= 2, grown.counts.tolist()  # fibers stop at different steps
    assert [c[0] for c in rec.calls] == list(range(len(rec.calls)))
    with torch.no_grad():
        feats = module.net.encode(image)
        for step, active, prob in rec.calls:
            idx = active.nonzero(as_tuple=True)[0]
            full = module.net.fiber_logits(feats, P, grown.points[idx], torch.full((len(idx),), step + 1), size)
            assert torch.allclose(prob[idx], torch.sigmoid(full), atol=1e-5), step
        # the decisions: each fiber stopped at the first step whose full-run probability fell below 0.5
        prob_all = torch.sigmoid(module.net.prefix_logits(feats, P, grown.points, grown.counts, size))
        assert torch.equal(first_stop(prob_all, grown.counts, 0.5), grown.counts - 1)  # no earlier stop
        capped = grown.counts == 13
        assert (prob_all[capped, :12] >= 0.5).all()  # asked at steps 0..11, then capped
        rows = torch.arange(len(grown.counts))
        assert (prob_all[rows, grown.counts - 1][~capped] < 0.5).all()  # and the others stopped at their tip


def test_rnn_ender_loads_every_variant_from_a_checkpoint(tmp_path, batch, one_thread):
    assert ENDERS.get("rnn") is RNNEnder
    for cls in VARIANTS:
        module = cls(**TINY)
        path = _save(module, tmp_path / f"{cls.MODULE_TYPE}.ckpt")
        assert MODULES.get(cls.MODULE_TYPE) is cls
        ender = RNNEnder(checkpoint=str(path))
        assert type(ender.module) is cls and not ender.module.training
        for a, b in zip(ender.module.state_dict().values(), module.state_dict().values(), strict=True):
            assert torch.equal(a, b) or (a.isnan().all() and b.isnan().all())
    ori = OriPredictorModule(num_stacks=1, depth=2, width=16, out_channels=16, num_groups=4, mlp_channels=[37, 8, 3])
    ori_path = _save(ori, tmp_path / "ori.ckpt")
    torch.save({**torch.load(ori_path, weights_only=True), MODULE_TYPE_KEY: "oripredictor"}, ori_path)
    with pytest.raises(DataError, match="has module type oripredictor, expected one of fiberender"):
        RNNEnder(checkpoint=str(ori_path))
    with pytest.raises(ConfigError, match="ckpt.fiberender"):
        RNNEnder()
    with pytest.raises(DataError, match="not found"):
        RNNEnder(checkpoint=str(tmp_path / "missing.ckpt"))


# --- encoder initialisation and pseudo labels ----------------------------------------------------


@pytest.fixture()
def ori_checkpoint(tmp_path):
    torch.manual_seed(1)
    ori = OriPredictorModule(num_stacks=2, depth=2, width=16, out_channels=16, num_groups=4, mlp_channels=[37, 8, 3])
    ckpt = {"state_dict": ori.state_dict(), "hyper_parameters": dict(ori.hparams)}
    ori.on_save_checkpoint(ckpt)
    torch.save(ckpt, tmp_path / "ori.ckpt")
    return tmp_path / "ori.ckpt", ori


def test_encoder_init_copies_the_oripredictors_stem_and_first_stack(ori_checkpoint, tmp_path):
    path, ori = ori_checkpoint
    module = FiberEnderModule(**TINY, init_from=str(path))
    before = {k: v.clone() for k, v in module.net.encoder.state_dict().items()}
    module.setup("fit")
    src, dst = ori.net.encoder.state_dict(), module.net.encoder.state_dict()
    assert set(dst) <= set(src)  # one stack: a subset of the names of two
    for k, v in dst.items():
        assert torch.equal(v, src[k]), k
    changed = [k for k, v in dst.items() if not torch.equal(v, before[k]) and v.is_floating_point()]
    assert any(k.startswith("hourglasses.0.") for k in changed) and any(k.startswith("stem.") for k in changed)
    assert module.init_report["copied"] == len(dst) and module.init_report["skipped"] == 0
    assert module.init_report["source_unused"] > 0  # the second stack and the remaps
    # a trained FiberEnder's checkpoint does not need the OriPredictor file any more
    saved = _save(module, tmp_path / "fe.ckpt")
    path.unlink()
    loaded = load_module_checkpoint(saved, "fiberender")
    assert torch.equal(loaded.net.encoder.stem[0].weight, src["stem.0.weight"])
    with pytest.raises(DataError, match="not found"):
        FiberEnderModule(**TINY, init_from=str(path)).setup("fit")


def test_encoder_init_refuses_a_checkpoint_that_matches_nothing(ori_checkpoint):
    wider = {**TINY, "width": 32, "out_channels": 8, "num_groups": 4}
    module = FiberEnderModule(**wider, init_from=str(ori_checkpoint[0]))
    with pytest.raises(ConfigError, match="no encoder tensor"):
        module.setup("fit")


def test_train_refuses_an_init_checkpoint_that_matches_nothing_before_any_data_is_made(ori_checkpoint, cli_check,
                                                                                      tmp_path):
    """The validator runs the module's check_training: a CPU-size OriPredictor for a wider FiberEnder stops
    the train task up front, not after the dataset was generated."""
    code, stderr = cli_check(["train", "module=fiberender", f"module.params.init_from={ori_checkpoint[0]}",
                              "module.params.width=32", "module.params.out_channels=8"])
    lines = [ln for ln in stderr.splitlines() if ln.strip()]
    assert code == 2 and len(lines) == 1 and "module.params.init_from: no encoder tensor" in lines[0], stderr
    assert not (tmp_path / "cache").exists() and not (tmp_path / "outputs").exists()


def test_pseudo_label_fibers_grow_from_the_ground_truth_roots(ori_checkpoint, batch, one_thread):
    with pytest.raises(ConfigError, match="pseudo_oripredictor"):
        FiberEnderModule(**TINY, labels="pseudo")
    module = FiberEnderModule(**TINY, labels="pseudo", pseudo_oripredictor=str(ori_checkpoint[0]))
    fib = module._view_fibers(batch, 0)
    gt = batch["fibers"][0][batch["root_valid"][0]]
    assert torch.equal(fib["counts"], fib["levels"] + 1) and len(fib["counts"]) == len(gt)
    assert torch.allclose(fib["points"][:, 0], gt[:, 0])
    seg = (fib["points"][:, 1:] - fib["points"][:, :-1]).norm(dim=-1)
    valid = torch.arange(seg.shape[1])[None] < fib["levels"][:, None]
    assert torch.allclose(seg[valid], torch.full_like(seg[valid], STEP_LENGTH), atol=1e-5)  # grown: exactly s̄
    assert not any(p.requires_grad for p in module._pseudo[0].parameters())
    assert "_pseudo" not in "".join(module.state_dict())  # the OriPredictor is not part of the model


# --- threshold calibration -----------------------------------------------------------------------


def test_the_threshold_grid_metric_and_the_calibrated_threshold_reach_the_ender(tmp_path, batch):
    grid = ThresholdGridMLE(3)
    grid.update(torch.tensor([[1, 2, 3], [2, 2, 2], [5, 5, 5]]), torch.tensor([2, 2, 2]))
    grid.update(torch.tensor([[2], [2], [2]]), torch.tensor([3]))
    assert grid.compute().tolist() == [0.75, 0.25, 2.5]
    module = FiberEnderModule(**TINY)
    assert math.isnan(float(module.calibrated_threshold))
    assert RNNEnder(module=module).threshold == 0.5  # never validated: the paper's 0.5
    module.calibrated_threshold.fill_(0.25)
    path = _save(module, tmp_path / "fe.ckpt")
    assert RNNEnder(checkpoint=str(path)).threshold == 0.25  # the validation-calibrated threshold
    assert RNNEnder(checkpoint=str(path), threshold=0.6).threshold == 0.6
    with pytest.raises(ConfigError, match="threshold"):
        RNNEnder(module=module, threshold=1.0)


# --- logging, configs, CLI -----------------------------------------------------------------------


def test_validation_logs_metrics_and_a_length_error_image(batch, monkeypatch, one_thread, logged_images):
    logged, images = {}, logged_images(FiberEnderModule)
    module = FiberEnderModule(**TINY).eval()
    monkeypatch.setattr(module, "log", lambda name, value, **k: logged.__setitem__(name, value))
    with torch.no_grad():
        module.validation_step(batch, 0)
    assert {"val/loss", "val/acc", "val/mle", "val/mle_mean_length"} <= set(logged)
    acc, mle = module.val_acc.compute().item(), module.val_mle.compute().item()
    assert 0 <= acc <= 1 and 0 <= mle <= STEP_LENGTH * 30 and math.isfinite(module.val_mle_mean.compute().item())
    h, w = batch["orientation"].shape[-2:]
    img = images["val/length_error"]
    assert img.shape == (1, 3, h, 2 * w) and img[..., w:].sum() > 0


@pytest.mark.parametrize("mean_level", [5, 2])
def test_mean_length_reference_puts_every_fiber_at_mean_level(batch, mean_level, monkeypatch, one_thread):
    module = FiberEnderModule(**TINY, mean_level=mean_level, image_log_every=0).eval()
    monkeypatch.setattr(module, "log", lambda *a, **k: None)
    seen = []
    original = module._length_metrics
    monkeypatch.setattr(module, "_length_metrics",
                        lambda b, f, views, stage: seen.extend(views) or original(b, f, views, stage))
    with torch.no_grad():
        module.validation_step(batch, 0)
    levels = torch.cat([v["levels"] for v in seen]).double()
    expected = STEP_LENGTH * (mean_level - levels).abs().mean()
    assert len(levels) > 0 and math.isclose(module.val_mle_mean.compute().item(), expected.item(), rel_tol=1e-5)
    with pytest.raises(ConfigError, match="module.params.mean_level must be an integer >= 1"):
        FiberEnderModule(**TINY, mean_level=0)


def test_the_growing_step_is_a_parameter_of_training_and_the_mle(ori_checkpoint, batch, monkeypatch, one_thread):
    """module.params.step_length sets the training fibers' spacing and levels, the pseudo fibers' step and the
    MLE's unit; the rnn ender warns when the synthesis grows with another step."""
    step = 2 * STEP_LENGTH
    module = FiberEnderModule(**TINY, step_length=step, image_log_every=0).eval()
    gt = batch["fibers"][0][batch["root_valid"][0]]
    fib = module._view_fibers(batch, 0)
    assert torch.equal(fib["levels"], length_levels(fiber_lengths(gt), step))
    assert not torch.equal(fib["levels"], length_levels(fiber_lengths(gt)))  # the default step gives others
    monkeypatch.setattr(module, "log", lambda *a, **k: None)
    with torch.no_grad():
        module.validation_step(batch, 0)
    levels = torch.cat([module._view_fibers(batch, b)["levels"] for b in range(2)]).double()
    assert math.isclose(module.val_mle_mean.compute().item(), (step * (5 - levels).abs().mean()).item(), rel_tol=1e-5)
    pseudo = FiberEnderModule(**TINY, labels="pseudo", pseudo_oripredictor=str(ori_checkpoint[0]), step_length=step)
    grown = pseudo._view_fibers(batch, 0)
    seg = (grown["points"][:, 1:] - grown["points"][:, :-1]).norm(dim=-1)
    valid = torch.arange(seg.shape[1])[None] < grown["levels"][:, None]
    assert torch.allclose(seg[valid], torch.full_like(seg[valid], step), atol=1e-5)
    for key, value in (("step_length", 0.0), ("theta_deg", 200.0)):
        with pytest.raises(ConfigError, match=f"module.params.{key} must"):
            FiberEnderModule(**TINY, **{key: value})
    with pytest.warns(RuntimeWarning, match=r"step_length=0.014 .* differs from the step 0.028"):
        RNNEnder(module=module, step_length=STEP_LENGTH)
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("error")
        RNNEnder(module=module, step_length=step)
        RNNEnder(module=FiberEnderModule(**TINY), step_length=STEP_LENGTH)


def test_configs_compose():
    from hydra import compose, initialize_config_dir

    from ems_lightning.config_paths import config_dir

    with initialize_config_dir(str(config_dir()), version_base="1.3"):
        cpu = compose("train", overrides=["module=fiberender", "trainer.max_epochs=10"])
        paper = compose("train", overrides=["module=fiberender_paper"])
        nope = compose("train", overrides=["module=fiberender_nope_paper"])
        norec = compose("train", overrides=["module=fiberender_norecurrent_paper"])
    from omegaconf import OmegaConf

    ender = OmegaConf.create({"ckpt": {"fiberender": "/x.ckpt"},
                              "ender": OmegaConf.load(config_dir() / "pipeline/ender/rnn.yaml")})
    assert cpu.module.params.max_epochs == 10 and cpu.module.monitor == "val/mle_best"
    m = FiberEnderModule(**{**dict(cpu.module.params), "mlp_channels": list(cpu.module.params.mlp_channels)})
    assert m.configure_optimizers()["lr_scheduler"]["scheduler"].milestones == {5: 1}
    p = paper.module.params
    assert (p.num_stacks, p.width, p.out_channels, p.gru_hidden, list(p.mlp_channels), p.lr, list(p.lr_milestones)) == (
        1, 256, 256, 256, [277, 1024, 512, 256, 128, 1], 1e-4, [50])
    assert nope.module.name == "fiberender_nope" and list(nope.module.params.mlp_channels)[0] == 256
    assert norec.module.name == "fiberender_norecurrent" and list(norec.module.params.mlp_channels)[0] == 277
    assert ender.ender.name == "rnn" and ender.ender.params.checkpoint == "/x.ckpt"
    assert set(ender.ender.params) <= set(RNNEnder.__init__.__code__.co_varnames)


def test_train_every_variant_fast_dev_run(tiny_dataset, isolated_env, tmp_path):
    env = {**isolated_env, "OMP_NUM_THREADS": "1"}
    res = run_cli(["train", "-m", "module=fiberender,fiberender_nope,fiberender_norecurrent",
                   f"data.root={tiny_dataset}", "trainer.fast_dev_run=true", "trainer.enable_progress_bar=false"],
                  env=env, cwd=tmp_path)
    assert res.returncode == 0, res.stderr[-3000:]
    files = sorted((tmp_path / "outputs/train/multiruns").glob("*/*/metrics.json"))
    assert len(files) == 3
    for f in files:
        metrics = json.loads(f.read_text())
        for key in ("train/loss", "val/loss", "val/acc", "val/mle", "val/mle_mean_length", "val/mle_best",
                    "val/threshold_best"):
            assert np.isfinite(metrics[key]), (f, key)
        assert 0 <= metrics["val/acc"] <= 1 and 0 <= metrics["val/mle_best"] <= metrics["val/mle"] + 1e-9
