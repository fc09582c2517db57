"""Evaluation metrics.

Root localisation (paper §6.2): NDE and DCD in :mod:`ems_lightning.metrics.nde_dcd`. The package
re-exports its functions, so ``ems_lightning.metrics.nde_dcd`` is the *function*; the module is
``importlib.import_module("ems_lightning.metrics.nde_dcd")``.

Orientation (§6.3): the mean L2 error :func:`orientation_l2` (and, not in the paper, the share of
backward directions :func:`reversed_fraction`) in :mod:`ems_lightning.metrics.orientation`.
Whole-eyebrow geometry (§6.2): FDO (:func:`fdo`, :func:`directed_fdo`) in :mod:`ems_lightning.metrics.fdo`
(likewise ``ems_lightning.metrics.fdo`` is the re-exported function, not the module); the volumetric IoU
:func:`eyebrow_iou` of Zhu–Bridson occupancies in :mod:`ems_lightning.metrics.iou`.
Fiber length (§6.2): the Mean Length Error :func:`mle` (world units; tables print ``100·mle``) with
:func:`length_errors` and :func:`steps_from_counts` in :mod:`ems_lightning.metrics.mle` (``ems_lightning.metrics.mle``
is the function, too).
"""

from .fdo import directed_fdo, fdo, fiber_directions
from .iou import eyebrow_iou
from .mle import length_errors, mle, steps_from_counts
from .nde_dcd import DEFAULT_RADII, directed_nde_dcd, nde_dcd, neighbour_density, root_metrics
from .orientation import orientation_l2, reversed_fraction

__all__ = [
    "DEFAULT_RADII",
    "directed_fdo",
    "directed_nde_dcd",
    "eyebrow_iou",
    "fdo",
    "fiber_directions",
    "length_errors",
    "mle",
    "nde_dcd",
    "neighbour_density",
    "orientation_l2",
    "reversed_fraction",
    "root_metrics",
    "steps_from_counts",
]
