"""Shared test helpers, DOLFINx style: reductions through comm.allreduce, a skip_in_parallel
marker (and its counterpart ``parallel_only`` for tests that compare the ranks of COMM_WORLD
with one rank, trivially equal serially), and the suite also runs under ``mpirun -n 2``
(``make test-mpi``)."""

from __future__ import annotations

import os
import sys
from pathlib import Path

import pytest
from mpi4py import MPI

ROOT = Path(__file__).resolve().parents[1]
SCENES = ROOT / "demos" / "scenes"


def pytest_collection_modifyitems(config, items):
    serial = MPI.COMM_WORLD.size == 1
    marker = "parallel_only" if serial else "skip_in_parallel"
    skip = pytest.mark.skip(reason=f"{'parallel' if serial else 'serial'}-only test ({marker})")
    for item in items:
        if marker in item.keywords:
            item.add_marker(skip)
    # the long tests first: pytest-xdist hands tests out in this order, and a long one drawn
    # last keeps one worker busy after the other has finished (the same order on every
    # worker and rank: a stable sort of the collection)
    items.sort(key=lambda item: "slow" not in item.keywords)


@pytest.fixture
def comm():
    return MPI.COMM_WORLD


@pytest.fixture
def tmp_out(tmp_path_factory):
    """An output folder shared by all ranks (rank 0 names it)."""
    c = MPI.COMM_WORLD
    path = str(tmp_path_factory.mktemp("out")) if c.rank == 0 else None
    return Path(c.bcast(path, root=0))


def raster_for(scene):
    """The lattice a scene's embedded model is built on."""
    from muscle_fenics.config.describe import plan
    from muscle_fenics.discretise.discretisation import raster_of

    p = plan(scene)
    return raster_of(p.muscle, p.grid)


MPI_RUNTIME_PREFIXES = ("OMPI_", "PMIX_", "ORTE_", "OPAL_", "PRTE_")
"""What Open MPI's runtime puts into a process' environment (a singleton MPI_Init in the
pytest-xdist controller hands it on to its workers): a child ``mpirun`` that inherits it
exits 1 without a word, a child CLI would join the wrong runtime."""


def cli_env() -> dict:
    """Environment for running the CLI (or mpirun) in a subprocess with this interpreter: this
    process' own, without the MPI runtime's variables, so that the child starts its own."""
    env = {k: v for k, v in os.environ.items() if not k.startswith(MPI_RUNTIME_PREFIXES)}
    env["PYTHONPATH"] = str(ROOT) + os.pathsep + env.get("PYTHONPATH", "")
    return env


def cli_sets(overrides) -> list[str]:
    """The CLI's ``--set`` pairs of scene overrides."""
    return [a for o in overrides for a in ("--set", o)]


def cli_command(*args: str) -> list[str]:
    return [sys.executable, "-m", "muscle_fenics.apps.cli", *args]


def serial_and_on_all_ranks(scene: Path, overrides: list[str]) -> tuple[dict, dict]:
    """For ``parallel_only`` tests: the scene stepped in memory on this rank alone
    (COMM_SELF: the serial run, each rank computing it) and on COMM_WORLD; the two
    :func:`muscle_fenics.apps.bench.run_scene` results (forces over time, probes at the end).
    No processes are started: the serial suite's mpirun-spawning comparisons cost about 4 s
    of start-up per process."""
    from muscle_fenics.apps.bench import run_scene

    serial = run_scene(scene, overrides, MPI.COMM_SELF)
    world = run_scene(scene, overrides, MPI.COMM_WORLD)
    assert serial["status"] == world["status"] == "ok", (serial["message"], world["message"])
    return serial, world


def forces_serial_and_on_two_ranks(args: list[str], tmp_path: Path):
    """Run the CLI with ``args`` serially (in this process) and under ``mpirun -n 2``;
    returns the two forces.csv arrays and the parallel run's summary."""
    import json
    import subprocess

    import numpy as np

    from muscle_fenics.apps.cli import main

    assert main([*args, "--out", str(tmp_path / "s")]) == 0
    par = subprocess.run(["mpirun", "--allow-run-as-root", "--oversubscribe", "-n", "2",
                          *cli_command(*args, "--out", str(tmp_path / "p"))],
                         env=cli_env(), capture_output=True, text=True)
    assert par.returncode == 0, par.stderr
    s = np.loadtxt(tmp_path / "s" / "forces.csv", delimiter=",", skiprows=1)
    p = np.loadtxt(tmp_path / "p" / "forces.csv", delimiter=",", skiprows=1)
    assert s.shape == p.shape
    return s, p, json.loads((tmp_path / "p" / "summary.json").read_text())


