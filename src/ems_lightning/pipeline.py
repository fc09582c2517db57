"""The EMS pipeline: roots R, orientation field D and ending L assembled from the registries.

``EyebrowPipeline(roots=..., orienter=..., ender=...)`` takes each stage as ``{"name": str,
"params": dict}`` (the ``pipeline/<stage>`` config groups), builds it from the ``roots``,
``orienters`` and ``enders`` registries, and grows one eyebrow per view with the paper's
algorithm (:func:`ems_lightning.synthesis.grow`)::

    pipe = EyebrowPipeline.from_config(cfg.pipeline, cfg.synthesis)
    eyebrow = pipe.reconstruct(orientation, camera, head)     # -> Eyebrow

Strategies with a ``fit`` method (baselines from training-split statistics, e.g. ``mean_length``)
are fitted with :meth:`fit` before the first view.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np
import torch
from omegaconf import OmegaConf

from .errors import ConfigError, EMSUserError
from .geometry.camera import Camera
from .geometry.fibers import STEP_LENGTH, PaddedFibers
from .geometry.head import Head
from .geometry.skin import AboveSkin
from .modules.checkpoints import check_stage_checkpoint
from .registry import ENDERS, ORIENTERS, ROOTS
from .strategies.orienters import OrientationView
from .strategies.roots import RootView, find_roots
from .synthesis import ContractError, grow, skin_clearance_setting, synthesis_settings
from .utils.checks import config_mapping


@dataclass
class Eyebrow:
    """One reconstructed eyebrow.

    Attributes:
        fibers: grown fibers, ``points (n, T, 3)`` root first (world units), ``counts (n,)``.
        roots_uv: ``(n, 2)`` 2D origin of each root in the view (pixels).
        info: per-eyebrow metadata: the stage names, the root strategy's info (count source),
            ``num_fibers``, ``num_roots_removed`` (fibers an ender with ``drop_at_root`` stopped at their
            root, e.g. ``mesh_cut`` with ``remove_outside_roots``: removed), ``num_stopped_nonfinite`` and
            ``seconds`` per stage.
        fiber_meta: per-fiber ``(n,)`` arrays: ``steps`` (length level), ``stopped_nonfinite``.
    """

    fibers: PaddedFibers
    roots_uv: np.ndarray
    info: dict = field(default_factory=dict)
    fiber_meta: dict = field(default_factory=dict)


STAGE_REGISTRIES = {"roots": ROOTS, "orienter": ORIENTERS, "ender": ENDERS}
"""The pipeline's stages (``pipeline/<key>`` config groups) and the registries they are built from."""


def _stage(spec, key: str = "stage") -> tuple[str, dict]:
    """``(name, params)`` of a stage's ``{"name", "params"}`` spec (``pipeline.<key>``).

    Raises:
        ConfigError: the spec or its params are not mappings (``pipeline.orienter=5``), or it has no name.
    """
    spec = config_mapping(spec, f"pipeline.{key}")
    if spec.get("name") is None:
        raise ConfigError(f"pipeline.{key} has no name (choose one with pipeline/{key}=<name>)")
    return str(spec["name"]), config_mapping(spec.get("params"), f"pipeline.{key}.params")


def build_stage(key: str, spec):
    """One stage (``key`` in :data:`STAGE_REGISTRIES`) from its ``{"name", "params"}`` spec.

    Raises:
        ConfigError: a parameter the strategy does not take or cannot convert, as one line naming the
            stage, e.g. ``"pipeline/roots=density: bad params under pipeline.roots.params
            (DensityRoots.__init__() got an unexpected keyword argument 'no_such')"``.
            The strategies' own :class:`~ems_lightning.errors.EMSUserError` messages pass unchanged.
    """
    name, params = _stage(spec, key)
    strategy = STAGE_REGISTRIES[key].get(name)
    try:
        return strategy(**params)
    except EMSUserError:
        raise
    except (TypeError, ValueError) as err:
        raise ConfigError(f"pipeline/{key}={name}: bad params under pipeline.{key}.params ({err})") from err


def check_stage_checkpoints(pipeline_cfg, keys=tuple(STAGE_REGISTRIES)) -> None:
    """Check the checkpoint of each stage in ``keys`` against the module types it accepts (before any work).

    Raises:
        DataError: see :func:`~ems_lightning.modules.checkpoints.check_stage_checkpoint`.
    """
    for key in keys:
        name, params = _stage(pipeline_cfg[key], key)
        label = f"pipeline/{key}={name}"
        if params.get("module_type"):  # e.g. pipeline/ender=rnn_nope: the rnn ender of a fiberender_nope
            label += f" (module_type {params['module_type']})"
        check_stage_checkpoint(STAGE_REGISTRIES[key].get(name), label, params)


_CONTRACTS = {"orienter": "ems_lightning.strategies.orienters: bind(view) returns a field, points (m, 3) -> "
                          "directions (m, 3)",
              "ender": "ems_lightning.strategies.enders.Ender"}


