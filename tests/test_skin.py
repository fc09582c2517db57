"""AboveSkin keeps grown fibers out of the head (beyond the paper's Syn, which follows directions into it)."""

import numpy as np
import pytest
import torch

from ems_lightning.errors import ConfigError
from ems_lightning.geometry import procedural_head
from ems_lightning.geometry.skin import AboveSkin, lift_above_skin
from ems_lightning.strategies.enders import FixedLengthEnder
from ems_lightning.synthesis import grow, skin_clearance_setting, synthesis_settings


@pytest.fixture(scope="module")
def head():
    return procedural_head()


def test_fibers_pointed_into_the_head_stay_above_the_clearance(head):
    samples = head.brow_samples()
    rng = np.random.default_rng(0)
    pick = rng.choice(len(samples.points), 200, replace=False)
    roots = torch.from_numpy(samples.points[pick])
    inward = torch.from_numpy(-samples.normals[pick] + 0.3 * rng.normal(size=(200, 3)))
    steps = torch.full((200,), 5)  # every fiber grows every step, so fiber i always gets inward[i]
    free = grow(roots, lambda p: inward[: len(p)], FixedLengthEnder(steps))
    kept = grow(roots, lambda p: inward[: len(p)], FixedLengthEnder(steps), constrain=AboveSkin(head, 0.0008))
    heights = lambda f: samples.closest(f.points[:, 1:].reshape(-1, 3).numpy())[2]  # noqa: E731
    assert (heights(free) < -0.01).mean() > 0.5  # the paper's growing goes deep into the head
    assert heights(kept).min() >= 0.0008 * 0.5
    seg = (kept.points[:, 1:] - kept.points[:, :-1]).norm(dim=-1)
    assert torch.allclose(seg, torch.full_like(seg, 0.014), atol=1e-12)


def test_points_above_the_clearance_are_left_alone(head):
    samples = head.brow_samples()
    high = torch.from_numpy(samples.points[:50] + 0.01 * samples.normals[:50])
    guard = AboveSkin(head, 0.0008)
    assert guard(high - 0.001, high) is high
    low = torch.from_numpy(samples.points[:50] - 0.002 * samples.normals[:50])
    before = low.clone()
    lifted = guard(low, low)
    assert torch.equal(low, before)  # the candidates are not modified in place
    height = samples.closest(lifted.numpy())[2]  # lifted along the samples' normal, not the exact face's
    assert ((height > 0.0007) & (height < 0.0008 + 1e-9)).all()


def test_the_setting_is_null_or_a_height():
    assert skin_clearance_setting({}) is None and skin_clearance_setting({"skin_clearance": None}) is None
    assert skin_clearance_setting({"skin_clearance": 0.001}) == 0.001
    for bad in (-1e-3, float("nan"), "high", True):
        with pytest.raises(ConfigError, match="synthesis.skin_clearance must be a finite number >= 0"):
            synthesis_settings({"skin_clearance": bad})
    assert "skin_clearance" not in synthesis_settings({"skin_clearance": 0.001})  # not a grow() argument
    with pytest.raises(ValueError, match="clearance"):
        AboveSkin(procedural_head(), -1.0)
    from ems_lightning.pipeline import EyebrowPipeline

    stages = {"roots": {"name": "dense_uniform"}, "orienter": {"name": "mean_direction"},
              "ender": {"name": "max_steps"}}
    with pytest.raises(ConfigError, match=r"^synthesis\.skin_clearance must be a finite number >= 0"):
        EyebrowPipeline(**stages, skin_clearance=-1.0)


def test_no_points_give_empty_answers():
    """The skin queries on 0 points (a view whose every fiber has stopped) return empty arrays of the right
    shapes instead of failing to reshape."""
    head = procedural_head()
    samples = head.brow_samples(5000)
    foot, normal, height = samples.closest(np.zeros((0, 3)))
    assert foot.shape == (0, 3) and normal.shape == (0, 3) and height.shape == (0,)
    lifted, moved = lift_above_skin(np.zeros((0, 3)), samples, 8e-4)
    assert lifted.shape == (0, 3) and moved.shape == (0,)
    assert AboveSkin(head, 8e-4)(torch.zeros(0, 3), torch.zeros(0, 3)).shape == (0, 3)
