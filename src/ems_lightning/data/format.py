"""The on-disk dataset format (EBStore-style), shared by the generator and real data.

::

    DIR/
      dataset.json                  format, splits, generator config + hash, content hash
      heads/<name>.ply              head meshes, each with <name>.brow.npy (V,) bool
      models/<model>/
        fibers.npy                  (N, 20, 3) float32, root first, world units
        meta.json                   identity, split, flip, style, head (path relative to DIR)
        views/<k>/
          camera.json               {"P": 3×4 list, "width": W, "height": H}
          orientation.png           RGB: R = mask, G = (cos 2θ+1)/2, B = (sin 2θ+1)/2
          mask.png                  fiber mask (0/255)
          photo.png                 grey synthetic photo
          roots2d.npy               (N, 3) float32: u, v, visible — same order as fibers.npy

``dataset.json`` keys: ``format`` (``"ems-ebstore"``), ``format_version``,
``splits`` (``{"train": [model, ...], "val": [...], "test": [...]}``), and for
generated data ``generator`` (the config), ``config_hash`` and ``content_hash``
(SHA-256 over every file's relative path and bytes, in sorted order). The ground-truth
density map is derived from ``roots2d.npy`` when loading (see :mod:`.density`).
"""

from __future__ import annotations

import hashlib
import io
import json
from collections import Counter
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from ..errors import DataError
from ..geometry.camera import Camera
from ..geometry.fibers import NUM_FIBER_POINTS
from ..utils.hashing import combined_sha256

FORMAT_NAME = "ems-ebstore"
FORMAT_VERSION = 1


# ---------------------------------------------------------------- encoding
def png_bytes(image: np.ndarray, rgb: bool = False) -> bytes:
    """PNG bytes of an (H, W) or (H, W, 3) uint8 image (``rgb=True``: channels are R, G, B)."""
    img = image[..., ::-1] if rgb and image.ndim == 3 else image
    ok, buf = cv2.imencode(".png", np.ascontiguousarray(img))
    if not ok:
        raise DataError("cannot encode PNG")
    return buf.tobytes()


def npy_bytes(array: np.ndarray) -> bytes:
    """The ``.npy`` bytes of ``array`` (never pickled)."""
    bio = io.BytesIO()
    np.save(bio, array, allow_pickle=False)
    return bio.getvalue()


def json_bytes(data) -> bytes:
    return (json.dumps(data, indent=1, sort_keys=True) + "\n").encode()


class ContentWriter:
    """Writes files under a root and accumulates their hash for ``content_hash``."""

    def __init__(self, root: Path) -> None:
        self.root = Path(root)
        self._digests: dict[str, str] = {}

    def write(self, rel: str, data: bytes) -> None:
        path = self.root / rel
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_bytes(data)
        self._digests[rel] = hashlib.sha256(data).hexdigest()

    def content_hash(self) -> str:
        return combined_sha256(self._digests)


# ----------------------------------------------------------------- reading
def read_json(path: Path) -> dict:
    """A JSON object file as a dict; a missing, unreadable or non-object file is a :class:`DataError` naming it."""
    if not path.is_file():
        raise DataError(f"{path}: file not found")
    try:
        data = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as err:
        raise DataError(f"{path}: not valid JSON ({err})") from None
    if not isinstance(data, dict):
        raise DataError(f"{path}: expected a JSON object")
    return data


def _is_folder_name(name) -> bool:
    """A plain folder name (a string without separators, not ``.`` or ``..``)."""
    return isinstance(name, str) and name not in ("", ".", "..") and Path(name).name == name


def read_dataset_index(root: Path) -> dict:
    """``dataset.json`` of ``root``, checked for format, splits and (when present) views_per_model."""
    root = Path(root)
    if not root.is_dir():
        raise DataError(f"{root}: dataset folder not found")
    index = read_json(root / "dataset.json")
    if index.get("format") != FORMAT_NAME:
        raise DataError(f"{root / 'dataset.json'}: format must be '{FORMAT_NAME}', got {index.get('format')!r}")
    splits = index.get("splits")
    if not isinstance(splits, dict) or not all(
        isinstance(models, list) and all(map(_is_folder_name, models)) for models in splits.values()
    ):
        raise DataError(f"{root / 'dataset.json'}: 'splits' must map split names to lists of model folder names")
    per_model = index.get("views_per_model")  # optional: hand-made datasets may number their views freely
    if per_model is not None and (isinstance(per_model, bool) or not isinstance(per_model, int) or per_model < 1):
        raise DataError(f"{root / 'dataset.json'}: views_per_model must be a positive integer, got {per_model!r}")
    version = index.get("format_version", FORMAT_VERSION)  # hand-made datasets may leave it out
    if version != FORMAT_VERSION:
        raise DataError(f"{root / 'dataset.json'}: format_version {version!r}; this version of ems_lightning reads "
                        f"format_version {FORMAT_VERSION}")
    test = set(splits.get("test") or ())
    for split, models in splits.items():
        twice = next((m for m, n in Counter(models).items() if n > 1), None)
        if twice is not None:  # its views would count twice
            raise DataError(f"{root / 'dataset.json'}: model {twice!r} is listed twice in split {split!r}")
        # validating on training models is allowed (the paper does); the test split must stand apart
        shared = sorted(test.intersection(models)) if split != "test" else []
        if shared:  # the test metrics would be measured on models that split also holds
            raise DataError(f"{root / 'dataset.json'}: model {shared[0]!r} is listed in both 'test' and {split!r}")
    return index


