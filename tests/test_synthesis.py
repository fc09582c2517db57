"""Tests of the fiber synthesis (:mod:`ems_lightning.synthesis`) and the built-in enders."""

from __future__ import annotations

import math

import pytest
import torch

from ems_lightning import builtins  # noqa: F401  registers the enders
from ems_lightning.errors import ConfigError
from ems_lightning.geometry.fibers import STEP_LENGTH, PaddedFibers
from ems_lightning.registry import ENDERS
from ems_lightning.strategies.enders import Ender, FixedLengthEnder, MaxStepsEnder
from ems_lightning.synthesis import grow, grow_reference

S = STEP_LENGTH


class Swirl:
    """A smooth rotating field: fast rotation (θ rule triggers) for y > 0, slow (never triggers) for y < 0.

    The heading angle is ``φ = k(y)·x + 3z`` with ``k`` from 15 rad/unit (one step turns ≤ ~13°) to
    300 rad/unit (up to ~240° per step), piecewise linear in ``y``; the output is deliberately not unit length.
    Records call sizes. Only elementwise ops that give bitwise the same result on one row as on a batch are used
    (``torch.sigmoid``, for one, does not on CPU): the fast field amplifies any ULP difference step by step.
    """

    def __init__(self) -> None:
        self.sizes: list[int] = []

    def __call__(self, p: torch.Tensor) -> torch.Tensor:
        self.sizes.append(len(p))
        k = 15.0 + 285.0 * (0.5 + 100.0 * p[:, 1]).clamp(0.0, 1.0)
        phi = k * p[:, 0] + 3.0 * p[:, 2]
        return torch.stack([torch.cos(phi), torch.sin(phi), 0.3 * torch.ones_like(phi)], -1) * 2.0


class TurnBudgetEnder(Ender):
    """Stateful test ender: stop after ``limit[i]`` steps or once the accumulated turning exceeds ``budget``."""

    def __init__(self, limit: torch.Tensor, budget: float = 1.2) -> None:
        self.limit = limit
        self.budget = budget
        self.max_steps = int(limit.max())

    def start(self, roots, context):
        self.turn = torch.zeros(len(roots), dtype=roots.dtype)
        self.last = torch.zeros_like(roots)

    def should_stop(self, points, directions, step, active):
        if step >= 2:
            cos = (directions * self.last).sum(-1).clamp(-1, 1)
            self.turn = torch.where(active, self.turn + torch.arccos(cos), self.turn)
        self.last = torch.where(active[:, None], directions, self.last)
        return (self.limit <= step) | (self.turn > self.budget)


def _random_roots(n: int, dtype=torch.float64, seed: int = 0) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    return ((torch.rand(n, 3, generator=g, dtype=torch.float64) - 0.5) * torch.tensor([0.6, 0.2, 0.05])).to(dtype)


def _assert_same(a: PaddedFibers, b: PaddedFibers, atol: float | None = None) -> None:
    """Same counts and valid points: bit for bit (``atol=None``, batched vs reference on one device), or
    within ``atol`` (CPU vs CUDA, whose kernels round differently)."""
    assert torch.equal(a.counts, b.counts)
    assert a.points.shape == b.points.shape
    valid = a.valid
    if atol is None:
        assert torch.equal(a.points[valid], b.points[valid])
    else:
        assert torch.allclose(a.points[valid], b.points[valid], atol=atol, rtol=0)


