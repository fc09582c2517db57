"""Geometry core: cameras and projection, positional encoding, fibers, the head.

Conventions (tested in ``tests/test_geometry.py``):

* World frame: right-handed, +y up, +z out of the face toward a frontal camera.
  The head is normalised so the face spans x ∈ [-1, 1]; the paper's radii
  (φ = 0.04/0.02/0.01) and step s̄ = 0.014 are in these units.
* Camera frame: OpenCV — x right, y *down*, z forward (into the scene).
* Image space: pixel (u, v), u to the right, v *down*; the centre of pixel
  (row i, column j) is at (u, v) = (j, i). ``grid_sample`` is always called with
  ``align_corners=True`` so that normalised −1/+1 are the centres of the first/last
  pixels (see :func:`pixels_to_grid`).
* 2D orientation θ is the angle of a fiber's projected direction measured from +u
  toward +v (so, on screen, positive θ turns clockwise because v points down). It is
  undirected (θ ≡ θ + π) and stored double-angle as (cos 2θ, sin 2θ).
"""

from .camera import (
    Camera,
    compose_image_transform,
    look_at,
    pixels_to_grid,
    project,
    views_on_sphere,
)
from .encoding import positional_encoding, positional_encoding_dim
from .fibers import (
    STEP_LENGTH,
    PaddedFibers,
    fiber_lengths,
    length_levels,
    resample_arclength,
)
from .head import Head, procedural_head

__all__ = [
    "Camera",
    "Head",
    "PaddedFibers",
    "STEP_LENGTH",
    "compose_image_transform",
    "fiber_lengths",
    "length_levels",
    "look_at",
    "pixels_to_grid",
    "positional_encoding",
    "positional_encoding_dim",
    "procedural_head",
    "project",
    "resample_arclength",
    "views_on_sphere",
]
