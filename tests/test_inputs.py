"""Bad inputs beyond the schema: surfaces that cross themselves or are of no muscle's size,
out-of-range indices, tendons that do not fit, and the memory budget.

The self-intersection test is checked on a case with a known answer: two boxes that overlap
cross along 12 triangle pairs' worth of edges, two apart do not; a closed surface whose
inside is a single solid (the shipped muscles) has none."""

from __future__ import annotations

import meshio
import numpy as np
import pytest
from conftest import SCENES, cli_sets, run_rejected

from muscle_fenics.meshes.box import box_surface
from muscle_fenics.model.surface import SurfaceError, crossing_triangles, load_surface

pytestmark = pytest.mark.skip_in_parallel


def _two_boxes(shift):
    v, t = box_surface((0.05, 0.02, 0.02))
    return np.vstack([v, v + shift]), np.vstack([t, t + len(v)])


def test_crossing_triangles_finds_overlapping_solids_only():
    v, t = _two_boxes([0.02, 0.01, 0.005])
    crossing = crossing_triangles(v, t)
    assert len(crossing) > 0
    assert np.all(crossing[:, 0] // 12 != crossing[:, 1] // 12)  # one from each box
    v, t = _two_boxes([0.1, 0.0, 0.0])
    assert len(crossing_triangles(v, t)) == 0
    for name in ("typical_muscle.stl", "rectus_femoris.stl"):
        s = load_surface(SCENES.parent.parent / "meshes" / name,
                         1e-3 if name.startswith("rectus") else 1.0)
        assert len(crossing_triangles(s.vertices, s.triangles)) == 0


def test_a_self_intersecting_surface_file_is_refused(tmp_path, capsys):
    v, t = _two_boxes([0.02, 0.01, 0.005])
    meshio.write(tmp_path / "two.stl", meshio.Mesh(v, [("triangle", t)]))
    with pytest.raises(SurfaceError, match="intersects itself"):
        load_surface(tmp_path / "two.stl")
    err = run_rejected("surface", f'geometry.file="{tmp_path / "two.stl"}"', tmp_path / "o",
                       capsys)
    assert "geometry.file" in err and "intersects itself" in err


@pytest.mark.parametrize("scale, why", [(1e200, "spans 1e+199 m"), (1e-200, "spans 1e-201 m"),
                                        (1e3, "spans 100 m")])
def test_a_surface_of_no_muscles_size_names_geometry_scale(scale, why, tmp_path, capsys):
    err = run_rejected("surface", f"geometry.scale={scale}", tmp_path, capsys)
    assert "geometry.scale" in err and why in err and not (tmp_path / "out").exists()


def test_out_of_range_indices_in_a_membrane_file(tmp_path, capsys):
    (tmp_path / "m.obj").write_text("v 0.05 0 0\nv 0.06 0 0\nv 0.05 0.01 0\nf 1 2 3\nf 1 2 7\n")
    err = run_rejected("bipennate", f'membrane.file="{tmp_path / "m.obj"}"', tmp_path / "o",
                       capsys)
    assert "membrane.file" in err and "triangle 1 names point 6" in err


def test_tendons_must_fit_and_springs_need_a_tendon(tmp_path, capsys):
    err = run_rejected("parallel", "geometry.tendon_length=0.06", tmp_path, capsys)
    assert "geometry.tendon_length" in err and "shorter than geometry.length" in err
    err = run_rejected("surface", "geometry.tendon_length=0.06", tmp_path, capsys)
    assert "geometry.tendon_length" in err and "do not fit" in err
    err = run_rejected("parallel", "geometry.tendon_length=0", tmp_path, capsys)
    assert "tendon_springs.enabled" in err


def test_an_all_belly_muscle_runs(tmp_path):
    """tendon_length = 0 with fibers: the fibers end just inside the end caps and pull."""
    from muscle_fenics.apps.cli import main

    out = tmp_path / "o"
    assert main(["run", str(SCENES / "parallel.toml"), "--out", str(out), "--quiet",
                 "--set", "geometry.tendon_length=0", "--set", "tendon_springs.enabled=false",
                 "--set", "solver.t_end=0.2", "--set", "output.fields_every=0"]) == 0
    import json

    assert json.loads((out / "summary.json").read_text())["peak_tendon_force_N"] > 10.0


def test_the_budget_refuses_what_does_not_fit(tmp_path, capsys):
    from muscle_fenics.apps.bench import TRILINEAR_20
    from muscle_fenics.apps.cli import main

    scene = str(SCENES / "bipennate.toml")
    coarse = cli_sets(TRILINEAR_20)  # where Python and DOLFINx are most of the estimate
    assert main(["run", scene, *coarse, "--out", str(tmp_path / "o"), "--max-memory",
                 "100M"]) == 2
    err = capsys.readouterr().err
    assert "--max-memory" in err and "Python and DOLFINx" in err and err.count("\n") == 1
    assert not (tmp_path / "o").exists()
    assert main(["check", scene, "--set", "grid.cells=150000"]) == 2  # > this machine
    assert "grid.cells = 150000" in capsys.readouterr().err
    assert main(["check", scene]) == 0
    assert "memory ≈" in capsys.readouterr().out


def test_the_memory_estimate_is_within_a_factor_of_the_measured_peaks():
    """The model of muscle_fenics/discretise/budget.py against peak resident sizes measured with
    /usr/bin/time on this code (docs/benchmarks.md): within -10 % / +30 % (conservative)."""
    from muscle_fenics.apps.bench import TRILINEAR_20
    from muscle_fenics.config.describe import plan
    from muscle_fenics.config.scene import load_scene
    from muscle_fenics.discretise.budget import estimate

    measured_MB = [(("bipennate", [*TRILINEAR_20, "grid.cells=656"]), 280),
                   (("bipennate", [*TRILINEAR_20, "grid.cells=5000"]), 983),
                   (("parallel", ["model.kind=reference", "reference.cell_size=0.0045"]), 799),
                   (("parallel", ["model.kind=reference", "reference.cell_size=0.0035"]), 1755),
                   (("bipennate", [*TRILINEAR_20, "fibers.n_fibers=2000",
                                   "fibers.segments_per_fiber=200"]), 3880),
                   (("bipennate", []), 578),  # as shipped: 68–72 triquadratic hexes
                   (("pennate", []), 386)]  # as shipped: 70–81 serendipity hexes
    for (scene, sets), mb in measured_MB:
        e = estimate(plan(load_scene(SCENES / f"{scene}.toml", sets)))
        assert 0.9 * mb <= e.memory_bytes / 1e6 <= 1.3 * mb, (scene, sets, e)


def test_triangles_sharing_a_corner_cross_when_one_passes_through_the_other():
    """A fan of two triangles around a shared corner: apart they do not cross; folded so that
    the second's far edge passes through the first, they do (a corner pushed through a
    face, which the vertex-disjoint test alone misses)."""
    v = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0],   # T0 in z = 0
                  [0.6, 0.2, 1.0], [0.2, 0.6, 1.0]])                  # T1's far edge, above
    t = np.array([[0, 1, 2], [0, 3, 4]])
    assert len(crossing_triangles(v, t)) == 0
    v[3, 2] = v[4, 2] = -1.0  # below: still apart (the far edge stays off T0's plane)
    assert len(crossing_triangles(v, t)) == 0
    v[3] = [0.5, 0.2, -0.5]
    v[4] = [0.2, 0.5, 0.5]  # the far edge pierces T0 at (0.35, 0.35, 0)
    assert crossing_triangles(v, t).tolist() == [[0, 1]]
