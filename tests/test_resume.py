"""Outputs that survive a kill, checkpoints and ``run --resume``, the output-folder policy.

- The time series (muscle_fenics/run/series.py) round-trip, serially and with each rank writing
  its block; an index names only complete steps, so a binary file cut anywhere after them
  (a kill during a write) leaves them readable.
- A run killed with SIGKILL at a random moment leaves every output readable up to the last
  step written; ``--resume`` continues from the last checkpoint and the forces equal those
  of an uninterrupted run to 1e-12 (serial: a subprocess killed; 2 ranks: the tail of a
  finished run recomputed from its checkpoint).
- A folder holding an earlier run is refused without ``--overwrite``; a resume of another
  scene, of a folder without a checkpoint or on another rank count is refused with one line.
"""

from __future__ import annotations

import json
import shutil
import signal
import subprocess
import time

import numpy as np
import pytest
from conftest import (
    SCENES,
    assert_meshio_reads_the_series,
    cli_command,
    cli_env,
    cli_sets,
    forces_serial_and_on_two_ranks,
)
from mpi4py import MPI

from muscle_fenics.apps.bench import TRILINEAR_20
from muscle_fenics.apps.cli import main
from muscle_fenics.run.series import SeriesWriter, read_series

STEPS = ["solver.t_end=0.4", "solver.dt=0.005", "output.checkpoint_every=9",
         "output.fields_every=4"]


def _forces(path):
    return np.loadtxt(path, delimiter=",", skiprows=1, ndmin=2)


def test_series_round_trip_and_reopen(comm, tmp_out):
    """Each rank writes its rows; the reader sees the global arrays in rank order."""
    r, n = comm.rank, comm.size
    rows = 3 + r  # uneven blocks
    start = sum(3 + q for q in range(r))
    pts = np.arange(3 * rows, dtype=float).reshape(-1, 3) + 100 * r
    cells = (start + np.array([[0, 1], [1, 2]])) % (sum(3 + q for q in range(n)))
    path = tmp_out / "s.xdmf"
    w = SeriesWriter(path, comm, pts, cells, "line", {"frac": ("Cell", np.full(2, 0.5 + r))})
    for k in range(4):
        w.write(0.1 * k, {"u": pts * k}, {"e": np.full(2, float(k + r))})
    w.close()
    s = read_series(path)
    all_pts = np.concatenate(comm.allgather(pts))
    assert np.array_equal(s.points, all_pts) and len(s.cells) == 2 * n
    assert np.allclose(s.times, [0, 0.1, 0.2, 0.3])
    assert np.array_equal(s.point_data[3]["u"], 3 * all_pts)
    assert np.array_equal(s.cell_data[2]["frac"], np.repeat(0.5 + np.arange(n), 2))
    w = SeriesWriter.reopen(path, comm, 0.1)
    w.write(0.2, {"u": pts * 7}, {"e": np.zeros(2)})
    w.close()
    s = read_series(path)
    assert np.allclose(s.times, [0, 0.1, 0.2]) and np.array_equal(s.point_data[2]["u"],
                                                                 7 * all_pts)


