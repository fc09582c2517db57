"""How far above the skin do a dataset's fibers stay? Exact heights of every non-root fiber point.

For each model of a dataset folder (``--root``; default: the cached default dataset of
``conf/data/synth.yaml``, generated on first use), this loads its head and measures every fiber
point after the root with :meth:`~ems_lightning.geometry.head.SurfaceSamples.closest` (exact near the
skin). It prints how many fibers have a point more than ``--tolerance`` under ``--floor``, the lowest
height and the number of points inside the head (height < 0). The generator's floor is
``CLEARANCE_FLOOR × min_clearance`` = 0.4 × 0.0008 = 3.2e-4. ``_flip`` models are skipped by default:
each mirrors its ``_orig`` model on the same mirror-symmetric head.

Usage:
    .venv/bin/python tools/measure_skin_heights.py [--root DIR] [--floor 3.2e-4] [--tolerance 1e-6] [--with-flips]
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path

import numpy as np

from ems_lightning.data.brows import CLEARANCE_FLOOR
from ems_lightning.data.datamodule import EyebrowDataModule
from ems_lightning.data.synth_config import SynthConfig
from ems_lightning.evaluation.views import run_tool
from ems_lightning.geometry.head import Head


def fiber_heights(fibers: np.ndarray, head: Head, samples: int = 50_000) -> np.ndarray:
    """Exact signed heights ``(N, T-1)`` above ``head``'s skin of the points after each fiber's root.

    Args:
        fibers: ``(N, T, 3)`` fibers, root first (world units).
    """
    body = np.asarray(fibers, dtype=np.float64)[:, 1:]
    # exact_below well above any height a fiber point keeps near the brows (fibers are < 0.25 long)
    height = head.brow_samples(samples, seed=0).closest(body.reshape(-1, 3), exact_below=0.05)[2]
    return height.reshape(body.shape[:2])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--root", type=Path, default=None)
    parser.add_argument("--floor", type=float, default=CLEARANCE_FLOOR * SynthConfig.min_clearance)
    parser.add_argument("--tolerance", type=float, default=1e-6)
    parser.add_argument("--with-flips", action="store_true")
    args = parser.parse_args()
    root = args.root
    if root is None:
        cache = Path(os.environ.get("EMS_LIGHTNING_CACHE", Path.home() / ".cache" / "ems_lightning")) / "datasets"
        dm = EyebrowDataModule(synth=SynthConfig(), cache_dir=str(cache))
        dm.prepare_data()
        root = dm.dataset_dir
    heads: dict[str, Head] = {}
    fibers_total = fibers_low = inside = 0
    lowest = np.inf
    for model in sorted(p for p in (root / "models").iterdir() if p.is_dir()):
        if model.name.endswith("_flip") and not args.with_flips:
            continue
        head_path = json.loads((model / "meta.json").read_text())["head"]
        if head_path not in heads:
            heads[head_path] = Head.load(root / head_path)
        height = fiber_heights(np.load(model / "fibers.npy"), heads[head_path])
        fibers_total += len(height)
        fibers_low += int((height < args.floor - args.tolerance).any(1).sum())
        inside += int((height < 0).sum())
        lowest = min(lowest, float(height.min()))
    print(f"{root}: {fibers_low} of {fibers_total} fibers have a non-root point more than {args.tolerance:g} under "
          f"{args.floor:g}; lowest point {lowest:.3g} above the skin; points inside the head: {inside}")


if __name__ == "__main__":
    sys.exit(run_tool(main, "measure_skin_heights"))
