"""Closed surfaces: exact volumes, inside test against analytic shapes, file round trips."""

from __future__ import annotations

import numpy as np
import pytest

from muscle_fenics.meshes.box import box_surface
from muscle_fenics.meshes.cylinder import generalized_cylinder, radius_profile
from muscle_fenics.model.surface import Surface, SurfaceError, load_surface, save_surface

pytestmark = pytest.mark.skip_in_parallel  # surfaces are numpy: alike on every rank

MUSCLE = dict(length=0.1, belly_radius=0.02, tendon_radius=0.0085, tendon_length=0.015)


def polygon_area(r, n):
    """Area of the regular n-gon inscribed in the circle of radius r."""
    return 0.5 * n * r * r * np.sin(2 * np.pi / n)


def test_box_volume_is_exact():
    s = Surface(*box_surface((0.03, 0.01, 0.02), origin=(1.0, -2.0, 0.5)))
    assert s.volume == pytest.approx(0.03 * 0.01 * 0.02, rel=1e-12)


def test_inward_surface_is_reoriented():
    v, t = box_surface((1.0, 2.0, 3.0))
    s = Surface(v, t[:, ::-1])
    assert s.volume == pytest.approx(6.0, rel=1e-12)


def test_cylinder_volume_converges_to_the_solid_of_revolution():
    """Polyhedral volume → ∫ π r(x)² dx as the surface is refined (second order in 1/n)."""
    x = np.linspace(0.0, MUSCLE["length"], 200_001)
    exact = np.trapz(np.pi * radius_profile(x, **MUSCLE) ** 2, x)
    errors = []
    ns = (16, 32, 64, 128)
    for n in ns:
        s = Surface(*generalized_cylinder(**MUSCLE, n_axial=4 * n, n_around=n))
        errors.append(abs(s.volume - exact) / exact)
    rate = -np.polyfit(np.log(ns), np.log(errors), 1)[0]
    assert rate == pytest.approx(2.0, abs=0.2)
    assert errors[-1] < 1e-3


def test_inside_matches_the_analytic_profile():
    n = 96
    s = Surface(*generalized_cylinder(**MUSCLE, n_axial=200, n_around=n))
    rng = np.random.default_rng(1)
    p = rng.uniform([-0.005, -0.025, -0.025], [0.105, 0.025, 0.025], (200_000, 3))
    r = np.hypot(p[:, 1], p[:, 2])
    rx = radius_profile(p[:, 0], **MUSCLE)
    # the polygon lies between its inscribed circle (r cos(π/n)) and the circle r
    sure_in = (r < rx * np.cos(np.pi / n) * 0.999) & (p[:, 0] > 1e-4) & (p[:, 0] < 0.1 - 1e-4)
    sure_out = (r > rx * 1.001) | (p[:, 0] < 0) | (p[:, 0] > 0.1)
    inside = s.inside(p)
    assert np.all(inside[sure_in])
    assert not np.any(inside[sure_out])


def test_inside_is_robust_on_grid_aligned_boxes():
    """Points on a lattice aligned with the box's faces and diagonals: no parity errors."""
    s = Surface(*box_surface((1.0, 1.0, 1.0)))
    g = (np.arange(21) - 5) / 10.0  # -0.5 .. 1.5, includes the diagonal x = y
    p = np.stack(np.meshgrid(g, g, g + 0.05, indexing="ij"), -1).reshape(-1, 3)
    expected = np.all((p > 1e-12) & (p < 1 - 1e-12), axis=1)
    on_face = np.any(np.isclose(p, 0.0) | np.isclose(p, 1.0), axis=1)
    inside = s.inside(p)
    assert np.array_equal(inside[~on_face], expected[~on_face])


@pytest.mark.parametrize("bad, message", [
    (lambda v, t: (v, t[:-1]), "not closed"),
    (lambda v, t: (v, np.vstack([t[:-1], t[-1, ::-1]])), "not consistently oriented"),
    (lambda v, t: (v * np.nan, t), "NaN"),
    (lambda v, t: (v, t + 100), "out of range"),
])
def test_bad_surfaces_are_rejected(bad, message):
    v, t = box_surface((1.0, 1.0, 1.0))
    with pytest.raises(SurfaceError, match=message):
        Surface(*bad(v, t))


@pytest.mark.skip_in_parallel
@pytest.mark.parametrize("suffix", [".stl", ".obj", ".vtk", ".ply"])
def test_surface_file_round_trip(tmp_path, suffix):
    s = Surface(*generalized_cylinder(**MUSCLE, n_axial=20, n_around=12))
    path = tmp_path / f"muscle{suffix}"
    save_surface(s, path)
    back = load_surface(path, scale=1.0)
    assert back.volume == pytest.approx(s.volume, rel=1e-6)
    mm = load_surface(path, scale=1e3)
    assert mm.volume == pytest.approx(s.volume * 1e9, rel=1e-6)
