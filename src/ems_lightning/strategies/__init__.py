"""Reconstruction strategies built on the geometry and the networks (e.g. 2D → 3D root lifting)."""
