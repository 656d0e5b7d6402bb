"""``muscle-fenics plot``: the figures of a short run, their panels, the refusals."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import SCENES, cli_in_process, cli_sets

from muscle_fenics.apps.bench import TRILINEAR_20

RAMP = "activation={ramp={t0=0.0, t1=0.02, a0=0.0, a1=1.0}}"


@pytest.fixture(scope="module")
def pennate_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("plot") / "run"
    from muscle_fenics.apps.cli import main

    assert main([
        "run", str(SCENES / "pennate.toml"), "--out", str(out), "--quiet", *cli_sets(TRILINEAR_20),
        "--set", "solver.t_end=0.04", "--set", "output.fields_every=2", "--set", RAMP]) == 0
    return out


def _is_image(path, magic: bytes) -> bool:
    return path.read_bytes()[:len(magic)] == magic


@pytest.mark.skip_in_parallel
def test_plot_draws_the_forces_and_the_deformed_muscle(pennate_run):
    from muscle_fenics.apps.plot import plot_run

    figures = plot_run(pennate_run)
    forces, deformed = figures
    assert forces.path == pennate_run / "plots" / "forces.png"
    assert _is_image(forces.path, b"\x89PNG")
    assert forces.panels[0].startswith("Tendon (insertion) and origin forces")
    # rest, the peak force and the end: the peak is at the end of this ramp, so two times,
    # each with a sagittal and a transverse section
    assert _is_image(deformed.path, b"\x89PNG")
    assert [p.split(" section")[0] for p in deformed.panels] == ["sagittal", "transverse"] * 2
    assert "t = 0 s" in deformed.panels[0] and "t = 0.04 s" in deformed.panels[-1]


@pytest.mark.skip_in_parallel
def test_a_section_of_a_cell_is_its_deformed_cut():
    """One unit hex stretched by 10 % along x: its cut by the plane y = 0.5 is the deformed
    unit square x ∈ [0, 1.1], z ∈ [0, 1]."""
    from muscle_fenics.apps.plot import section
    from muscle_fenics.run.series import Series

    X = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0],
                  [0, 0, 1], [1, 0, 1], [1, 1, 1], [0, 1, 1]], dtype=float)
    u = np.zeros_like(X)
    u[:, 0] = 0.1 * X[:, 0]
    s = Series(X, np.arange(8)[None, :], "hexahedron", np.array([0.0]),
               [{"displacement": u}], [{"e": np.array([0.3])}])
    (poly, value), = section(s, 0, 1, 0.5, "e")
    assert value == 0.3 and len(poly) == 4
    assert np.allclose(np.sort(poly[:, 0]), [0, 0, 1.1, 1.1])
    assert np.allclose(poly[:, 1], 0.5) and np.allclose(np.sort(poly[:, 2]), [0, 0, 1, 1])


@pytest.mark.skip_in_parallel
def test_plot_formats_and_refusals(pennate_run, tmp_path, capsys, monkeypatch):
    status, _, err = cli_in_process(capsys, monkeypatch, "plot", str(pennate_run), "--format",
                                    "svg", "--times", "0.02", "--compare", str(pennate_run))
    assert status == 0, err
    assert (pennate_run / "plots" / "forces.svg").read_text().lstrip().startswith("<?xml")
    assert (pennate_run / "plots" / "deformed.svg").exists()
    empty = tmp_path / "empty"
    empty.mkdir()
    status, _, err = cli_in_process(capsys, monkeypatch, "plot", str(empty))
    assert status == 2 and "holds no run" in err
    assert "Traceback" not in err


@pytest.mark.skip_in_parallel
def test_loads_csv_holds_the_load_and_its_displacement(tmp_path):
    """loads.csv: for the box's stretch, the prescribed end displacement (λ − 1) L s and the
    insertion's reaction of forces.csv; for a point load, s |F| and the displacement at the
    load's position along it (probed independently); `plot` draws the curve."""
    from muscle_fenics.apps.plot import plot_run
    from muscle_fenics.apps.simulation import build
    from muscle_fenics.config.scene import load_scene
    from muscle_fenics.run.probes import probe

    box = build(load_scene(SCENES / "uniaxial.toml"))
    box.run(tmp_path / "box", progress=False)
    loads = np.genfromtxt(tmp_path / "box" / "loads.csv", delimiter=",", names=True)
    forces = np.genfromtxt(tmp_path / "box" / "forces.csv", delimiter=",", names=True)
    length = box.plan.muscle.surface.bounds[1][0] - box.plan.muscle.surface.bounds[0][0]
    assert np.allclose(loads["load_displacement_m"], 0.2 * length * loads["load_scale"])
    assert np.allclose(loads["load_N"], forces["tendon_force_N"], rtol=1e-9)
    sim = build(load_scene(SCENES / "muscle.toml", ["solver.t_end=0.02"]))
    sim.run(tmp_path / "point", progress=False)
    last = np.genfromtxt(tmp_path / "point" / "loads.csv", delimiter=",", names=True)[-1]
    (load,) = sim.muscle.supports.point_loads
    f = np.asarray(load.force)
    u = probe(sim.u, np.array([load.position]))[0]
    assert last["load_N"] == pytest.approx(sim.boundary.scale_at(0.02) * np.linalg.norm(f))
    assert last["load_displacement_m"] == pytest.approx(u @ f / np.linalg.norm(f), rel=1e-9)
    figures = plot_run(tmp_path / "box")
    assert [fig.path.name for fig in figures][:2] == ["forces.png", "load_displacement.png"]