@pytest.mark.parametrize("dtype", [torch.float64, torch.float32])
def test_batched_matches_reference_mixed_lengths(dtype):
    n = 60
    roots = _random_roots(n, dtype)
    steps = torch.randint(0, 16, (n,), generator=torch.Generator().manual_seed(1))
    batched = grow(roots, Swirl(), ENDERS.get("lengths")(), context={"gt_steps": steps})
    ref = grow_reference(roots, Swirl(), FixedLengthEnder(), context={"gt_steps": steps})
    _assert_same(batched, ref)
    assert torch.equal(batched.counts, steps + 1)
    assert batched.points.dtype == dtype
    # the θ rule is exercised: some fibers change when smoothing is disabled, some do not
    plain = grow(roots, Swirl(), FixedLengthEnder(steps))
    unsmoothed = grow(roots, Swirl(), FixedLengthEnder(steps), theta_deg=180.0)
    diff = ((plain.points - unsmoothed.points).norm(dim=-1) * plain.valid).amax(1)
    assert (diff > 1e-4).sum() >= 5
    assert ((diff == 0) & (steps >= 3)).sum() >= 5


def test_batched_matches_reference_stateful_ender():
    n = 40
    roots = _random_roots(n, seed=3)
    limit = torch.randint(1, 20, (n,), generator=torch.Generator().manual_seed(4))
    batched = grow(roots, Swirl(), TurnBudgetEnder(limit))
    ref = grow_reference(roots, Swirl(), TurnBudgetEnder(limit))
    _assert_same(batched, ref)
    assert (batched.counts < limit + 1).any() and (batched.counts == limit + 1).any()  # both stop causes occur


class Kink:
    """Heading 0 while x < s̄/2, then a fixed heading ``angle_deg`` in the xy-plane."""

    def __init__(self, angle_deg: float) -> None:
        self.a = math.radians(angle_deg)

    def __call__(self, p):
        late = (p[:, 0] > S / 2)[:, None]
        turned = torch.tensor([math.cos(self.a), math.sin(self.a), 0.0], dtype=p.dtype).expand_as(p)
        return torch.where(late, turned, torch.tensor([1.0, 0.0, 0.0], dtype=p.dtype).expand_as(p))


def _dir(deg: float) -> torch.Tensor:
    return torch.tensor([math.cos(math.radians(deg)), math.sin(math.radians(deg)), 0.0], dtype=torch.float64)


def test_theta_rule_hand_computed():
    root = torch.zeros(1, 3, dtype=torch.float64)
    for fn in (grow, grow_reference):
        # 50° > θ: the second step uses the mean of 0° and 50° (25°); the third sees 50° vs 25° (≤ θ) → 50°
        out = fn(root, Kink(50.0), MaxStepsEnder(3))
        p = out.points[0]
        expect = [torch.zeros(3, dtype=torch.float64)]
        for deg in (0.0, 25.0, 50.0):
            expect.append(expect[-1] + S * _dir(deg))
        assert torch.allclose(p, torch.stack(expect), atol=1e-12)
        # 20° ≤ θ: no smoothing
        p = fn(root, Kink(20.0), MaxStepsEnder(2)).points[0]
        assert torch.allclose(p[2], S * _dir(0.0) + S * _dir(20.0), atol=1e-12)
        # θ = 10°: 20° is now smoothed to 10°
        p = fn(root, Kink(20.0), MaxStepsEnder(2), theta_deg=10.0).points[0]
        assert torch.allclose(p[2], S * _dir(0.0) + S * _dir(10.0), atol=1e-12)


def test_a_turn_of_exactly_theta_is_not_smoothed():
    """The paper smooths when the turn *exceeds* θ: a turn whose cosine is exactly cos θ keeps its direction,
    one a hair beyond is averaged."""
    import math

    from ems_lightning.synthesis import _smooth

    cos_theta = math.cos(math.radians(30.0))  # as grow computes it
    prev = torch.tensor([[1.0, 0.0, 0.0]], dtype=torch.float64)
    at = torch.tensor([[cos_theta, math.sqrt(1 - cos_theta**2), 0.0]], dtype=torch.float64)
    assert float((at * prev).sum()) == cos_theta
    assert torch.equal(_smooth(at, prev, cos_theta), at)
    beyond = torch.tensor([[cos_theta - 1e-9, math.sqrt(1 - (cos_theta - 1e-9) ** 2), 0.0]], dtype=torch.float64)
    smoothed = _smooth(beyond, prev, cos_theta)
    assert torch.allclose(smoothed, (beyond + prev) / (beyond + prev).norm(), atol=1e-15)


