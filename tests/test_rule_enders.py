"""Tests of the rule-based enders (:mod:`ems_lightning.strategies.rule_enders`) inside the synthesis."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch
from omegaconf import OmegaConf

from ems_lightning import builtins  # noqa: F401  registers the enders
from ems_lightning.errors import ConfigError
from ems_lightning.geometry.brow_mesh import brow_mesh
from ems_lightning.geometry.camera import Camera
from ems_lightning.geometry.fibers import STEP_LENGTH, fiber_lengths, length_levels
from ems_lightning.registry import ENDERS
from ems_lightning.strategies.orienters import OracleOrienter, OrientationView
from ems_lightning.strategies.rule_enders import MaskExitEnder, MeanLengthEnder, MeshCutEnder
from ems_lightning.synthesis import grow, grow_reference

S = STEP_LENGTH
CONF = Path(__file__).resolve().parents[1] / "conf" / "pipeline" / "ender"


def plus_x(points: torch.Tensor) -> torch.Tensor:
    """Analytic orienter: +x everywhere."""
    return torch.tensor([1.0, 0.0, 0.0], dtype=points.dtype).expand(len(points), 3).clone()


def _straight_gt(levels: list[int], gap: float = 0.05) -> torch.Tensor:
    """Well-separated straight fibers along +x with lengths ``levels[i]·s̄``, 20 points each (float64)."""
    roots = torch.tensor([[0.0, gap * i, 0.0] for i in range(len(levels))], dtype=torch.float64)
    t = torch.linspace(0, 1, 20, dtype=torch.float64)[None, :, None]
    length = torch.tensor(levels, dtype=torch.float64)[:, None, None] * S
    return roots[:, None] + t * length * torch.tensor([1.0, 0.0, 0.0], dtype=torch.float64)


def _arc_gt(n: int = 12, seed: int = 0) -> torch.Tensor:
    """Separated curved fibers (arcs of radius 0.5, slightly rising in z) with assorted lengths.

    The oracle field gives the tangent of the nearest segment; following it with steps of s̄ drifts outward by about
    s̄²/(2·radius) per step, which must stay below the tube radius (0.004) over a fiber's length.
    """
    rng = np.random.default_rng(seed)
    lengths = rng.uniform(0.03, 0.12, n)
    fibers = []
    for i, L in enumerate(lengths):
        a = np.linspace(0, L / 0.5, 20)
        pts = np.stack([0.5 * np.sin(a), 0.5 * (1 - np.cos(a)) + 0.06 * i, 0.05 * a], -1)
        fibers.append(pts)
    return torch.from_numpy(np.stack(fibers))


class FakeViews:
    """The two members of :class:`EyebrowViews` that ``fit`` uses."""

    def __init__(self, fibers: dict[str, np.ndarray]) -> None:
        self._fibers = fibers

    @property
    def models(self) -> list[str]:
        return list(self._fibers)

    def model_fibers(self, model: str) -> np.ndarray:
        return self._fibers[model]


def test_configs_build_every_ender():
    for stem in ("max_steps", "lengths", "mean_length", "mesh_cut", "mask_exit"):
        path = CONF / f"{stem}.yaml"
        cfg = OmegaConf.to_container(OmegaConf.load(path), resolve=True)
        assert cfg["name"] == path.stem
        ENDERS.get(cfg["name"])(**cfg["params"])


# --------------------------------------------------------------------------------------- mean length
def test_mean_length_fixed_level():
    roots = torch.zeros(7, 3)
    out = grow(roots, plus_x, ENDERS.get("mean_length")(level=5))
    assert out.counts.tolist() == [6] * 7
    assert torch.allclose(fiber_lengths(out.points, out.counts), torch.full((7,), 5 * S))
    with pytest.raises(ConfigError, match="pipeline.ender.params.level"):
        MeanLengthEnder(level=0)


def test_mean_length_fit_and_unfitted_error():
    ender = MeanLengthEnder()
    with pytest.raises(ConfigError, match="pipeline.ender.params.level"):
        grow(torch.zeros(2, 3), plus_x, ender)
    a = _straight_gt([3, 4]).numpy()  # lengths 3s̄, 4s̄
    b = _straight_gt([8]).numpy()  # 8s̄ — pooled mean (3 + 4 + 8)/3 = 5 steps
    ender.fit(FakeViews({"a": a, "b": b}))
    assert ender.level == 5 and ender.max_steps == 5
    assert ender.mean_length == pytest.approx(5 * S)
    assert grow(torch.zeros(3, 3), plus_x, ender).counts.tolist() == [6, 6, 6]
    ender = MeanLengthEnder()
    ender.fit(FakeViews({"c": _straight_gt([5, 5, 6]).numpy()}))  # mean 5.33 steps
    assert ender.level == 5
    ender = MeanLengthEnder()
    ender.fit(FakeViews({"d": _straight_gt([5, 6, 6]).numpy()}))  # mean 5.67 steps: rounded, not floored
    assert ender.level == 6
    given = MeanLengthEnder(level=2)
    given.fit(FakeViews({"b": b}))  # a given level wins
    assert given.level == 2


# ------------------------------------------------------------------------------------------ mesh cut
def test_mesh_cut_straight_fibers_stop_at_gt_length():
    levels = [2, 3, 5, 7, 10, 13]
    gt = _straight_gt(levels)
    ender = ENDERS.get("mesh_cut")()
    out = grow(gt[:, 0], plus_x, ender, context={"gt_fibers": gt})
    assert out.counts.tolist() == [lv + 1 for lv in levels]
    ref = grow_reference(gt[:, 0], plus_x, MeshCutEnder(), context={"gt_fibers": gt})
    assert torch.equal(ref.counts, out.counts)


def test_mesh_cut_curved_fibers_with_oracle_field():
    gt = _arc_gt()
    field = OracleOrienter().bind(OrientationView(None, None, None, gt.float()))
    out = grow(gt[:, 0].float(), field, MeshCutEnder(), context={"gt_fibers": gt})
    gt_levels = length_levels(fiber_lengths(gt))
    diff = (out.counts - 1 - gt_levels).abs()
    assert int(diff.max()) <= 1
    assert float(diff.float().mean()) < 0.5


def test_mesh_cut_step_zero_never_stops_and_needs_gt():
    gt = _straight_gt([5])
    far_roots = torch.tensor([[1.0, 1.0, 1.0], [2.0, 0.0, 0.0]], dtype=torch.float64)
    out = grow(far_roots, plus_x, MeshCutEnder(), context={"gt_fibers": gt})
    assert out.counts.tolist() == [2, 2]  # one step, then the lookahead is outside
    capped = grow(gt[:, 0], plus_x, MeshCutEnder(max_steps=3), context={"gt_fibers": gt})
    assert capped.counts.tolist() == [4]
    with pytest.raises(ValueError, match="gt_fibers"):
        grow(far_roots, plus_x, MeshCutEnder(), context={})
    with pytest.raises(ConfigError, match="pipeline.ender.params.max_steps"):
        MeshCutEnder(max_steps=0)


def test_mesh_cut_from_mesh_file(tmp_path):
    levels = [3, 6, 9]
    gt = _straight_gt(levels)
    path = tmp_path / "brow.ply"
    brow_mesh(gt).export(path)
    out = grow(gt[:, 0], plus_x, MeshCutEnder(mesh=str(path)), context={})
    assert (out.counts - 1 - torch.tensor(levels)).abs().max() <= 1
    with pytest.raises(ConfigError, match="pipeline.ender.params.mesh"):
        MeshCutEnder(mesh=str(tmp_path / "missing.ply"))
    open_mesh = brow_mesh(gt)
    open_mesh.update_faces(np.arange(len(open_mesh.faces)) > 0)  # drop a face: a hole
    open_mesh.export(tmp_path / "open.ply")
    with pytest.raises(ConfigError, match="watertight"):
        MeshCutEnder(mesh=str(tmp_path / "open.ply"))


# ----------------------------------------------------------------------------------------- mask exit
def _frontal(width: int = 101, height: int = 61) -> Camera:
    # from +z looking at the origin, focal 1000: u = 50 + 200·x, v = 30 − 200·y on the plane z = 0
    return Camera.from_look_at([0.0, 0.0, 5.0], [0.0, 0.0, 0.0], focal=1000.0, width=width, height=height)


def test_mask_exit_stops_where_the_tip_leaves_the_mask():
    cam = _frontal()
    orientation = torch.zeros(3, 61, 101)
    orientation[0, 20:41, 40:71] = 1.0  # mask columns 40..70 (u), rows 20..40 (v)
    # roots at x = 0 (u = 50) growing +x: u(p_j) = 50 + 200·j·s̄ = 50 + 2.8j; first outside: round(u) > 70 → j = 8
    roots = torch.tensor([[0.0, 0.0, 0.0], [0.0, 0.02, 0.0], [-0.06, 0.0, 0.0], [0.0, 0.5, 0.0]])
    ctx = {"orientation": orientation, "camera": cam}
    out = grow(roots, plus_x, ENDERS.get("mask_exit")(), context=ctx)
    u = 50 + 200 * S * np.arange(1, 20)
    first_out = int(np.argmax(np.round(u) > 70)) + 1
    assert first_out == 8
    # root 2 starts at u = 38, outside the mask (never stopped at step 0), is inside from j = 1 (u = 40.8)
    u2 = 38 + 200 * S * np.arange(1, 30)
    second = int(np.argmax(np.round(u2) > 70)) + 1
    # root 3 projects far outside the image (v = 30 - 100): stopped at step 1
    assert out.counts.tolist() == [first_out + 1, first_out + 1, second + 1, 2]
    ref = grow_reference(roots, plus_x, MaskExitEnder(), context=ctx)
    assert torch.equal(ref.counts, out.counts)


def test_mask_exit_behind_camera_threshold_and_errors():
    cam = _frontal()
    orientation = torch.zeros(3, 61, 101)
    orientation[0] = 0.4
    roots = torch.tensor([[0.0, 0.0, 0.0], [0.0, 0.0, 6.0]])  # the second is behind the camera (z > 5)
    ctx = {"orientation": orientation, "camera": cam}
    out = grow(roots, plus_x, MaskExitEnder(max_steps=10, threshold=0.3), context=ctx)
    assert out.counts.tolist() == [11, 2]
    out = grow(roots, plus_x, MaskExitEnder(threshold=0.5), context=ctx)
    assert out.counts.tolist() == [2, 2]
    with pytest.raises(ValueError, match="context"):
        grow(roots, plus_x, MaskExitEnder(), context={"camera": cam})
    with pytest.raises(ConfigError, match="pipeline.ender.params.max_steps"):
        MaskExitEnder(max_steps=-1)


def test_mesh_cut_removes_fibers_rooted_outside_the_mesh():
    """remove_outside_roots (the scalp-SVR row): roots outside the ground-truth volume give no fiber."""
    from ems_lightning.geometry.head import procedural_head
    from ems_lightning.pipeline import EyebrowPipeline

    head = procedural_head()
    gt_roots, _ = head.sample_brow_region(40, seed=1)
    direction = np.array([1.0, 0.2, 0.0]) / np.linalg.norm([1.0, 0.2, 0.0])
    steps = np.arange(20)[None, :, None] * (0.06 / 19)
    gt = torch.as_tensor(gt_roots[:, None] + steps * direction, dtype=torch.float64)  # 40 straight fibers
    cam = Camera.from_look_at([0, 0.35, 4.95], [0, 0.35, 0.95], 731.4, 384, 160)
    ender = MeshCutEnder(remove_outside_roots=True)
    inside_root = torch.as_tensor(gt_roots[:1], dtype=torch.float64)
    far_root = inside_root + torch.tensor([[0.5, 0.0, 0.0]], dtype=torch.float64)
    ender.start(torch.cat([inside_root, far_root]), {"gt_fibers": gt})
    stop = ender.should_stop(torch.cat([inside_root, far_root]), torch.zeros(2, 3, dtype=torch.float64), 0,
                             torch.ones(2, dtype=torch.bool))
    assert stop.tolist() == [False, True]

    def reconstruct(**mesh_cut_params):
        pipe = EyebrowPipeline(
            roots={"name": "dense_uniform", "params": {"num_roots": 2000}},
            orienter={"name": "mean_direction", "params": {"direction": direction.tolist()}},
            ender={"name": "mesh_cut", "params": mesh_cut_params},
        )
        return pipe.reconstruct(torch.zeros(3, 160, 384), cam, head, gt_fibers=gt)

    eyebrow = reconstruct(remove_outside_roots=True)
    kept = eyebrow.fibers
    assert 0 < len(kept) < 2000 and eyebrow.info["num_roots_removed"] == 2000 - len(kept)
    assert ender.inside(kept.points[:, 0].numpy()).all() and len(eyebrow.roots_uv) == len(kept)
    keep_all = reconstruct()
    assert len(keep_all.fibers) == 2000 and keep_all.info["num_roots_removed"] == 0


def test_a_pipeline_needs_fitting_only_while_a_stage_lacks_its_statistics():
    """``mean_length`` / ``mean_direction`` with ``level`` / ``direction`` given run from an image alone
    (``reconstruct`` refuses only a pipeline that ``needs_fit``); without them they need the training split."""
    from ems_lightning.pipeline import EyebrowPipeline

    def pipeline(ender: dict, orienter: dict) -> EyebrowPipeline:
        return EyebrowPipeline(roots={"name": "dense_uniform", "params": {"num_roots": 10}}, orienter=orienter,
                               ender=ender)

    fixed = {"name": "mean_length", "params": {"level": 5}}
    given = {"name": "mean_direction", "params": {"direction": [1.0, 0.2, 0.1]}}
    assert not pipeline(fixed, given).needs_fit
    assert pipeline({"name": "mean_length", "params": {}}, given).needs_fit
    assert pipeline(fixed, {"name": "mean_direction", "params": {}}).needs_fit
