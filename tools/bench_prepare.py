"""Photo preparation cost against photo size: seconds per stage and peak memory.

Upscales ``skimage.data.astronaut()`` (bicubic) to each ``--sides`` square size, then per size runs
:meth:`ems_lightning.prepare.Preparation.prepare` and :meth:`Prepared.save` ``--repeats`` times and
prints the median seconds of detection, region, mask, orientation, the save (``prepared/*.png``) and
the peak of numpy/OpenCV-visible allocations during one prepare + save (``tracemalloc``; the uint8
photo is allocated before and not counted, any float copy of it is). Reads the installed package, so running it with
``PYTHONPATH=<another checkout>/src`` measures that checkout on the same machine and photo.

Usage:
    .venv/bin/python tools/bench_prepare.py [--sides 512,2048,4096,8000] [--repeats 3]
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time
import tracemalloc

import cv2
import numpy as np
import skimage.data

from ems_lightning.prepare import Preparation, load_prepare_config

STAGES = ("detect", "region", "mask", "orientation")


def photo_of_side(side: int) -> np.ndarray:
    """The astronaut (512×512 RGB uint8) resized to ``side × side``."""
    return cv2.resize(skimage.data.astronaut(), (side, side), interpolation=cv2.INTER_CUBIC)


def measure(prep: Preparation, photo: np.ndarray, repeats: int) -> dict[str, float]:
    """Median seconds per stage and of the save over ``repeats`` runs, and the peak MiB of one run."""
    times: dict[str, list[float]] = {k: [] for k in (*STAGES, "save")}
    with tempfile.TemporaryDirectory() as tmp:
        for i in range(repeats):
            prepared = prep.prepare(photo, "astronaut")
            start = time.perf_counter()
            prepared.save(f"{tmp}/{i}")
            times["save"].append(time.perf_counter() - start)
            for k in STAGES:
                times[k].append(prepared.timings[k])
        tracemalloc.start()
        prep.prepare(photo, "astronaut").save(f"{tmp}/peak")
        peak = tracemalloc.get_traced_memory()[1]
        tracemalloc.stop()
    return {**{k: statistics.median(v) for k, v in times.items()}, "peak_mib": peak / 2**20}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sides", default="512,2048,4096,8000", help="comma-separated square photo sides, px")
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()
    prep = Preparation.from_config(load_prepare_config("default"))
    prep.prepare(skimage.data.astronaut(), "warm-up")
    print("| photo | " + " | ".join(f"{k} s" for k in (*STAGES, "save")) + " | total s | peak MiB |")
    print("|---" * (len(STAGES) + 4) + "|")
    for side in (int(s) for s in args.sides.split(",")):
        r = measure(prep, photo_of_side(side), args.repeats)
        total = sum(r[k] for k in (*STAGES, "save"))
        cells = " | ".join(f"{r[k]:.3f}" for k in (*STAGES, "save"))
        print(f"| {side}×{side} | {cells} | {total:.3f} | {r['peak_mib']:.0f} |")


if __name__ == "__main__":
    main()