def test_opposite_direction_keeps_previous():
    root = torch.zeros(1, 3, dtype=torch.float64)
    p = grow(root, Kink(180.0), MaxStepsEnder(3)).points[0]
    assert torch.allclose(p[3], torch.tensor([3 * S, 0.0, 0.0], dtype=torch.float64), atol=1e-12)


@pytest.mark.parametrize("dtype,tol", [(torch.float64, 1e-12), (torch.float32, 1e-7)])
def test_step_length_is_exactly_s_bar(dtype, tol):
    out = grow(_random_roots(50, dtype), Swirl(), MaxStepsEnder(12))
    seg = (out.points[:, 1:] - out.points[:, :-1]).norm(dim=-1)
    assert torch.allclose(seg, torch.full_like(seg, S), atol=tol, rtol=0)
    assert torch.allclose(out.lengths(), torch.full((50,), 12 * S, dtype=dtype), atol=20 * tol)


def test_max_steps_ender_counts_and_validation():
    out = grow(_random_roots(7), Swirl(), ENDERS.get("max_steps")(steps=5))
    assert out.points.shape == (7, 6, 3)
    assert torch.equal(out.counts, torch.full((7,), 6))
    assert MaxStepsEnder(5).max_steps == 5
    for bad in (0, -1, 2.5, True, "3"):
        with pytest.raises(ConfigError, match=r"pipeline\.ender\.params\.steps"):
            MaxStepsEnder(bad)


def test_loop_caps():
    roots = _random_roots(5)
    assert torch.equal(grow(roots, Swirl(), MaxStepsEnder(9), max_steps=4).counts, torch.full((5,), 5))
    out = grow(roots, Swirl(), MaxStepsEnder(9), max_steps=0)
    assert out.points.shape == (5, 1, 3) and torch.equal(out.points[:, 0], roots)
    # the ender's max_steps attribute caps the loop too: no orienter call beyond it
    orienter = Swirl()
    ender = TurnBudgetEnder(torch.full((5,), 100), budget=math.inf)
    ender.max_steps = 3
    assert torch.equal(grow(roots, orienter, ender).counts, torch.full((5,), 4))
    assert orienter.sizes == [5, 5, 5]


def test_lengths_ender_context_and_errors():
    roots = _random_roots(4)
    out = grow(roots, Swirl(), FixedLengthEnder(), context={"gt_steps": [0, 1, 5, 2]})
    assert out.counts.tolist() == [1, 2, 6, 3]
    assert torch.equal(out.points[0, 0], roots[0])
    assert FixedLengthEnder([3, 1]).max_steps == 3
    fixed_wins = grow(roots, Swirl(), FixedLengthEnder([2, 2, 2, 2]), context={"gt_steps": [9] * 4})
    assert fixed_wins.counts.tolist() == [3] * 4  # a constructor value takes precedence over the context
    with pytest.raises(ValueError, match="gt_steps"):
        grow(roots, Swirl(), FixedLengthEnder())
    with pytest.raises(ValueError, match="3 entries but there are 4 roots"):
        grow(roots, Swirl(), FixedLengthEnder([1, 2, 3]))
    for bad in ([1, -1], [1.5], [[1]]):
        with pytest.raises(ValueError, match="steps"):
            FixedLengthEnder(bad)


class RecordingEnder(FixedLengthEnder):
    def start(self, roots, context):
        super().start(roots, context)
        self.calls = []

    def should_stop(self, points, directions, step, active):
        self.calls.append((step, active.clone(), directions.clone()))
        return super().should_stop(points, directions, step, active)


