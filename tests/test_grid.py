"""Rasterised grid: material volume, sampling convergence, Gauss point ordering, tissues."""

from __future__ import annotations

import dolfinx
import numpy as np
import pytest
import ufl

from muscle_fenics.grid import QUADRATURE_DEGREE, Grid, rasterise
from muscle_fenics.meshes.box import box_surface
from muscle_fenics.meshes.cylinder import generalized_cylinder
from muscle_fenics.scene import scene_from_dict
from muscle_fenics.simulation import make_raster, make_surface, tissue_classifier
from muscle_fenics.surface import Surface

MUSCLE = dict(length=0.1, belly_radius=0.02, tendon_radius=0.0085, tendon_length=0.015)


@pytest.fixture(scope="module")
def muscle():
    scene = scene_from_dict({})
    surface = make_surface(scene)
    return scene, surface, tissue_classifier(scene, surface)


def test_material_volume_within_one_percent_at_18_hexes(muscle):
    scene, surface, tissue = muscle
    raster = rasterise(surface, 18, scene.grid.samples, tissue)
    assert 10 <= raster.n_cells <= 30
    assert raster.material_volume == pytest.approx(surface.volume, rel=0.01)


def test_material_volume_converges_with_sampling_density(muscle):
    _, surface, tissue = muscle
    samples = np.array([4, 8, 16, 32])
    errors = np.array([abs(rasterise(surface, 18, int(s), tissue).material_volume
                           - surface.volume) / surface.volume for s in samples])
    rate = -np.polyfit(np.log(samples), np.log(errors), 1)[0]
    assert rate > 0.8, errors  # midpoint sampling of an indicator: about first order or better
    assert errors[-1] < 2e-3


def test_tendon_volume_is_the_polygonal_cylinders(muscle):
    scene, surface, tissue = muscle
    raster = rasterise(surface, 18, 16, tissue)
    n = scene.geometry.n_around
    r = MUSCLE["tendon_radius"]
    exact = 2 * MUSCLE["tendon_length"] * 0.5 * n * r * r * np.sin(2 * np.pi / n)
    tendon = raster.fractions[..., 1].sum() * raster.hex_volume / 8
    assert tendon == pytest.approx(exact, rel=0.02)


def test_cell_counts_follow_the_target(muscle):
    _, surface, tissue = muscle
    assert 400 <= rasterise(surface, 608, 2, tissue).n_cells <= 800
    assert 1 <= rasterise(surface, 1, 2, tissue).n_cells <= 4


def test_box_lattice_is_exact():
    s = Surface(*box_surface((0.03, 0.01, 0.01)))
    r = rasterise(s, (6, 2, 2), 2, lambda p: np.zeros(len(p), bool))
    assert r.n_cells == 24
    assert np.allclose(r.fractions[..., 0], 1.0)
    assert r.material_volume == pytest.approx(3e-6, rel=1e-12)


def test_quadrature_values_follow_basix_point_order(comm):
    """Fill φ at each Gauss point with a function of its own position; ∫ φ x dx then equals
    ∫ x² dx exactly (the 2-point Gauss rule integrates x² exactly) only if the values sit at
    the right points."""
    s = Surface(*box_surface((0.02, 0.01, 0.01)))
    r = rasterise(s, (2, 1, 1), 1, lambda p: np.zeros(len(p), bool))
    # a fraction that differs per octant: 0.1 + 0.8 * (4 ix + 2 iy + iz) / 7
    octant = np.arange(8)
    frac = np.zeros_like(r.fractions)
    frac[:, :, 0] = 0.1 + 0.8 * octant / 7.0
    grid = Grid(comm, type(r)(r.origin, r.spacing, r.shape, r.cells, frac))
    x = ufl.SpatialCoordinate(grid.mesh)
    dx = ufl.dx(domain=grid.mesh, metadata={"quadrature_degree": QUADRATURE_DEGREE})
    got = comm.allreduce(dolfinx.fem.assemble_scalar(
        dolfinx.fem.form(grid.phi["muscle"] * dx)))
    # octant fractions → the exact octant-weighted volume
    assert got == pytest.approx(frac[..., 0].sum() * r.hex_volume / 8, rel=1e-12)
    # position dependence: ∫ φ x dx with φ piecewise constant per octant
    h = r.spacing
    gp = 0.5 - 0.5 / np.sqrt(3.0), 0.5 + 0.5 / np.sqrt(3.0)
    expected = 0.0
    for c, ijk in enumerate(r.cells):
        for o in range(8):
            ix, iy, iz = (o >> 2) & 1, (o >> 1) & 1, o & 1
            xg = r.origin + (ijk + np.array([gp[ix], gp[iy], gp[iz]])) * h
            expected += frac[c, o, 0] * (xg[0] + 2 * xg[1] + 3 * xg[2]) * r.hex_volume / 8
    got = comm.allreduce(dolfinx.fem.assemble_scalar(dolfinx.fem.form(
        grid.phi["muscle"] * (x[0] + 2 * x[1] + 3 * x[2]) * dx)))
    assert got == pytest.approx(expected, rel=1e-12)


def test_grid_volume_matches_raster_on_every_rank_count(comm):
    scene = scene_from_dict({"grid": {"cells": 18}})
    surface = make_surface(scene)
    raster = make_raster(scene, surface)
    grid = Grid(comm, raster)
    assert grid.material_volume() == pytest.approx(raster.material_volume, rel=1e-12)
    tendon = raster.fractions[..., 1].sum() * raster.hex_volume / 8
    assert grid.material_volume("tendon") == pytest.approx(tendon, rel=1e-12)
    n = comm.allreduce(grid.mesh.topology.index_map(3).size_local)
    assert n == raster.n_cells


def test_cylinder_sits_inside_its_grid():
    s = Surface(*generalized_cylinder(**MUSCLE))
    r = rasterise(s, 18, 2, lambda p: np.zeros(len(p), bool))
    lo, hi = s.bounds
    assert np.all(r.origin <= lo) and np.all(r.origin + np.array(r.shape) * r.spacing >= hi)


def test_surface_file_scene_rasterises_like_the_generated_muscle():
    from conftest import SCENES

    from muscle_fenics.scene import load_scene

    from_file = load_scene(SCENES / "surface.toml")
    generated = load_scene(SCENES / "muscle.toml")
    a = make_raster(from_file, make_surface(from_file))
    b = make_raster(generated, make_surface(generated))
    assert a.n_cells == b.n_cells
    assert np.allclose(a.fractions, b.fractions, atol=1e-12)
