"""The CLI contract: outputs of a run, overrides, and MPI runs equal to serial ones."""

from __future__ import annotations

import csv
import json
import shutil
import subprocess

import numpy as np
import pytest
from analytic import uniaxial
from conftest import SCENES, cli_command, cli_env

from muscle_fenics.apps.cli import main
from muscle_fenics.laws.materials import MUSCLE

SUMMARY_KEYS = {
    "n_cells", "n_dofs", "n_steps", "wall_s", "steps_per_s", "newton_iterations",
    "final_tendon_force_N", "peak_tendon_force_N", "status", "message", "models",
}


def _run(scene: str, out, *overrides: str) -> dict:
    """Run a shipped scene quietly through the CLI; return its summary."""
    args = ["run", str(SCENES / scene), "--out", str(out), "--quiet"]
    for o in overrides:
        args += ["--set", o]
    assert main(args) == 0
    return json.loads((out / "summary.json").read_text())


def _rows(path):
    with open(path) as f:
        return list(csv.DictReader(f))


@pytest.mark.skip_in_parallel
def test_uniaxial_scene_end_to_end(tmp_path, capsys):
    out = tmp_path / "out"
    assert main(["run", str(SCENES / "uniaxial.toml"), "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    assert str(out) in printed
    summary = json.loads((out / "summary.json").read_text())
    assert SUMMARY_KEYS <= set(summary)
    assert summary["status"] == "ok" and summary["models"] == ["matrix"]
    assert summary["n_cells"] == 3 and summary["n_dofs"] == 48
    rows = _rows(out / "forces.csv")
    assert list(rows[0])[:3] == ["time_s", "activation", "tendon_force_N"]
    assert len(rows) == summary["n_steps"] == 10
    P11, _ = uniaxial(1.2, MUSCLE)
    assert float(rows[-1]["tendon_force_N"]) == pytest.approx(P11 * 1e-4, rel=1e-6)
    assert summary["final_tendon_force_N"] == pytest.approx(P11 * 1e-4, rel=1e-6)
    xdmf = (out / "fields.xdmf").read_text()
    for name in ("displacement", "max_principal_green_lagrange_strain", "volume_fraction"):
        assert f'Name="{name}"' in xdmf
    assert (out / "fields.h5d" / "step_000000.h5").stat().st_size > 0


def test_max_principal_strain_of_uniaxial_stretch(comm, tmp_out):
    """For F = diag(λ, μ, μ), λ > 1, the largest Green–Lagrange strain is (λ² − 1)/2."""
    from muscle_fenics.apps.simulation import build
    from muscle_fenics.config.scene import load_scene
    from muscle_fenics.run.output import FieldsWriter

    scene = load_scene(SCENES / "uniaxial.toml", ["solver.dt=0.5"])
    sim = build(scene)
    sim.stepper.advance(0.0, 0.5)
    sim.stepper.advance(0.5, 1.0)
    writer = FieldsWriter(tmp_out / "fields.xdmf", sim.disc.cells, sim.u)
    strain = writer.max_principal_strain()
    writer.close()
    assert np.allclose(strain, (1.2 ** 2 - 1) / 2, rtol=1e-9)


@pytest.mark.skip_in_parallel
def test_set_overrides_reach_the_run(tmp_path):
    summary = _run("uniaxial.toml", tmp_path / "o", "boundary.stretch=1.1", "solver.dt=0.5")
    assert summary["n_steps"] == 2
    P11, _ = uniaxial(1.1, MUSCLE)
    assert summary["final_tendon_force_N"] == pytest.approx(P11 * 1e-4, rel=1e-6)


@pytest.mark.skip_in_parallel
def test_demo_scene_runs(tmp_path):
    summary = _run("muscle.toml", tmp_path / "demo", "solver.t_end=0.05")
    assert summary["status"] == "ok"
    assert 10 <= summary["n_cells"] <= 30
    assert "point_loads" in summary["models"] and "inertia" in summary["models"]


@pytest.mark.skip_in_parallel
@pytest.mark.skipif(shutil.which("mpirun") is None, reason="no mpirun")
def test_two_ranks_give_the_serial_forces(tmp_path):
    """The demo scene (point load, tendons, fractions, inertia) on 1 and 2 MPI ranks."""
    args = ["run", str(SCENES / "muscle.toml"), "--quiet", "--set", "solver.t_end=0.1"]
    assert main([*args, "--out", str(tmp_path / "s")]) == 0
    parallel = subprocess.run(
        ["mpirun", "--allow-run-as-root", "--oversubscribe", "-n", "2",
         *cli_command(*args, "--out", str(tmp_path / "p"))],
        env=cli_env(), capture_output=True, text=True)
    assert parallel.returncode == 0, parallel.stderr
    assert json.loads((tmp_path / "p" / "summary.json").read_text())["n_ranks"] == 2
    s = _rows(tmp_path / "s" / "forces.csv")
    p = _rows(tmp_path / "p" / "forces.csv")
    assert len(s) == len(p) == 50
    for key in ("tendon_force_N", "origin_force_N"):
        a = np.array([float(r[key]) for r in s])
        b = np.array([float(r[key]) for r in p])
        # the anchors' reactions, k (J u), carry round-off k·ε·|u| ≈ 1e-11 N
        assert np.allclose(a, b, rtol=1e-8, atol=1e-9 * np.abs(a).max())


@pytest.mark.skip_in_parallel
def test_fiber_scene_end_to_end(tmp_path):
    out = tmp_path / "fib"
    summary = _run("parallel.toml", out, "solver.t_end=0.05", "output.fields_every=5")
    for key in ("n_fibers", "n_segments", "F0_N", "insertion_area_m2"):
        assert key in summary
    assert summary["n_fibers"] == 25 and summary["n_segments"] == 500
    assert summary["models"] == ["matrix", "fibers", "tendon_springs", "supports",
                                 "ghost_penalty", "inertia"]
    xdmf = (out / "fibers.xdmf").read_text()
    assert 'Name="tension_N"' in xdmf and 'Name="displacement"' in xdmf
    assert xdmf.count("<Time ") == 3  # t = 0 and every 5 of the 10 steps
    rows = _rows(out / "forces.csv")
    assert float(rows[-1]["activation"]) == pytest.approx(0.0)  # the burst starts at 0.1 s


@pytest.mark.skip_in_parallel
def test_wire_model_cli(tmp_path):
    summary = _run("bipennate.toml", tmp_path / "wire", "model.kind=wire",
                   "activation.constant=0.6", "wire.tendon=rigid")
    assert summary["models"] == ["wire"]
    cos = np.cos(np.radians(summary["rest_pennation_deg"]))
    F0 = summary["F0_N"]
    assert F0 == pytest.approx(25e4 * summary["pcsa_m2"])  # the shipped 25 N/cm² over the PCSA
    assert summary["peak_tendon_force_N"] == pytest.approx(0.6 * F0 * cos)
    assert 0.8 < cos < 0.95  # the bipennate template's fibers at ≈ 26° to the line of action
    elastic = _run("bipennate.toml", tmp_path / "elastic", "model.kind=wire",
                   "activation.constant=0.6")
    assert elastic["max_abs_residual_N"] < 1e-8 * F0
    assert (tmp_path / "elastic" / "wire.csv").is_file()


@pytest.mark.slow
@pytest.mark.skip_in_parallel
def test_bench_quick_writes_the_trade(tmp_path, monkeypatch):
    """``muscle-fenics bench --quick`` (shortened protocol) on its coarsest grid only (the
    suite's time budget: each case is a process of its own): rows with the contract keys,
    the markdown table and the pareto plot."""
    from muscle_fenics.apps import bench

    quick_sweep = bench.sweep
    monkeypatch.setattr(bench, "sweep", lambda quick: [
        case for case in quick_sweep(quick) if case[0].startswith("1 cells")])
    status = main(["bench", "--out", str(tmp_path), "--quick", "--t-end", "0.02"])
    assert status == 0
    rows = json.loads((tmp_path / "bench.json").read_text())
    keys = {"n_cells", "scheme", "dt", "steps_per_s", "force_error", "displacement_error",
            "peak_rss_mb"}
    assert all(keys <= set(r) for r in rows)
    embedded = [r for r in rows if r["model"] == "embedded"]
    assert {r["scheme"] for r in embedded} == {"linearized", "newton"}
    # grid.cells = 1 on the tendon-aligned lattice: one belly hex and the tendon hexes
    assert max(r["n_cells"] for r in embedded) <= 4 and len(embedded) == 2
    assert all(r["steps_per_s"] > 0 and r["peak_rss_mb"] > 50 for r in rows)
    assert (tmp_path / "pareto.png").stat().st_size > 5_000
    assert "| reference" in (tmp_path / "bench.md").read_text()


@pytest.mark.slow
@pytest.mark.skip_in_parallel
def test_auto_resolution_picks_the_coarsest_grid_within_tolerance(tmp_path, monkeypatch,
                                                                  capsys):
    """--tolerance calibrates against the reference once (then from the cache) and runs the
    coarsest candidate grid of a degree whose force time-course error is within the
    tolerance; that error bounds the peak-force error (|max|F| − max|F_ref|| ≤ max|F −
    F_ref|); another window is another calibration."""
    from muscle_fenics.apps import autores
    from muscle_fenics.apps.autores import choose

    monkeypatch.setenv("MUSCLE_FENICS_CACHE", str(tmp_path / "cache"))
    monkeypatch.setattr(autores, "CANDIDATES", (1, 18, 40, 80))  # the suite's time budget
    monkeypatch.setattr(autores, "TRIQUADRATIC", (18,))
    monkeypatch.setattr(autores, "SERENDIPITY", (18,))
    tol = 0.15  # the shortened protocol (a 20 ms ramp) is no accuracy test: the mechanism is
    args = ["run", str(SCENES / "parallel.toml"), "--quiet", "--tolerance", str(tol),
            "--set", "solver.t_end=0.02", "--set", "reference.cell_size=0.014",
            "--set", "output.fields_every=0",
            "--set", "activation.ramp={t0=0.0, t1=0.02, a0=0.0, a1=0.5}"]
    assert main([*args, "--out", str(tmp_path / "a")]) == 0
    first = capsys.readouterr().out
    assert "auto-resolution: grid.cells = " in first and "calibrated now" in first
    table_file = next((tmp_path / "cache").glob("calibration-*.json"))
    table = json.loads(table_file.read_text())
    row, _ = choose(table, tol)
    coarser = [r for r in table["rows"] if r["n_cells"] is not None
               and (r["degree"], r["element"]) == (row["degree"], row["element"])
               and r["n_cells"] < row["n_cells"]]
    assert row["error"] <= tol and all(r["error"] > tol for r in coarser)
    assert all(r["peak_error"] <= r["error"] + 1e-12 for r in table["rows"] if r["error"])
    for family, cells in autores.ladders().items():  # each element climbed from its coarsest
        ran = [r for r in table["rows"] if (r["degree"], r["element"]) == family]
        assert [r["grid_cells"] for r in ran] == list(cells[:len(ran)])
        assert all(r["error"] > tol for r in ran[:-1])  # and stopped at its first within tol
    assert table["t_end_s"] == 0.02
    summary = json.loads((tmp_path / "a" / "summary.json").read_text())
    assert summary["n_cells"] == row["n_cells"]
    assert summary["displacement_degree"] == row["degree"]
    assert summary["displacement_element"] == row["element"]
    assert main([*args, "--out", str(tmp_path / "b")]) == 0
    assert "cached" in capsys.readouterr().out
    assert main([*args, "--calibrate-until", "0.01", "--out", str(tmp_path / "w")]) == 0
    assert "calibrated now" in capsys.readouterr().out
    assert len(list((tmp_path / "cache").glob("calibration-*.json"))) == 2
    # no activation before t_end: nothing to calibrate against, a clear error
    status = main(["run", str(SCENES / "parallel.toml"), "--quiet", "--tolerance", "0.05",
                   "--out", str(tmp_path / "c"), "--set", "solver.t_end=0.01",
                   "--set", "reference.cell_size=0.014", "--set", "activation.constant=0.0"])
    assert status == 2 and "nothing to calibrate against" in capsys.readouterr().err


def test_auto_resolution_takes_the_cheapest_of_the_elements_coarsest_grids():
    """Per element the coarsest grid within the tolerance; of those the one that cost less
    per step in the calibration; none within: the most accurate."""
    from muscle_fenics.apps.autores import choose

    def row(cells, degree, error, ms, element="lagrange"):
        return {"grid_cells": cells, "degree": degree, "element": element, "n_cells": cells,
                "peak_N": 1.0, "error": error, "ms_per_step": ms}

    table = {"reference_peak_N": 1.0, "reference_cells": 9, "reference_cell_size_m": 0.006,
             "t_end_s": 0.2, "rows": [
                 row(20, 1, 0.08, 5.0), row(170, 1, 0.029, 60.0), row(650, 1, 0.02, 400.0),
                 row(20, 2, 0.02, 230.0), row(40, 2, 0.01, 900.0),
                 {"grid_cells": 80, "degree": 2, "element": "lagrange", "n_cells": None,
                  "peak_N": None, "error": None, "message": "failed"}]}
    assert choose(table, 0.03)[0]["n_cells"] == 170  # Q1 170 hexes: 60 ms, Q2 20: 230 ms
    chosen, why = choose(table, 0.025)
    assert (chosen["n_cells"], chosen["degree"]) == (20, 2) and "grid.degree = 2" in why
    chosen, why = choose(table, 0.005)
    assert (chosen["n_cells"], chosen["degree"]) == (40, 2) and "no candidate" in why
    # a serendipity grid within the tolerance and cheaper than the triquadratic one
    table["rows"] += [row(20, 2, 0.028, 120.0, "serendipity"),
                      row(46, 2, 0.022, 210.0, "serendipity")]
    assert choose(table, 0.03)[0]["n_cells"] == 170  # still the cheapest: 60 ms
    chosen, why = choose(table, 0.025)
    assert (chosen["n_cells"], chosen["element"]) == (46, "serendipity")
    assert "grid.element = serendipity" in why and "46 S2: 2.2 %" in why


def test_the_calibration_climb_chooses_what_the_full_table_chooses():
    """climb runs the candidates cheapest first and stops where no candidate left could be
    chosen: on random tables (errors in any order, costs growing up each element's ladder)
    choose gives the full table's grid from the climbed rows, with fewer runs when a grid
    qualifies; rows already known are not measured again."""
    from muscle_fenics.apps.autores import choose, ladder

    rng = np.random.default_rng(7)
    families = {(1, "lagrange"): 1.0, (2, "lagrange"): 8.0, (2, "serendipity"): 4.0}
    runs_saved = 0
    for _ in range(300):
        truth = {}
        for f, unit in families.items():
            cells = [c for d, e, c in ladder() if (d, e) == f]
            ms = np.cumsum(rng.uniform(0.2, 3.0, len(cells))) * unit
            for rank, (c, t) in enumerate(zip(cells, ms, strict=True)):
                failed = rng.random() < 0.05
                truth[(*f, c)] = {"grid_cells": c, "degree": f[0], "element": f[1],
                                  "n_cells": None if failed else 10 * (rank + 1),
                                  "peak_N": 1.0, "ms_per_step": float(t),
                                  "error": None if failed else float(rng.uniform(0, 0.1))}
        tol = float(rng.uniform(0.005, 0.08))
        full = {"reference_peak_N": 1.0, "reference_cells": 1, "reference_cell_size_m": 0.006,
                "t_end_s": 0.2, "rows": list(truth.values())}
        rows, measured = _climbed([], truth, tol)
        assert len(set(measured)) == len(measured)  # each candidate at most once
        assert choose({**full, "rows": rows}, tol)[0] is choose(full, tol)[0]
        runs_saved += len(truth) - len(measured)
        assert _climbed(rows, truth, tol)[1] == []  # the cache answers the same tolerance
    assert runs_saved > 300


def _climbed(rows, truth, tol):
    """climb over the rows ``truth`` holds: (the rows, the keys it measured)."""
    from muscle_fenics.apps.autores import climb

    measured = []

    def measure(*key):
        measured.append(key)
        rows.append(truth[key])
        return truth[key]

    climb(rows, measure, tol)
    return rows, measured


@pytest.mark.skip_in_parallel
@pytest.mark.parametrize("out, expected", [
    ("", "--out is empty"), ("FILE", "is a file"), ("FILE/sub", "lies under the file")],
    ids=["empty", "a-file", "under-a-file"])
def test_unusable_output_folder_is_one_line(out, expected, tmp_path, capsys):
    from muscle_fenics.apps.cli import main

    (tmp_path / "f.txt").write_text("x")
    out = out.replace("FILE", str(tmp_path / "f.txt"))
    status = main(["run", str(SCENES / "parallel.toml"), "--out", out, "--quiet"])
    err = capsys.readouterr().err
    assert status == 2 and expected in err and err.count("\n") == 1, err


@pytest.mark.skip_in_parallel
def test_text_encodings(tmp_path, capsys):
    """A CSV with a UTF-8 byte-order mark (what spreadsheets write) is read; a scene that is
    not UTF-8 is one clear line."""
    from muscle_fenics.apps.cli import main

    (tmp_path / "a.csv").write_bytes(b"\xef\xbb\xbftime_s,activation\n0,0\n1,1\n")
    assert main(["check", str(SCENES / "parallel.toml"), "--set",
                 f'activation.file="{tmp_path / "a.csv"}"']) == 0
    (tmp_path / "s.toml").write_bytes(b"[solver]\ndt = 0.001 # \xe9\n")
    capsys.readouterr()
    assert main(["check", str(tmp_path / "s.toml")]) == 2
    err = capsys.readouterr().err
    assert "not UTF-8" in err and err.count("\n") == 1


def test_summary_is_valid_json_with_non_finite_values(tmp_path):
    import json

    from mpi4py import MPI

    from muscle_fenics.run.output import write_summary

    write_summary(tmp_path / "s.json", {"a": float("nan"), "b": [1.0, float("inf")], "c": 2},
                  MPI.COMM_SELF)
    data = json.loads((tmp_path / "s.json").read_text())
    assert data["a"] is None and data["b"] == [1.0, None] and data["c"] == 2
    assert data["non_finite"] == ["a", "b[1]"]
