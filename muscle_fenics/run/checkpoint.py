"""Checkpoints of a run, written atomically and read back by ``run --resume``.

A checkpoint holds what the next step needs and nothing that can be recomputed: the
stepper's state (u, u_n, v_n and the accepted internal force as each rank's local arrays,
ghosts included; the quasi-static continuation's last loads, fraction and secant; the
iteration totals) and the run's progress (steps done, the time reached, the forces.csv rows
written, the peak and final tendon forces). The activation is a function of time (a file or
an EMG record processed offline), so it has no state to save; a run driven live
(``--realtime``, ``--stream``) says so in its checkpoint and is not resumed: its activation
came from a causal chain fed by the clock, and continuing it with the offline chain would
splice two signals into one run.

Layout in the output folder: ``checkpoint/step_<k>/rank_<r>.npz`` and
``checkpoint/latest.json`` naming the complete one. Each rank writes its file under a
temporary name, fsyncs it and renames it; after a barrier rank 0 writes ``latest.json`` the
same way, with each rank file's SHA-256, and removes the older step folders. A kill at any
moment leaves ``latest.json`` naming a complete checkpoint (or none).

Before anything is used, :func:`load` validates (rank 0: the index's fields and types, the
scene, the ranks, the time grid, ``forces.csv`` up to the checkpoint; every rank: its file's
checksum and arrays) and the ranks decide together: every rank raises the same one-line
:class:`CheckpointError`, none waits for another.

The run that resumes must be the same: the same scene (a digest of the translated scene is
compared) on the same number of ranks (the local arrays follow the partition).
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import re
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
    written, the peak and final tendon forces (N); ``live``: the activation came from a live
    feed (not resumable)."""

    steps: int
    t: float
    rows: int
    peak_N: float
    final_N: float
    n_ranks: int
    scene_digest: str
    live: bool


def _count(minimum: int):
    return lambda v: isinstance(v, int) and not isinstance(v, bool) and v >= minimum


def _finite(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


FIELD_CHECKS = {
    "steps": _count(0), "rows": _count(0), "n_ranks": _count(1),
    "t": lambda v: _finite(v) and v >= 0, "peak_N": _finite, "final_N": _finite,
    "scene_digest": lambda v: isinstance(v, str),
    "live": lambda v: isinstance(v, bool),
    "folder": lambda v: isinstance(v, str) and re.fullmatch(r"step_\d{8}", v) is not None,
    "files": lambda v: isinstance(v, dict) and all(
        isinstance(k, str) and isinstance(h, str) for k, h in v.items()),
}
"""The index's fields and what each must be (indexes written before ``live`` and ``files``
existed lack them and are refused)."""


def sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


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
    digests = comm.gather((target.name, sha256(target)), root=0)
    if comm.rank == 0:
        latest = folder / LATEST
        tmp_json = folder / (LATEST + ".tmp")
        with open(tmp_json, "w") as f:
            json.dump({**asdict(progress), "folder": step_dir.name, "files": dict(digests)},
                      f, indent=2)
            f.flush()
            os.fsync(f.fileno())
        tmp_json.replace(latest)
        for old in folder.glob("step_*"):
            if old.name != step_dir.name:
                shutil.rmtree(old, ignore_errors=True)
    comm.barrier()


def _index(out: Path, scene_digest: str, n_ranks: int, times, row_files: list[Path]):
    """(meta, None) of a usable index, or (None, why) (rank 0)."""
    folder = Path(out) / FOLDER
    latest = folder / LATEST
    try:
        meta = json.loads(latest.read_text())
    except FileNotFoundError:
        return None, f"--resume: {out} holds no checkpoint ({FOLDER}/{LATEST})"
    except (OSError, ValueError) as exc:
        return None, f"--resume: {latest} is unreadable ({exc})"
    if not isinstance(meta, dict):
        return None, f"--resume: {latest} is not a JSON object"
    for key, ok in FIELD_CHECKS.items():
        if key not in meta:
            return None, f"--resume: {latest} lacks its field {key!r}"
        if not ok(meta[key]):
            return None, f"--resume: {latest}: {key} = {meta[key]!r} is not valid"
    if meta["scene_digest"] != scene_digest:
        return None, ("--resume: the scene (with its --set overrides) differs from the one "
                      f"the run in {out} was started with")
    if meta["n_ranks"] != n_ranks:
        return None, (f"--resume: the run in {out} was checkpointed on {meta['n_ranks']} "
                      f"ranks; resume it on as many (mpirun -n {meta['n_ranks']})")
    if meta["live"]:
        return None, (f"--resume: the run in {out} was driven live (--realtime or --stream): "
                      "its activation came from a causal chain fed by the clock, which a "
                      "resume cannot continue; run it again")
    k = meta["steps"]
    if k >= len(times) or abs(float(times[k]) - meta["t"]) > 1e-9 * max(1.0, meta["t"]):
        return None, (f"--resume: {latest}: steps = {k} at t = {meta['t']} s is not a step "
                      "of this run's time grid")
    expected = {f"rank_{r}.npz" for r in range(n_ranks)}
    if set(meta["files"]) != expected:
        return None, f"--resume: {latest}: files must name {sorted(expected)}"
    if meta["rows"] < k:
        return None, f"--resume: {latest}: rows = {meta['rows']} for {k} steps"
    for path in row_files:
        try:
            lines = [line for line in path.read_text().splitlines()[1:] if line.strip()]
        except (OSError, UnicodeDecodeError) as exc:
            return None, f"--resume: {path} is unreadable ({exc})"
        if len(lines) < meta["rows"]:
            return None, (f"--resume: {path} holds {len(lines)} rows, the checkpoint "
                          f"{meta['rows']}")
    return meta, None


def load(out: Path, comm, scene_digest: str, times, row_files: list[Path]
         ) -> tuple[Progress, dict[str, np.ndarray]]:
    """The last complete checkpoint of the run in ``out`` on the time grid ``times`` with its
    per-step CSVs ``row_files`` (collective; validated as the module docstring says, the
    ranks deciding together)."""
    meta, why = _index(out, scene_digest, comm.size, times, row_files) if comm.rank == 0 \
        else (None, None)
    meta, why = comm.bcast((meta, why), root=0)
    if why:
        raise CheckpointError(why)
    progress = Progress(**{k: meta[k] for k in Progress.__dataclass_fields__})
    name = f"rank_{comm.rank}.npz"
    path = Path(out) / FOLDER / meta["folder"] / name
    problem = ""
    try:
        if sha256(path) != meta["files"][name]:
            problem = f"{path}: its checksum is not the index's (damaged or replaced)"
        else:
            with np.load(path) as data:
                arrays = {k: data[k] for k in data.files}
    except Exception as exc:  # any reader error: one line, on every rank
        problem = f"{path}: {type(exc).__name__}: {exc}"
    problems = [p for p in comm.allgather(problem) if p]
    if problems:
        raise CheckpointError(f"--resume: a checkpoint file is unusable ({problems[0]})")
    return progress, arrays
