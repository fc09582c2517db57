"""Benchmark the Zhu–Bridson eyebrow mesh, the volumetric IoU and the mesh-cut ender on one pair of eyebrows.

The ground truth is the first ``--fibers`` fibers (20 points each, both brows) of the first test model of the
default dataset (``conf/data/synth.yaml``; generated or reused from the cache); ``--synthetic`` (or a missing
dataset) uses a procedural pair instead. The prediction is grown from the ground-truth roots along the
``oracle`` field and ended at the mean length (5 steps), like the paper's length baseline. Default grid
(spacing 0.004, kernel radius 0.01, particle radius 0.004). Prints median times over ``--repeat`` runs, the grid
shape and the metric values.

Usage:
    .venv/bin/python tools/bench_mesh_iou.py [--fibers 1000] [--repeat 3] [--synthetic]
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time

import numpy as np
import torch

from ems_lightning import builtins  # noqa: F401  registers the enders
from ems_lightning.evaluation.views import run_tool
from ems_lightning.geometry.brow_mesh import (
    fibers_to_particles,
    implicit_field,
    mesh_from_field,
    shared_grid,
)
from ems_lightning.geometry.fibers import fiber_lengths, length_levels
from ems_lightning.metrics import eyebrow_iou, mle, steps_from_counts
from ems_lightning.registry import ENDERS
from ems_lightning.strategies.orienters import OracleOrienter, OrientationView
from ems_lightning.synthesis import grow


def _dataset_fibers(n: int) -> np.ndarray:
    from ems_lightning.data.dataset import EyebrowViews
    from ems_lightning.evaluation.views import evaluate_config_and_data

    _, dm = evaluate_config_and_data()
    views = EyebrowViews(dm.dataset_dir, "test", load_photo=False)
    return views.model_fibers(views.models[0])[:n]


def _synthetic_fibers(n: int, seed: int = 0) -> np.ndarray:
    """Two arched brows on a curved band at x ∈ ±[0.15, 0.8], roots ~0.006 apart, lengths 0.03–0.12."""
    rng = np.random.default_rng(seed)
    side = np.where(np.arange(n) % 2 == 0, 1.0, -1.0)
    x = side * rng.uniform(0.15, 0.8, n)
    y = 0.3 + 0.08 * np.sin(np.pi * (np.abs(x) - 0.15) / 0.65) + rng.uniform(-0.02, 0.02, n)
    z = 1.1 - 0.5 * x**2
    roots = np.stack([x, y, z], -1)
    d = np.stack([side * 0.9, np.full(n, 0.4), -side * x], -1)
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    length = rng.uniform(0.03, 0.12, n)
    return roots[:, None] + np.linspace(0, 1, 20)[None, :, None] * (length[:, None] * d)[:, None]


def _time(fn, repeat: int):
    times, out = [], None
    for _ in range(repeat):
        start = time.perf_counter()
        out = fn()
        times.append(1000 * (time.perf_counter() - start))
    return statistics.median(times), out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--fibers", type=int, default=1000)
    parser.add_argument("--repeat", type=int, default=3)
    parser.add_argument("--synthetic", action="store_true")
    parser.add_argument("--threads", type=int, default=1)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    source = "synthetic"
    if not args.synthetic:
        try:
            gt = _dataset_fibers(args.fibers)
            source = "default dataset, first test model"
        except Exception as exc:  # no dataset (e.g. offline without a cache): fall back
            print(f"dataset unavailable ({exc}); using synthetic fibers")
            gt = _synthetic_fibers(args.fibers)
    else:
        gt = _synthetic_fibers(args.fibers)
    gt_t = torch.from_numpy(np.ascontiguousarray(gt, dtype=np.float32))
    print(f"ground truth: {len(gt)} fibers x {gt.shape[1]} points ({source})")

    field = OracleOrienter().bind(OrientationView(None, None, None, gt_t))
    pred = grow(gt_t[:, 0], field, ENDERS.get("mean_length")(level=5))

    rows: list[tuple[str, float]] = []
    t, particles = _time(lambda: fibers_to_particles(gt), args.repeat)
    rows.append(("particles (gt)", t))
    grid = shared_grid(particles)
    t, phi = _time(lambda: implicit_field(particles, grid), args.repeat)
    rows.append(("implicit field phi (gt)", t))
    t, mesh = _time(lambda: mesh_from_field(phi, grid), args.repeat)
    rows.append(("marching cubes + trimesh", t))
    t, iou = _time(lambda: eyebrow_iou(pred, gt), args.repeat)
    rows.append(("eyebrow_iou(pred, gt)", t))
    gt_steps = length_levels(fiber_lengths(gt_t))
    t, cut = _time(lambda: grow(gt_t[:, 0], field, ENDERS.get("mesh_cut")(), context={"gt_fibers": gt_t}),
                   args.repeat)
    rows.append(("grow with mesh_cut (oracle field)", t))

    print(f"particles: {len(particles)}; grid shape {grid.shape} = {int(np.prod(grid.shape)):,} points "
          f"(spacing {grid.spacing}); inside {int((phi < 0).sum()):,}")
    print(f"gt mesh: {len(mesh.vertices):,} vertices, {len(mesh.faces):,} faces, watertight {mesh.is_watertight}, "
          f"volume {mesh.volume:.5f}")
    print(f"IoU(mean length 5 via oracle, gt) = {iou:.4f};  "
          f"MLE x1e-2: mean length {100 * mle(steps_from_counts(pred.counts), gt_steps):.4f}, "
          f"mesh cut {100 * mle(steps_from_counts(cut.counts), gt_steps):.4f}")
    for name, ms in rows:
        print(f"{name:36s} median {ms:9.1f} ms")


if __name__ == "__main__":
    sys.exit(run_tool(main, "bench_mesh_iou"))
