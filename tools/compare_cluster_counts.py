"""Does DBSCAN help when each of its clusters gets the count its density integral implies?

The paper counts roots as DBSCAN clusters, which fails here (see ``tools/sweep_dbscan.py``: the
clusters are whole blobs of brow, not roots). A middle way keeps DBSCAN's job of finding the *valid*
clusters (dropping its noise pixels) and gives cluster ``c`` the count ``round(∫_c density)``, with
K-Means run inside each cluster. This script scores that reading against ``density_count`` (one
global ``round(Σ density)`` and one K-Means over all responding pixels) on the same predicted,
mask-gated density maps, with the same lifting, the same K-Means weights ``density ** weight_power``
and the same grid (``supersample``: a cluster's K-Means runs on the responding sub-pixels of its
pixels).

It prints the mean DCD / NDE at φ = 0.04, 0.02, 0.01 against the ground-truth roots, the roots per
view and the 2D extraction time per view. Run it on the validation split: the test split is for the
tables.

Usage:
    .venv/bin/python tools/compare_cluster_counts.py [--views 12] [--split val] \
        [--thresholds 0.005,0.01,0.02] [--eps 1.5] [--min-samples 2] ckpt.rootfinder=R [OVERRIDE ...]
"""

from __future__ import annotations

import sys
import time
import warnings

import numpy as np
from sklearn.cluster import DBSCAN

from ems_lightning.evaluation.roots import root_metrics_markdown
from ems_lightning.evaluation.views import (
    comma_floats,
    evaluate_config_and_data,
    iter_views,
    run_tool,
    view_tool_parser,
)
from ems_lightning.metrics import DEFAULT_RADII as RADII
from ems_lightning.metrics import root_metrics
from ems_lightning.pipeline import build_stage
from ems_lightning.strategies.root_extraction import kmeans_centres, responding_pixels, supersampled_pixels


def per_cluster_roots(density: np.ndarray, threshold: float, eps: float, min_samples: int,
                      weight_power: float, seed: int, supersample: int = 1) -> np.ndarray:
    """2D roots (n, 2): per DBSCAN cluster of the responding pixels, ``round(∫ density)`` K-Means centres,
    placed on the cluster's responding sub-pixels (those whose nearest pixel is in the cluster)."""
    pixels, weights = responding_pixels(density, threshold)
    if len(pixels) == 0:
        return np.zeros((0, 2))
    labels = DBSCAN(eps=eps, min_samples=min_samples).fit(pixels).labels_
    label_of_pixel = np.full(np.shape(density), -1)
    label_of_pixel[pixels[:, 1].astype(int), pixels[:, 0].astype(int)] = labels
    fine, fine_weights = supersampled_pixels(density, threshold, supersample)
    h, w = label_of_pixel.shape
    fine_labels = label_of_pixel[np.rint(fine[:, 1]).astype(int).clip(0, h - 1),
                                 np.rint(fine[:, 0]).astype(int).clip(0, w - 1)]
    centres = []
    for label in sorted(set(labels.tolist()) - {-1}):
        k = int(round(float(weights[labels == label].sum())))
        inside = fine_labels == label
        if k > 0 and inside.any():
            centres.append(kmeans_centres(fine[inside], fine_weights[inside] ** weight_power, k, seed))
    return np.concatenate(centres) if centres else np.zeros((0, 2))


def main() -> None:
    parser = view_tool_parser(__doc__.splitlines()[0])
    parser.add_argument("--thresholds", type=comma_floats, default=[0.005, 0.01, 0.02],
                        help="comma-separated responding-pixel thresholds")
    parser.add_argument("--eps", type=float, default=1.5)
    parser.add_argument("--min-samples", type=int, default=2)
    args = parser.parse_args()
    warnings.simplefilter("ignore", RuntimeWarning)
    cfg, dm = evaluate_config_and_data(["pipeline/roots=density_count", *args.overrides])
    roots = build_stage("roots", cfg.pipeline.roots)
    variants = {"density_count (global integral)": None}
    variants.update({f"per-cluster integral, threshold {t:g}": t for t in args.thresholds})
    rows: dict[str, list[dict]] = {name: [] for name in variants}
    views = list(iter_views(dm, args.split, args.views))
    for view in views:
        density = roots.gated_density(view.orientation)
        gt = view.item["fibers"][:, 0].double().numpy()
        for name, threshold in variants.items():
            start = time.perf_counter()
            if threshold is None:
                uv = roots.roots_2d(density)[0]  # density_count itself
            else:
                uv = per_cluster_roots(density, threshold, args.eps, args.min_samples, roots.weight_power, roots.seed,
                                       roots.supersample)
            seconds = time.perf_counter() - start
            row = root_metrics(roots.lift(view.head, uv, view.camera), gt, RADII)
            rows[name].append({**row, "roots": len(uv), "seconds": seconds})
    print(f"{len(views)} {args.split} views; DBSCAN eps={args.eps:g} min_samples={args.min_samples}, "
          f"K-Means weights density^{roots.weight_power:g} on the map resampled x{roots.supersample}")
    print(root_metrics_markdown(rows, RADII, "variant", (("roots/view", "roots", ".0f"),
                                                         ("s/view (2D)", "seconds", ".3f"))))


if __name__ == "__main__":
    sys.exit(run_tool(main, "compare_cluster_counts"))
