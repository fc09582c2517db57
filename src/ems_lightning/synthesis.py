"""Fiber-level eyebrow synthesis ``S = Syn(R, D, L)``: grow every root step by step (EMS §5.5).

The paper's algorithm table ("Growing algorithm of the fiber-level eyebrow"), verbatim::

    for i = 0 : n do
        build the empty point list S_i of the i-th fiber
        p_{i,0} = r_i
        S_i = {S_i, p_{i,0}}
        while j = 0 : ∞ do
            d_{i,j} = D(p_{i,j})
            l_{i,j} = L(S_i)
            if l_{i,j} = 0: break
            p_{i,j+1} = p_{i,j} + s̄ d_{i,j}
            S_i = {S_i, p_{i,j+1}}
        end
    end

Our reading, followed exactly by both :func:`grow` and :func:`grow_reference`:

* The root is the fiber's first point; ``counts[i]`` counts it.
* At iteration ``j`` the fiber holds ``j + 1`` points ``p_0 … p_j`` (``j`` steps taken). The ender is asked
  about that fiber *before* the next point is added, and stopping keeps ``p_j`` as the tip. So the first
  question is asked at ``j = 0`` about the root-only fiber (an ender may leave a fiber as just its root), and
  one more after every appended point. A fiber stopped at ``j`` has ``j`` steps, ``j + 1`` points and length
  ``j·s̄`` — length level ``j`` in the supplementary's convention (:func:`~ems_lightning.geometry.fibers.length_levels`).
  In the ender interface ``step = j``.
* The table queries ``D(p_{i,j})`` before ``L``; the direction is unused when the fiber stops.
  :func:`grow_reference` keeps that order; :func:`grow` asks the ender first and queries the orienter only on
  the fibers that continue, which gives the same fibers for any orienter without side effects.
* Direction smoothing (§5.5, not in the table): "the growing direction is set to the mean value of the current
  and the last node if their angle difference is larger than a particular threshold θ", θ = 30°. With
  ``d = D(p_j)/‖D(p_j)‖`` and ``d_prev`` the (already smoothed) direction of the previous step ``p_{j-1} → p_j``:
  if ``angle(d, d_prev) > θ`` (strictly, i.e. ``d·d_prev < cos θ``) the step uses ``(d + d_prev)/‖d + d_prev‖``,
  else ``d``. The first step (``j = 0``) has no previous direction and uses ``d`` as is. If ``d + d_prev`` is
  (numerically) zero — exactly opposite directions — ``d_prev`` is kept. A zero orienter output normalises to
  zero; after the first step it is replaced by ``d_prev`` whatever θ (for θ < 90° the rule does so anyway:
  its dot product 0 < cos θ; for θ ≥ 90° it would keep the zero and take a step of length 0).
* A non-finite (NaN/inf) orienter direction stops that fiber where it is (the tip stays ``p_j``); the fiber
  is flagged in ``meta["stopped_nonfinite"]`` (n,) bool and counted in ``meta["num_stopped_nonfinite"]``.
* Every step therefore has length exactly ``s̄`` (unless the orienter returns zero on the first step).
* Beyond the paper, optional: ``constrain(tips (m, 3), candidates (m, 3)) -> (m, 3)`` moves each candidate
  next point ``p_j + s̄·d`` to an allowed one (:class:`~ems_lightning.geometry.skin.AboveSkin` lifts points
  that would end under the skin). The step then follows the moved point, re-normalised to length ``s̄``;
  this is done twice per step (re-normalising can undo part of a lift on a curved surface), and the final
  direction is the ``d_prev`` of the next step. ``None`` (the default) is the paper's algorithm.
* The loop is capped at ``max_steps`` steps (and at the ender's ``max_steps`` attribute, if set): a fiber still
  growing after the cap keeps ``max_steps + 1`` points and is not asked again.

Orienter contract: ``orienter(points (m, 3)) -> directions (m, 3)`` (registry ``orienters``), unit vectors
(re-normalised here); :func:`grow` calls it once per step on the ``m`` active tips only. Ender contract: see
:mod:`ems_lightning.strategies.enders`. Growing runs under :func:`torch.no_grad`; points keep the dtype
(float32/float64) and device of ``roots``.
"""

