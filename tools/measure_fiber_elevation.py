"""Do grown fibers leave the skin, or dive into the head? The first step's elevation over the skin.

For every fiber grown with the paper's Syn (``synthesis.skin_clearance=null``: no skin constraint),
the elevation is the angle between its first segment and the skin's tangent plane at its root,
positive away from the head. The script prints, per source, the fibers, the median elevation
(degrees) and the share of fibers whose first step points into the head. It runs the reconstruct
task's pipeline (default: the bundled weights) on:

- ``photo``: a portrait through the reconstruct task's preparation (``--photo PATH``; default
  ``skimage.data.astronaut()``), on the template head that the preparation places;
- ``synthetic``: every ``--every``-th of the first ``--views`` views of ``--split``, each on its own
  head, with its rendered orientation map (the evaluate task's default);

and on three controls, each the synthetic source with one thing of the photo's changed, to find
which one turns the fibers inward: ``synthetic, gabor`` (the orientation map estimated from the
view's photo, as for a portrait), ``synthetic, sparse mask`` (a random ``--mask-keep`` share of the
fiber pixels kept, to reach a real brow's thinner mask) and ``synthetic, template head`` (grown on
the photo's template head instead of the view's own). Ground-truth fibers are the reference.

Usage:
    .venv/bin/python tools/measure_fiber_elevation.py [--photo PATH] [--views 36] [--every 3]
        [--split test] [--mask-keep 0.3] [OVERRIDE ...]   (Hydra overrides of the reconstruct config, e.g. ckpt.*)
"""

from __future__ import annotations

import argparse
import sys
import warnings

import numpy as np
import torch

from ems_lightning.config_paths import load_config
from ems_lightning.evaluation.views import evaluate_config_and_data, iter_views, run_tool
from ems_lightning.geometry.head import Head
from ems_lightning.pipeline import EyebrowPipeline


def first_step_elevation(points: torch.Tensor, counts: torch.Tensor, head: Head) -> np.ndarray:
    """Elevation (degrees) of each fiber's first segment over the skin's tangent plane at its root.

    Args:
        points: ``(n, T, 3)`` fibers, root first (world units); counts: ``(n,)`` valid points.
        head: the head they grow on; normals from its 50k brow-region samples (as the root lifting).

    Returns:
        ``(m,)`` degrees for the ``m`` fibers with at least two points; positive = away from the head.
    """
    p = points.double().numpy()[counts.numpy() >= 2]
    step = p[:, 1] - p[:, 0]
    step /= np.linalg.norm(step, axis=1, keepdims=True)
    _, normal, _ = head.brow_samples(50_000).closest(p[:, 0])
    return np.degrees(np.arcsin(np.clip((step * normal).sum(1), -1.0, 1.0)))


def summary(name: str, elevations: list[np.ndarray]) -> str:
    e = np.concatenate(elevations)
    return f"| {name} | {len(e)} | {np.median(e):.1f} | {100 * (e < 0).mean():.1f} % |"


def reconstruct_config(overrides: list[str]):
    """The reconstruct config (default: the bundled weights) grown the paper's way (no skin constraint)."""
    return load_config("reconstruct", ["input=unused", "out=unused", *overrides, "synthesis.skin_clearance=null"])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--photo", default=None, help="a portrait (default: skimage.data.astronaut())")
    parser.add_argument("--views", type=int, default=36)
    parser.add_argument("--every", type=int, default=3)
    parser.add_argument("--split", default="test")
    parser.add_argument("--mask-keep", type=float, default=0.3)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("overrides", nargs="*", help="Hydra overrides of the reconstruct config")
    args = parser.parse_args()
    warnings.simplefilter("ignore", RuntimeWarning)
    from ems_lightning.prepare import Preparation, load_image

    cfg = reconstruct_config(args.overrides)
    pipe = EyebrowPipeline.from_config(cfg.pipeline, cfg.synthesis)
    if args.photo is None:
        import skimage.data

        image, source = skimage.data.astronaut(), "skimage.data.astronaut()"
    else:
        image, source = load_image(args.photo, keep_integer=True), args.photo  # as reconstruct reads it
    prepared = Preparation.from_config(cfg.prepare).prepare(image, source=source)
    eyebrow = pipe.reconstruct(prepared.orientation, prepared.camera, prepared.head)
    rows = {"photo": [first_step_elevation(eyebrow.fibers.points, eyebrow.fibers.counts, prepared.head)]}

    rng = np.random.default_rng(args.seed)
    for source_name, orientation_source in (("synthetic", "rendered"), ("synthetic, gabor", "gabor")):
        _, dm = evaluate_config_and_data([f"data.orientation_source={orientation_source}"])
        dm.setup("test")
        split = dm.splits.get(args.split, args.split)
        for k, view in enumerate(iter_views(dm, split, args.views)):
            if k % args.every:
                continue
            grown = {source_name: (view.orientation, view.head)}
            if orientation_source == "rendered":
                sparse = view.orientation.clone()
                fiber = sparse[0] > 0.5
                sparse[:, fiber & torch.from_numpy(rng.random(tuple(fiber.shape)) >= args.mask_keep)] = 0.0
                grown["synthetic, sparse mask"] = (sparse, view.head)
                grown["synthetic, template head"] = (view.orientation, prepared.head)
                gt = view.item["fibers"]
                rows.setdefault("ground truth", []).append(
                    first_step_elevation(gt, torch.full((len(gt),), gt.shape[1]), view.head))
            for name, (orientation, head) in grown.items():
                eb = pipe.reconstruct(orientation, view.camera, head)
                rows.setdefault(name, []).append(first_step_elevation(eb.fibers.points, eb.fibers.counts, head))
    print(f"photo: {source}; synthetic: 1 in {args.every} of the first {args.views} {args.split} views; "
          f"sparse mask keeps {args.mask_keep:g} of the fiber pixels")
    print("| source | fibers | median elevation (deg) | first step into the head |")
    print("|---|---|---|---|")
    for name, elevations in rows.items():
        print(summary(name, elevations))


if __name__ == "__main__":
    sys.exit(run_tool(main, "measure_fiber_elevation"))
