"""How DCD and NDE answer a wrong root count: K-Means roots with the count scaled by a factor.

``density_count`` places ``round(Σ density)`` K-Means centres, so the count the RootFinder's map
integrates to decides how many roots there are. This script multiplies the map by each factor
(``--factors``, default 0.8, 0.9, 1, 1.1, 1.2) before the same extraction (threshold, K-Means
weights ``density ** weight_power``, which a uniform factor leaves in the same proportions; the
responding-pixel threshold applies to the scaled map, so a factor below 1 drops a few faint pixels) and
lifting, on three inputs per view:

- ``ground truth ×f``: the ground-truth density, so the roots sit where a perfect RootFinder
  would put them and only the count is off;
- ``predicted ×f``: the RootFinder's mask-gated density (``density_count`` at ``f = 1``);
- ``random ×f``: uniform random mask pixels, ``f`` times the ground-truth count (the paper's
  baseline with the oracle count at ``f = 1``).

It prints the mean DCD / NDE at φ = 0.04, 0.02, 0.01 against the ground-truth roots and the roots
per view. Evenly spaced K-Means roots give every root about the same neighbour count, so a count
that is too high raises every ``den(x, R')`` at once; random roots, which clump, are less sensitive.

Usage:
    .venv/bin/python tools/sweep_root_count.py [--views 12] [--split val] [--factors 0.9,1,1.1] ckpt.rootfinder=R
"""

from __future__ import annotations

import sys
import warnings

from ems_lightning.evaluation.roots import root_metrics_markdown
from ems_lightning.evaluation.views import (
    comma_positive_floats,
    evaluate_config_and_data,
    iter_views,
    run_tool,
    view_tool_parser,
)
from ems_lightning.metrics import DEFAULT_RADII as RADII
from ems_lightning.metrics import root_metrics
from ems_lightning.pipeline import build_stage
from ems_lightning.strategies.roots import random_mask_points, view_rng

INPUTS = ("ground truth", "predicted", "random")


def main() -> None:
    parser = view_tool_parser(__doc__.splitlines()[0])
    parser.add_argument("--factors", type=comma_positive_floats, default=(0.8, 0.9, 1.0, 1.1, 1.2),
                        help="comma-separated count factors (> 0)")
    args = parser.parse_args()
    warnings.simplefilter("ignore", RuntimeWarning)
    cfg, dm = evaluate_config_and_data(["pipeline/roots=density_count", *args.overrides])
    roots = build_stage("roots", cfg.pipeline.roots)
    rows: dict[str, list[dict]] = {f"{name} ×{f:g}": [] for name in INPUTS for f in args.factors}
    views = list(iter_views(dm, args.split, args.views))
    for view in views:
        mask = view.orientation[0].numpy() > 0.5
        truth = view.item["density"][0].numpy()
        predicted = roots.gated_density(view.orientation)
        gt_roots = view.item["fibers"][:, 0].double().numpy()
        for factor in args.factors:
            candidates = {
                "ground truth": roots.roots_2d(truth * factor)[0],
                "predicted": roots.roots_2d(predicted * factor)[0],
                "random": random_mask_points(mask, round(factor * len(gt_roots)), view_rng(roots.seed, mask)),
            }
            for name, uv in candidates.items():
                row = root_metrics(roots.lift(view.head, uv, view.camera), gt_roots, RADII)
                rows[f"{name} ×{factor:g}"].append({**row, "roots": len(uv)})
    print(f"{len(views)} {args.split} views; threshold {roots.threshold:g}, "
          f"K-Means weights density^{roots.weight_power:g}")
    print(root_metrics_markdown(rows, RADII, "input", (("roots/view", "roots", ".0f"),)))


if __name__ == "__main__":
    sys.exit(run_tool(main, "sweep_root_count"))
