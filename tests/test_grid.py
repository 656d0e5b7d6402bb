"""Rasterised grid: material volume, sampling convergence, Gauss point ordering, tissues."""

from __future__ import annotations

import dolfinx
import numpy as np
import pytest
import ufl
from conftest import SCENES, raster_for

from muscle_fenics.apps.bench import TRILINEAR_20
from muscle_fenics.config.describe import make_surface, tissue_classifier
from muscle_fenics.config.scene import scene_from_dict
from muscle_fenics.discretise.grid import Grid, gauss_1d, rasterise, rule_degree, subbox_weights
from muscle_fenics.meshes.box import box_surface
from muscle_fenics.meshes.cylinder import generalized_cylinder
from muscle_fenics.model.surface import Surface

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


@pytest.mark.skip_in_parallel  # the raster is numpy, alike on every rank
def test_material_volume_converges_with_sampling_density(muscle):
    _, surface, tissue = muscle
    samples = np.array([4, 8, 16])  # at 32 the error levels off at 9e-4 (the surface's facets)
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
    assert raster.material_volume_of(1) == pytest.approx(exact, rel=0.02)


@pytest.mark.skip_in_parallel  # the raster is numpy, alike on every rank
def test_cell_counts_follow_the_target(muscle):
    _, surface, tissue = muscle
    assert 400 <= rasterise(surface, 608, 2, tissue).n_cells <= 800
    assert 1 <= rasterise(surface, 1, 2, tissue).n_cells <= 4


def test_box_lattice_is_exact():
    s = Surface(*box_surface((0.03, 0.01, 0.01)))
    r = rasterise(s, (6, 2, 2), 2, lambda p: np.zeros(len(p), bool))
    assert r.n_cells == 24
    assert np.allclose(r.fractions[2][..., 0], 1.0)
    assert r.material_volume == pytest.approx(3e-6, rel=1e-12)


@pytest.mark.parametrize("m", [2, 3, 4])
def test_quadrature_values_follow_basix_point_order(comm, m):
    """Fill φ at each Gauss point of the m-point rule with a function of its sub-box; then
    ∫ φ dx and ∫ φ (x + 2y + 3z) dx equal the sums over the sub-boxes at their Gauss points
    (the rule's own values) only if every value sits at its own point."""
    s = Surface(*box_surface((0.02, 0.01, 0.01)))
    r = rasterise(s, (2, 1, 1), 1, lambda p: np.zeros(len(p), bool), rules=(m,))
    n_b = m ** 3
    box = np.arange(n_b)
    frac = np.zeros_like(r.fractions[m])
    frac[:, :, 0] = 0.1 + 0.8 * box / (n_b - 1)
    grid = Grid(comm, type(r)(r.origin, r.spacing, r.shape, r.cells, {m: frac}))
    x = ufl.SpatialCoordinate(grid.mesh)
    dx = ufl.dx(domain=grid.mesh, metadata={"quadrature_degree": rule_degree(m)})
    w = subbox_weights(m)
    got = comm.allreduce(dolfinx.fem.assemble_scalar(
        dolfinx.fem.form(grid.phi[m]["muscle"] * dx)))
    assert got == pytest.approx(np.sum(frac[..., 0] * w) * r.hex_volume, rel=1e-12)
    g, _ = gauss_1d(m)
    expected = 0.0
    for c, ijk in enumerate(r.cells):
        for b in range(n_b):
            ix, iy, iz = b // (m * m), (b // m) % m, b % m
            xg = r.origin + (ijk + np.array([g[ix], g[iy], g[iz]])) * r.spacing
            expected += frac[c, b, 0] * (xg[0] + 2 * xg[1] + 3 * xg[2]) * w[b] * r.hex_volume
    got = comm.allreduce(dolfinx.fem.assemble_scalar(dolfinx.fem.form(
        grid.phi[m]["muscle"] * (x[0] + 2 * x[1] + 3 * x[2]) * dx)))
    assert got == pytest.approx(expected, rel=1e-12)


@pytest.mark.parametrize("m", [3, 4])
def test_finer_rules_hold_the_same_material(muscle, m):
    """The sub-boxes of every rule tile the hex: each rule's material volume is the
    surface's to the sampling accuracy (a fraction of a percent at 8 samples per direction,
    docs/benchmarks.md), and the rules agree with each other to that accuracy."""
    scene, surface, tissue = muscle
    r = rasterise(surface, 18, 8, tissue, rules=(2, m))
    assert r.material_volume_of(m=m) == pytest.approx(r.material_volume_of(m=2), rel=1e-2)
    assert r.material_volume_of(m=m) == pytest.approx(surface.volume, rel=0.01)


def test_offset_shifts_the_lattice_by_a_fraction_of_a_cell(muscle):
    """grid.offset moves the lattice without changing its spacing; the material is the same."""
    scene, surface, tissue = muscle
    a = rasterise(surface, 18, 8, tissue)
    b = rasterise(surface, 18, 8, tissue, offset=(0.5, 0.25, 0.0))
    assert np.allclose(a.spacing, b.spacing)
    assert np.allclose(a.origin - b.origin, np.array([0.5, 0.25, 0.0]) * a.spacing)
    assert b.material_volume == pytest.approx(surface.volume, rel=0.01)
    lo, hi = surface.bounds
    assert np.all(b.origin <= lo) and np.all(b.origin + np.array(b.shape) * b.spacing >= hi)


