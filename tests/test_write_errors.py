"""A write error during a run (muscle_fenics/core/files.py), serially and on 2 ranks."""

from __future__ import annotations

import json

from conftest import SCENES


def test_a_write_error_ends_the_run_naming_the_file_on_every_rank(comm, tmp_out, monkeypatch):
    """forces.csv refusing a row (the disk full at step 5; rank 0 writes it): status failed on
    every rank, one message naming the file and the errno, the summary written, no temporary
    file left (on 2 ranks the other rank must not wait in the next step's collectives)."""
    import errno as errno_codes

    from muscle_fenics.apps.simulation import build
    from muscle_fenics.config.scene import load_scene
    from muscle_fenics.run.output import RowsWriter

    original = RowsWriter._append
    calls = {"n": 0}

    def full_disk(self, values):
        calls["n"] += 1
        if calls["n"] > 5 and self.path.name == "forces.csv" and self.rank == 0:
            raise OSError(errno_codes.ENOSPC, "No space left on device")
        original(self, values)

    monkeypatch.setattr(RowsWriter, "_append", full_disk)
    out = tmp_out / "o"
    summary = build(load_scene(SCENES / "parallel.toml", ["solver.t_end=0.05"])).run(
        out, progress=False)
    assert summary["status"] == "failed"
    assert summary["message"] == (f"{out / 'forces.csv'}: No space left on device "
                                  "(errno 28 ENOSPC)"), summary["message"]
    comm.barrier()
    s = json.loads((out / "summary.json").read_text())
    assert s["status"] == "failed" and sorted(p.name for p in out.rglob("*.tmp")) == []
    assert len((out / "forces.csv").read_text().splitlines()) == 1 + 5