def cli_in_process(capsys, monkeypatch, *args: str, stdin: str | None = None):
    """The CLI's ``main`` on ``args`` in this process (no interpreter start-up: about 3 s per
    subprocess); ``stdin``: the text standard input holds (``monkeypatch`` sets it; None
    without one). Returns (exit status, stdout, stderr) of this command alone."""
    import io

    from muscle_fenics.apps.cli import main

    capsys.readouterr()
    if stdin is not None:
        monkeypatch.setattr(sys, "stdin", io.StringIO(stdin))
    status = main(list(args))
    captured = capsys.readouterr()
    return status, captured.out, captured.err


def run_rejected(scene_name: str, override: str, tmp_path: Path, capsys) -> str:
    """Run a shipped scene with one bad ``--set``: the CLI must exit with status 2 and no
    traceback; returns its stderr."""
    status, _, err = cli_in_process(capsys, None, "run", str(SCENES / f"{scene_name}.toml"),
                                    "--out", str(tmp_path), "--quiet", "--set", override)
    assert status == 2
    assert "Traceback" not in err
    return err


def jacobian_errors(stepper, x0, w, epsilons, comm) -> list[float]:
    """‖(F(x0 + εw) − F(x0 − εw))/2ε − J(x0) w‖ / ‖J(x0) w‖ for each ε: the stepper's SNES
    Jacobian against central differences of its SNES residual (reductions over ranks)."""
    import numpy as np

    def residual(x):
        b = stepper.problem.b.duplicate()
        stepper.problem.residual(x, b)
        return b.array.copy()

    A = stepper.solver.A
    stepper.problem.jacobian(x0, A)
    jw = A.createVecLeft()
    A.mult(w, jw)
    errors = []
    for eps in epsilons:
        xp, xm = x0.copy(), x0.copy()
        xp.axpy(eps, w)
        xm.axpy(-eps, w)
        fd = (residual(xp) - residual(xm)) / (2 * eps)
        num = comm.allreduce(float(np.sum((fd - jw.array) ** 2)))
        den = comm.allreduce(float(np.sum(jw.array ** 2)))
        errors.append(float(np.sqrt(num / den)))
    return errors



def assert_meshio_reads_the_series(out: Path, elsewhere: Path) -> int:
    """meshio's TimeSeriesReader, from the working folder ``elsewhere``, reads every step of
    each series in ``out`` with the arrays :func:`read_series` gives; returns the steps
    compared."""
    import meshio
    import numpy as np

    from muscle_fenics.run.series import read_series

    elsewhere.mkdir(parents=True, exist_ok=True)
    here = os.getcwd()
    os.chdir(elsewhere)
    compared = 0
    try:
        for path in sorted(Path(out).resolve().glob("*.xdmf")):
            ours = read_series(path)
            with meshio.xdmf.TimeSeriesReader(path) as reader:
                points, cells = reader.read_points_cells()
                assert np.array_equal(points, ours.points), path.name
                assert len(cells) == 1 and np.array_equal(cells[0].data, ours.cells)
                assert reader.num_steps == len(ours.times), path.name
                for k in range(reader.num_steps):
                    t, point_data, cell_data = reader.read_data(k)
                    assert t == ours.times[k]
                    assert set(point_data) == set(ours.point_data[k])
                    assert set(cell_data) == set(ours.cell_data[k])
                    for name, a in point_data.items():
                        assert np.array_equal(a, ours.point_data[k][name]), (path.name, name)
                    for name, a in cell_data.items():
                        assert np.array_equal(a[0], ours.cell_data[k][name]), (path.name, name)
                    compared += 1
    finally:
        os.chdir(here)
    return compared