def read_fibers(path: Path) -> np.ndarray:
    """``fibers.npy`` as (N, 20, 3) float32."""
    arr = _read_npy(path)
    if arr.ndim != 3 or arr.shape[1:] != (NUM_FIBER_POINTS, 3):
        raise DataError(f"{path}: expected shape (N, {NUM_FIBER_POINTS}, 3), got {arr.shape}")
    if len(arr) == 0:
        raise DataError(f"{path}: no fibers")
    if not np.all(np.isfinite(arr)):
        raise DataError(f"{path}: contains NaN or infinite values")
    return arr.astype(np.float32, copy=False)


def _read_npy(path: Path) -> np.ndarray:
    if not path.is_file():
        raise DataError(f"{path}: file not found")
    try:
        arr = np.load(path, allow_pickle=False)
    except Exception as err:  # numpy raises ValueError/OSError/EOFError on corrupt files
        raise DataError(f"{path}: cannot read ({err})") from None
    if arr.dtype.kind not in "fiu":
        raise DataError(f"{path}: expected a numeric array, got dtype {arr.dtype}")
    return arr


def read_image(path: Path, color: bool) -> np.ndarray:
    """An 8-bit PNG: (H, W, 3) RGB when ``color`` else (H, W)."""
    if not path.is_file():
        raise DataError(f"{path}: file not found")
    if color and _png_colour_type(path) in (0, 4):  # IMREAD_COLOR would copy the grey into all three channels
        raise DataError(f"{path}: a grey PNG; expected RGB (R = mask, G/B = the orientation's cos 2θ / sin 2θ)")
    img = cv2.imread(str(path), cv2.IMREAD_COLOR if color else cv2.IMREAD_GRAYSCALE)
    if img is None:
        raise DataError(f"{path}: cannot decode image")
    return img[..., ::-1].copy() if color else img


def _png_colour_type(path: Path) -> int | None:
    """The colour type of a PNG's IHDR (0 grey, 2 RGB, 3 palette, 4 grey + alpha, 6 RGBA), None if not a PNG."""
    try:
        with open(path, "rb") as handle:
            head = handle.read(26)
    except OSError:
        return None
    return head[25] if len(head) == 26 and head[:8] == b"\x89PNG\r\n\x1a\n" and head[12:16] == b"IHDR" else None


@dataclass
class ViewFiles:
    """One view as read from disk (numpy, no derived data)."""

    camera: Camera
    orientation_rgb: np.ndarray  # (H, W, 3) uint8
    mask: np.ndarray  # (H, W) uint8
    photo: np.ndarray | None  # (H, W) uint8
    roots2d: np.ndarray  # (N, 3) float32


def read_view(view_dir: Path, num_fibers: int | None = None, need_photo: bool = True) -> ViewFiles:
    """Read and validate ``views/<k>/``; ``num_fibers`` checks ``roots2d.npy`` against ``fibers.npy``."""
    camera = Camera.from_json(read_json(view_dir / "camera.json"), source=str(view_dir / "camera.json"))
    orient = read_image(view_dir / "orientation.png", color=True)
    mask = read_image(view_dir / "mask.png", color=False)
    size = (camera.height, camera.width)
    for name, img in (("orientation.png", orient), ("mask.png", mask)):
        if img.shape[:2] != size:
            raise DataError(f"{view_dir / name}: size {img.shape[1]}x{img.shape[0]} != camera {size[1]}x{size[0]}")
    if not (mask > 127).any():
        raise DataError(f"{view_dir / 'mask.png'}: the fiber mask is empty")
    photo = None
    if need_photo:
        photo = read_image(view_dir / "photo.png", color=False)
        if photo.shape != size:
            raise DataError(f"{view_dir / 'photo.png'}: size does not match camera.json")
    roots = _read_npy(view_dir / "roots2d.npy")
    if roots.ndim != 2 or roots.shape[1] != 3:
        raise DataError(f"{view_dir / 'roots2d.npy'}: expected shape (N, 3), got {roots.shape}")
    if num_fibers is not None and len(roots) != num_fibers:
        raise DataError(f"{view_dir / 'roots2d.npy'}: {len(roots)} roots for {num_fibers} fibers")
    if not np.all(np.isfinite(roots)):
        raise DataError(f"{view_dir / 'roots2d.npy'}: contains NaN or infinite values")
    return ViewFiles(camera, orient, mask, photo, roots.astype(np.float32, copy=False))
