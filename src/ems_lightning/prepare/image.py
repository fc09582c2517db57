"""Reading portraits and converting them to the grey level the model sees.

Every image of the preparation path is grey ``(H, W)`` or RGB ``(H, W, 3)`` in **RGB** channel order
(not OpenCV's BGR), as float32 in [0, 1]. The whole photo may instead stay uint8 or uint16
(:func:`as_photo`, ``load_image(keep_integer=True)``): the stages convert only what they read of it
(the detector its shrunken copy, the region the window its crop samples), so a 64-megapixel RGB photo
costs its 192 MB of uint8 rather than a 768 MB float32 copy.

Pixel (u, v): u = column to the right, v = row *down*; pixel centres on integers (see
:mod:`ems_lightning.geometry`).
"""

from __future__ import annotations

import math
from pathlib import Path

import cv2
import numpy as np

from ..errors import DataError

MIN_IMAGE_SIDE = 64
"""Smallest accepted width and height in pixels: below this a face is at most a few dozen
pixels wide and the Haar cascades (24x24 px face windows, 20x20 px eye windows inside the
face) cannot find the eyes."""


def _to_unit_float(image: np.ndarray, source: str) -> np.ndarray:
    """Integer or float pixels → float32 in [0, 1] (uint8 /255, uint16 /65535, floats clipped)."""
    if image.dtype == np.uint8:
        return image.astype(np.float32) / np.float32(255.0)
    if image.dtype == np.uint16:
        return image.astype(np.float32) / np.float32(65535.0)
    if image.dtype == np.bool_:
        return image.astype(np.float32)
    if np.issubdtype(image.dtype, np.integer):  # int8/int16/int32 (rare: some TIFFs)
        info = np.iinfo(image.dtype)
        return ((image.astype(np.float64) - info.min) / (info.max - info.min)).astype(np.float32)
    if np.issubdtype(image.dtype, np.floating):
        image = image.astype(np.float32, copy=False)
        lo, hi = float(image.min()), float(image.max())  # NaN propagates through min and max
        if not (math.isfinite(lo) and math.isfinite(hi)):
            raise DataError(f"{source}: image contains NaN or infinite values")
        # Already in range (e.g. the output of as_float_image, which every stage calls): no copy,
        # which matters for a 50-megapixel photo passed from stage to stage.
        return image if 0.0 <= lo and hi <= 1.0 else np.clip(image, 0.0, 1.0)
    raise DataError(f"{source}: unsupported pixel type {image.dtype}")


def as_float_image(image: np.ndarray, source: str = "image") -> np.ndarray:
    """Normalise an in-memory image to the preparation convention.

    Args:
        image: ``(H, W)``, ``(H, W, 1)``, ``(H, W, 3)`` RGB or ``(H, W, 4)`` RGBA; uint8, uint16,
            bool or float (floats are taken to be in [0, 1] and clipped).
        source: name used in error messages.

    Returns:
        float32 grey ``(H, W)`` or RGB ``(H, W, 3)`` in [0, 1]; RGBA is composited over white. An
        input that is already such an array is returned itself, not copied.

    Raises:
        DataError: on another shape, an empty image or non-finite values.
    """
    image = np.asarray(image)
    if image.ndim == 3 and image.shape[2] == 1:
        image = image[..., 0]
    if image.ndim not in (2, 3) or (image.ndim == 3 and image.shape[2] not in (3, 4)):
        raise DataError(f"{source}: expected an (H, W), (H, W, 3) or (H, W, 4) image, got shape {image.shape}")
    if image.size == 0:
        raise DataError(f"{source}: empty image")
    out = _to_unit_float(image, source)
    if out.ndim == 3 and out.shape[2] == 4:
        alpha = out[..., 3:4]
        out = out[..., :3] * alpha + (1.0 - alpha)  # straight alpha over a white background
    return np.ascontiguousarray(out, dtype=np.float32)


INTEGER_PHOTO_TYPES = (np.uint8, np.uint16)
"""Pixel types :func:`as_photo` keeps as they are (the types image files decode to)."""


def as_photo(image: np.ndarray, source: str = "image") -> np.ndarray:
    """A whole photo as the stages take it: checked like :func:`as_float_image`, but uint8 and uint16
    grey or RGB pixels are kept as they are (no float copy of the photo); anything else (RGBA, floats,
    other types) is :func:`as_float_image`'s result.

    Returns:
        grey ``(H, W)`` or RGB ``(H, W, 3)``: uint8 / uint16 as given, else float32 in [0, 1].

    Raises:
        DataError: as :func:`as_float_image`.
    """
    image = np.asarray(image)
    if image.ndim == 3 and image.shape[2] == 1:
        image = image[..., 0]
    integer = image.dtype in INTEGER_PHOTO_TYPES and (image.ndim == 2 or (image.ndim == 3 and image.shape[2] == 3))
    if integer and image.size:
        return np.ascontiguousarray(image)
    return as_float_image(image, source)


