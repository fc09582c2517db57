"""Importing this module registers every built-in registry entry."""

from .data import (
    gabor,  # noqa: F401  orientation_filters: gabor
    generate,  # noqa: F401  datasets: synth
)
from .modules import rootfinder  # noqa: F401  modules: rootfinder
