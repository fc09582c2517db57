"""Where does ``density_count``'s gain over random roots come from: the network, or K-Means?

``density_count`` places ``round(Σ density)`` K-Means centres on the density map and lifts them.
Two things can make it beat uniform random roots: the RootFinder's density (where the roots are
dense or sparse) and K-Means itself (its centres are evenly spaced, random samples clump). This
script separates them by running the same extraction (threshold, K-Means weights
``density ** weight_power``, seed) and the same lifting on four inputs per view:

- ``predicted``: the RootFinder's mask-gated density, i.e. ``density_count`` itself;
- ``flat in mask``: a flat density over the fiber mask with the predicted integral. It keeps
  K-Means' spacing and the count but drops everything the network says about *where*;
- ``ground truth``: the ground-truth density, the best a RootFinder could predict (upper bound);
- ``ground truth, blurred σ = S px`` (``--blur S`` or ``--blur 1,3,5``; default 3): the ground truth with its
  per-root peaks smoothed away by a Gaussian. It keeps where the roots are dense at the scale of the
  radii (φ = 0.04 is about 12 px at 384×160) and drops which pixel each root sits on, so it tells
  whether the predicted map falls short in its coarse layout or only in per-root detail;
- ``ground truth, i.i.d. samples``: as many roots as the ground-truth integral drawn independently
  from the ground-truth density (a pixel with probability ∝ its density, jittered within it). It
  keeps the perfect layout and drops K-Means' even spacing;
- ``ground-truth 2D roots``: the true 2D roots themselves, lifted with no density and no
  extraction. What is left is the lifting's own error (occluded roots land on the nearest
  visible sample), the floor of every 2D strategy;
- ``random in mask``: uniform random mask pixels, the predicted count (the paper's baseline).

It prints the mean DCD / NDE at φ = 0.04, 0.02, 0.01 against the ground-truth roots, the roots per
view, and the mean squared error of each map against the ground-truth density (none for the
last three rows, which extract no roots from a map). Run it on the
validation split: the test split is for the tables.

Usage:
    .venv/bin/python tools/ablate_root_density.py [--views 12] [--split val] ckpt.rootfinder=R [OVERRIDE ...]
"""

from __future__ import annotations

import sys
import warnings

import numpy as np
from scipy.ndimage import gaussian_filter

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
from ems_lightning.strategies.root_extraction import count_from_integral
from ems_lightning.strategies.roots import random_mask_points, view_rng


def uniform_in_mask(mask: np.ndarray, total: float) -> np.ndarray:
    """A flat density (H, W) over ``mask`` (H, W, bool) that integrates to ``total`` (zeros for an empty mask)."""
    area = int(mask.sum())
    return mask * (float(total) / area) if area else np.zeros(mask.shape)


def blurred(density: np.ndarray, sigma: float) -> np.ndarray:
    """``density`` (H, W) convolved with a Gaussian of ``sigma`` px, zero beyond the image. The integral,
    and so the ``density_count`` count, stays that of ``density`` up to the mass blurred off the image."""
    return gaussian_filter(np.asarray(density, dtype=np.float64), sigma, mode="constant")


def sampled_from(density: np.ndarray, count: int, rng: np.random.Generator) -> np.ndarray:
    """``count`` independent 2D points (count, 2) as (u, v) drawn from ``density`` (H, W, >= 0): a pixel
    with probability ∝ its density, jittered uniformly within it. Zero points for ``count <= 0`` or an
    all-zero map."""
    weights = np.clip(np.asarray(density, dtype=np.float64), 0.0, None).ravel()
    if count <= 0 or weights.sum() <= 0:
        return np.zeros((0, 2))
    rows, cols = np.divmod(rng.choice(weights.size, size=count, p=weights / weights.sum()), density.shape[1])
    return np.stack([cols, rows], 1) + rng.uniform(-0.5, 0.5, (count, 2))


def main() -> None:
    parser = view_tool_parser(__doc__.splitlines()[0])
    parser.add_argument("--blur", type=comma_positive_floats, default=[3.0], metavar="S[,S...]",
                        help="also score the ground truth blurred by Gaussians of these sigmas, px (default 3)")
    args = parser.parse_args()
    warnings.simplefilter("ignore", RuntimeWarning)
    cfg, dm = evaluate_config_and_data(["pipeline/roots=density_count", *args.overrides])
    roots = build_stage("roots", cfg.pipeline.roots)
    blurs_by_name = {f"ground truth, blurred σ = {s:g} px": s for s in args.blur}
    names = ("predicted", "flat in mask", "ground truth", *blurs_by_name, "ground truth, i.i.d. samples",
             "ground-truth 2D roots", "random in mask")
    rows: dict[str, list[dict]] = {name: [] for name in names}
    views = list(iter_views(dm, args.split, args.views))
    for view in views:
        mask = view.orientation[0].numpy() > 0.5
        predicted = roots.gated_density(view.orientation)
        truth = view.item["density"][0].numpy()
        gt_roots = view.item["fibers"][:, 0].double().numpy()
        maps = {"predicted": predicted, "flat in mask": uniform_in_mask(mask, predicted.sum()),
                "ground truth": truth}
        maps.update({name: blurred(truth, sigma) for name, sigma in blurs_by_name.items()})
        for name, density in maps.items():
            uv = roots.roots_2d(density)[0]  # the density_count rule: integral count, K-Means
            row = root_metrics(roots.lift(view.head, uv, view.camera), gt_roots, RADII)
            rows[name].append({**row, "roots": len(uv), "mse": float(((density - truth) ** 2).mean())})
        mapless = {  # each draw from its own generator, so the random row is the one `random` would give
            "ground truth, i.i.d. samples": sampled_from(truth, count_from_integral(truth), view_rng(roots.seed, mask)),
            "ground-truth 2D roots": view.item["roots2d"][:, :2].double().numpy(),
            "random in mask": random_mask_points(mask, count_from_integral(predicted), view_rng(roots.seed, mask)),
        }
        for name, uv in mapless.items():
            row = root_metrics(roots.lift(view.head, uv, view.camera), gt_roots, RADII)
            rows[name].append({**row, "roots": len(uv), "mse": float("nan")})
    print(f"{len(views)} {args.split} views; threshold {roots.threshold:g}, "
          f"K-Means weights density^{roots.weight_power:g}")
    print(root_metrics_markdown(rows, RADII, "input", (("roots/view", "roots", ".0f"),
                                                       ("MSE vs ground-truth density", "mse", ".4g"))))


if __name__ == "__main__":
    sys.exit(run_tool(main, "ablate_root_density"))
