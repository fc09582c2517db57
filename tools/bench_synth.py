"""Benchmark: seconds to generate one default-sized identity (2 flips x 3 views) on one core.

Usage: python tools/bench_synth.py [--identities 8] [--width 384 --height 160]

Pins the process to one CPU and one thread for every numeric library before importing them,
generates identities in memory (no disk writes) and prints the median and max time.
"""

from __future__ import annotations

import argparse
import os

for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[var] = "1"
if hasattr(os, "sched_setaffinity"):
    os.sched_setaffinity(0, {sorted(os.sched_getaffinity(0))[0]})

import statistics  # noqa: E402
import time  # noqa: E402

import torch  # noqa: E402

from ems_lightning.data.generate import generate_identity  # noqa: E402
from ems_lightning.data.synth_config import SynthConfig  # noqa: E402


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--identities", type=int, default=8)
    parser.add_argument("--width", type=int, default=SynthConfig.image_width)
    parser.add_argument("--height", type=int, default=SynthConfig.image_height)
    args = parser.parse_args()
    torch.set_num_threads(1)
    cfg = SynthConfig(image_width=args.width, image_height=args.height)
    generate_identity(cfg, 10_000, "train")  # warm-up (imports, caches)
    times, sizes = [], []
    for ident in range(args.identities):
        start = time.perf_counter()
        files = generate_identity(cfg, ident, "train")
        times.append(time.perf_counter() - start)
        sizes.append(sum(len(f.data) for f in files))
    print(f"synth bench: {args.identities} identities at {args.width}x{args.height}, "
          f"{2 * cfg.views_per_model} views each, 1 core")
    print(f"seconds per identity: median {statistics.median(times):.3f}, max {max(times):.3f}, "
          f"runs {[round(t, 3) for t in times]}")
    print(f"bytes per identity: median {statistics.median(sizes) / 1e6:.2f} MB")


if __name__ == "__main__":
    main()