from __future__ import annotations

import math
import numbers
from collections.abc import Callable
from typing import Any

import torch

from .errors import ConfigError
from .geometry.fibers import STEP_LENGTH, PaddedFibers
from .utils.checks import config_float, config_int, config_mapping

__all__ = ["checked_growth_settings", "grow", "grow_reference", "skin_clearance_setting", "synthesis_settings"]

Orienter = Callable[[torch.Tensor], torch.Tensor]
Constraint = Callable[[torch.Tensor, torch.Tensor], torch.Tensor]


class ContractError(ValueError):
    """A strategy broke its calling contract during the growth: an orienter's directions, an ender's
    decisions or a constraint's points of the wrong shape or type. ``stage`` is ``"orienter"``, ``"ender"``
    or ``"constrain"``; the pipeline names the configured strategy (``pipeline/<stage>=<name>``)."""

    def __init__(self, stage: str, message: str) -> None:
        super().__init__(message)
        self.stage = stage


_EPS = 1e-12


def synthesis_settings(node: Any, key: str = "synthesis") -> dict:
    """The ``synthesis`` config node (``step_length``, ``theta_deg``, ``max_steps``) as :func:`grow` kwargs.

    Missing entries take :func:`grow`'s defaults. Validated here, so a task's validator can refuse a bad
    value before any work.

    Raises:
        ConfigError: naming the key, e.g. ``"synthesis.theta_deg must be in [0, 180], got 'abc'"``.
    """
    node = config_mapping(node, key)
    names = ("step_length", "theta_deg", "max_steps")
    unknown = sorted(set(node) - {*names, "skin_clearance"})
    if unknown:
        raise ConfigError(f"{key}: unknown setting {unknown[0]!r} (has {', '.join(names)}, skin_clearance)")
    values = checked_growth_settings(node.get("step_length", STEP_LENGTH), node.get("theta_deg", 30.0),
                               node.get("max_steps", 64), prefix=f"{key}.")
    skin_clearance_setting(node, key)
    return dict(zip(names, values, strict=True))


def skin_clearance_setting(node: Any, key: str = "synthesis") -> float | None:
    """``<key>.skin_clearance``: the height above the skin below which the full pipeline lifts a grown point
    (:class:`~ems_lightning.geometry.skin.AboveSkin`, world units), or None (missing or null) for the
    paper's growing, which may enter the head.

    Raises:
        ConfigError: not null and not a finite number >= 0.
    """
    value = dict(node or {}).get("skin_clearance")
    return None if value is None else config_float(value, f"{key}.skin_clearance", minimum=0.0)


def checked_growth_settings(
    step_length: Any, theta_deg: Any, max_steps: Any, prefix: str = ""
) -> tuple[float, float, int]:
    """The one check of the growing settings (:func:`grow`'s arguments, :func:`synthesis_settings` and
    FiberEnder's training step and θ).

    ``prefix`` names their config node in the messages (``"synthesis."``).

    Raises:
        ConfigError: ``"<prefix>step_length must be a finite number > 0"``, ``"<prefix>theta_deg must be in
            [0, 180]"`` or ``"<prefix>max_steps must be an integer >= 0"``, each with the value.
    """
    step_length = config_float(step_length, f"{prefix}step_length", positive=True)
    if isinstance(theta_deg, bool) or not (isinstance(theta_deg, numbers.Real) and 0.0 <= theta_deg <= 180.0):
        raise ConfigError(f"{prefix}theta_deg must be in [0, 180], got {theta_deg!r}")
    return step_length, float(theta_deg), config_int(max_steps, f"{prefix}max_steps", minimum=0)


