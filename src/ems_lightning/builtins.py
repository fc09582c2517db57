"""Importing this module registers every built-in registry entry."""

from .data import (
    gabor,  # noqa: F401  orientation_filters: gabor
    generate,  # noqa: F401  datasets: synth
)
from .modules import rootfinder  # noqa: F401  modules: rootfinder
from .strategies import (
    enders,  # noqa: F401, E402  enders: max_steps, lengths
    roots,  # noqa: F401, E402  roots: density, density_count, random, dense_uniform
)
