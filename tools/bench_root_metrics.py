"""Benchmark :func:`ems_lightning.metrics.nde_dcd` (k-d trees) against a brute-force O(N²) reference.

Both compute the bidirectional NDE and DCD at the paper's radii (0.04, 0.02, 0.01) for two independent uniform
random root clouds in a 1.6 × 0.5 × 0.2 box (world units, face width 2; 10k roots give on average ~17 other
roots within φ = 0.04). The reference works in row chunks of plain numpy distance matrices (so a 10k × 10k
problem fits in memory) and, like the k-d tree version, computes each distance block once for all radii.
Both are single-threaded scipy/numpy calls; the median of several repeats is printed, with the ratio
brute/kdtree and the largest difference between the two results.

Usage:
    .venv/bin/python tools/bench_root_metrics.py [--pred 10000] [--gt 10000] [--repeats 5] [--brute-repeats 3]
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np

from ems_lightning.metrics import DEFAULT_RADII as RADII
from ems_lightning.metrics import root_metrics

BOX = (1.6, 0.5, 0.2)


def brute_force_root_metrics(pred: np.ndarray, gt: np.ndarray, radii=RADII, chunk: int = 256) -> dict[str, float]:
    """Same result as :func:`root_metrics` from chunked dense distance matrices (O(N·M) time, O(chunk·M) memory)."""
    radii = tuple(radii)

    def scan(src: np.ndarray, tgt: np.ndarray, same: bool):
        """Per source point: density against ``src`` itself (if ``same``) or nearest target distance/index."""
        dens = np.zeros((len(radii), len(src)), np.int64)
        nn_d = np.zeros(len(src))
        nn_i = np.zeros(len(src), np.int64)
        for start in range(0, len(src), chunk):
            block = src[start:start + chunk]
            d = np.sqrt(((block[:, None, :] - tgt[None, :, :]) ** 2).sum(-1))
            if same:
                for k, r in enumerate(radii):
                    dens[k, start:start + chunk] = (d <= r).sum(1) - 1
            else:
                idx = d.argmin(1)
                nn_i[start:start + chunk] = idx
                nn_d[start:start + chunk] = d[np.arange(len(block)), idx]
        return dens, nn_d, nn_i

    den_p, _, _ = scan(pred, pred, True)
    den_g, _, _ = scan(gt, gt, True)
    _, p2g_d, p2g_i = scan(pred, gt, False)
    _, g2p_d, g2p_i = scan(gt, pred, False)
    out = {}
    for k, r in enumerate(radii):
        diff_p = den_p[k] - den_g[k][p2g_i]
        diff_g = den_g[k] - den_p[k][g2p_i]
        out[f"nde@{r:g}"] = 0.5 * (np.abs(diff_p).mean() + np.abs(diff_g).mean())
        out[f"dcd@{r:g}"] = 0.5 * ((np.abs(diff_p + 1) * p2g_d).mean() + (np.abs(diff_g + 1) * g2p_d).mean())
    return {key: float(v) for key, v in out.items()}


def timed(fn, repeats: int):
    times, result = [], None
    for _ in range(repeats):
        start = time.perf_counter()
        result = fn()
        times.append(time.perf_counter() - start)
    return statistics.median(times), times, result


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--pred", type=int, default=10_000)
    parser.add_argument("--gt", type=int, default=10_000)
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--brute-repeats", type=int, default=3)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    rng = np.random.default_rng(args.seed)
    box = np.asarray(BOX)
    pred = rng.uniform(0.0, 1.0, (args.pred, 3)) * box
    gt = rng.uniform(0.0, 1.0, (args.gt, 3)) * box
    mean_nb = (args.pred - 1) * (4 / 3 * np.pi * RADII[0] ** 3) / np.prod(box)
    print(f"root metrics bench: {args.pred} pred vs {args.gt} gt roots, uniform in a "
          f"{BOX[0]}x{BOX[1]}x{BOX[2]} box, radii {RADII} (~{mean_nb:.1f} neighbours at {RADII[0]})")

    root_metrics(pred[:100], gt[:100])  # warm-up
    t_kd, runs_kd, res_kd = timed(lambda: root_metrics(pred, gt, RADII), args.repeats)
    t_bf, runs_bf, res_bf = timed(lambda: brute_force_root_metrics(pred, gt, RADII), args.brute_repeats)
    print(f"kdtree  root_metrics: median {t_kd * 1e3:9.1f} ms  runs {[round(t * 1e3, 1) for t in runs_kd]}")
    print(f"brute   O(N^2) numpy: median {t_bf * 1e3:9.1f} ms  runs {[round(t * 1e3, 1) for t in runs_bf]}")
    print(f"ratio brute/kdtree: {t_bf / t_kd:.1f}x")
    print("metric      kdtree              brute")
    for key in res_kd:
        print(f"{key:10s}  {res_kd[key]:.12f}  {res_bf[key]:.12f}")
    print(f"max |kdtree - brute|: {max(abs(res_kd[k] - res_bf[k]) for k in res_kd):.3e}")


if __name__ == "__main__":
    main()