@pytest.mark.parametrize("aspect", [0.5, 0.33])
def test_aspect_shortens_the_hexes_along_the_muscle(muscle, aspect):
    """grid.aspect: hexes of a·h × h × h, the tendon–belly junctions still node planes, about
    the target's hex count, the same material volume."""
    scene, surface, tissue = muscle
    planes = (0.015, 0.085)  # the default muscle's junctions
    cube = rasterise(surface, 40, 8, tissue, planes)
    flat = rasterise(surface, 40, 8, tissue, planes, aspect=aspect)
    hx, hy, hz = flat.spacing
    assert hy == pytest.approx(hz, rel=1e-12)
    n_b = round((planes[1] - planes[0]) / (aspect * hy))
    assert hx == pytest.approx((planes[1] - planes[0]) / n_b, rel=1e-12)
    for x in planes:
        k = (x - flat.origin[0]) / hx
        assert k == pytest.approx(round(k), abs=1e-9)
    assert flat.shape[0] > cube.shape[0]
    assert 0.7 * 40 <= flat.n_cells <= 1.5 * 40
    assert flat.material_volume == pytest.approx(surface.volume, rel=0.01)


def test_grid_volume_matches_raster_on_every_rank_count(comm):
    scene = scene_from_dict({"grid": {"cells": 18}})
    raster = raster_for(scene)
    grid = Grid(comm, raster)
    assert grid.material_volume() == pytest.approx(raster.material_volume, rel=1e-12)
    tendon = raster.material_volume_of(1)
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

    from muscle_fenics.config.scene import load_scene

    from_file = load_scene(SCENES / "surface.toml")
    generated = load_scene(SCENES / "muscle.toml")
    a = raster_for(from_file)
    b = raster_for(generated)
    assert a.n_cells == b.n_cells
    assert np.allclose(a.fractions[2], b.fractions[2], atol=1e-12)


@pytest.mark.parametrize("cells", [18, 30, 80])
def test_flat_aponeuroses_get_node_planes(cells):
    """grid.align_sheets: the bipennate template's central aponeurosis (the plane z = 0) is
    found and becomes a node plane of the lattice whatever its y shift and resolution; the
    pennate muscle's sheets are curved (none is aligned); a z shift is refused by name."""
    from conftest import SCENES

    from muscle_fenics.config.describe import plan
    from muscle_fenics.config.scene import load_scene
    from muscle_fenics.discretise.discretisation import (
        DiscretisationError,
        planar_sheets,
        raster_of,
    )

    p = plan(load_scene(SCENES / "bipennate.toml", [*TRILINEAR_20, f"grid.cells={cells}",
                                                    "grid.align_sheets=true",
                                                    "grid.offset=[0.0, 0.37, 0.0]"]))
    size = float(np.max(np.ptp(p.muscle.surface.vertices, axis=0)))
    assert planar_sheets(p.muscle.membrane.sheet, size) == ((2, pytest.approx(0.0, abs=1e-12)),)
    r = raster_of(p.muscle, p.grid)
    k = (0.0 - r.origin[2]) / r.spacing[2]
    assert abs(k - round(k)) < 1e-9
    pennate = plan(load_scene(SCENES / "pennate.toml", list(TRILINEAR_20)))
    assert planar_sheets(pennate.muscle.membrane.sheet, size) == ()
    shifted = plan(load_scene(SCENES / "bipennate.toml", [*TRILINEAR_20, "grid.align_sheets=true",
                                                          "grid.offset=[0.0, 0.0, 0.3]"]))
    with pytest.raises(DiscretisationError, match="grid.offset"):
        raster_of(shifted.muscle, shifted.grid)


def test_triquadratic_lattice_gives_every_node_mass(comm):
    """On triquadratic hexes a cut hex may hold material only at 3×3×3 points on its
    mid-planes, where all but one of each node's 1D factors vanish: lumped point by point, its
    own nodes got no mass and the Jacobian was singular (this shifted 27-hex bipennate
    lattice: 36 massless dofs). Lumped with each hex's mean fraction, every dof has mass and
    the total is ρ times the material volume."""
    from muscle_fenics.apps.simulation import build
    from muscle_fenics.config.scene import load_scene

    sim = build(load_scene(SCENES / "bipennate.toml", [
        "grid.degree=2", "grid.element=lagrange", "grid.cells=18", "grid.align_sheets=false",
        "grid.offset=[0.0, 0.973, 0.676]", "solver.scheme=newton"]))
    mass = sim.stepper.problem.mass.array
    assert comm.allreduce(int(np.sum(mass <= 0.0))) == 0
    total = comm.allreduce(float(np.sum(mass))) / 3.0
    volume = sim.disc.summary.material_volume
    assert total == pytest.approx(sim.muscle.density * volume, rel=1e-3)