def test_orienter_sees_only_active_points():
    orienter = Swirl()
    ender = RecordingEnder([1, 2, 3, 3])
    out = grow(_random_roots(4), orienter, ender)
    assert orienter.sizes == [4, 3, 2]
    assert out.counts.tolist() == [2, 3, 4, 4]
    # asked at the root (step 0) and after every step; fibers at the cap (ender.max_steps = 3) are not asked again
    assert [c[0] for c in ender.calls] == [0, 1, 2]
    assert torch.equal(ender.calls[0][2], torch.zeros(4, 3, dtype=torch.float64))  # no step taken yet
    assert ender.calls[2][1].tolist() == [False, True, True, True]
    assert torch.allclose(ender.calls[1][2].norm(dim=-1), torch.ones(4, dtype=torch.float64))


def test_empty_roots():
    for fn in (grow, grow_reference):
        orienter = Swirl()
        out = fn(torch.zeros(0, 3), orienter, MaxStepsEnder(3))
        assert len(out) == 0 and out.points.shape == (0, 1, 3) and out.counts.shape == (0,)
        assert orienter.sizes == []
        assert len(fn(torch.zeros(0, 3), orienter, FixedLengthEnder(), context={"gt_steps": []})) == 0


def test_bad_arguments():
    roots = _random_roots(3)
    with pytest.raises(ValueError, match="roots"):
        grow(torch.zeros(3, 2), Swirl(), MaxStepsEnder(2))
    with pytest.raises(ValueError, match="orienter"):
        grow(roots, lambda p: p[:, :2], MaxStepsEnder(2))
    with pytest.raises(ConfigError, match="step_length"):
        grow(roots, Swirl(), MaxStepsEnder(2), step_length=0.0)
    with pytest.raises(ConfigError, match="theta_deg"):
        grow(roots, Swirl(), MaxStepsEnder(2), theta_deg=200.0)
    with pytest.raises(ConfigError, match="max_steps"):
        grow(roots, Swirl(), MaxStepsEnder(2), max_steps=-1)


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs CUDA")
@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_cuda_matches_cpu(dtype):
    roots = _random_roots(200, dtype)
    steps = torch.randint(0, 16, (200,), generator=torch.Generator().manual_seed(1))
    cpu = grow(roots, Swirl(), FixedLengthEnder(steps))
    gpu = grow(roots.cuda(), Swirl(), FixedLengthEnder(steps.cuda()))
    assert gpu.points.device.type == "cuda" and gpu.points.dtype == dtype
    _assert_same(cpu, PaddedFibers(gpu.points.cpu(), gpu.counts.cpu()), atol=1e-5)


def test_a_nan_direction_stops_that_fiber_and_is_counted():
    """Fibers whose orienter output turns NaN stop at their tip; the others grow on; both ways agree."""

    def orienter(points):
        d = torch.zeros_like(points)
        d[:, 1] = 1.0
        d[points[:, 0] < 0, :] = float("nan")  # fibers left of x = 0 get NaN from their first step
        d[(points[:, 0] > 0.5) & (points[:, 1] > 0.03)] = float("nan")  # these after a few steps
        return d

    roots = torch.tensor([[-0.2, 0.0, 0.0], [0.2, 0.0, 0.0], [0.7, 0.0, 0.0]], dtype=torch.float64)
    for fn in (grow, grow_reference):
        fibers = fn(roots, orienter, MaxStepsEnder(6))
        assert torch.isfinite(fibers.points).all()
        assert fibers.counts.tolist() == [1, 7, 4]  # 0.014·3 = 0.042 > 0.03 stops the third after 3 steps
        assert fibers.meta["num_stopped_nonfinite"] == 2
        assert fibers.meta["stopped_nonfinite"].tolist() == [True, False, True]