@pytest.mark.skip_in_parallel
def test_a_step_cut_anywhere_after_the_indexed_steps_leaves_them_readable(tmp_path):
    """The step being written when the run is killed: its file partly out (cut at any byte,
    or not there), and the index of the steps before it; those steps read back whole."""
    from muscle_fenics.run.series import data_folder

    path = tmp_path / "s.xdmf"
    pts = np.random.default_rng(1).random((6, 3))
    w = SeriesWriter(path, MPI.COMM_SELF, pts, [[0, 1, 2], [3, 4, 5]], "triangle")
    w.write(0.0, {"u": pts})
    w.write(0.5, {"u": 2 * pts})
    index = path.read_text()
    w.write(1.0, {"u": 3 * pts})
    w.close()
    path.write_text(index)
    last = data_folder(path) / "step_000002.h5"
    whole = last.read_bytes()
    for cut in (0, 8, len(whole) // 2, None):
        if cut is None:
            last.unlink()
        else:
            last.write_bytes(whole[:cut])
        s = read_series(path)
        assert np.allclose(s.times, [0.0, 0.5]) and np.array_equal(s.point_data[1]["u"],
                                                                   2 * pts)


def _wait_rows(out, n, proc, timeout=180):
    deadline = time.time() + timeout
    while time.time() < deadline and proc.poll() is None:
        f = out / "forces.csv"
        if f.exists() and f.read_text().count("\n") > n:
            return
        time.sleep(0.05)
    raise AssertionError(f"the run did not write {n} rows (exit {proc.poll()})")


@pytest.mark.slow
@pytest.mark.skip_in_parallel
def test_sigkill_leaves_readable_outputs_and_resume_equals_an_uninterrupted_run(tmp_path):
    scene = str(SCENES / "bipennate.toml")
    sets = cli_sets([*TRILINEAR_20, *STEPS])
    full = tmp_path / "full"
    assert main(["run", scene, "--out", str(full), "--quiet", *sets]) == 0
    reference = _forces(full / "forces.csv")
    rng = np.random.default_rng(7)
    out = tmp_path / "part"
    for attempt, rows in enumerate(sorted(rng.integers(12, len(reference) - 5, size=2))):
        proc = subprocess.Popen(
            cli_command("run", scene, "--out", str(out), "--quiet", *sets,
                        *(["--resume"] if attempt else [])),
            env=cli_env(), stdout=subprocess.PIPE, stderr=subprocess.PIPE)
        _wait_rows(out, rows, proc)
        time.sleep(float(rng.uniform(0.0, 0.05)))
        proc.kill()
        proc.wait()
        for name in ("fields", "fibers", "membrane"):  # readable up to the last written step
            s = read_series(out / f"{name}.xdmf")
            assert len(s.times) >= 1 and np.all(np.diff(s.times) > 0)
            assert all(np.all(np.isfinite(d["displacement"])) for d in s.point_data)
        assert assert_meshio_reads_the_series(out, tmp_path / f"elsewhere{attempt}") >= 3
        latest = json.loads((out / "checkpoint" / "latest.json").read_text())
        written = (out / "forces.csv").read_text().count("\n") - 1
        assert latest["steps"] % 9 == 0 and latest["rows"] <= written
    assert main(["run", scene, "--out", str(out), "--quiet", *sets, "--resume"]) == 0
    forces = _forces(out / "forces.csv")
    assert forces.shape == reference.shape
    scale = np.max(np.abs(reference[:, 2]))
    assert np.max(np.abs(forces[:, 2:4] - reference[:, 2:4])) <= 1e-12 * scale
    for name in ("fields", "fibers", "membrane"):
        a, b = read_series(full / f"{name}.xdmf"), read_series(out / f"{name}.xdmf")
        assert np.allclose(a.times, b.times)
        for p, q in zip(a.point_data, b.point_data, strict=True):
            assert np.max(np.abs(p["displacement"] - q["displacement"])) <= 1e-12
    summary = json.loads((out / "summary.json").read_text())
    assert summary["status"] == "ok" and summary["n_steps"] == len(reference)
    assert assert_meshio_reads_the_series(out, tmp_path / "elsewhere") >= 3
    assert summary["resumed_at_s"] > 0


@pytest.mark.slow
@pytest.mark.parametrize("cells", [18, 150], ids=["fresh-LU", "reused-LU"])
def test_resume_recomputes_the_tail_to_the_same_forces(cells, comm, tmp_out):
    """Serial and on 2 ranks: a finished run with checkpoints, its tail recomputed from the
    last checkpoint by a freshly built simulation, equals itself to 1e-12 — also on a grid
    above 500 dofs, whose factorisation is reused (a checkpoint makes both runs rebuild it)."""
    from muscle_fenics.apps.simulation import build
    from muscle_fenics.config.scene import load_scene

    # the paper's tendon: with the shipped 1.2 GPa one the 150-hex linearized run sits at its
    # cut-back edge, where two-rank round-off (not bit-reproducible from run to run, even with
    # a fresh LU) changes which steps are cut back — uninterrupted runs then differ too
    # (docs/findings.md, "Two ranks at a cut-back edge")
    scene = load_scene(SCENES / "pennate.toml", [*TRILINEAR_20, *STEPS, "solver.t_end=0.2",
                                                 f"grid.cells={cells}",
                                                 "tendon_springs.youngs_modulus=200e3",
                                                 "tendon_springs.strain_at_max_force=0"])
    out = tmp_out / f"run{cells}"
    first = build(scene).run(out, progress=False)
    assert first["status"] == "ok"
    before = _forces(out / "forces.csv") if comm.rank == 0 else None
    again = build(scene).run(out, progress=False, resume=True)
    assert again["status"] == "ok" and again["resumed_at_s"] == pytest.approx(0.18)
    assert again["factorisation_reused"] == (cells > 18)
    if comm.rank == 0:
        after = _forces(out / "forces.csv")
        assert after.shape == before.shape
        assert np.max(np.abs(after[:, 2:4] - before[:, 2:4])) <= 1e-12 * np.max(
            np.abs(before[:, 2]))


@pytest.mark.skip_in_parallel
def test_interrupted_runs_resume(tmp_path):
    """SIGTERM writes a checkpoint at the step boundary; --resume finishes the run."""
    scene = str(SCENES / "parallel.toml")
    sets = ["--set", "solver.t_end=0.3", "--set", "solver.dt=0.005"]
    out = tmp_path / "out"
    proc = subprocess.Popen(cli_command("run", scene, "--out", str(out), "--quiet", *sets),
                            env=cli_env(), stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True)
    _wait_rows(out, 15, proc)
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 143 and "--resume" in err, err
    t = json.loads((out / "summary.json").read_text())["t_reached_s"]
    latest = json.loads((out / "checkpoint" / "latest.json").read_text())
    assert latest["t"] == pytest.approx(t)
    assert main(["run", scene, "--out", str(out), "--quiet", *sets, "--resume"]) == 0
    forces = _forces(out / "forces.csv")
    assert len(forces) == 60 and np.all(np.diff(forces[:, 0]) > 0)


@pytest.mark.skip_in_parallel
def test_output_folder_policy_and_resume_errors(tmp_path, capsys):
    from muscle_fenics.apps.cli import main

    out = tmp_path / "out"
    base = ["run", str(SCENES / "parallel.toml"), "--out", str(out), "--quiet"]
    assert main([*base, "--set", "solver.t_end=0.02"]) == 0
    assert (out / "fibers.xdmf").exists()
    capsys.readouterr()
    assert main([*base, "--set", "solver.t_end=0.02"]) == 2  # another run's outputs
    err = capsys.readouterr().err
    assert "--overwrite" in err and err.count("\n") == 1
    assert main([*base, "--resume"]) == 2  # no checkpoint was written
    assert "holds no checkpoint" in capsys.readouterr().err
    muscle = ["run", str(SCENES / "muscle.toml"), "--out", str(out), "--quiet",
              "--set", "solver.t_end=0.004"]
    assert main([*muscle, "--overwrite"]) == 0
    assert not (out / "fibers.xdmf").exists()  # the fiberless rerun leaves no old fibers
    summary = json.loads((out / "summary.json").read_text())
    assert summary["n_steps"] == len(_forces(out / "forces.csv"))
    assert main([*base, "--set", "solver.t_end=0.05", "--set", "output.checkpoint_every=2",
                 "--overwrite"]) == 0
    capsys.readouterr()
    assert main([*base, "--set", "solver.t_end=0.06", "--resume"]) == 2  # another scene
    assert "differs" in capsys.readouterr().err
    (out / "unrelated.txt").write_text("a user's file")
    assert main([*base, "--set", "solver.t_end=0.05", "--overwrite"]) == 0
    assert (out / "unrelated.txt").exists() and not (out / "checkpoint").exists()
    assert main([*base, "--resume", "--overwrite"]) == 2


@pytest.mark.skip_in_parallel
@pytest.mark.skipif(shutil.which("mpirun") is None, reason="no mpirun")
def test_meshio_reads_finished_runs_written_serially_and_on_two_ranks(tmp_path):
    """The pennate scene with its sheets (fields, fibers and membrane series), 1 and 2 ranks:
    meshio reads every step of every series from another folder, with read_series' arrays;
    the two runs' fiber and sheet series (rank 0's gathered arrays) are equal."""
    s, p, _ = forces_serial_and_on_two_ranks(
        ["run", str(SCENES / "pennate.toml"), "--quiet", *cli_sets(TRILINEAR_20),
         "--set", "solver.t_end=0.02",
         "--set", "activation.constant=0.5", "--set", "output.fields_every=1"], tmp_path)
    assert np.allclose(s[:, 2], p[:, 2], rtol=1e-8)
    for run in ("s", "p"):
        assert assert_meshio_reads_the_series(tmp_path / run, tmp_path / f"cwd_{run}") == 15
    for name in ("fibers", "membrane"):
        a, b = read_series(tmp_path / "s" / f"{name}.xdmf"), read_series(
            tmp_path / "p" / f"{name}.xdmf")
        assert np.allclose(a.point_data[-1]["displacement"], b.point_data[-1]["displacement"],
                           atol=1e-12)
