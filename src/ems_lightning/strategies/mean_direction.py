"""The constant mean-direction orienter: a baseline with no image and no position evidence.

``D(p) = normalize((sign(p_x)·m_x, m_y, m_z))``: one direction ``m`` for the whole dataset, mirrored
across the face's midplane ``x = 0`` (the two brows are mirror images, so a single unmirrored mean
would cancel its lateral component). ``m`` is the normalised mean, over every segment of every
ground-truth fiber of the training split, of the segment's unit direction with its x component
multiplied by the sign of its start point's x (``sign(0) = +1``). Frame: x toward the face's left
(+x lateral on the x > 0 brow), y up, z out of the face (see :mod:`ems_lightning.geometry`).

Give ``direction`` to skip fitting; otherwise the ``evaluate`` task calls :meth:`fit` with the
training split before the first :meth:`bind`.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import torch

from ..errors import ConfigError
from ..registry import ORIENTERS


def mirrored_mean_direction(fibers: Sequence[np.ndarray]) -> np.ndarray:
    """Unit ``(3,)`` mean of the lateral-mirrored segment directions of ``(N, T, 3)`` fiber arrays."""
    total = np.zeros(3)
    for f in fibers:
        f = np.asarray(f, dtype=np.float64)
        seg = f[:, 1:] - f[:, :-1]
        length = np.linalg.norm(seg, axis=-1, keepdims=True)
        unit = np.divide(seg, length, out=np.zeros_like(seg), where=length > 0)
        unit[..., 0] *= np.where(f[:, :-1, 0] >= 0, 1.0, -1.0)
        total += unit.reshape(-1, 3).sum(0)
    norm = np.linalg.norm(total)
    if norm == 0:
        raise ConfigError("mean_direction: the training fibers have no segments to average")
    return total / norm


@ORIENTERS.register("mean_direction")
class MeanDirectionOrienter:
    """A constant, midplane-mirrored direction (see the module docstring)."""

    def __init__(self, direction: Sequence[float] | None = None) -> None:
        self.direction = None
        if direction is not None:
            d = np.asarray(direction, dtype=np.float64).reshape(-1)
            if d.shape != (3,) or not np.isfinite(d).all() or np.linalg.norm(d) == 0:
                raise ConfigError(
                    f"pipeline.orienter.params.direction must be 3 finite numbers, not all 0, got {direction!r}"
                )
            self.direction = d / np.linalg.norm(d)

    @property
    def needs_fit(self) -> bool:
        """True until ``direction`` is known (given, or set by :meth:`fit`)."""
        return self.direction is None

    def fit(self, train_views) -> None:
        """Set ``m`` from every model of a training :class:`~ems_lightning.data.dataset.EyebrowViews`."""
        if self.direction is not None:
            return
        self.direction = mirrored_mean_direction([train_views.model_fibers(m) for m in train_views.models])

    def bind(self, view=None):
        if self.direction is None:
            raise ConfigError("mean_direction needs pipeline.orienter.params.direction or fit() on the training split")
        m = torch.as_tensor(self.direction, dtype=torch.float32)

        def field(points: torch.Tensor) -> torch.Tensor:
            d = m.to(points.device).expand(points.shape[0], 3).clone()
            d[:, 0] = d[:, 0] * torch.where(points[:, 0] >= 0, 1.0, -1.0).to(d)
            return d

        return field
