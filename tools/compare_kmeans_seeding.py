"""Where does the finer K-Means grid's gain come from: the k-means++ seeds, or Lloyd's iterations?

``density_count`` places ``round(Σ density)`` weighted K-Means centres on the responding sub-pixels of
the density map resampled twice finer (``supersample: 2``; see
:mod:`ems_lightning.strategies.root_extraction`). scikit-learn's K-Means draws k-means++ seeds and
then runs Lloyd's iterations, both on those sub-pixels. This script splits the two, on the same
count, weights (``density ** weight_power``), threshold and seed, and lifts every variant's roots the
same way:

- ``pixels``: seeds and Lloyd on the pixels (``supersample=1``);
- ``×2 (the strategy's)``: seeds and Lloyd on the ×2 grid, the ``density_count`` default
  (``pipeline.roots.params.supersample=3`` makes every ×2 below ×3);
- ``seeds on pixels, Lloyd on ×2``: the seeds drawn on the pixels (four times fewer points), Lloyd on ×2;
- ``pixel K-Means, refined on ×2``: the whole pixel K-Means, then Lloyd on ×2 from its centres;
- ``seeds on ×2, no Lloyd``: the k-means++ seeds themselves;
- ``seeds on ×2 (3 local trials), Lloyd on ×2``: cheaper seeds (scikit-learn's default tries
  2 + ln k ≈ 9 candidates per centre).

It scores each on the RootFinder's mask-gated density (``predicted``) and on the ground-truth density
(the training target's kernels), prints the mean DCD / NDE at φ = 0.04, 0.02, 0.01 against the
ground-truth roots, and the median time per view of the placement, seeds and Lloyd (the resampling
is shared and not timed; one thread with OMP_NUM_THREADS=1 as below;
compare the times within one run only). Run it on the validation split: the test split is for the
tables.

Usage:
    OMP_NUM_THREADS=1 .venv/bin/python tools/compare_kmeans_seeding.py [--views 12] [--split val] \
        ckpt.rootfinder=R [OVERRIDE ...]
"""

from __future__ import annotations

import statistics
import sys
import time
import warnings

import numpy as np
from sklearn.cluster import kmeans_plusplus

from ems_lightning.evaluation.roots import root_metrics_markdown
from ems_lightning.evaluation.views import evaluate_config_and_data, iter_views, run_tool, view_tool_parser
from ems_lightning.metrics import DEFAULT_RADII as RADII
from ems_lightning.metrics import root_metrics
from ems_lightning.pipeline import build_stage
from ems_lightning.strategies.root_extraction import (
    count_from_integral,
    kmeans_centres,
    responding_pixels,
    supersampled_pixels,
)


def variants(density: np.ndarray, threshold: float, power: float, seed: int, factor: int = 2) -> dict:
    """``{name: () -> roots_uv (k, 2)}`` for one density map (H, W), all with the integral count; the fine
    grid is the map resampled ``factor`` times finer (the strategy's ``supersample``, 2 by default)."""
    pixels, pixel_weights = responding_pixels(density, threshold)
    fine, fine_weights = supersampled_pixels(density, threshold, factor)
    x = f"×{factor}"
    pixel_weights, fine_weights = pixel_weights ** power, fine_weights ** power
    k = min(count_from_integral(density), len(pixels))

    def seeds(points, weights, trials=None):
        if k == 0:  # an all-zero map: no roots, as extract_roots_2d gives
            return np.zeros((0, 2))
        return kmeans_plusplus(points, k, sample_weight=weights, random_state=seed, n_local_trials=trials)[0]

    return {
        "pixels": lambda: kmeans_centres(pixels, pixel_weights, k, seed),
        f"{x} (the strategy's)": lambda: kmeans_centres(fine, fine_weights, k, seed),
        f"seeds on pixels, Lloyd on {x}": lambda: kmeans_centres(fine, fine_weights, k, seed,
                                                                 init=seeds(pixels, pixel_weights)),
        f"pixel K-Means, refined on {x}": lambda: kmeans_centres(
            fine, fine_weights, k, seed, init=kmeans_centres(pixels, pixel_weights, k, seed)),
        f"seeds on {x}, no Lloyd": lambda: seeds(fine, fine_weights),
        f"seeds on {x} (3 local trials), Lloyd on {x}": lambda: kmeans_centres(
            fine, fine_weights, k, seed, init=seeds(fine, fine_weights, trials=3)),
    }


def main() -> None:
    parser = view_tool_parser(__doc__.splitlines()[0])
    args = parser.parse_args()
    warnings.simplefilter("ignore", RuntimeWarning)
    cfg, dm = evaluate_config_and_data(["pipeline/roots=density_count", *args.overrides])
    roots = build_stage("roots", cfg.pipeline.roots)
    rows: dict[str, list[dict]] = {}
    views = list(iter_views(dm, args.split, args.views))
    for view in views:
        gt_roots = view.item["fibers"][:, 0].double().numpy()
        maps = {"predicted": roots.gated_density(view.orientation), "ground truth": view.item["density"][0].numpy()}
        for map_name, density in maps.items():
            for name, place in variants(density, roots.threshold, roots.weight_power, roots.seed,
                                        roots.supersample).items():
                start = time.perf_counter()
                uv = place()
                ms = 1000 * (time.perf_counter() - start)
                row = root_metrics(roots.lift(view.head, uv, view.camera), gt_roots, RADII)
                rows.setdefault(f"{map_name}: {name}", []).append({**row, "roots": len(uv), "ms": ms})
    print(f"{len(views)} {args.split} views; threshold {roots.threshold:g}, "
          f"K-Means weights density^{roots.weight_power:g}, seed {roots.seed}, fine grid x{roots.supersample}")
    for measured in rows.values():  # the table averages its columns: give every view the median time
        median_ms = statistics.median(r["ms"] for r in measured)
        for r in measured:
            r["median_ms"] = median_ms
    print(root_metrics_markdown(rows, RADII, "density: K-Means", (("roots/view", "roots", ".0f"),
                                                                   ("ms/view (median)", "median_ms", ".0f"))))


if __name__ == "__main__":
    sys.exit(run_tool(main, "compare_kmeans_seeding"))
