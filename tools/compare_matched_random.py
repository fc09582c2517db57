"""Does the paper's DBSCAN rule place its few roots better than random roots of the same count?

The paper's ``density`` strategy finds ~5 roots per view here, against ~1000 in the ground truth
(README, RootFinder), so against the oracle-count ``random`` baseline it loses on every metric. This
script asks the narrower question of placement: per view it runs ``density`` (predicted, mask-gated
density → DBSCAN count → K-Means centres → lift) and draws the *same number* of uniform random mask
pixels (the ``random`` strategy's draw, :func:`ems_lightning.strategies.roots.view_rng`), lifted the
same way. It prints the mean DCD / NDE at φ = 0.04, 0.02, 0.01 of both against the ground-truth
roots and the roots per view. Run it on the validation split: the test split is for the tables.

Usage:
    .venv/bin/python tools/compare_matched_random.py [--views 12] [--split val] ckpt.rootfinder=R [OVERRIDE ...]
"""

from __future__ import annotations

import sys
import warnings

from ems_lightning.evaluation.roots import root_metrics_markdown
from ems_lightning.evaluation.views import evaluate_config_and_data, iter_views, run_tool, view_tool_parser
from ems_lightning.metrics import DEFAULT_RADII as RADII
from ems_lightning.metrics import root_metrics
from ems_lightning.pipeline import build_stage
from ems_lightning.strategies.roots import random_mask_points, view_rng


def score_views(roots, views) -> dict[str, list[dict]]:
    """Per variant, one dict per view with DBSCAN roots: DCD / NDE at :data:`RADII` and ``roots``.

    ``roots`` is a built ``density`` strategy; both variants of a view get the same count, and a view
    where DBSCAN finds nothing is left out of both (neither has roots to score)."""
    rows: dict[str, list[dict]] = {"density (DBSCAN count)": [], "random in mask (same count)": []}
    for view in views:
        mask = view.orientation[0].numpy() > 0.5
        gt_roots = view.item["fibers"][:, 0].double().numpy()
        uv = roots.roots_2d(roots.gated_density(view.orientation))[0]
        if len(uv) == 0:
            continue
        drawn = random_mask_points(mask, len(uv), view_rng(roots.seed, mask))
        for name, points in zip(rows, (uv, drawn), strict=True):
            row = root_metrics(roots.lift(view.head, points, view.camera), gt_roots, RADII)
            rows[name].append({**row, "roots": len(points)})
    return rows


def main() -> None:
    parser = view_tool_parser(__doc__.splitlines()[0])
    args = parser.parse_args()
    warnings.simplefilter("ignore", RuntimeWarning)
    cfg, dm = evaluate_config_and_data(["pipeline/roots=density", *args.overrides])
    roots = build_stage("roots", cfg.pipeline.roots)
    views = list(iter_views(dm, args.split, args.views))
    rows = score_views(roots, views)
    scored = len(rows["density (DBSCAN count)"])
    print(f"{len(views)} {args.split} views ({scored} with DBSCAN roots); threshold {roots.threshold:g}, "
          f"eps {roots.eps:g} px, min_samples {roots.min_samples}")
    if scored:
        print(root_metrics_markdown(rows, RADII, "roots", (("roots/view", "roots", ".2f"),)))


if __name__ == "__main__":
    sys.exit(run_tool(main, "compare_matched_random"))
