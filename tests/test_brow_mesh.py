"""Tests of the Zhu–Bridson eyebrow meshes (:mod:`ems_lightning.geometry.brow_mesh`)."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from ems_lightning.geometry.brow_mesh import (
    ParticleField,
    VoxelGrid,
    brow_mesh,
    fibers_to_particles,
    implicit_field,
    occupancy,
    shared_grid,
)
from ems_lightning.geometry.fibers import PaddedFibers


def _brute_phi(grid: VoxelGrid, particles: np.ndarray, radii: np.ndarray, R: float) -> np.ndarray:
    """φ by a plain double loop over grid points and particles."""
    out = np.empty(grid.shape)
    x_axis, y_axis, z_axis = grid.axes()
    for i, x in enumerate(x_axis):
        for j, y in enumerate(y_axis):
            for k, z in enumerate(z_axis):
                g = np.array([x, y, z])
                wsum, xs, rs = 0.0, np.zeros(3), 0.0
                for p, r in zip(particles, radii, strict=True):
                    s = math.dist(g, p) / R
                    w = max(0.0, 1.0 - s * s) ** 3
                    wsum += w
                    xs += w * p
                    rs += w * r
                out[i, j, k] = R if wsum == 0 else math.dist(g, xs / wsum) - rs / wsum
    return out


def _curved_fibers(n: int = 6, t: int = 8, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    roots = rng.uniform([-0.03, -0.01, 0.0], [0.03, 0.01, 0.005], (n, 3))
    s = np.linspace(0, 1, t)[None, :, None]
    bend = np.stack([np.full(t, 0.0), 0.01 * np.linspace(0, 1, t) ** 2, np.zeros(t)], -1)[None]
    return roots[:, None] + s * np.array([0.04, 0.01, 0.0]) + bend


def test_particles_spacing_counts_and_single_point():
    fibers = np.zeros((3, 4, 3))
    fibers[0, :, 0] = [0.0, 0.01, 0.025, 0.025]  # last segment has length 0
    fibers[1, :2] = [[0, 1, 0], [0, 1.003, 0]]  # 2 valid points, rest padding (NaN must not be read)
    fibers[1, 2:] = np.nan
    fibers[2, 0] = [5, 5, 5]
    fibers[2, 1:] = np.nan
    counts = np.array([4, 2, 1])
    p = fibers_to_particles(fibers, 0.002, counts)
    assert np.isfinite(p).all()
    # fiber 0: ceil(0.01/0.002)=5 + ceil(0.015/0.002)=8 + 1 (zero segment) + tip; fiber 1: 2 + tip; fiber 2: tip
    assert len(p) == (5 + 8 + 1 + 1) + (2 + 1) + 1
    f0 = fibers_to_particles(fibers[:1], 0.002)
    assert len(f0) == 15 and np.allclose(f0[:, 1:], 0)
    f1 = fibers_to_particles(fibers[1:2, :2], 0.002)
    assert np.allclose(f1, [[0, 1, 0], [0, 1.0015, 0], [0, 1.003, 0]])
    assert np.allclose(np.sort(p, axis=0), np.sort(np.concatenate([f0, f1, fibers[2, :1]]), 0))
    assert np.diff(np.sort(f0[:, 0])).max() <= 0.002 + 1e-12
    assert np.allclose(p[-1], [5, 5, 5])
    for point in fibers[0]:  # every valid point is a particle
        assert np.linalg.norm(f0 - point, axis=1).min() < 1e-12
    same = fibers_to_particles(PaddedFibers(torch.from_numpy(fibers), torch.from_numpy(counts)), 0.002)
    assert np.allclose(same, p)
    assert fibers_to_particles(np.zeros((0, 20, 3))).shape == (0, 3)
    with pytest.raises(ValueError, match="fibers"):
        fibers_to_particles(np.zeros((2, 3)))
    with pytest.raises(ValueError, match="spacing"):
        fibers_to_particles(fibers, 0.0, counts)


def test_voxel_grid_lattice_union_and_points():
    g = VoxelGrid.from_bounds([0.011, -0.02, 0.3], [0.05, 0.0, 0.3], spacing=0.01, margin=0.005)
    assert np.allclose(np.asarray(g.origin) / 0.01, np.round(np.asarray(g.origin) / 0.01))  # on the lattice
    assert (np.asarray(g.origin) <= np.array([0.006, -0.025, 0.295]) + 1e-12).all()
    assert (g.upper >= np.array([0.055, 0.005, 0.305]) - 1e-12).all()
    pts = g.points()
    assert pts.shape == (int(np.prod(g.shape)), 3)
    i, j, k = 2, 1, 0
    assert np.allclose(pts[(i * g.shape[1] + j) * g.shape[2] + k], np.asarray(g.origin) + 0.01 * np.array([i, j, k]))
    h = VoxelGrid.from_bounds([-0.1, 0.0, 0.0], [-0.05, 0.01, 0.31], spacing=0.01)
    u = g.union(h)
    assert u == h.union(g)
    assert np.allclose(u.origin, np.minimum(g.origin, h.origin))
    assert np.allclose(u.upper, np.maximum(g.upper, h.upper))
    with pytest.raises(ValueError, match="lattice"):
        g.union(VoxelGrid((0.0015, 0.0, 0.0), 0.01, (2, 2, 2)))
    with pytest.raises(ValueError, match="spacing"):
        g.union(VoxelGrid((0.0, 0.0, 0.0), 0.02, (2, 2, 2)))
    with pytest.raises(ValueError, match="shape"):
        VoxelGrid((0.0, 0.0, 0.0), 0.01, (0, 2, 2))


def test_implicit_field_matches_brute_force():
    rng = np.random.default_rng(3)
    particles = np.concatenate([rng.uniform(-0.02, 0.02, (12, 3)), [[0.09, 0.0, 0.0]]])  # one far, isolated
    radii = rng.uniform(0.004, 0.008, len(particles))
    R = 0.02
    grid = VoxelGrid.from_bounds(particles.min(0), particles.max(0), spacing=0.01, margin=0.02)
    phi = implicit_field(particles, grid, radii, R)
    ref = _brute_phi(grid, particles, radii, R)
    assert phi.shape == grid.shape
    assert np.allclose(phi, ref, atol=1e-12)
    assert (ref == R).any() and (ref < 0).any()  # both far and inside grid points were tested
    # the same at arbitrary points (ParticleField, used by the mesh_cut ender)
    field = ParticleField(particles, radii, R)
    assert np.allclose(field.phi(grid.points()), ref.reshape(-1), atol=1e-12)


def test_implicit_field_particles_outside_grid_still_count():
    particles = np.array([[0.0, 0.0, 0.0]])
    grid = VoxelGrid((0.003, -0.004, -0.004), 0.002, (4, 5, 5))  # the particle is just left of the grid
    phi = implicit_field(particles, grid, 0.005, 0.01)
    ref = _brute_phi(grid, particles, np.array([0.005]), 0.01)
    assert np.allclose(phi, ref, atol=1e-12)
    assert (phi < 0).any()


def test_single_particle_is_a_sphere():
    grid = VoxelGrid.from_bounds([0, 0, 0], [0, 0, 0], spacing=0.001, margin=0.012)
    phi = implicit_field(np.zeros((1, 3)), grid, 0.004, 0.01)
    d = np.linalg.norm(grid.points(), axis=1).reshape(grid.shape)
    within = d < 0.01
    assert np.allclose(phi[within], d[within] - 0.004)
    assert (phi[~within] == 0.01).all()


def test_occupancy_does_not_depend_on_the_grid_extent():
    fibers = _curved_fibers()
    own = shared_grid(fibers_to_particles(fibers, 0.002), spacing=0.004, kernel_radius=0.01)
    big = own.union(VoxelGrid.from_bounds([0.2, 0.1, 0.0], [0.2, 0.1, 0.0], spacing=0.004))
    a = occupancy(fibers, own)
    b = occupancy(fibers, big)
    off = np.rint((np.asarray(own.origin) - np.asarray(big.origin)) / 0.004).astype(int)
    sub = b[off[0] : off[0] + own.shape[0], off[1] : off[1] + own.shape[1], off[2] : off[2] + own.shape[2]]
    assert a.any() and np.array_equal(a, sub) and sub.sum() == b.sum()
    assert not a[0].any() and not a[-1].any()  # the margin keeps the border outside


def test_brow_mesh_watertight_and_matches_occupancy():
    fibers = _curved_fibers(n=10, t=12, seed=1)
    mesh = brow_mesh(fibers)
    assert len(mesh.faces) > 0
    assert mesh.is_watertight
    assert mesh.volume > 0
    particles = fibers_to_particles(fibers, 0.002)
    grid = shared_grid(particles)
    voxels = occupancy(fibers, grid).sum() * 0.004**3
    assert mesh.volume == pytest.approx(voxels, rel=0.25)
    lo, hi = mesh.bounds
    assert (lo >= particles.min(0) - 0.0041).all() and (hi <= particles.max(0) + 0.0041).all()
    assert mesh.contains(fibers[:, 5]).all()  # fiber points lie inside the mesh
    field = ParticleField(particles)
    far = fibers[:, 5] + np.array([0.0, 0.0, 0.05])  # 5 cm off the skin: outside the field and the mesh
    assert (field.phi(far) > 0).all() and not mesh.contains(far).any()


def test_brow_mesh_tube_volume_single_point_and_empty():
    L, r = 0.06, 0.004
    line = np.linspace([0, 0, 0], [L, 0, 0], 7)[None]
    tube = brow_mesh(line, grid_spacing=0.001, particle_radius=r, kernel_radius=0.01)
    assert tube.is_watertight
    assert tube.volume == pytest.approx(math.pi * r * r * L + 4 / 3 * math.pi * r**3, rel=0.1)
    ball = brow_mesh(np.zeros((1, 1, 3)))
    assert ball.is_watertight and ball.volume > 0
    empty = brow_mesh(np.zeros((0, 20, 3)))
    assert len(empty.vertices) == 0 and len(empty.faces) == 0
    torch_in = brow_mesh(PaddedFibers(torch.from_numpy(line).float(), torch.tensor([7])))
    assert torch_in.is_watertight
