"""Evaluation metrics. Root localisation: :mod:`ems_lightning.metrics.root_metrics` (NDE, DCD).

Note: the function :func:`root_metrics` shadows the submodule of the same name as an attribute of this
package; reach the module itself with ``importlib.import_module("ems_lightning.metrics.root_metrics")``.
"""

from .root_metrics import DEFAULT_RADII, directed_nde_dcd, nde_dcd, neighbour_density, root_metrics

__all__ = ["DEFAULT_RADII", "directed_nde_dcd", "nde_dcd", "neighbour_density", "root_metrics"]
