"""Write perturbed copies of a portrait, to see how ``reconstruct`` holds up beyond one photo.

With no real portraits with known eyebrows at hand, the variants of one photo are a robustness check:
the mirror image, rotations, a smaller and a larger copy, darker and brighter tones (gamma), a
strong JPEG compression and sensor-like noise. Each variant is a PNG named after its perturbation
(the JPEG one is decoded back first, so the folder holds one format), written with OpenCV. Then::

    .venv/bin/python tools/photo_variants.py photo.png variants/
    .venv/bin/python -m ems_lightning reconstruct input=variants out=variants_out
    .venv/bin/python tools/measure_growth_directions.py variants_out/*/

Frames: pixels (u right, v down); rotations are about the image centre, positive = counter-clockwise
on screen, with the uncovered corners filled by replicating the border.

Usage:
    .venv/bin/python tools/photo_variants.py PHOTO OUT_DIR [--seed 0]
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable
from pathlib import Path

import cv2
import numpy as np

from ems_lightning.errors import EMSUserError
from ems_lightning.prepare import load_image
from ems_lightning.utils.atomic import atomic_path


def _rotate(degrees: float) -> Callable[[np.ndarray, np.random.Generator], np.ndarray]:
    def apply(img: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        h, w = img.shape[:2]
        m = cv2.getRotationMatrix2D(((w - 1) / 2, (h - 1) / 2), degrees, 1.0)
        return cv2.warpAffine(img, m, (w, h), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    return apply


def _scale(factor: float) -> Callable[[np.ndarray, np.random.Generator], np.ndarray]:
    def apply(img: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        h, w = img.shape[:2]
        interp = cv2.INTER_AREA if factor < 1 else cv2.INTER_CUBIC
        return cv2.resize(img, (round(w * factor), round(h * factor)), interpolation=interp)
    return apply


def _gamma(g: float) -> Callable[[np.ndarray, np.random.Generator], np.ndarray]:
    return lambda img, rng: np.clip(img, 0.0, 1.0) ** g


def _jpeg(quality: int) -> Callable[[np.ndarray, np.random.Generator], np.ndarray]:
    def apply(img: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        ok, buf = cv2.imencode(".jpg", _to_u8(img), [cv2.IMWRITE_JPEG_QUALITY, quality])
        return cv2.imdecode(buf, cv2.IMREAD_UNCHANGED).astype(np.float32) / 255.0
    return apply


def _noise(std: float) -> Callable[[np.ndarray, np.random.Generator], np.ndarray]:
    return lambda img, rng: np.clip(img + rng.normal(0.0, std, img.shape).astype(np.float32), 0.0, 1.0)


VARIANTS: dict[str, Callable[[np.ndarray, np.random.Generator], np.ndarray]] = {
    "original": lambda img, rng: img,
    "mirror": lambda img, rng: img[:, ::-1],
    "rotate_plus8": _rotate(8.0),
    "rotate_minus8": _rotate(-8.0),
    "scale_0.6": _scale(0.6),
    "scale_1.6": _scale(1.6),
    "gamma_0.6": _gamma(0.6),
    "gamma_1.6": _gamma(1.6),
    "jpeg_q25": _jpeg(25),
    "noise_0.03": _noise(0.03),
}
"""Name → perturbation of a float image in [0, 1] (grey or channel-last, OpenCV's BGR order)."""


def _to_u8(img: np.ndarray) -> np.ndarray:
    return np.clip(np.rint(img * 255.0), 0, 255).astype(np.uint8)


def write_variants(photo: Path, out: Path, seed: int = 0) -> list[Path]:
    """Write every :data:`VARIANTS` entry of ``photo`` as ``out/<name>.png``; returns the paths."""
    rgb = load_image(photo)  # float32 RGB or grey in [0, 1]
    bgr = rgb[..., ::-1] if rgb.ndim == 3 else rgb
    out.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(seed)
    written = []
    for name, perturb in VARIANTS.items():
        path = out / f"{name}.png"
        ok, buf = cv2.imencode(".png", _to_u8(np.ascontiguousarray(perturb(bgr, rng))))
        if not ok:
            raise OSError(f"{path}: could not encode")
        with atomic_path(path) as tmp:  # a killed run leaves no half-written variant
            tmp.write_bytes(buf.tobytes())
        written.append(path)
    return written


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("photo", type=Path)
    parser.add_argument("out", type=Path, help="folder for the variants (created)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the noise variant")
    args = parser.parse_args()
    try:
        paths = write_variants(args.photo, args.out, args.seed)
    except (EMSUserError, OSError) as err:
        print(f"photo_variants: error: {err}", file=sys.stderr)
        return 2
    print(f"{len(paths)} variants -> {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
