"""Rule-based enders (registry ``enders``): the paper's length baselines (EMS §6.3) and an image-mask rule.

See :mod:`ems_lightning.strategies.enders` for the calling contract. Context keys read here (the evaluate task
passes ``{"orientation": (3, H, W) [mask, cos 2θ, sin 2θ], "camera": Camera, "head": Head,
"gt_fibers": (N, T, 3) or None, "gt_steps": (N,) or None}``):

=========== ======================================================================================================
name        stops a fiber when
=========== ======================================================================================================
mean_length ``step >= level`` for every fiber — the paper's "End with mean length (Baseline)": ``level`` is the
            mean ground-truth fiber length of the training split in steps of ``s̄`` (0.0714 → level 5 in the
            paper), set by :meth:`MeanLengthEnder.fit` unless given
mesh_cut    its next point would leave the eyebrow mesh — the paper's "Cut by ground-truth mesh": the Zhu–Bridson
            surface of ``context["gt_fibers"]`` (``mesh: gt``) or a watertight mesh file
mask_exit   the projection of its tip falls outside the view's eyebrow mask ``context["orientation"][0]``
=========== ======================================================================================================

All three decide from the current tip, the last step's direction and ``step`` only, computed for the active fibers
at once (so :func:`~ems_lightning.synthesis.grow` and :func:`~ems_lightning.synthesis.grow_reference` agree), and
never stop a fiber at ``step = 0``: every fiber gets at least one step (length level ≥ 1, like every ground-truth
label). ``mesh_cut`` and ``mask_exit`` cap the growth at ``max_steps`` (default 64).
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np
import torch

from ..errors import ConfigError
from ..geometry.brow_mesh import (
    DEFAULT_GRID_SPACING,
    DEFAULT_KERNEL_RADIUS,
    DEFAULT_PARTICLE_RADIUS,
    ParticleField,
    fibers_to_particles,
)
from ..geometry.camera import project
from ..geometry.fibers import STEP_LENGTH, fiber_lengths
from ..registry import ENDERS
from .enders import Ender

__all__ = ["MaskExitEnder", "MeanLengthEnder", "MeshCutEnder", "mean_length_level"]

NO_LEVEL = "mean_length: pipeline.ender.params.level is null and fit() was not called on a training split"


def _check_int(value: Any, key: str, minimum: int) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < minimum:
        raise ConfigError(f"{key} must be an integer >= {minimum}, got {value!r}")
    return int(value)


def _check_positive(value: Any, key: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float, np.floating, np.integer)) or not (
        math.isfinite(float(value)) and float(value) > 0
    ):
        raise ConfigError(f"{key} must be a positive finite number, got {value!r}")
    return float(value)


def _no_stop(active: torch.Tensor) -> torch.Tensor:
    return torch.zeros(active.shape, dtype=torch.bool, device=active.device)


# -------------------------------------------------------------------------------------- mean length
def mean_length_level(fibers: list[np.ndarray], step_length: float = STEP_LENGTH) -> tuple[int, float]:
    """``(level, mean_length)``: the pooled mean length of ``(N, T, 3)`` fiber arrays and its level.

    ``level = max(1, floor(mean / s̄ + 1/2))`` (round half up); the paper's 0.0714 gives 5.
    """
    total, count = 0.0, 0
    for f in fibers:
        f = np.asarray(f, dtype=np.float64)
        if f.size == 0:
            continue
        total += float(fiber_lengths(f).sum())
        count += len(f)
    if count == 0:
        raise ConfigError("mean_length: the training split has no fibers to average (set pipeline.ender.params.level)")
    mean = total / count
    return max(1, int(math.floor(mean / step_length + 0.5))), mean


@ENDERS.register("mean_length")
class MeanLengthEnder(Ender):
    """Every fiber stops after ``level`` steps (``level + 1`` points, length ``level·s̄``).

    Args:
        level: the length level (integer ≥ 1); ``None`` (default) to take it from :meth:`fit`: the mean
            ground-truth fiber length of the training split divided by ``step_length``, rounded half up.
            Config key ``pipeline.ender.params.level``.
        step_length: ``s̄`` used by :meth:`fit` (> 0; default 0.014; configs pass ``synthesis.step_length``).

    Attributes:
        mean_length: the fitted mean length (world units), ``None`` before :meth:`fit` or when ``level`` is given.

    Raises:
        ConfigError: a bad ``level``/``step_length``; :meth:`start` before :meth:`fit` with ``level = None``.
    """

    def __init__(self, level: int | None = None, step_length: float = STEP_LENGTH) -> None:
        self.level = None if level is None else _check_int(level, "pipeline.ender.params.level", 1)
        self.step_length = _check_positive(step_length, "pipeline.ender.params.step_length")
        self.mean_length: float | None = None
        self.max_steps = self.level

    @property
    def needs_fit(self) -> bool:
        """True until ``level`` is known (given, or set by :meth:`fit`)."""
        return self.level is None

    def fit(self, train_views) -> None:
        """Set ``level`` from every model of a training split (``train_views.models``, ``model_fibers(m)``).

        A no-op when ``level`` was given.
        """
        if self.level is not None:
            return
        fibers = [train_views.model_fibers(m) for m in train_views.models]
        self.level, self.mean_length = mean_length_level(fibers, self.step_length)
        self.max_steps = self.level

    def start(self, roots: torch.Tensor, context: dict[str, Any]) -> None:
        if self.level is None:
            raise ConfigError(NO_LEVEL)
        self.max_steps = self.level

    def should_stop(
        self, points: torch.Tensor, directions: torch.Tensor, step: int, active: torch.Tensor
    ) -> torch.Tensor:
        if self.level is None:
            raise ConfigError(NO_LEVEL)
        return torch.full(active.shape, step >= self.level, dtype=torch.bool, device=active.device)


# ---------------------------------------------------------------------------------------- mesh cut
def _gt_fibers(value: Any) -> tuple[Any, Any]:
    if value is None:
        raise ConfigError("pipeline/ender=mesh_cut with mesh=gt needs the view's ground-truth fibers "
                          "(context['gt_fibers']), and none were given: set pipeline.ender.params.mesh=PATH "
                          "(a watertight mesh) or choose an ender that runs from the image (e.g. rnn)")
    if hasattr(value, "points") and hasattr(value, "counts"):
        return value.points, value.counts
    return value, None


@ENDERS.register("mesh_cut")
class MeshCutEnder(Ender):
    """Stop a fiber when its next point would leave the eyebrow mesh (the paper's "cut by ground-truth mesh").

    At ``step = j ≥ 1``, with tip ``p_j`` and ``d_j`` the unit direction of the step that led to it, the next point
    is predicted as ``q = p_j + s̄·d_j`` (the last step's direction as the lookahead: the orienter's next
    direction is not known to an ender; the θ-smoothing keeps consecutive directions close) and the fiber stops
    at ``p_j`` if ``q`` is outside. At ``step = 0`` no fiber stops (there is no direction yet, and a root sits on
    the mesh boundary, where "inside" is a matter of one voxel). So a fiber's tip stays inside the mesh unless
    the actual step turned away from the lookahead.

    With ``remove_outside_roots`` (the scalp-hair convention, where strands outside the hair volume are cut away
    entirely) a fiber whose root itself is outside the mesh stops at ``step = 0`` and
    :class:`~ems_lightning.pipeline.EyebrowPipeline` removes it (``drop_at_root``): dense pre-sampled roots keep
    only those under the eyebrow.

    Inside test:

    * ``mesh = "gt"`` (default): the Zhu–Bridson implicit function ``φ`` of ``context["gt_fibers"]``
      (:mod:`ems_lightning.geometry.brow_mesh`, same particles and parameters as :func:`brow_mesh` and the IoU)
      evaluated exactly at ``q`` (KD-tree over the particles, no grid): inside iff ``φ(q) < 0``. This is the
      marching-cubes mesh of that function without its grid discretisation.
    * otherwise ``mesh`` is the path of a watertight mesh file (any format :func:`trimesh.load` reads), the same
      mesh for every eyebrow grown with this ender; inside iff :meth:`trimesh.Trimesh.contains`.

    Args:
        mesh: ``"gt"`` or a mesh file path (config key ``pipeline.ender.params.mesh``).
        grid_spacing: sets the default particle spacing ``grid_spacing / 2`` (as in :func:`brow_mesh`).
        kernel_radius: Zhu–Bridson kernel support ``R``.
        particle_radius: particle radius ``r``.
        step_length: ``s̄`` of the lookahead (default 0.014; configs pass ``synthesis.step_length``).
        max_steps: cap on the steps of any fiber (integer ≥ 1).
        remove_outside_roots: remove the fibers whose root is outside the mesh (see above).

    Raises:
        ConfigError: bad parameters; a mesh file that is missing, unreadable, empty or not watertight.
        ValueError: (in :meth:`start`) ``mesh = "gt"`` without ``context["gt_fibers"]``.
    """

    def __init__(
        self,
        mesh: str = "gt",
        grid_spacing: float = DEFAULT_GRID_SPACING,
        kernel_radius: float = DEFAULT_KERNEL_RADIUS,
        particle_radius: float = DEFAULT_PARTICLE_RADIUS,
        step_length: float = STEP_LENGTH,
        max_steps: int = 64,
        remove_outside_roots: bool = False,
    ) -> None:
        if not isinstance(mesh, (str, Path)) or not str(mesh):
            raise ConfigError(f"pipeline.ender.params.mesh must be 'gt' or a mesh file path, got {mesh!r}")
        self.mesh = str(mesh)
        self.grid_spacing = _check_positive(grid_spacing, "pipeline.ender.params.grid_spacing")
        self.kernel_radius = _check_positive(kernel_radius, "pipeline.ender.params.kernel_radius")
        self.particle_radius = _check_positive(particle_radius, "pipeline.ender.params.particle_radius")
        self.step_length = _check_positive(step_length, "pipeline.ender.params.step_length")
        self.max_steps = _check_int(max_steps, "pipeline.ender.params.max_steps", 1)
        if not isinstance(remove_outside_roots, bool):
            raise ConfigError(
                f"pipeline.ender.params.remove_outside_roots must be true or false, got {remove_outside_roots!r}"
            )
        self.drop_at_root = remove_outside_roots
        self._field: ParticleField | None = None
        self._trimesh = None if self.mesh == "gt" else self._load(self.mesh)

    @property
    def needs_ground_truth(self) -> bool:
        """``mesh=gt`` builds the cut mesh from the view's ground-truth fibers: evaluation only."""
        return self.mesh == "gt"

    @staticmethod
    def _load(path: str):
        import trimesh

        if not Path(path).is_file():
            raise ConfigError(f"pipeline.ender.params.mesh: no mesh file {path!r} (or use 'gt')")
        try:
            mesh = trimesh.load(path, force="mesh")
        except Exception as exc:  # any loader failure means a bad file
            raise ConfigError(f"pipeline.ender.params.mesh: cannot read {path!r}: {exc}") from None
        if len(mesh.faces) == 0:
            raise ConfigError(f"pipeline.ender.params.mesh: {path!r} has no faces")
        if not mesh.is_watertight:
            raise ConfigError(
                f"pipeline.ender.params.mesh: {path!r} is not watertight (inside tests need a closed mesh)"
            )
        return mesh

    def start(self, roots: torch.Tensor, context: dict[str, Any]) -> None:
        if self._trimesh is None:
            fibers, counts = _gt_fibers(context.get("gt_fibers"))
            particles = fibers_to_particles(fibers, self.grid_spacing / 2, counts)
            self._field = ParticleField(particles, self.particle_radius, self.kernel_radius)

    def inside(self, points: np.ndarray) -> np.ndarray:
        """``(m,)`` bool: which ``points (m, 3)`` are inside the mesh."""
        if self._trimesh is not None:
            return np.asarray(self._trimesh.contains(points), dtype=bool) if len(points) else np.zeros(0, bool)
        if self._field is None:
            raise RuntimeError("MeshCutEnder.should_stop called before start()")
        return self._field.inside(points)

    def should_stop(
        self, points: torch.Tensor, directions: torch.Tensor, step: int, active: torch.Tensor
    ) -> torch.Tensor:
        stop = _no_stop(active)
        if step == 0 and not self.drop_at_root:
            return stop
        idx = active.nonzero(as_tuple=True)[0]
        if idx.numel() == 0:
            return stop
        if step == 0:
            stop[idx] = torch.from_numpy(~self.inside(points[idx].detach().cpu().double().numpy())).to(active.device)
            return stop
        p = points[idx].detach().cpu().to(torch.float64)
        d = directions[idx].detach().cpu().to(torch.float64)
        ahead = (p + self.step_length * d).numpy()
        out = torch.from_numpy(~self.inside(ahead)).to(active.device)
        stop[idx] = out
        return stop


# --------------------------------------------------------------------------------------- mask exit
@ENDERS.register("mask_exit")
class MaskExitEnder(Ender):
    """Stop a fiber when its tip projects outside the view's eyebrow mask (rule-based; no training).

    At ``step = j ≥ 1`` the tip ``p_j`` is projected with ``context["camera"]`` and the mask
    ``context["orientation"][0]`` is read at the nearest pixel (pixel centres on integers:
    ``(row, col) = (round(v), round(u))``). The fiber stops at ``p_j`` (keeping it) when ``mask ≤ threshold`` there,
    when the pixel is outside the image, or when the tip is not in front of the camera (depth ≤ 0). At
    ``step = 0`` no fiber stops: a root can be hidden under other fibers or skin-coloured in the mask.

    Args:
        max_steps: cap on the steps of any fiber (integer ≥ 1; default 64).
        threshold: mask values ``> threshold`` are inside (default 0.5).

    Raises:
        ConfigError: bad parameters.
        ValueError: (in :meth:`start`) no ``context["orientation"]`` ``(C ≥ 1, H, W)`` or ``context["camera"]``.
    """

    def __init__(self, max_steps: int = 64, threshold: float = 0.5) -> None:
        self.max_steps = _check_int(max_steps, "pipeline.ender.params.max_steps", 1)
        if isinstance(threshold, bool) or not isinstance(threshold, (int, float)) or not math.isfinite(threshold):
            raise ConfigError(f"pipeline.ender.params.threshold must be a finite number, got {threshold!r}")
        self.threshold = float(threshold)
        self._inside: torch.Tensor | None = None
        self._P: torch.Tensor | None = None

    def start(self, roots: torch.Tensor, context: dict[str, Any]) -> None:
        orientation, camera = context.get("orientation"), context.get("camera")
        if orientation is None or camera is None:
            raise ValueError("mask_exit needs context['orientation'] (3, H, W) and context['camera']")
        o = torch.as_tensor(orientation)
        if o.ndim != 3 or o.shape[0] < 1:
            raise ValueError(f"context['orientation'] must be (3, H, W), got {tuple(o.shape)}")
        P = getattr(camera, "P", camera)
        self._P = torch.as_tensor(np.asarray(P, dtype=np.float64))
        if self._P.shape != (3, 4):
            raise ValueError(f"context['camera'] must be a Camera (or a 3x4 P), got shape {tuple(self._P.shape)}")
        self._inside = (o[0].detach().cpu() > self.threshold).contiguous()

    def inside(self, points: torch.Tensor) -> torch.Tensor:
        """``(m,)`` bool (CPU): which tips ``points (m, 3)`` project into the mask (see the class docstring)."""
        if self._inside is None or self._P is None:
            raise RuntimeError("MaskExitEnder.should_stop called before start()")
        h, w = self._inside.shape
        uv, depth = project(points.detach().cpu().to(torch.float64), self._P)
        ok = (depth > 0) & torch.isfinite(uv).all(-1)
        col = torch.round(uv[:, 0])
        row = torch.round(uv[:, 1])
        ok &= (col >= 0) & (col <= w - 1) & (row >= 0) & (row <= h - 1)
        r = torch.where(ok, row, torch.zeros_like(row)).long()
        c = torch.where(ok, col, torch.zeros_like(col)).long()
        return ok & self._inside[r, c]

    def should_stop(
        self, points: torch.Tensor, directions: torch.Tensor, step: int, active: torch.Tensor
    ) -> torch.Tensor:
        stop = _no_stop(active)
        if step == 0:
            return stop
        idx = active.nonzero(as_tuple=True)[0]
        if idx.numel() == 0:
            return stop
        stop[idx] = (~self.inside(points[idx])).to(active.device)
        return stop
