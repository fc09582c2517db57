"""Benchmark the batched fiber synthesis :func:`ems_lightning.synthesis.grow` against :func:`grow_reference`.

Both grow ``--fibers`` roots (uniform in a 0.6 × 0.2 × 0.05 brow-sized box, world units, face width 2) for
``--steps`` steps with :class:`~ems_lightning.strategies.enders.MaxStepsEnder` and a cheap analytic orienter (a
swirl whose turning rate triggers the θ = 30° smoothing rule for part of the fibers), s̄ = 0.014. ``grow`` makes
one orienter call per step on all active fibers; ``grow_reference`` is the paper's table as a Python loop over
fibers and steps (one orienter call per fiber and step). Prints the median of several repeats, the ratio
reference/batched, and the largest point difference between the two results.

Usage:
    .venv/bin/python tools/bench_synthesis.py [--fibers 1000] [--steps 20] [--repeats 5] [--ref-repeats 1]
        [--dtype float32|float64] [--device cpu|cuda]
"""

from __future__ import annotations

import argparse
import statistics
import time

import torch

from ems_lightning.strategies.enders import MaxStepsEnder
from ems_lightning.synthesis import grow, grow_reference


def swirl(p: torch.Tensor) -> torch.Tensor:
    """``(m, 3) -> (m, 3)``: heading ``φ = k(y)·x + 3z`` in the xy-plane with a 0.3 z-lift, k from 15 to 300.

    ``k`` is piecewise linear in ``y`` (not a sigmoid): ``torch.sigmoid`` rounds differently on one row than on a
    batch on CPU, and this fast-turning field amplifies such ULP differences step by step (float32: up to ~0.1
    apart after 20 steps). With these ops the batched and reference results are bitwise equal.
    """
    k = 15.0 + 285.0 * (0.5 + 100.0 * p[:, 1]).clamp(0.0, 1.0)
    phi = k * p[:, 0] + 3.0 * p[:, 2]
    return torch.stack([torch.cos(phi), torch.sin(phi), torch.full_like(phi, 0.3)], -1)


def timed(fn, repeats: int, sync):
    times, result = [], None
    for _ in range(repeats):
        sync()
        start = time.perf_counter()
        result = fn()
        sync()
        times.append(time.perf_counter() - start)
    return statistics.median(times), times, result


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--fibers", type=int, default=1000)
    parser.add_argument("--steps", type=int, default=20)
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--ref-repeats", type=int, default=1)
    parser.add_argument("--dtype", choices=["float32", "float64"], default="float32")
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    dtype, dev = getattr(torch, args.dtype), torch.device(args.device)
    sync = torch.cuda.synchronize if dev.type == "cuda" else (lambda: None)
    gen = torch.Generator().manual_seed(args.seed)
    roots = ((torch.rand(args.fibers, 3, generator=gen) - 0.5) * torch.tensor([0.6, 0.2, 0.05])).to(dev, dtype)
    print(
        f"synthesis bench: {args.fibers} fibers x {args.steps} steps, {args.dtype} on {dev}, "
        f"torch {torch.__version__}, {torch.get_num_threads()} threads"
    )

    def batched():
        return grow(roots, swirl, MaxStepsEnder(args.steps))

    def reference():
        return grow_reference(roots, swirl, MaxStepsEnder(args.steps))

    grow(roots[:10], swirl, MaxStepsEnder(args.steps))  # warm-up
    t_b, runs_b, res_b = timed(batched, args.repeats, sync)
    t_r, runs_r, res_r = timed(reference, args.ref_repeats, sync)
    print(f"grow (batched)  : median {t_b * 1e3:10.2f} ms  runs {[round(t * 1e3, 2) for t in runs_b]}")
    print(f"grow_reference  : median {t_r * 1e3:10.2f} ms  runs {[round(t * 1e3, 1) for t in runs_r]}")
    print(f"ratio reference/batched: {t_r / t_b:.1f}x")
    same = torch.equal(res_b.counts, res_r.counts)
    diff = (res_b.points - res_r.points).abs().max().item() if same else float("nan")
    print(f"counts equal: {same}; max |batched - reference| point difference: {diff:.3e}")


if __name__ == "__main__":
    main()
