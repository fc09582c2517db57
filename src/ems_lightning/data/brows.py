"""Procedural eyebrows: brow shape, root layout, growth directions and fiber curves.

One identity has a *style* ``s`` ∈ [0, 1] (short-sparse → long-bushy) shared by its
two brows, which differ by small asymmetries. Each brow is a band along a
centre-line over the brow bone: a medial head above the inner eye corner, an arch
at 0.93–0.98 of the eye width from the inner corner, and a tapering tail. Roots are
denser in the body than in the head and tail. Growth directions depend on the
region (angles in the skin's tangent plane, from the lateral axis toward up):

============ ===================== ==========================
region       angle                 note
============ ===================== ==========================
medial head  +60 … +90°            fibers point up
lower body   +15 … +30°            up and out
upper body   −10 … −25°            down and out (herringbone)
tail         −10 … −30°            out and down
glabella     +80 … +100°           optional sparse fibers
============ ===================== ==========================

Fibers leave the skin at 5–20° elevation, bend gently back toward it, never go
below ``min_clearance`` above the skin, and are resampled to 20 points by arc
length. Lengths follow the paper's level table (:mod:`.lengths`): each fiber's
length quantile mixes the identity's style, its region (head/tail/glabella shorter)
and noise so that the marginal over a dataset matches the table.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.special import ndtr, ndtri

from ..geometry.fibers import NUM_FIBER_POINTS, resample_arclength
from ..geometry.head import EYE_INNER_X, EYE_WIDTH, EYE_Y, Head, SurfaceSamples
from ..geometry.skin import EXACT_BAND, lift_above_skin
from .lengths import length_quantile

# Weights of the length quantile's normal score: style, region, noise (squares sum to 1).
_W_STYLE, _W_REGION = np.sqrt(0.30), np.sqrt(0.20)
_W_NOISE = np.sqrt(1.0 - _W_STYLE**2 - _W_REGION**2)
CLEARANCE_RAMP = 0.02
"""Arc length over which the minimum height above the skin ramps up to ``min_clearance``."""
CLEARANCE_FLOOR = 0.4
"""The ramp starts at this fraction of ``min_clearance``, and the grown fibers are lifted to it at the
end (``keep_above_skin``), so no point ends up inside the mesh. The floor is not exact: that last lift
takes tangent-plane heights above ``EXACT_BAND`` x the floor at their word (they err by up to ~1e-3),
and resampling to 20 points cuts chords. Exact heights of the default dataset's ``_orig`` models
(``tools/measure_skin_heights.py``): 414 of 62,142 fibers have a non-root point more than 1e-6 under the
floor (3.2e-4), the lowest 1.0e-4 above the skin; none is inside."""
GENERATOR_V3_FACES = 8
"""The candidate faces of the generator's skin heights: those of the 8 nearest samples, the query of
:data:`~ems_lightning.data.synth_config.GENERATOR_VERSION` 3 (``SurfaceSamples.closest(sample_faces=8)``;
the exact vertex-ring query would move a few fibers, and a cached dataset's bytes with them)."""


@dataclass
class BrowShape:
    """One brow's 2D template in frontal world (|x|, y) coordinates (x measured from the midline)."""

    x_head: float
    x_arch: float
    x_tail: float
    y_head: float
    lift: float
    tail_drop: float
    h_head: float
    h_body: float
    h_tail: float

    def centerline(self, t: np.ndarray) -> np.ndarray:
        """Centre-line height at parameter t ∈ [0, 1] (0 = medial head, 1 = tail tip)."""
        ta = (self.x_arch - self.x_head) / (self.x_tail - self.x_head)
        up = _smoothstep(t / ta)
        down = np.clip((t - ta) / (1.0 - ta), 0.0, 1.0) ** 1.6
        return self.y_head + self.lift * up - (self.lift + self.tail_drop) * down * (t > ta)

    def thickness(self, t: np.ndarray) -> np.ndarray:
        ta = (self.x_arch - self.x_head) / (self.x_tail - self.x_head)
        h = np.where(
            t < ta,
            self.h_head + (self.h_body - self.h_head) * np.clip(t / ta, 0, 1),
            self.h_body + (self.h_tail - self.h_body) * np.clip((t - ta) / (1 - ta), 0, 1) ** 0.8,
        )
        return h * (0.65 + 0.35 * _smoothstep(t / 0.06))  # rounded medial head


@dataclass
class IdentityStyle:
    """Per-identity parameters shared by both brows (see module docstring)."""

    style: float
    num_fibers: int
    thickness_scale: float
    elevation_range: tuple[float, float]
    between_brows: int
    fiber_darkness: float
    shape: BrowShape

    def to_json(self) -> dict:
        return {
            "style": round(self.style, 6),
            "num_fibers": self.num_fibers,
            "thickness_scale": round(self.thickness_scale, 6),
            "elevation_range_deg": [round(v, 4) for v in self.elevation_range],
            "between_brows": self.between_brows,
            "fiber_darkness": round(self.fiber_darkness, 6),
        }


def _smoothstep(x):
    x = np.clip(x, 0.0, 1.0)
    return x * x * (3 - 2 * x)


def _fiber_weighted_style_quantile(s: float) -> float:
    """CDF of the style over *fibers* (bushier identities have more fibers: count ∝ 0.45 + 1.1·s).

    Mapping the style through it makes the length score's style term standard
    normal over all fibers of a dataset, so the length table is matched.
    """
    return 0.45 * s + 0.55 * s * s


def sample_identity_style(rng: np.random.Generator, mean_fibers: float, between_brows_prob: float):
    """Draw one identity's style, fiber count and brow template."""
    s = float(rng.uniform(0.0, 1.0))
    count = mean_fibers * (0.45 + 1.1 * s) * rng.uniform(0.85, 1.15)
    ts = 0.75 + 0.5 * s
    shape = BrowShape(
        x_head=EYE_INNER_X + rng.uniform(-0.05, 0.02),
        x_arch=EYE_INNER_X + rng.uniform(0.93, 0.98) * EYE_WIDTH,
        x_tail=EYE_INNER_X + EYE_WIDTH * 0.955 + rng.uniform(0.10, 0.21),
        y_head=EYE_Y + rng.uniform(0.17, 0.22),
        lift=rng.uniform(0.02, 0.07),
        tail_drop=rng.uniform(0.02, 0.08),
        h_head=rng.uniform(0.11, 0.16) * ts,
        h_body=rng.uniform(0.09, 0.13) * ts,
        h_tail=rng.uniform(0.02, 0.04) * ts,
    )
    e_lo = rng.uniform(5.0, 9.0)
    between = int(rng.integers(8, 40)) if rng.random() < between_brows_prob else 0
    num_fibers = int(round(count))
    # leave each brow a fiber: a small ``mean_fibers`` can draw fewer fibers than glabella ones. This
    # and the split's clamp in generate_eyebrow only change styles that could not generate before.
    between = min(between, max(num_fibers - 2, 0))
    return IdentityStyle(
        style=s,
        num_fibers=num_fibers,
        thickness_scale=ts,
        elevation_range=(e_lo, min(20.0, e_lo + rng.uniform(6.0, 11.0))),
        between_brows=between,
        fiber_darkness=float(rng.uniform(0.25, 0.6)),
        shape=shape,
    )


def _perturbed(shape: BrowShape, rng: np.random.Generator, amount: float = 0.03) -> BrowShape:
    """The other brow: the same template with small relative asymmetries."""
    values = {k: v * (1.0 + rng.normal(0.0, amount)) for k, v in shape.__dict__.items()}
    values["x_arch"] = np.clip(values["x_arch"], EYE_INNER_X + 0.93 * EYE_WIDTH, EYE_INNER_X + 0.98 * EYE_WIDTH)
    values["x_tail"] = max(values["x_tail"], values["x_arch"] + 0.08)
    return BrowShape(**values)


def _sample_band(rng: np.random.Generator, shape: BrowShape, count: int):
    """Roots (t, w) in one brow band: area-uniform × density profile (sparse head and tail)."""
    h_max = max(shape.h_head, shape.h_body, shape.h_tail)
    knots_t = np.array([0.0, 0.12, 0.25, 0.7, 0.85, 1.0])
    knots_rho = np.array([0.45, 0.7, 1.0, 1.0, 0.55, 0.25])
    out_t, out_w = [], []
    need = count
    while need > 0:
        m = max(64, need * 5)
        t = rng.random(m)
        w = rng.random(m) - 0.5
        accept = np.interp(t, knots_t, knots_rho) * shape.thickness(t) / h_max
        accept *= 1.0 - 0.6 * np.abs(2 * w) ** 3  # sparser at the band's edges
        keep = rng.random(m) < accept
        out_t.append(t[keep][:need])
        out_w.append(w[keep][:need])
        need -= len(out_t[-1])
    return np.concatenate(out_t), np.concatenate(out_w)


def _region_angles(rng: np.random.Generator, t: np.ndarray, w: np.ndarray) -> np.ndarray:
    """In-plane growth angle (deg, from lateral toward up) by brow region."""
    n = len(t)
    head = rng.uniform(60.0, 90.0, n)
    lower = rng.uniform(15.0, 30.0, n)
    upper = rng.uniform(-25.0, -10.0, n)
    tail = rng.uniform(-30.0, -10.0, n)
    body = lower + (upper - lower) * _smoothstep((w + 0.08) / 0.16)
    angle = head + (body - head) * _smoothstep((t - 0.08) / 0.1)
    angle = angle + (tail - angle) * _smoothstep((t - 0.74) / 0.1)
    return angle + rng.normal(0.0, 3.0, n)


def _region_score(t: np.ndarray) -> np.ndarray:
    """Length tendency by position: shorter at the head and the tail, longest mid-body."""
    return 0.9 * np.exp(-(((t - 0.45) / 0.3) ** 2)) - 0.9 * _smoothstep((0.12 - t) / 0.12) - 0.7 * (
        _smoothstep((t - 0.8) / 0.2)
    )


def _tangent_frames(normals: np.ndarray, lateral_sign: np.ndarray):
    """Orthonormal (lateral, up, normal) frames on the skin at each root."""
    x_axis = np.stack([lateral_sign, np.zeros_like(lateral_sign), np.zeros_like(lateral_sign)], 1)
    lateral = x_axis - (x_axis * normals).sum(1, keepdims=True) * normals
    lateral /= np.linalg.norm(lateral, axis=1, keepdims=True)
    up = np.cross(normals, lateral) * lateral_sign[:, None]
    up /= np.linalg.norm(up, axis=1, keepdims=True)
    return lateral, up, normals


def _grow_curves(
    rng: np.random.Generator,
    roots: np.ndarray,
    normals: np.ndarray,
    lateral_sign: np.ndarray,
    angle_deg: np.ndarray,
    lengths: np.ndarray,
    elevation_range: tuple[float, float],
    samples: SurfaceSamples,
    clearance: float,
) -> np.ndarray:
    """Gently bending curves (n, 20, 3) grown from each root, keeping above the skin.

    Each of the 19 equal steps follows the planned direction (elevation falling
    from ``e0`` by 4–12°, a small in-plane bend); a step that would end lower than
    ``clearance`` above the skin is lifted to that height and re-normalised to the
    step length, so every fiber keeps its sampled length exactly.
    """
    n = len(roots)
    lateral, up, normal = _tangent_frames(normals, lateral_sign)
    k = np.linspace(0.0, 1.0, NUM_FIBER_POINTS - 1)[None, :]  # per segment
    e0 = rng.uniform(*elevation_range, n)[:, None]
    elev = np.radians(e0 - rng.uniform(4.0, 12.0, n)[:, None] * k)
    bend = rng.normal(0.0, 6.0, n)[:, None] - 4.0 * (angle_deg[:, None] < 0)
    alpha = np.radians(angle_deg[:, None] + bend * k)
    in_plane = np.cos(alpha)[..., None] * lateral[:, None] + np.sin(alpha)[..., None] * up[:, None]
    direction = np.cos(elev)[..., None] * in_plane + np.sin(elev)[..., None] * normal[:, None]
    step = (lengths / (NUM_FIBER_POINTS - 1))[:, None]
    points = np.empty((n, NUM_FIBER_POINTS, 3))
    points[:, 0] = roots
    for j in range(NUM_FIBER_POINTS - 1):  # 19 vectorised steps over all fibers
        prev = points[:, j]
        cand = prev + step * direction[:, j]
        _, nrm, height = samples.closest(cand, exact_below=EXACT_BAND * clearance, sample_faces=GENERATOR_V3_FACES)
        # the required height ramps up over the first CLEARANCE_RAMP of arc length, so a
        # fiber leaves its root at its own elevation instead of being kicked upward
        need = clearance * np.clip((j + 1) * step[:, 0] / CLEARANCE_RAMP, CLEARANCE_FLOOR, 1.0)
        low = height < need
        cand[low] += (need[low] - height[low])[:, None] * nrm[low]
        delta = cand - prev
        points[:, j + 1] = prev + step * delta / np.linalg.norm(delta, axis=1, keepdims=True)
    return points


def keep_above_skin(fibers: np.ndarray, samples: SurfaceSamples, clearance: float) -> np.ndarray:
    """Lift every non-root point that is lower than ``clearance`` above the skin to that height."""
    n, t, _ = fibers.shape
    out = fibers.copy()
    lifted = lift_above_skin(fibers[:, 1:].reshape(-1, 3), samples, clearance, sample_faces=GENERATOR_V3_FACES)[0]
    out[:, 1:] = lifted.reshape(n, t - 1, 3)
    return out


def generate_eyebrow(
    rng: np.random.Generator,
    head: Head,
    samples: SurfaceSamples,
    style: IdentityStyle,
    min_clearance: float,
) -> tuple[np.ndarray, dict]:
    """Both brows (and optional glabella fibers) of one identity on ``head``.

    Returns:
        ``fibers (N, 20, 3)`` float32, root first, and per-fiber info arrays
        ``{"side": (N,) int8 (+1 right/x>0, −1 left, 0 glabella), "t": (N,), "w": (N,)}``.
    """
    shapes = {+1: style.shape, -1: _perturbed(style.shape, rng)}
    n_glabella = style.between_brows
    n_side = style.num_fibers - n_glabella
    split = int(round(n_side * (0.5 + rng.normal(0.0, 0.015))))
    split = min(max(split, 1), n_side - 1)  # a brow of few fibers may round one side to none: keep one each
    counts = {+1: split, -1: n_side - split}

    xy, t_all, w_all, side_all = [], [], [], []
    for side, shape in shapes.items():
        t, w = _sample_band(rng, shape, counts[side])
        x = shape.x_head + t * (shape.x_tail - shape.x_head)
        y = shape.centerline(t) + w * shape.thickness(t)
        xy.append(np.stack([side * x, y], 1))
        t_all.append(t)
        w_all.append(w)
        side_all.append(np.full(len(t), side, np.int8))
    if n_glabella:
        half = min(shapes[1].x_head, shapes[-1].x_head) - 0.02
        gx = rng.uniform(-half, half, n_glabella)
        gy = style.shape.y_head + rng.uniform(-0.05, 0.05, n_glabella)
        xy.append(np.stack([gx, gy], 1))
        t_all.append(np.full(n_glabella, -0.2))
        w_all.append(np.zeros(n_glabella))
        side_all.append(np.zeros(n_glabella, np.int8))
    xy = np.concatenate(xy)
    t = np.concatenate(t_all)
    w = np.concatenate(w_all)
    side = np.concatenate(side_all)

    roots, normals = head.front_points(xy)
    angles = _region_angles(rng, np.clip(t, 0, 1), w)
    glabella = side == 0
    angles[glabella] = rng.uniform(80.0, 100.0, glabella.sum())
    lateral_sign = np.where(side == 0, np.sign(xy[:, 0]) + (xy[:, 0] == 0), side).astype(np.float64)

    region = _region_score(np.clip(t, 0, 1))
    region[glabella] = -1.2
    region = (region - region.mean()) / max(region.std(), 1e-6)
    z = _W_STYLE * ndtri(np.clip(_fiber_weighted_style_quantile(style.style), 1e-4, 1 - 1e-4))
    z = z + _W_REGION * region
    z = z + _W_NOISE * rng.standard_normal(len(t))
    lengths = length_quantile(ndtr(z))

    curves = _grow_curves(
        rng, roots, normals, lateral_sign, angles, lengths, style.elevation_range, samples, min_clearance
    )
    curves = keep_above_skin(curves, samples, CLEARANCE_FLOOR * min_clearance)
    fibers = resample_arclength(curves).astype(np.float32)
    return fibers, {"side": side, "t": t.astype(np.float32), "w": w.astype(np.float32)}


__all__ = ["BrowShape", "IdentityStyle", "generate_eyebrow", "keep_above_skin", "sample_identity_style"]
