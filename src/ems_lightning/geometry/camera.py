"""Pinhole cameras, look-at, views on a sphere, projection.

A camera is one 3×4 projection ``P = K [R | t]`` mapping homogeneous world points
to homogeneous pixels (see :mod:`ems_lightning.geometry` for the frames). Any 2D
image transform ``A`` (3×3, pixel → pixel) applied by augmentation is composed as
``A @ P`` so that :func:`project` keeps landing on the transformed pixels.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch

from ..errors import ConfigError, DataError


def look_at(eye: np.ndarray, target: np.ndarray, up: np.ndarray = (0.0, 1.0, 0.0)) -> np.ndarray:
    """World → camera extrinsics ``[R | t]`` (3, 4) for an OpenCV camera at ``eye`` looking at ``target``.

    The camera's +z axis points from ``eye`` to ``target``; its +y axis (image down)
    is as close as possible to ``-up``.
    """
    eye = np.asarray(eye, dtype=np.float64)
    target = np.asarray(target, dtype=np.float64)
    up = np.asarray(up, dtype=np.float64)
    forward = target - eye
    norm = np.linalg.norm(forward)
    if norm < 1e-12:
        raise ConfigError("camera: eye and target coincide")
    forward /= norm
    right = np.cross(forward, up)
    if np.linalg.norm(right) < 1e-9:
        raise ConfigError("camera: the up vector is parallel to the viewing direction")
    right /= np.linalg.norm(right)
    down = np.cross(forward, right)
    rot = np.stack([right, down, forward])  # rows: camera axes in world coordinates
    trans = -rot @ eye
    return np.concatenate([rot, trans[:, None]], axis=1)


def intrinsics(focal: float, width: int, height: int) -> np.ndarray:
    """Square-pixel intrinsics (3, 3) with the principal point at the image centre.

    The centre is ``((W-1)/2, (H-1)/2)`` because pixel centres sit on integers.
    """
    return np.array(
        [[focal, 0.0, (width - 1) / 2.0], [0.0, focal, (height - 1) / 2.0], [0.0, 0.0, 1.0]]
    )


@dataclass
class Camera:
    """A view: projection ``P`` (3, 4), image ``width``/``height`` in pixels.

    ``P`` maps world points (x, y, z, 1) to homogeneous pixels (u·w, v·w, w) where
    ``w`` is the depth along the optical axis (positive in front of the camera).
    """

    P: np.ndarray
    width: int
    height: int

    def __post_init__(self) -> None:
        self.P = np.asarray(self.P, dtype=np.float64)
        if self.P.shape != (3, 4):
            raise DataError(f"camera: P must be 3x4, got shape {self.P.shape}")
        if not np.all(np.isfinite(self.P)):
            raise DataError("camera: P contains NaN or infinite values")
        if np.linalg.cond(self.P[:, :3]) > 1e12:  # no finite centre: not a perspective camera
            raise DataError("camera: the left 3x3 block of P is singular (a perspective camera needs it invertible)")
        if int(self.width) <= 0 or int(self.height) <= 0:
            raise DataError(f"camera: width/height must be positive, got {self.width}x{self.height}")
        self.width, self.height = int(self.width), int(self.height)

    @classmethod
    def from_look_at(
        cls, eye, target, focal: float, width: int, height: int, up=(0.0, 1.0, 0.0)
    ) -> Camera:
        return cls(intrinsics(focal, width, height) @ look_at(eye, target, up), width, height)

    @property
    def center(self) -> np.ndarray:
        """Camera centre in world coordinates (3,): the null space of ``P``."""
        m, p4 = self.P[:, :3], self.P[:, 3]
        return -np.linalg.solve(m, p4)

    def transformed(self, image_transform: np.ndarray, width: int | None = None, height: int | None = None):
        """The camera seen through a 2D pixel transform (3, 3) (crop, resize, rotation, flip)."""
        return Camera(
            compose_image_transform(self.P, image_transform), width or self.width, height or self.height
        )

    def to_json(self) -> dict:
        return {"P": self.P.tolist(), "width": self.width, "height": self.height}

    @classmethod
    def from_json(cls, data: dict, source: str = "camera.json") -> Camera:
        try:
            size = {key: data[key] for key in ("width", "height")}
            for key, value in size.items():
                if isinstance(value, bool) or not isinstance(value, int):  # 383.7, true, Infinity, "384"
                    raise DataError(f"camera: {key} must be a whole number of pixels, got {value!r}")
            return cls(np.asarray(data["P"], dtype=np.float64), size["width"], size["height"])
        except DataError as err:
            raise DataError(f"{source}: {str(err).removeprefix('camera: ')}") from None
        except (KeyError, TypeError, ValueError) as err:
            raise DataError(f"{source}: needs keys P (3x4 list), width, height ({err})") from None


def views_on_sphere(
    target: np.ndarray,
    radius: float,
    azimuth_deg: np.ndarray,
    polar_deg: np.ndarray,
    focal: float,
    width: int,
    height: int,
) -> list[Camera]:
    """Cameras on a sphere of ``radius`` around ``target``, all looking at ``target``.

    Azimuth rotates about +y (positive toward +x); polar offsets tilt toward +y
    (positive = camera above the target). (0, 0) is the frontal camera on +z.
    """
    cams = []
    for az, po in zip(np.atleast_1d(azimuth_deg), np.atleast_1d(polar_deg), strict=True):
        a, p = math.radians(float(az)), math.radians(float(po))
        offset = radius * np.array([math.sin(a) * math.cos(p), math.sin(p), math.cos(a) * math.cos(p)])
        cams.append(Camera.from_look_at(np.asarray(target) + offset, target, focal, width, height))
    return cams


def compose_image_transform(P, image_transform):
    """``A @ P``: the projection after a 2D pixel transform ``A`` (…, 3, 3). Works on numpy or torch."""
    return image_transform @ P


def project(points, P, eps: float = 1e-9):
    """Project world points to pixels.

    Args:
        points: (..., N, 3) world points (numpy or torch).
        P: (..., 3, 4) projection(s), broadcast against the leading dims of ``points``.

    Returns:
        ``(uv, depth)``: uv (..., N, 2) pixel coordinates (u right, v down, pixel
        centres on integers) and depth (..., N) along the optical axis.

    Example:
        >>> cam = Camera.from_look_at([0, 0, 5], [0, 0, 0], focal=100, width=101, height=101)
        >>> uv, z = project(np.array([[0.0, 0.0, 0.0], [0.5, 0.5, 0.0]]), cam.P)
        >>> uv.round(3).tolist(), z.tolist()
        ([[50.0, 50.0], [60.0, 40.0]], [5.0, 5.0])
    """
    if isinstance(points, torch.Tensor):
        P = torch.as_tensor(P, dtype=points.dtype, device=points.device)
        hom = points @ P[..., :3].transpose(-1, -2) + P[..., None, :, 3]
        depth = hom[..., 2]
        safe = torch.where(depth.abs() < eps, torch.full_like(depth, eps), depth)
        return hom[..., :2] / safe[..., None], depth
    points = np.asarray(points, dtype=np.float64)
    P = np.asarray(P, dtype=np.float64)
    hom = points @ np.swapaxes(P[..., :3], -1, -2) + P[..., None, :, 3]
    depth = hom[..., 2]
    safe = np.where(np.abs(depth) < eps, eps, depth)
    return hom[..., :2] / safe[..., None], depth


def pixels_to_grid(uv, width: int, height: int):
    """Pixel coordinates (..., 2) → ``grid_sample`` coordinates in [-1, 1] for ``align_corners=True``."""
    scale = uv.new_tensor([2.0 / max(width - 1, 1), 2.0 / max(height - 1, 1)])
    return uv * scale - 1.0


def nearest_pixels(uv: torch.Tensor, width: int, height: int) -> tuple[torch.Tensor, torch.Tensor]:
    """The pixel each 2D point falls on, for drawing points into a flattened ``(C, H·W)`` image.

    Args:
        uv: ``(M, 2)`` pixel coordinates (u right, v down, pixel centres on integers).

    Returns:
        ``(index, inside)``: ``inside (M,)`` bool marks the points whose nearest pixel lies in the image,
        ``index (K,)`` the flat index ``v·W + u`` of those pixels (``K = inside.sum()``).
    """
    px = uv.round().long()
    inside = (px[:, 0] >= 0) & (px[:, 0] < width) & (px[:, 1] >= 0) & (px[:, 1] < height)
    return px[inside, 1] * width + px[inside, 0], inside