class EyebrowPipeline:
    """Roots + orienter + ender, each a registry name plus parameters (see the module docstring).

    Args:
        roots, orienter, ender: ``{"name": ..., "params": {...}}`` of each stage.
        step_length, theta_deg, max_steps: the synthesis (s̄ = 0.014, θ = 30°).
        skin_clearance: None grows the paper's way; a height (world units) keeps every grown point at least
            that far above the head's skin (:class:`~ems_lightning.geometry.skin.AboveSkin`, beyond the paper).
    """

    def __init__(
        self, roots, orienter, ender, step_length: float = STEP_LENGTH, theta_deg: float = 30.0, max_steps: int = 64,
        skin_clearance: float | None = None,
    ) -> None:
        self.skin_clearance = skin_clearance_setting({"skin_clearance": skin_clearance})  # before any stage is built
        specs = {"roots": roots, "orienter": orienter, "ender": ender}
        self.names = {key: _stage(spec, key)[0] for key, spec in specs.items()}
        self.roots, self.orienter, self.ender = (build_stage(key, spec) for key, spec in specs.items())
        for key, methods in (("orienter", ("bind",)), ("ender", ("start", "should_stop"))):
            lacking = [m for m in methods if not callable(getattr(getattr(self, key), m, None))]
            if lacking:
                raise ConfigError(f"pipeline/{key}={self.names[key]}: {type(getattr(self, key)).__name__} has no "
                                  f"{' or '.join(f'{m}()' for m in lacking)} (see {_CONTRACTS[key]})")
        self.synthesis = {"step_length": float(step_length), "theta_deg": float(theta_deg), "max_steps": int(max_steps)}

    @classmethod
    def from_config(cls, pipeline_cfg, synthesis_cfg=None) -> EyebrowPipeline:
        syn = OmegaConf.to_container(synthesis_cfg, resolve=True) if synthesis_cfg is not None else {}
        return cls(pipeline_cfg.roots, pipeline_cfg.orienter, pipeline_cfg.ender, **synthesis_settings(syn),
                   skin_clearance=skin_clearance_setting(syn))

    @property
    def needs_fit(self) -> bool:
        """Whether a stage still needs its ``fit`` (training-split statistics, e.g. ``mean_length`` without a
        ``level``): its ``needs_fit`` when it has one, else whether it has a ``fit`` at all."""
        return any(getattr(stage, "needs_fit", callable(getattr(stage, "fit", None)))
                   for stage in (self.roots, self.orienter, self.ender))

    @property
    def ground_truth_stages(self) -> list[str]:
        """The stages that read the view's ground truth (``needs_ground_truth``: the oracle orienter, the
        oracle root count, ``mesh_cut`` with ``mesh=gt``, ``lengths``), as ``pipeline/<key>=<name>``: they
        evaluate on a dataset and cannot run from a photo."""
        stages = {"roots": self.roots, "orienter": self.orienter, "ender": self.ender}
        return [f"pipeline/{key}={self.names[key]}" for key, stage in stages.items()
                if getattr(stage, "needs_ground_truth", False)]

    def fit(self, train_views) -> None:
        """Fit every stage that has a ``fit`` (training-split statistics) on ``train_views``."""
        for stage in (self.roots, self.orienter, self.ender):
            if callable(getattr(stage, "fit", None)):
                stage.fit(train_views)

    def reconstruct(self, orientation: torch.Tensor, camera: Camera, head: Head, gt_fibers=None) -> Eyebrow:
        """Grow the eyebrow of one view.

        Args:
            orientation: ``(3, H, W)`` [mask, cos 2θ, sin 2θ] map of the view.
            camera: its camera; head: the head the eyebrow grows on.
            gt_fibers: optional ``(N, T, 3)`` ground truth, only for oracle stages and ``gt`` counts.
        """
        seconds = {}
        start = time.perf_counter()
        gt_count = None if gt_fibers is None else len(gt_fibers)
        roots = find_roots(self.roots, RootView(orientation, camera, head, gt_count=gt_count), self.names["roots"])
        seconds["roots"] = time.perf_counter() - start
        start = time.perf_counter()
        field_ = self.orienter.bind(OrientationView(orientation, camera, head, gt_fibers=gt_fibers))
        if not callable(field_):
            raise ConfigError(f"pipeline/orienter={self.names['orienter']}: bind(view) returned a "
                              f"{type(field_).__name__}, not a field (see {_CONTRACTS['orienter']})")
        context = {"orientation": orientation, "camera": camera, "head": head, "gt_fibers": gt_fibers, "gt_steps": None}
        constrain = None if self.skin_clearance is None else AboveSkin(head, self.skin_clearance)
        try:
            fibers = grow(
                torch.as_tensor(roots.points, dtype=torch.float64), field_, self.ender, context=context,
                constrain=constrain, **self.synthesis,
            )
        except ContractError as err:  # a plugin's orienter or ender: name the configured strategy
            if err.stage not in self.names:
                raise
            raise ConfigError(f"pipeline/{err.stage}={self.names[err.stage]}: {err}") from None
        seconds["grow"] = time.perf_counter() - start
        nonfinite = fibers.meta.get("stopped_nonfinite", torch.zeros(len(fibers), dtype=torch.bool))
        uv = np.asarray(roots.uv)
        if getattr(self.ender, "drop_at_root", False):  # e.g. mesh_cut's remove_outside_roots
            keep = ~((fibers.counts == 1) & ~nonfinite)
            fibers = PaddedFibers(fibers.points[keep], fibers.counts[keep], {
                k: v[keep] if torch.is_tensor(v) and v.shape[:1] == keep.shape else v for k, v in fibers.meta.items()
            })
            nonfinite, uv = nonfinite[keep], uv[keep.numpy()]
        info = {
            **{f"{k}_strategy": v for k, v in self.names.items()},
            **roots.info,
            "num_fibers": len(fibers),
            "num_roots_removed": len(roots.points) - len(fibers),
            "num_stopped_nonfinite": int(nonfinite.sum()),
            "seconds": sum(seconds.values()),
            **{f"seconds_{k}": v for k, v in seconds.items()},
        }
        meta = {"steps": (fibers.counts - 1).numpy(), "stopped_nonfinite": nonfinite.numpy()}
        return Eyebrow(fibers, uv, info, meta)