def _check_args(roots: Any, step_length: float, theta_deg: float, max_steps: int) -> torch.Tensor:
    r = roots if isinstance(roots, torch.Tensor) else torch.as_tensor(roots)
    if r.ndim == 1 and r.numel() == 0:
        r = r.reshape(0, 3)
    if r.ndim != 2 or r.shape[1] != 3:
        raise ValueError(f"roots must have shape (n, 3), got {tuple(r.shape)}")
    if not r.dtype.is_floating_point:
        r = r.to(torch.get_default_dtype())
    checked_growth_settings(step_length, theta_deg, max_steps)
    return r.detach()


def _start(roots, ender, step_length, theta_deg, max_steps, context) -> tuple[torch.Tensor, int, float]:
    """Shared preamble of both growers: validated roots, ``ender.start``, the step cap and ``cos θ``."""
    roots = _check_args(roots, step_length, theta_deg, max_steps)
    ender.start(roots, {} if context is None else context)
    return roots, _cap(ender, max_steps), math.cos(math.radians(theta_deg))


def _cap(ender: Any, max_steps: int) -> int:
    bound = getattr(ender, "max_steps", None)
    return max_steps if bound is None else max(0, min(max_steps, int(bound)))


def _unit(d: torch.Tensor) -> torch.Tensor:
    """Row-normalise ``(m, 3)``; zero rows stay zero."""
    return d / d.norm(dim=-1, keepdim=True).clamp_min(_EPS)


def _smooth(d: torch.Tensor, prev: torch.Tensor, cos_theta: float) -> torch.Tensor:
    """The θ rule on ``(m, 3)`` unit rows: ``normalize(d + prev)`` where ``d·prev < cos θ``, else ``d``;
    a zero row ``d`` (the orienter's zero) becomes ``prev`` at every θ."""
    mean = d + prev
    norm = mean.norm(dim=-1, keepdim=True)
    mean = torch.where(norm > _EPS, mean / norm.clamp_min(_EPS), prev)
    turn = ((d * prev).sum(-1, keepdim=True) < cos_theta) | (d.norm(dim=-1, keepdim=True) <= _EPS)
    return torch.where(turn, mean, d)


def _orient(orienter: Orienter, points: torch.Tensor) -> torch.Tensor:
    d = orienter(points)
    if not isinstance(d, torch.Tensor) or d.shape != points.shape:
        got = tuple(d.shape) if isinstance(d, torch.Tensor) else type(d).__name__
        raise ContractError("orienter", f"the orienter's field must return a tensor of directions of shape "
                            f"{tuple(points.shape)}, got {got}")
    return _unit(d.to(device=points.device, dtype=points.dtype))


def _constrained(constrain: Constraint | None, p: torch.Tensor, d: torch.Tensor, step_length: float) -> torch.Tensor:
    """The step direction ``(m, 3)`` after ``constrain`` moved the candidates ``p + s̄·d``; ``d`` when None."""
    if constrain is None:
        return d
    for _ in range(2):  # a second pass catches what re-normalising the first lift to s̄ put back under
        moved = constrain(p, p + step_length * d)
        if not isinstance(moved, torch.Tensor) or moved.shape != p.shape:
            got = tuple(moved.shape) if isinstance(moved, torch.Tensor) else type(moved).__name__
            raise ContractError("constrain", f"constrain must return points of shape {tuple(p.shape)}, got {got}")
        d = _unit(moved.to(device=p.device, dtype=p.dtype) - p)
    return d


def _ask(ender: Any, tips: torch.Tensor, dirs: torch.Tensor, step: int, active: torch.Tensor) -> torch.Tensor:
    stop = ender.should_stop(tips, dirs, step, active)
    try:
        stop = torch.as_tensor(stop, device=active.device)
    except (TypeError, ValueError, RuntimeError):
        stop = None
    if stop is None or stop.shape != active.shape or stop.dtype != torch.bool:
        got = "an object torch cannot read" if stop is None else f"{stop.dtype} {tuple(stop.shape)}"
        raise ContractError("ender", f"{type(ender).__name__}.should_stop must return a ({len(active)},) bool tensor, "
                            f"got {got}")
    return stop


