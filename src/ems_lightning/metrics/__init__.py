"""Evaluation metrics.

Root localisation (paper §6.2): NDE and DCD in :mod:`ems_lightning.metrics.nde_dcd`. The package
re-exports its functions, so ``ems_lightning.metrics.nde_dcd`` is the *function*; the module is
``importlib.import_module("ems_lightning.metrics.nde_dcd")``.
"""

from .nde_dcd import DEFAULT_RADII, directed_nde_dcd, nde_dcd, neighbour_density, root_metrics

__all__ = ["DEFAULT_RADII", "directed_nde_dcd", "nde_dcd", "neighbour_density", "root_metrics"]
