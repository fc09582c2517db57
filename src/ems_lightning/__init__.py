"""ems_lightning: fiber-level 3D eyebrow reconstruction from a single portrait.

A re-implementation of "EMS: 3D Eyebrow Modeling from Single-view Images"
(Li et al., 2023) as a PyTorch Lightning + Hydra framework. Run
``python -m ems_lightning --help`` for the tasks.
"""

__version__ = "0.1.0"
