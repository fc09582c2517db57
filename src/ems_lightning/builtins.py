"""Importing this module registers every built-in registry entry."""

from .data import (
    gabor,  # noqa: F401  orientation_filters: gabor
    generate,  # noqa: F401  datasets: synth
)
from .modules import rootfinder  # noqa: F401  modules: rootfinder
from .prepare import (
    detect,  # noqa: F401, E402  face_detectors: haar
    mask,  # noqa: F401, E402  brow_maskers: darkness
    region,  # noqa: F401, E402  brow_regions: eye_similarity
)
from .strategies import (
    enders,  # noqa: F401, E402  enders: max_steps, lengths
    mean_direction,  # noqa: F401, E402  orienters: mean_direction
    orienters,  # noqa: F401, E402  orienters: learned, oracle, image_lift (+ modules: oripredictor)
    rnn_ender,  # noqa: F401, E402  enders: rnn (+ modules: fiberender, fiberender_nope, fiberender_norecurrent)
    roots,  # noqa: F401, E402  roots: density, density_count, random, dense_uniform
    rule_enders,  # noqa: F401, E402  enders: mean_length, mesh_cut, mask_exit
)
