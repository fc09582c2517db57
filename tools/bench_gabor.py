"""Benchmark the torch Gabor orientation filter against the OpenCV ``filter2D`` reference.

Both run with the settings of the default torch module (even + odd quadrature bank, coherence
refinement, high-pass pre-filter; only the number of refinement passes can be changed) on one
synthetic hair-like grey image, in the same process, side by side; the settings are printed.
Torch uses its current ``torch.get_num_threads()``; OpenCV its current ``cv2.getNumThreads()``.

Usage:
    .venv/bin/python tools/bench_gabor.py [--repeats 3] [--size 1500x600] [--passes 3] [--device cpu]
"""

from __future__ import annotations

import argparse
import statistics
import time

import cv2
import numpy as np
import torch

from ems_lightning.data.gabor import GaborOrientationFilter, angular_error_deg, opencv_gabor_orientation


def parse_size(text: str) -> tuple[int, int]:
    """``"WxH"`` -> ``(W, H)``."""
    try:
        w, h = (int(x) for x in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"size must look like 1500x600, got {text!r}") from None
    if w < 32 or h < 32:
        raise argparse.ArgumentTypeError(f"size must be at least 32x32, got {text!r}")
    return w, h


def hair_image(width: int, height: int, seed: int = 0) -> np.ndarray:
    """``(H, W)`` float32 in [0, 1]: light noisy skin crossed by many thin dark wavy strands."""
    rng = np.random.default_rng(seed)
    img = np.full((height, width), 0.75, np.float32)
    us = np.arange(-8, width + 8, 1.0)
    period, amp = width / 3.0, height / 12.0
    v0 = -amp - 8.0
    while v0 < height + amp + 8:
        v0 += rng.uniform(2.5, 7.0)
        vs = v0 + amp * np.sin(2 * np.pi * us / period + rng.normal(0, 0.05))
        pts = np.round(np.stack([us, vs], 1) * 16).astype(np.int32)
        cv2.polylines(img, [pts], False, float(rng.uniform(0.2, 0.6)), 1, cv2.LINE_AA, shift=4)
    img += rng.normal(0.0, 0.05, img.shape).astype(np.float32)
    return np.clip(img, 0.0, 1.0)


def time_runs(fn, repeats: int, sync=None) -> list[float]:
    """Run ``fn`` once to warm up, then ``repeats`` timed times; returns seconds per run."""
    fn()
    if sync:
        sync()
    out = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        if sync:
            sync()
        out.append(time.perf_counter() - t0)
    return out


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=3, help="timed runs of each (after one warm-up)")
    parser.add_argument("--size", type=parse_size, default=(1500, 600), help="image size WxH")
    parser.add_argument("--passes", type=int, default=3, help="refinement passes (paper: 3)")
    parser.add_argument("--device", default="cpu", help="torch device for the torch filter")
    args = parser.parse_args(argv)
    width, height = args.size
    device = torch.device(args.device)

    gray = hair_image(width, height)
    filt = GaborOrientationFilter(refine_passes=args.passes).to(device)
    # Every setting of the torch module, so that the OpenCV reference computes the same thing.
    reference_kwargs = {
        "bank": filt.bank[:, 0].cpu().numpy(),
        "bank_odd": None if filt.bank_odd is None else filt.bank_odd[:, 0].cpu().numpy(),
        "refine_passes": filt.refine_passes,
        "invert": filt.invert,
        "interpolate": filt.interpolate,
        "refine": filt.refine,
        "refine_sigma": filt.refine_sigma,
        "highpass_sigma": filt.highpass_sigma,
    }
    x = torch.from_numpy(gray)[None, None].to(device)
    sync = torch.cuda.synchronize if device.type == "cuda" else None

    result: dict[str, object] = {}

    def run_torch() -> None:
        with torch.no_grad():
            result["torch"] = filt(x)

    def run_cv() -> None:
        result["cv"] = opencv_gabor_orientation(gray, **reference_kwargs)

    t_torch = time_runs(run_torch, args.repeats, sync)
    t_cv = time_runs(run_cv, args.repeats)
    med_torch, med_cv = statistics.median(t_torch), statistics.median(t_cv)

    theta_t = result["torch"].theta[0, 0].cpu().numpy()
    theta_cv, _ = result["cv"]
    dtheta = angular_error_deg(theta_t, theta_cv)
    agree = float(np.median(dtheta))

    k = filt.kernel_size
    print(f"gabor bench: {width}x{height} px, repeats={args.repeats} (+1 warm-up)")
    print(
        f"settings (torch and opencv): N={filt.num_orientations} kernels {k}x{k}, "
        f"quadrature={filt.bank_odd is not None}, refine={filt.refine!r}, refine_passes={filt.refine_passes}, "
        f"refine_sigma={filt.refine_sigma}, highpass_sigma={filt.highpass_sigma}, invert={filt.invert}, "
        f"interpolate={filt.interpolate}"
    )
    dev = f"{device.type}, {torch.get_num_threads()} threads" if device.type == "cpu" else str(device)
    print(f"torch  ({dev}): median {med_torch:.3f} s  runs {[round(t, 3) for t in t_torch]}")
    print(
        f"opencv (filter2D, {cv2.getNumThreads()} threads): median {med_cv:.3f} s  runs {[round(t, 3) for t in t_cv]}"
    )
    print(f"ratio opencv/torch: {med_cv / med_torch:.2f}x")
    print(
        f"agreement: median |dtheta| torch vs opencv = {agree:.4f} deg, "
        f"pixels with |dtheta| > 1 deg: {100 * float(np.mean(dtheta > 1.0)):.3f}%"
    )


if __name__ == "__main__":
    main()