def test_a_zero_direction_keeps_the_previous_one_at_any_theta():
    """Every step has length s̄: a zero orienter output after the first step repeats the last direction,
    also for θ ≥ 90°, where the θ rule alone would keep the zero (and θ = true is refused, not 1°)."""

    class ThenZero:
        def __init__(self) -> None:
            self.calls = 0

        def __call__(self, points):
            self.calls += 1
            d = torch.zeros_like(points)
            d[:, 0] = 1.0 if self.calls == 1 else 0.0
            return d

    for fn in (grow, grow_reference):
        for theta in (30.0, 120.0, 180.0):
            fibers = fn(torch.zeros(1, 3, dtype=torch.float64), ThenZero(), MaxStepsEnder(3), theta_deg=theta)
            steps = fibers.points[0, 1:] - fibers.points[0, :-1]
            assert torch.allclose(steps, torch.tensor([[STEP_LENGTH, 0.0, 0.0]] * 3, dtype=torch.float64))
    with pytest.raises(ConfigError, match="theta_deg must be in"):
        grow(torch.zeros(1, 3), ThenZero(), MaxStepsEnder(3), theta_deg=True)


def test_zero_roots_give_an_empty_eyebrow():
    fibers = grow(torch.zeros(0, 3), lambda p: p, MaxStepsEnder(3))
    assert len(fibers) == 0 and fibers.meta["num_stopped_nonfinite"] == 0


class AboveFloor:
    """A constraint that lifts candidates below the plane ``z = floor`` onto it (records call sizes)."""

    def __init__(self, floor: float) -> None:
        self.floor = floor
        self.sizes: list[int] = []

    def __call__(self, tips: torch.Tensor, candidates: torch.Tensor) -> torch.Tensor:
        self.sizes.append(len(tips))
        out = candidates.clone()
        out[:, 2] = out[:, 2].clamp_min(self.floor)
        return out


def test_a_constraint_bends_steps_keeps_their_length_and_matches_the_reference():
    """Fibers heading down into ``z < 0`` follow the floor instead; steps stay s̄ long; batched == reference."""
    n = 30
    roots = _random_roots(n).abs() * torch.tensor([1.0, 1.0, 0.0])  # on the floor z = 0
    steps = torch.randint(1, 12, (n,), generator=torch.Generator().manual_seed(3))

    def downward(p):
        return torch.stack([torch.cos(40 * p[:, 1]), torch.sin(40 * p[:, 0]), -0.5 * torch.ones_like(p[:, 0])], -1)

    free = grow(roots, downward, FixedLengthEnder(steps))
    floor = AboveFloor(0.0)
    kept = grow(roots, downward, FixedLengthEnder(steps), constrain=floor)
    ref = grow_reference(roots, downward, FixedLengthEnder(steps), constrain=AboveFloor(0.0))
    _assert_same(kept, ref)
    assert (free.points[free.valid][:, 2] < -1e-3).any()  # unconstrained, they go under
    assert (kept.points[kept.valid][:, 2] >= -1e-12).all()
    seg = (kept.points[:, 1:] - kept.points[:, :-1]).norm(dim=-1)[kept.valid[:, 1:]]
    assert torch.allclose(seg, torch.full_like(seg, S), atol=1e-12)
    assert len(floor.sizes) == 2 * int(steps.max())  # twice per step
    assert floor.sizes[:2] == [n, n] and floor.sizes[-1] == int((steps == steps.max()).sum())  # active tips only
    nothing_to_do = grow(roots + torch.tensor([0.0, 0.0, 1.0]), downward, FixedLengthEnder(steps),
                         constrain=AboveFloor(-10.0))
    unconstrained = grow(roots + torch.tensor([0.0, 0.0, 1.0]), downward, FixedLengthEnder(steps))
    _assert_same(nothing_to_do, unconstrained, atol=1e-12)  # equal up to re-normalising s̄·d / s̄
    with pytest.raises(ValueError, match="constrain must return points of shape"):
        grow(roots, downward, FixedLengthEnder(steps), constrain=lambda tips, cand: cand[:1])
