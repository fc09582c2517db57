"""Benchmark the learned orientation field: encoder, decoder, batched growing, per-fiber growing.

Side by side in one process, with the OriPredictor built from a module config (untrained weights:
the cost does not depend on them):

* ``encoder``: the stacked Hourglass forward on one orientation map at the CPU-default size
  (384×160, the CPU-default encoder) and at the paper's (1500×600, 4 stacks, width 256);
* ``decoder``: one call of the paper-size decoder (pixel-aligned sampling + Φ(p) + MLP
  277-1024-512-256-128-3) on ``fibers × steps`` points at once;
* ``grow``: :func:`ems_lightning.synthesis.grow` of ``fibers`` roots for exactly ``steps`` steps with
  the ``learned`` orienter bound to the view (features encoded beforehand), i.e. ``steps`` decoder
  calls on the active tips plus the synthesis bookkeeping;
* ``grow_reference``: the same with the literal per-fiber loop (one decoder call per point);
  ``--reference-fibers`` of them (the per-fiber cost is constant, so it is reported per fiber and
  scaled to ``fibers``).

Prints medians and the ratios grow/decoder and reference/grow.

Usage:
    .venv/bin/python tools/bench_oripredictor.py [--fibers 1000] [--steps 20] [--repeats 3]
        [--reference-fibers 50] [--threads 2]
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time

import torch
from omegaconf import OmegaConf

from ems_lightning.config_paths import load_config
from ems_lightning.evaluation.views import run_tool
from ems_lightning.geometry.camera import Camera
from ems_lightning.geometry.head import procedural_head
from ems_lightning.modules.oripredictor import OriPredictorModule
from ems_lightning.strategies.enders import MaxStepsEnder
from ems_lightning.strategies.orienters import LearnedOrienter, OrientationView
from ems_lightning.synthesis import grow, grow_reference


def _module(preset: str) -> OriPredictorModule:
    cfg = load_config("train", [f"module={preset}"])
    params = OmegaConf.to_container(cfg.module.params, resolve=True)
    return OriPredictorModule(**params).eval()


def _median_s(fn, repeats: int) -> float:
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return statistics.median(times)


def _view(width: int, height: int) -> tuple[OrientationView, torch.Tensor]:
    head = procedural_head()
    focal = 731.4 * width / 384
    camera = Camera.from_look_at([0, 0.35, 4.95], [0, 0.35, 0.95], focal, width, height)
    gen = torch.Generator().manual_seed(0)
    orientation = torch.rand(3, height, width, generator=gen) * 2 - 1
    return OrientationView(orientation, camera, head), torch.as_tensor(camera.P, dtype=torch.float32)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--fibers", type=int, default=1000)
    parser.add_argument("--steps", type=int, default=20)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--reference-fibers", type=int, default=50)
    parser.add_argument("--threads", type=int, default=2)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    cpu, paper = _module("oripredictor"), _module("oripredictor_paper")
    with torch.no_grad():
        for name, module, (w, h) in (("cpu default", cpu, (384, 160)), ("paper", paper, (1500, 600))):
            x = torch.rand(1, 3, h, w)
            module.net.encode(x)  # warm-up
            t = _median_s(lambda module=module, x=x: module.net.encode(x), args.repeats)
            print(f"encoder [{name}, {w}x{h}]: {1000 * t:.1f} ms")

    view, P = _view(1500, 600)
    field = LearnedOrienter(module=paper).bind(view)
    gen = torch.Generator().manual_seed(1)
    roots = torch.tensor([0.4, 0.45, 0.9]) + 0.05 * torch.randn(args.fibers, 3, generator=gen)
    roots[: args.fibers // 2, 0] *= -1
    points = roots.repeat(args.steps, 1) + 0.01 * torch.randn(args.fibers * args.steps, 3, generator=gen)
    field(points[:100])  # warm-up
    t_dec = _median_s(lambda: field(points), args.repeats)
    t_grow = _median_s(lambda: grow(roots, field, MaxStepsEnder(args.steps), max_steps=args.steps), args.repeats)
    fibers = grow(roots, field, MaxStepsEnder(args.steps), max_steps=args.steps)
    assert int(fibers.counts.min()) == args.steps + 1, "every fiber must grow all steps"
    k = min(args.reference_fibers, args.fibers)
    t_ref = _median_s(lambda: grow_reference(roots[:k], field, MaxStepsEnder(args.steps), max_steps=args.steps), 1)
    t_ref_all = t_ref * args.fibers / k
    n = args.fibers * args.steps
    print(f"decoder alone on {n} points (one call): {1000 * t_dec:.1f} ms")
    print(f"grow {args.fibers} fibers x {args.steps} steps (batched): {1000 * t_grow:.1f} ms"
          f"  -> grow / decoder = {t_grow / t_dec:.2f}x")
    print(f"grow_reference ({k} fibers, scaled to {args.fibers}): {1000 * t_ref_all:.0f} ms"
          f"  -> reference / grow = {t_ref_all / t_grow:.1f}x")


if __name__ == "__main__":
    sys.exit(run_tool(main, "bench_oripredictor"))