def _empty(roots: torch.Tensor) -> PaddedFibers:
    return _result(roots.new_zeros(0, 1, 3), torch.zeros(0, dtype=torch.long, device=roots.device),
                   torch.zeros(0, dtype=torch.bool, device=roots.device))


@torch.no_grad()
def grow(
    roots: torch.Tensor,
    orienter: Orienter,
    ender: Any,
    step_length: float = STEP_LENGTH,
    theta_deg: float = 30.0,
    max_steps: int = 64,
    context: dict[str, Any] | None = None,
    constrain: Constraint | None = None,
) -> PaddedFibers:
    """Grow all fibers at once (batched over the active fibers; no Python loop over fibers).

    Per step ``j = 0, 1, …`` (see the module docstring for the exact reading of the paper's table):
    ``stop = ender.should_stop(tips, last_dirs, j, active)``; stopped fibers become inactive; the remaining
    ``m`` tips are gathered, ``d = normalize(orienter(tips))`` (one call on ``(m, 3)``), the θ rule is applied
    against each fiber's previous step direction (from ``j = 1`` on), and ``p_{j+1} = p_j + s̄·d`` is scattered
    back. The loop ends when no fiber is active or after ``min(max_steps, ender.max_steps)`` steps.

    Args:
        roots: ``(n, 3)`` root points (float32/float64, any device; ``n = 0`` allowed).
        orienter: ``orienter(points (m, 3)) -> (m, 3)`` growing directions (normalised here).
        ender: an :class:`~ems_lightning.strategies.enders.Ender` (``start`` is called once here).
        step_length: fixed step ``s̄`` (world units, face width 2); default 0.014.
        theta_deg: smoothing threshold ``θ`` in degrees (default 30; 180 disables smoothing).
        max_steps: hard cap on the steps per fiber (``≥ 0``).
        context: passed to ``ender.start`` (e.g. ``{"gt_steps": (n,)}``, camera, head, image); default ``{}``.
        constrain: optional ``(tips, candidates) -> allowed next points``, all ``(m, 3)`` (see the module
            docstring); None grows the paper's way.

    Returns:
        :class:`PaddedFibers` with ``points (n, T, 3)`` (dtype/device of ``roots``; ``T = max(counts)``, ``T = 1``
        for ``n = 0``; padding is zero) and ``counts (n,)`` long — points per fiber, root included (``≥ 1``).

    Raises:
        ValueError: ``roots`` not ``(n, 3)``; the orienter or the ender returned a wrong shape.
        ConfigError: a bad ``step_length``, ``theta_deg`` or ``max_steps``.
    """
    roots, cap, cos_theta = _start(roots, ender, step_length, theta_deg, max_steps, context)
    n = roots.shape[0]
    if n == 0:
        return _empty(roots)
    dev = roots.device
    buf = roots.new_zeros(n, cap + 1, 3)
    buf[:, 0] = roots
    counts = torch.ones(n, dtype=torch.long, device=dev)
    tips = roots.clone()
    dirs = torch.zeros_like(roots)
    active = torch.ones(n, dtype=torch.bool, device=dev)
    nonfinite = torch.zeros(n, dtype=torch.bool, device=dev)
    for step in range(cap):
        active = active & ~_ask(ender, tips, dirs, step, active)
        idx = active.nonzero(as_tuple=True)[0]
        if idx.numel() == 0:
            break
        p = tips[idx]
        d = _orient(orienter, p)
        finite = torch.isfinite(d).all(-1)
        if not bool(finite.all()):  # a non-finite direction stops that fiber (counted in meta)
            nonfinite[idx[~finite]] = True
            active[idx[~finite]] = False
            idx, p, d = idx[finite], p[finite], d[finite]
            if idx.numel() == 0:
                break
        if step > 0:
            d = _smooth(d, dirs[idx], cos_theta)
        d = _constrained(constrain, p, d, step_length)
        new = p + step_length * d
        tips[idx] = new
        dirs[idx] = d
        buf[idx, step + 1] = new  # every active fiber has exactly step + 1 points
        counts[idx] += 1
    t = int(counts.max())
    return _result(buf[:, :t].contiguous(), counts, nonfinite)