def to_gray(image: np.ndarray) -> np.ndarray:
    """Grey level ``(H, W)`` float32 in [0, 1] of a grey or RGB image (BT.601 weights, as OpenCV)."""
    image = as_float_image(image)
    if image.ndim == 2:
        return image
    return cv2.cvtColor(image, cv2.COLOR_RGB2GRAY)


def to_gray_u8(image: np.ndarray) -> np.ndarray:
    """``to_gray`` scaled to uint8 ``(H, W)`` (what the OpenCV cascades expect)."""
    return np.clip(np.rint(to_gray(image) * 255.0), 0, 255).astype(np.uint8)


def _check_whole_jpeg(path: Path) -> None:
    """Refuse a truncated or damaged JPEG. libjpeg (under ``cv2.imread``) only prints "Premature end of
    JPEG file" and fills the missing rows with grey, which would be reconstructed as if it were the photo;
    Pillow's decode raises instead. It decodes at 1/8 scale (JPEG's DCT scaling: 0.05 s for 48 MP), which
    still reads the whole stream. The file is opened with Pillow's JPEG plugin class itself rather than
    ``Image.open``, which skips Pillow's "decompression bomb" size limit (a 200 MP photo is a photo here;
    OpenCV decodes it next) without touching the process-wide ``Image.MAX_IMAGE_PIXELS``, so it is safe
    while other threads use Pillow.

    Raises:
        DataError: ``"<path>: a truncated or damaged JPEG (image file is truncated ...)"``.
    """
    with open(path, "rb") as handle:
        if handle.read(3) != b"\xff\xd8\xff":  # not a JPEG
            return
    from PIL import JpegImagePlugin

    try:
        with JpegImagePlugin.JpegImageFile(path) as image:
            image.draft(image.mode, (max(1, image.width // 8), max(1, image.height // 8)))
            image.load()  # reads the whole stream all the same, so a missing end is still found
    except Exception as err:  # OSError (truncated), SyntaxError / ValueError (damaged markers) and others
        raise DataError(f"{path}: a truncated or damaged JPEG ({err})") from None


PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
PNG_IEND = b"IEND\xaeB`\x82"
"""The IEND chunk's type and CRC: the last 8 bytes of every complete PNG."""


def _check_whole_png(path: Path) -> None:
    """Refuse a PNG that was cut short (no IEND chunk) or whose chunks fail their CRC before libpng sees
    it: libpng would print its own "libpng error: Read Error" or "bad adaptive filter value" line on
    stderr beside this one. The CRCs are checked by Pillow's ``verify`` (no decode: 0.02 s for 16 MP),
    opened with the PNG plugin class itself, as for JPEGs (no decompression-bomb limit).

    Raises:
        DataError: ``"<path>: a truncated PNG (no IEND chunk)"`` or ``"<path>: a damaged PNG (...)"``.
    """
    with open(path, "rb") as handle:
        if handle.read(len(PNG_SIGNATURE)) != PNG_SIGNATURE:
            return
        if PNG_IEND not in handle.read():  # a complete PNG may carry bytes after IEND, so not just the end
            raise DataError(f"{path}: a truncated PNG (no IEND chunk)")
    from PIL import PngImagePlugin

    try:
        with PngImagePlugin.PngImageFile(path) as image:
            image.verify()
    except Exception as err:  # SyntaxError "broken PNG file (bad header checksum ...)" and others
        raise DataError(f"{path}: a damaged PNG ({err})") from None


_CV_LOGGING = getattr(cv2.utils, "logging", None)  # OpenCV 5; OpenCV 4 has cv2.getLogLevel / cv2.setLogLevel
CV_LOG_LEVEL_SILENT = 0
"""OpenCV's ``LOG_LEVEL_SILENT`` (0 in OpenCV 4 and 5)."""


def cv_log_level() -> int:
    """OpenCV's current log level (``cv2.utils.logging`` in OpenCV 5, ``cv2.getLogLevel`` in OpenCV 4)."""
    return int(_CV_LOGGING.getLogLevel() if _CV_LOGGING is not None else cv2.getLogLevel())


def set_cv_log_level(level: int) -> None:
    """Set OpenCV's log level (see :func:`cv_log_level`)."""
    (_CV_LOGGING.setLogLevel if _CV_LOGGING is not None else cv2.setLogLevel)(int(level))


def _imread(path: Path, flags: int) -> np.ndarray | None:
    """``cv2.imread`` with OpenCV's own log lines silenced (its decoders print ``[ERROR:0@...]`` lines
    for damaged TIFF/BMP/JP2 files; the caller reports one line) and its exceptions as a DataError."""
    level = cv_log_level()
    set_cv_log_level(CV_LOG_LEVEL_SILENT)
    try:
        return cv2.imread(str(path), flags)
    except cv2.error as err:  # e.g. a header claiming 100000x100000 px: OpenCV's size check
        if "CV_IO_MAX_IMAGE_PIXELS" in str(err):
            raise DataError(f"{path}: image too large to decode (its header claims more pixels than OpenCV's "
                            "limit, CV_IO_MAX_IMAGE_PIXELS = 2**30)") from None
        raise DataError(f"{path}: not an image (cannot decode: {' '.join(str(err).split())})") from None
    finally:
        set_cv_log_level(level)


def load_image(path: str | Path, min_side: int = MIN_IMAGE_SIDE, keep_integer: bool = False) -> np.ndarray:
    """Read a portrait from disk.

    Decoded with ``cv2.imread``. Images without alpha are decoded with
    ``IMREAD_ANYDEPTH | IMREAD_ANYCOLOR``, so 16-bit depth and single-channel files are kept
    *and* a JPEG's EXIF orientation is applied (``IMREAD_UNCHANGED`` would ignore it); images
    with an alpha channel keep the ``IMREAD_UNCHANGED`` decode and are composited over white.

    Args:
        path: image file (any format OpenCV decodes: PNG, JPEG, TIFF, BMP, WebP, ...).
        min_side: smallest accepted width and height, pixels.
        keep_integer: return 8- and 16-bit grey and RGB pixels as uint8 / uint16 (:func:`as_photo`)
            instead of float32, for :meth:`~.prepare.Preparation.prepare`, which converts only what it
            reads; images with alpha are composited and returned as float32 all the same.

    Returns:
        float32 in [0, 1]: grey ``(H, W)`` for single-channel files, else RGB ``(H, W, 3)``
        (RGB order). 8-bit values are divided by 255, 16-bit values by 65535. With ``keep_integer``,
        the decoded uint8 / uint16 values instead.

    Raises:
        DataError: ``"<path>: file not found"``, ``"<path>: empty file (0 bytes), not an image"``,
            ``"<path>: not an image (cannot decode)"``, ``"<path>: a truncated or damaged JPEG (...)"``,
            ``"<path>: a truncated PNG (no IEND chunk)"``, ``"<path>: a damaged PNG (...)"``,
            ``"<path>: image too large to decode (...)"`` (a header beyond OpenCV's pixel limit),
            ``"<path>: empty image"`` or
            ``"<path>: image too small (WxH px, need at least NxN)"``.
    """
    path = Path(path)
    if not path.is_file():
        raise DataError(f"{path}: file not found")
    if path.stat().st_size == 0:
        raise DataError(f"{path}: empty file (0 bytes), not an image")
    _check_whole_jpeg(path)
    _check_whole_png(path)
    raw = _imread(path, cv2.IMREAD_UNCHANGED)
    if raw is None:
        raise DataError(f"{path}: not an image (cannot decode)")
    if raw.size == 0:
        raise DataError(f"{path}: empty image")
    has_alpha = raw.ndim == 3 and raw.shape[2] == 4
    if not has_alpha:
        del raw  # not kept alive during the second decode (192 MB of a 64-megapixel RGB photo)
        raw = _imread(path, cv2.IMREAD_ANYDEPTH | cv2.IMREAD_ANYCOLOR)
        if raw is None or raw.size == 0:  # not seen in practice: fall back to the first decode
            raw = _imread(path, cv2.IMREAD_UNCHANGED)
    h, w = raw.shape[:2]
    if min(h, w) < min_side:
        raise DataError(f"{path}: image too small ({w}x{h} px, need at least {min_side}x{min_side})")
    if raw.ndim == 3 and raw.shape[2] == 1:
        raw = raw[..., 0]
    if raw.ndim == 3:
        code = cv2.COLOR_BGRA2RGBA if raw.shape[2] == 4 else cv2.COLOR_BGR2RGB
        raw = cv2.cvtColor(raw, code, dst=raw)  # in place: no second copy of the photo
    return as_photo(raw, source=str(path)) if keep_integer else as_float_image(raw, source=str(path))


__all__ = [
    "INTEGER_PHOTO_TYPES", "MIN_IMAGE_SIDE", "as_float_image", "as_photo", "load_image", "to_gray", "to_gray_u8",
]
