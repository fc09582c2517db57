"""Benchmark the ``rnn`` ender (incremental GRU) against a full re-run over the prefix, and training memory.

**Speed** — ``n`` fibers (default 1,000) × ``steps`` (default 20) growing steps on a random orientation map
(``--height × --width``, default the dataset's 160×384) with untrained weights (the cost does not depend on
them), for the CPU default model (``module=fiberender``) and the paper's size (``module=fiberender_paper``):

* ``incremental``: :class:`~ems_lightning.strategies.rnn_ender.RNNEnder` — ``start`` (encodes the image once,
  timed separately as ``encode``) then one ``should_stop`` per step for all fibers (one GRU step each);
* ``full re-run``: at every step ``j`` the module is run from ``h_0`` over the whole prefix
  ``p_0 … p_j`` of every fiber (:meth:`FiberEnder.fiber_logits`), i.e. what an ender without state
  would do — O(j) per fiber and step, O(steps²) in all.

Prints both totals (ms, excluding the encoder), their ratio and the largest probability difference.

**Memory** — one training step (forward + backward, ``labels=gt``) at the paper's 1500×600 input with all
``--fibers`` (default 1,000) fibers of one eyebrow in one batch, for each ``--chunks`` value of
``fiber_chunk``; each configuration runs in a fresh subprocess and reports its peak resident set size
(``resource.getrusage(RUSAGE_SELF).ru_maxrss``) and the increase over the RSS just before the step.
``tracemalloc`` is not used: it only sees Python's allocator, not torch's tensor memory. The fibers follow
the paper's length table (:func:`~ems_lightning.data.lengths.length_quantile`).

Usage:
    .venv/bin/python tools/bench_ender.py [--fibers 1000] [--steps 20] [--threads 1] [--skip-memory]
        [--chunks 4096 256 64] [--memory-sizes paper cpu]
"""

from __future__ import annotations

import argparse
import json
import resource
import subprocess
import sys
import time

import numpy as np
import torch

from ems_lightning.data.lengths import length_quantile
from ems_lightning.geometry.camera import Camera
from ems_lightning.geometry.fibers import STEP_LENGTH
from ems_lightning.modules.fiberender import FiberEnderModule
from ems_lightning.strategies.rnn_ender import RNNEnder

SIZES = {
    "cpu": {},
    "paper": {"num_stacks": 1, "depth": 4, "width": 256, "out_channels": 256, "gru_hidden": 256, "gru_layers": 2,
              "mlp_channels": [277, 1024, 512, 256, 128, 1]},
}


def _camera(width: int, height: int) -> Camera:
    """A frontal camera whose image spans x ∈ [-1.05, 1.05] at z = 0."""
    focal = 0.5 * width * 4.0 / 1.05
    return Camera.from_look_at([0.0, 0.0, 4.0], [0.0, 0.0, 0.0], focal=focal, width=width, height=height)


def _walks(n: int, points: int, seed: int, lengths: np.ndarray | None = None) -> torch.Tensor:
    """``(n, points, 3)`` smooth random walks in the brow region; ``lengths`` (n,) = total lengths, else s̄ steps."""
    g = torch.Generator().manual_seed(seed)
    roots = torch.rand(n, 3, generator=g) * torch.tensor([1.6, 0.5, 0.05]) - torch.tensor([0.8, 0.25, 0.0])
    heading = torch.rand(n, generator=g) * 2 * np.pi
    turn = 0.2 * torch.randn(n, points - 1, generator=g)
    angle = heading[:, None] + turn.cumsum(1)
    d = torch.stack([angle.cos(), angle.sin(), torch.zeros_like(angle)], -1)
    if lengths is None:
        seg = STEP_LENGTH
    else:
        seg = torch.as_tensor(lengths, dtype=torch.float32)[:, None, None] / (points - 1)
    return torch.cat([roots[:, None], roots[:, None] + (seg * d).cumsum(1)], 1)


