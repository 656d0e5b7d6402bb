"""Damaged checkpoints: every one is refused with one line, on every rank, before anything
is used (muscle_fenics/run/checkpoint.py validates the index's fields and types, each rank
file's SHA-256 and arrays, the time grid and forces.csv up to the checkpoint, and the ranks
decide together). On 2 ranks the damaged file is the last rank's: no rank may wait for
another (the suite's 2-rank run would hang instead of failing)."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest
from conftest import SCENES
from mpi4py import MPI

from muscle_fenics.apps.simulation import build
from muscle_fenics.config.scene import load_scene
from muscle_fenics.run.checkpoint import CheckpointError

SETS = ["solver.t_end=0.05", "solver.dt=0.005", "output.checkpoint_every=4",
        "output.fields_every=0"]


def _damage(out, case, n_ranks):
    folder = out / "checkpoint"
    latest = folder / "latest.json"
    meta = json.loads(latest.read_text())
    npz = folder / meta["folder"] / f"rank_{n_ranks - 1}.npz"
    if case == "npz-cut-in-half":
        data = npz.read_bytes()
        npz.write_bytes(data[: len(data) // 2])
        return str(npz.name)
    if case == "npz-one-byte-changed":
        data = bytearray(npz.read_bytes())
        data[len(data) // 2] ^= 0xFF
        npz.write_bytes(bytes(data))
        return "checksum"
    if case == "npz-deleted":
        npz.unlink()
        return "FileNotFoundError"
    if case == "index-not-json":
        latest.write_text("{ not json")
        return "is unreadable"
    if case == "index-without-steps":
        del meta["steps"]
        latest.write_text(json.dumps(meta))
        return "lacks its field 'steps'"
    if case == "index-with-strings-for-numbers":
        meta["t"] = str(meta["t"])
        latest.write_text(json.dumps(meta))
        return "t = '"
    if case == "index-claims-more-steps":
        meta["steps"] += 1
        latest.write_text(json.dumps(meta))
        return "is not a step of this run's time grid"
    if case == "index-claims-more-rows":
        meta["rows"] = 10_000
        latest.write_text(json.dumps(meta))
        return "holds"
    if case == "forces-deleted":
        (out / "forces.csv").unlink()
        return "forces.csv is unreadable"
    raise AssertionError(case)


@pytest.fixture(scope="module")
def finished_run(tmp_path_factory):
    """One finished run with checkpoints, shared by all ranks; each case damages a copy."""
    c = MPI.COMM_WORLD
    path = str(tmp_path_factory.mktemp("finished")) if c.rank == 0 else None
    out = Path(c.bcast(path, root=0)) / "run"
    scene = load_scene(SCENES / "parallel.toml", SETS)
    assert build(scene, c).run(out, progress=False)["status"] == "ok"
    c.barrier()
    return out


@pytest.mark.parametrize("case", [
    "npz-cut-in-half", "npz-one-byte-changed", "npz-deleted", "index-not-json",
    "index-without-steps", "index-with-strings-for-numbers", "index-claims-more-steps",
    "index-claims-more-rows", "forces-deleted"])
def test_a_damaged_checkpoint_is_refused_on_every_rank(case, comm, tmp_out, finished_run):
    scene = load_scene(SCENES / "parallel.toml", SETS)
    out = tmp_out / case
    expected = None
    if comm.rank == 0:
        shutil.copytree(finished_run, out)
        expected = _damage(out, case, comm.size)
    expected = comm.bcast(expected, root=0)
    comm.barrier()
    with pytest.raises(CheckpointError) as info:
        build(scene).run(out, progress=False, resume=True)
    message = str(info.value)
    assert expected in message and "\n" not in message, message
    assert message.startswith("--resume: ")
