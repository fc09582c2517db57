"""Benchmark one view of the root stage: density prediction, DBSCAN/integral extraction, lifting.

For the first views of the test split of the default dataset (384×160) it times, per view:

* ``unet``: the CPU-default RootFinder U-Net forward pass (untrained weights: the cost does not
  depend on them), or a given checkpoint's;
* ``extract[dbscan]`` / ``extract[integral]`` / ``extract[integral x2]``: :func:`extract_roots_2d` on
  the view's *ground-truth* density, with the training target's kernels (``data.density``), so the
  integral's root count is realistic, ~1000 per view, whatever the weights. ``dbscan`` is the
  ``density`` strategy (K-Means on the pixels), ``integral x2`` the ``density_count`` default (K-Means
  on the map resampled twice finer), ``integral`` the same count on the pixels (``supersample=1``);
* ``lift[<rule>]``: :meth:`RootLifter.lift` of the roots that rule found (visibility z-buffer + 2D
  KD-tree per view);
* ``lifter_init``: building the 50k dense brow samples of a head (once per head, not per view).

Prints the median over views in milliseconds. Single process; torch uses ``--threads`` threads.

Usage:
    .venv/bin/python tools/bench_roots.py [--views 6] [--threads 1] [--checkpoint PATH]
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
import warnings

import torch

from ems_lightning.data.dataset import EyebrowViews
from ems_lightning.evaluation.views import evaluate_config_and_data, run_tool
from ems_lightning.geometry.camera import Camera
from ems_lightning.geometry.head import Head
from ems_lightning.modules.checkpoints import load_module_checkpoint
from ems_lightning.modules.rootfinder import RootFinderModule
from ems_lightning.strategies.lifting import RootLifter
from ems_lightning.strategies.root_extraction import extract_roots_2d

RULES = {"dbscan": ("dbscan", 1), "integral": ("integral", 1), "integral x2": ("integral", 2)}  # count, supersample


def _ms(fn) -> tuple[float, object]:
    start = time.perf_counter()
    out = fn()
    return 1000 * (time.perf_counter() - start), out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--views", type=int, default=6)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--checkpoint", default=None)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    warnings.simplefilter("ignore", RuntimeWarning)
    _, dm = evaluate_config_and_data()
    views = EyebrowViews(dm.dataset_dir, "test", load_photo=False, density=dm.density)  # the training target
    module = load_module_checkpoint(args.checkpoint, "rootfinder") if args.checkpoint else RootFinderModule().eval()
    times: dict[str, list[float]] = {}
    heads: dict[str, tuple[Head, RootLifter]] = {}
    counts: dict[str, list[int]] = {}
    for i in range(min(args.views, len(views))):
        item = views[i]
        if item["head"] not in heads:
            head = Head.load(item["head"])
            t, lifter = _ms(lambda head=head: RootLifter(head, num_samples=50_000))
            times.setdefault("lifter_init (per head)", []).append(t)
            heads[item["head"]] = (head, lifter)
        _, lifter = heads[item["head"]]
        h, w = item["orientation"].shape[-2:]
        camera = Camera(item["P"].double().numpy(), w, h)
        with torch.no_grad():
            t, _ = _ms(lambda item=item: module.predict_density(item["orientation"][None]))
        times.setdefault("unet", []).append(t)
        density = item["density"][0].numpy()
        for rule, (count, factor) in RULES.items():  # each rule lifts its own roots (DBSCAN's are far fewer)
            t, (uv, info) = _ms(lambda count=count, factor=factor, density=density:
                                extract_roots_2d(density, count=count, supersample=factor))
            times.setdefault(f"extract[{rule}]", []).append(t)
            counts.setdefault(rule, []).append(len(uv))
            lifter.forget_view()  # a strategy lifts once per view: each rule pays the view's visibility
            t, _ = _ms(lambda uv=uv, camera=camera, lifter=lifter: lifter.lift(uv, camera))
            times.setdefault(f"lift[{rule}]", []).append(t)
    roots = ", ".join(f"{rule} {statistics.median(n):.0f}" for rule, n in counts.items())
    print(f"views: {len(counts['integral'])} at {w}x{h}, roots per view (median): {roots}")
    for key, values in times.items():
        print(f"{key:24s} median {statistics.median(values):8.1f} ms   max {max(values):8.1f} ms")
    for rule in RULES:
        per_view = sum(statistics.median(times[k]) for k in ("unet", f"extract[{rule}]", f"lift[{rule}]"))
        print(f"per view (unet + {rule} extraction + lift): {per_view:.1f} ms")


if __name__ == "__main__":
    sys.exit(run_tool(main, "bench_roots"))
