"""Node layers fitted to the aponeuroses (muscle_fenics/discretise/fitting.py)."""

from __future__ import annotations

import numpy as np
import pytest

from muscle_fenics.apps.bench import TRILINEAR_20
from muscle_fenics.discretise.fitting import MIN_GAP, fitted_node_shift, sheet_parts
from muscle_fenics.discretise.grid import Grid, rasterise
from muscle_fenics.laws.membrane import TriangleMesh, merge

ORIGIN = np.array([0.0, 0.0, 0.0])
SPACING = np.array([0.01, 0.01, 0.01])
SHAPE = (8, 4, 6)


def plane_sheet(z0, slope, x=(0.015, 0.065), y=(0.005, 0.035), n=(9, 5)) -> TriangleMesh:
    """A tilted plane z = z0 + slope (x − x0), triangulated on an n[0] × n[1] grid."""
    X, Y = np.meshgrid(np.linspace(*x, n[0]), np.linspace(*y, n[1]), indexing="ij")
    pts = np.stack([X.ravel(), Y.ravel(), z0 + slope * (X.ravel() - x[0])], -1)
    idx = np.arange(n[0] * n[1]).reshape(n)
    a, b, c, d = idx[:-1, :-1].ravel(), idx[1:, :-1].ravel(), idx[:-1, 1:].ravel(), \
        idx[1:, 1:].ravel()
    return TriangleMesh(pts, np.concatenate([np.stack([a, b, d], -1), np.stack([a, d, c], -1)]))


def layer_height(shift, k, x, y):
    """The height of fitted node level k at (x, y): bilinear in its column cell."""
    i, j = (x - ORIGIN[0]) / SPACING[0], (y - ORIGIN[1]) / SPACING[1]
    i0, j0 = np.minimum(np.floor(i).astype(int), SHAPE[0] - 1), \
        np.minimum(np.floor(j).astype(int), SHAPE[1] - 1)
    fi, fj = i - i0, j - j0
    z = np.zeros_like(x)
    for di, wi in ((0, 1 - fi), (1, fi)):
        for dj, wj in ((0, 1 - fj), (1, fj)):
            z += wi * wj * (ORIGIN[2] + k * SPACING[2] + shift[i0 + di, j0 + dj, k, 2])
    return z


def test_a_tilted_plane_becomes_a_node_surface():
    """A plane tilted by 15° in x, rising across 1.3 cells, lies on one fitted node level
    to round-off (bilinear faces reproduce a plane), x and y never move, and every column's
    levels stay in order with at least MIN_GAP of a cell between them."""
    sheet = plane_sheet(0.022, np.tan(np.radians(15.0)))
    shift = fitted_node_shift(sheet, ORIGIN, SPACING, SHAPE)
    assert np.all(shift[..., :2] == 0.0)
    p = sheet.points
    distance = min(np.max(np.abs(layer_height(shift, k, p[:, 0], p[:, 1]) - p[:, 2]))
                   for k in range(SHAPE[2] + 1))
    assert distance < 1e-12
    z = ORIGIN[2] + np.arange(SHAPE[2] + 1) * SPACING[2] + shift[..., 2]
    assert np.all(np.diff(z, axis=2) >= MIN_GAP * SPACING[2] - 1e-15)
    # the lattice's first and last levels stay (the material stays covered)
    assert np.all(shift[:, :, 0, 2] == 0.0) and np.all(shift[:, :, -1, 2] == 0.0)


def test_overlapping_sheets_get_their_own_levels_in_order():
    """Two parallel planes 0.6 cells apart, both nearest the same level: each lies on a
    level of its own, the lower one below."""
    lower, upper = plane_sheet(0.0265, 0.0), plane_sheet(0.0325, 0.0)
    shift = fitted_node_shift(merge([lower, upper]), ORIGIN, SPACING, SHAPE)
    levels = []
    for sheet in (lower, upper):
        p = sheet.points
        err = [np.max(np.abs(layer_height(shift, k, p[:, 0], p[:, 1]) - p[:, 2]))
               for k in range(SHAPE[2] + 1)]
        assert min(err) < 1e-12
        levels.append(int(np.argmin(err)))
    assert levels[0] < levels[1]
    assert len(sheet_parts(merge([lower, upper]))) == 2


def test_a_sheet_normal_to_the_muscle_axis_is_left_to_the_junction_planes():
    X = plane_sheet(0.02, 0.0).points[:, [2, 1, 0]]
    sheet = TriangleMesh(X, plane_sheet(0.02, 0.0).triangles)
    assert not np.any(fitted_node_shift(sheet, ORIGIN, SPACING, SHAPE))


def test_fitted_grid_holds_the_material_and_integrates_its_fractions(comm):
    """The typical muscle's lattice bent onto the pennate template's sheets: the raster's
    material volume is the surface's to the sampling error of the regular lattice, and the
    DOLFINx mesh (bent by the same shift) integrates the fractions to the same volume."""
    from conftest import SCENES

    from muscle_fenics.config.describe import plan
    from muscle_fenics.config.scene import load_scene
    from muscle_fenics.discretise.discretisation import raster_of

    p = plan(load_scene(SCENES / "pennate.toml", [*TRILINEAR_20, "grid.cells=80",
                                                   "grid.fit_sheets=true"]))
    fitted = raster_of(p.muscle, p.grid)
    assert fitted.node_shift is not None and np.any(fitted.node_shift)
    regular = rasterise(p.muscle.surface, 80, p.grid.samples, p.muscle.is_tendon,
                        p.muscle.tendon_planes)
    volume = p.muscle.surface.volume
    assert abs(fitted.material_volume - volume) <= 1.5 * abs(regular.material_volume - volume)
    grid = Grid(comm, fitted)
    assert grid.material_volume() == pytest.approx(fitted.material_volume, rel=1e-12)
    assert grid.material_volume("tendon") == pytest.approx(fitted.material_volume_of(1),
                                                           rel=1e-12)