def bench_speed(size: str, n: int, steps: int, height: int, width: int, repeats: int) -> dict:
    torch.manual_seed(0)
    module = FiberEnderModule(**SIZES[size]).eval()
    cam = _camera(width, height)
    orientation = torch.rand(3, height, width) * 2 - 1
    fibers = _walks(n, steps, seed=1)  # p_0 ... p_{steps-1}: one question per point
    ender = RNNEnder(module=module, threshold=1e-9, max_steps=steps)  # nobody stops: all n asked every step
    active = torch.ones(n, dtype=torch.bool)
    zeros = torch.zeros(n, 3)
    best_inc = best_full = best_enc = float("inf")
    for _ in range(repeats):
        t0 = time.perf_counter()
        ender.start(fibers[:, 0], {"orientation": orientation, "camera": cam})
        t1 = time.perf_counter()
        inc = []
        for j in range(steps):
            ender.should_stop(fibers[:, j], zeros, j, active)
            inc.append(ender.probabilities.clone())
        t2 = time.perf_counter()
        full = []
        with torch.no_grad():
            for j in range(steps):
                lengths = torch.full((n,), j + 1)
                full.append(torch.sigmoid(module.net.fiber_logits(ender.features, ender.P, fibers[:, : j + 1], lengths,
                                                              ender.image_size)))
        t3 = time.perf_counter()
        best_enc, best_inc, best_full = min(best_enc, t1 - t0), min(best_inc, t2 - t1), min(best_full, t3 - t2)
    diff = max(float((a - b).abs().max()) for a, b in zip(inc, full, strict=True))
    return {"size": size, "encode_ms": 1000 * best_enc, "incremental_ms": 1000 * best_inc,
            "full_rerun_ms": 1000 * best_full, "ratio": best_full / best_inc, "max_prob_diff": diff}


def memory_child(size: str, chunk: int, fibers: int, height: int, width: int) -> dict:
    """One training step in this process; peak RSS in MiB (Linux ``ru_maxrss`` is in KiB)."""
    torch.manual_seed(0)
    module = FiberEnderModule(**SIZES[size], fiber_chunk=chunk).train()
    module.log = lambda *a, **k: None  # no trainer attached
    cam = _camera(width, height)
    rng = np.random.default_rng(0)
    lengths = length_quantile(rng.random(fibers))
    gt = _walks(fibers, 20, seed=2, lengths=lengths)
    batch = {"orientation": torch.rand(1, 3, height, width) * 2 - 1,
             "P": torch.as_tensor(cam.P, dtype=torch.float32)[None],
             "fibers": gt[None], "root_valid": torch.ones(1, fibers, dtype=torch.bool)}
    before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    t0 = time.perf_counter()
    loss, _, views = module._step(batch, 0, "train")
    loss.backward()
    seconds = time.perf_counter() - t0
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    return {"size": size, "fiber_chunk": chunk, "fibers": fibers, "pairs": 2 * fibers,
            "max_points": int(views[0]["counts"].max()), "rss_before_mib": before, "peak_rss_mib": peak,
            "step_increase_mib": peak - before, "step_s": seconds, "loss": float(loss)}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--fibers", type=int, default=1000)
    parser.add_argument("--steps", type=int, default=20)
    parser.add_argument("--height", type=int, default=160)
    parser.add_argument("--width", type=int, default=384)
    parser.add_argument("--repeats", type=int, default=2)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--sizes", nargs="+", default=["cpu", "paper"], choices=sorted(SIZES))
    parser.add_argument("--skip-memory", action="store_true")
    parser.add_argument("--memory-sizes", nargs="+", default=["paper"], choices=sorted(SIZES))
    parser.add_argument("--chunks", nargs="+", type=int, default=[4096, 256, 64])
    parser.add_argument("--memory-child", nargs=2, metavar=("SIZE", "CHUNK"), help=argparse.SUPPRESS)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    if args.memory_child:
        size, chunk = args.memory_child
        print(json.dumps(memory_child(size, int(chunk), args.fibers, 600, 1500)))
        return
    for size in args.sizes:
        r = bench_speed(size, args.fibers, args.steps, args.height, args.width, args.repeats)
        print(f"[speed] {size:5s} {args.fibers} fibers x {args.steps} steps, {args.height}x{args.width}: "
              f"encode {r['encode_ms']:.0f} ms | incremental {r['incremental_ms']:.0f} ms "
              f"({r['incremental_ms'] / args.steps:.1f} ms/step) | full re-run {r['full_rerun_ms']:.0f} ms | "
              f"ratio {r['ratio']:.1f}x | max |p_inc - p_full| {r['max_prob_diff']:.1e}", flush=True)
    if args.skip_memory:
        return
    for size in args.memory_sizes:
        for chunk in args.chunks:
            cmd = [sys.executable, __file__, "--memory-child", size, str(chunk), "--fibers", str(args.fibers),
                   "--threads", str(args.threads)]
            out = subprocess.run(cmd, capture_output=True, text=True, check=True).stdout.strip().splitlines()[-1]
            r = json.loads(out)
            print(f"[memory] {size:5s} 1500x600, {r['fibers']} fibers ({r['pairs']} pairs, <= {r['max_points']} "
                  f"points), fiber_chunk {chunk:5d}: peak RSS {r['peak_rss_mib']:.0f} MiB "
                  f"(+{r['step_increase_mib']:.0f} MiB during the step), step {r['step_s']:.1f} s", flush=True)


if __name__ == "__main__":
    main()
