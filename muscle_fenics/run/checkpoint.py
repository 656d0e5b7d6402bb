"""Checkpoints of a run, written atomically and read back by ``run --resume``.

A checkpoint holds what the next step needs and nothing that can be recomputed: the
stepper's state (u, u_n, v_n and the accepted internal force as each rank's local arrays,
ghosts included; the quasi-static continuation's last loads, fraction and secant; the
iteration totals) and the run's progress (steps done, the time reached, the forces.csv rows
written, the peak and final tendon forces). The activation is a function of time (a file or
an EMG record processed offline), so it has no state to save; live feeds (``--realtime``,
``--stream``) cannot be resumed.

Layout in the output folder: ``checkpoint/step_<k>/rank_<r>.npz`` and
``checkpoint/latest.json`` naming the complete one. Each rank writes its file under a
temporary name, fsyncs it and renames it; after a barrier rank 0 writes ``latest.json`` the
same way and removes the older step folders. A kill at any moment leaves ``latest.json``
naming a complete checkpoint (or none).

The run that resumes must be the same: the same scene (a digest of the translated scene is
compared) on the same number of ranks (the local arrays follow the partition).
"""

from __future__ import annotations

import json
import os
import shutil
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

FOLDER = "checkpoint"
LATEST = "latest.json"


class CheckpointError(Exception):
    """A resume that cannot be done (no checkpoint, another scene, another rank count)."""


@dataclass(frozen=True, slots=True)
class Progress:
    """Where the run is: ``steps`` time steps done, time ``t`` (s), ``rows`` forces.csv rows
    written, the peak and final tendon forces (N)."""

    steps: int
    t: float
    rows: int
    peak_N: float
    final_N: float
    n_ranks: int
    scene_digest: str


def save(out: Path, comm, progress: Progress, arrays: dict[str, np.ndarray]) -> None:
    """Write a checkpoint (collective), then drop the older ones."""
    folder = Path(out) / FOLDER
    step_dir = folder / f"step_{progress.steps:08d}"
    if comm.rank == 0:
        step_dir.mkdir(parents=True, exist_ok=True)
    comm.barrier()
    target = step_dir / f"rank_{comm.rank}.npz"
    tmp = step_dir / f"rank_{comm.rank}.tmp.npz"
    with open(tmp, "wb") as f:
        np.savez(f, **arrays)
        f.flush()
        os.fsync(f.fileno())
    tmp.replace(target)
    comm.barrier()
    if comm.rank == 0:
        latest = folder / LATEST
        tmp_json = folder / (LATEST + ".tmp")
        with open(tmp_json, "w") as f:
            json.dump({**asdict(progress), "folder": step_dir.name}, f, indent=2)
            f.flush()
            os.fsync(f.fileno())
        tmp_json.replace(latest)
        for old in folder.glob("step_*"):
            if old.name != step_dir.name:
                shutil.rmtree(old, ignore_errors=True)
    comm.barrier()


def load(out: Path, comm, scene_digest: str) -> tuple[Progress, dict[str, np.ndarray]]:
    """The last complete checkpoint of the run in ``out`` (collective; the reasons it cannot
    be resumed are decided on rank 0 and raised on every rank)."""
    folder = Path(out) / FOLDER
    why, meta = None, None
    if comm.rank == 0:
        try:
            meta = json.loads((folder / LATEST).read_text())
            progress = Progress(**{k: meta[k] for k in Progress.__dataclass_fields__})
        except FileNotFoundError:
            why = f"--resume: {out} holds no checkpoint ({FOLDER}/{LATEST})"
        except (ValueError, KeyError, TypeError) as exc:
            why = f"--resume: {folder / LATEST} is unreadable ({exc})"
        else:
            if progress.scene_digest != scene_digest:
                why = ("--resume: the scene (with its --set overrides) differs from the one "
                       f"the run in {out} was started with")
            elif progress.n_ranks != comm.size:
                why = (f"--resume: the run in {out} was checkpointed on {progress.n_ranks} "
                       f"ranks; resume it on as many (mpirun -n {progress.n_ranks})")
    why, meta = comm.bcast((why, meta), root=0)
    if why:
        raise CheckpointError(why)
    progress = Progress(**{k: meta[k] for k in Progress.__dataclass_fields__})
    path = folder / meta["folder"] / f"rank_{comm.rank}.npz"
    try:
        with np.load(path) as data:
            arrays = {k: data[k] for k in data.files}
        problem = ""
    except (OSError, ValueError) as exc:
        problem = f"{path}: {exc}"
    problems = [p for p in comm.allgather(problem) if p]
    if problems:
        raise CheckpointError(f"--resume: a checkpoint file is unreadable ({problems[0]})")
    return progress, arrays