def _result(points: torch.Tensor, counts: torch.Tensor, nonfinite: torch.Tensor) -> PaddedFibers:
    meta = {"stopped_nonfinite": nonfinite, "num_stopped_nonfinite": int(nonfinite.sum())}
    return PaddedFibers(points, counts, meta)


@torch.no_grad()
def grow_reference(
    roots: torch.Tensor,
    orienter: Orienter,
    ender: Any,
    step_length: float = STEP_LENGTH,
    theta_deg: float = 30.0,
    max_steps: int = 64,
    context: dict[str, Any] | None = None,
    constrain: Constraint | None = None,
) -> PaddedFibers:
    """The paper's table, literally: a Python loop over fibers, and for each a loop over steps.

    For testing and benchmarking :func:`grow` (same arguments, same result). Per fiber ``i`` and step ``j``:
    ``d = normalize(orienter(p_j[None]))`` (then the θ rule for ``j ≥ 1``), ``l = ender.should_stop(...)`` with
    only fiber ``i`` active (``(n, 3)`` tips/directions of which row ``i`` is fiber ``i``'s), break if it
    stops, else append ``p_j + s̄·d``. ``ender.start`` is called once for all fibers; ``step`` restarts at 0
    for every fiber, which the ender contract (decisions depend on a fiber's own history) allows.
    """
    roots, cap, cos_theta = _start(roots, ender, step_length, theta_deg, max_steps, context)
    n = roots.shape[0]
    if n == 0:
        return _empty(roots)
    dev = roots.device
    tips = roots.clone()
    dirs = torch.zeros_like(roots)
    fibers: list[list[torch.Tensor]] = []
    nonfinite = torch.zeros(n, dtype=torch.bool, device=dev)
    for i in range(n):  # for i = 0 : n do
        fiber = [roots[i]]  # build the empty point list S_i;  p_{i,0} = r_i;  S_i = {S_i, p_{i,0}}
        only_i = torch.zeros(n, dtype=torch.bool, device=dev)
        only_i[i] = True
        prev = None
        for j in range(cap):  # while j = 0 : ∞ do  (capped)
            p = fiber[-1]
            d = _orient(orienter, p[None])  # d_{i,j} = D(p_{i,j})
            if not bool(torch.isfinite(d).all()):  # a fiber the ender keeps, stopped by a non-finite direction
                nonfinite[i] = not bool(_ask(ender, tips, dirs, j, only_i)[i])
                break
            if prev is not None:
                d = _smooth(d, prev[None], cos_theta)
            d = _constrained(constrain, p[None], d, step_length)[0]
            stop = _ask(ender, tips, dirs, j, only_i)[i]  # l_{i,j} = L(S_i)
            if bool(stop):  # if l_{i,j} = 0: break
                break
            nxt = p + step_length * d  # p_{i,j+1} = p_{i,j} + s̄ d_{i,j}
            fiber.append(nxt)  # S_i = {S_i, p_{i,j+1}}
            tips[i] = nxt
            dirs[i] = d
            prev = d
        fibers.append(fiber)
    counts = torch.tensor([len(f) for f in fibers], dtype=torch.long, device=dev)
    out = roots.new_zeros(n, int(counts.max()), 3)
    for i, fiber in enumerate(fibers):
        out[i, : len(fiber)] = torch.stack(fiber)
    return _result(out, counts, nonfinite)
