"""Which way do a reconstruction's fibers grow? Per brow and band, the share growing away from the midline.

Eyebrow fibers grow laterally (root → tip away from the face's midline, x = 0), except at the medial
head, where they grow up. For each ``eyebrow.npz`` that ``reconstruct`` wrote (give its output
folders), this takes the brow fibers (root at ``|x| >= --medial``, below ``y = --top``: not the
glabella or a hair fringe), splits them by side and by ``|x|`` band, and prints per band the number
of fibers, the share whose root → tip chord points laterally (``sign(x_root) · dx > 0``) and the
chord's mean components. Frame: the project's world frame (+y up, +z out of the face, face width 2).

Usage:
    .venv/bin/python tools/measure_growth_directions.py OUT_DIR [OUT_DIR ...] [--bands 0.15,0.35,0.55,0.8]
        [--per-side]   (one line per folder: each brow's share over all its bands)
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

from ems_lightning.evaluation.views import run_tool
from ems_lightning.export import read_npz


def chords(points: np.ndarray, counts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Roots ``(n, 3)`` and unit root → tip chords ``(n, 3)`` of padded fibers ``points (n, T, 3)`` with
    ``counts (n,)`` valid points (a one-point fiber's chord is zero)."""
    roots = points[:, 0].astype(np.float64)
    tips = points[np.arange(len(counts)), np.maximum(counts, 1) - 1].astype(np.float64)
    chord = tips - roots
    norm = np.linalg.norm(chord, axis=1, keepdims=True)
    return roots, np.divide(chord, norm, out=np.zeros_like(chord), where=norm > 0)


def band_rows(roots: np.ndarray, chord: np.ndarray, bands: list[float], medial: float = 0.15,
              top: float = 0.5) -> list[dict]:
    """One row per side (``x<0``, ``x>0``) and ``|x|`` band ``[bands[i], bands[i+1])`` with fibers in it:
    ``side``, ``band``, ``fibers``, ``lateral`` (share growing away from the midline) and the mean chord
    (``mean_lateral``, ``mean_up``, ``mean_z``). Fibers rooted at ``|x| < medial`` or ``y >= top`` are left out."""
    rows = []
    brow = (np.abs(roots[:, 0]) >= medial) & (roots[:, 1] < top)
    for side, sign in (("x<0", -1.0), ("x>0", 1.0)):
        on_side = brow & (np.sign(roots[:, 0]) == sign)
        for lo, hi in zip(bands[:-1], bands[1:], strict=True):
            sel = on_side & (np.abs(roots[:, 0]) >= lo) & (np.abs(roots[:, 0]) < hi)
            if not sel.any():
                continue
            lateral = sign * chord[sel, 0]
            rows.append({"side": side, "band": (lo, hi), "fibers": int(sel.sum()),
                         "lateral": float(np.mean(lateral > 0)), "mean_lateral": float(lateral.mean()),
                         "mean_up": float(chord[sel, 1].mean()), "mean_z": float(chord[sel, 2].mean())})
    return rows


def side_rows(rows: list[dict]) -> list[dict]:
    """One row per side of :func:`band_rows` rows: ``side``, ``fibers`` and ``lateral`` over all its bands."""
    out = []
    for side in ("x<0", "x>0"):
        mine = [r for r in rows if r["side"] == side]
        fibers = sum(r["fibers"] for r in mine)
        if fibers:
            out.append({"side": side, "fibers": fibers,
                        "lateral": sum(r["fibers"] * r["lateral"] for r in mine) / fibers})
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("outputs", nargs="+", type=Path, help="reconstruct output folders (with eyebrow.npz)")
    parser.add_argument("--bands", default="0.15,0.35,0.55,0.8", help="|x| band edges, comma-separated")
    parser.add_argument("--medial", type=float, default=0.15)
    parser.add_argument("--top", type=float, default=0.5)
    parser.add_argument("--per-side", action="store_true", help="one line per output: each brow over all its bands")
    args = parser.parse_args()
    bands = [float(b) for b in args.bands.split(",")]
    if len(bands) < 2 or any(b >= c for b, c in zip(bands[:-1], bands[1:], strict=True)):
        parser.error(f"--bands must be at least two increasing numbers, got {args.bands!r}")
    for out in args.outputs:
        path = out / "eyebrow.npz"
        if not path.is_file():
            parser.error(f"{path}: no such file (give a reconstruct output folder)")
        points, counts, _ = read_npz(path)
        rows = band_rows(*chords(points, counts), bands, args.medial, args.top)
        if args.per_side:
            cells = [f"{r['side']}: {r['fibers']} fibers, {r['lateral']:.1%} lateral" for r in side_rows(rows)]
            print(f"{out}: " + "; ".join(cells))
            continue
        print(f"== {out}")
        for r in rows:
            print(f"  {r['side']} |x| {r['band'][0]:g}-{r['band'][1]:g}: {r['fibers']:4d} fibers, "
                  f"{r['lateral']:.0%} grow laterally (mean chord: lateral {r['mean_lateral']:+.2f}, "
                  f"up {r['mean_up']:+.2f}, z {r['mean_z']:+.2f})")


if __name__ == "__main__":
    sys.exit(run_tool(main, "measure_growth_directions"))
