"""Output folders. One command writes into a folder at a time (muscle_fenics/run/lock.py): a second
run, an --overwrite of a running folder and a register into a finished run's folder are
refused with one line; a lock left by a killed process is stale and taken over; bench's
folder and protocol length are checked like run's. A write error (a full disk) ends the run
with one line naming the file and the errno, a summary, no temporary file and complete
indexes (muscle_fenics/core/files.py)."""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import time

import pytest
from conftest import SCENES, cli_command, cli_env, cli_in_process, cli_sets

from muscle_fenics.apps.bench import TRILINEAR_20

pytestmark = pytest.mark.skip_in_parallel
LONG = ["--set", "solver.t_end=60.0", "--set", "solver.dt=0.005", "--set",
        "output.fields_every=0", "--set", "activation.constant=0.1"]  # minutes of stepping


def _start(out):
    proc = subprocess.Popen(cli_command("run", str(SCENES / "parallel.toml"), "--out",
                                        str(out), "--quiet", *LONG),
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env=cli_env())
    deadline = time.monotonic() + 240
    while not (out / "forces.csv").exists():  # locked and stepping
        assert proc.poll() is None and time.monotonic() < deadline, proc.communicate()
        time.sleep(0.1)
    return proc


@pytest.mark.slow
def test_a_folder_in_use_is_refused_and_released_after(tmp_path, capsys, monkeypatch):
    out = tmp_path / "o"
    first = _start(out)
    try:
        holder = json.loads((out / ".muscle-fenics.lock").read_text())
        assert holder["pid"] == first.pid and holder["command"] == "run"
        for extra in ([], ["--overwrite"], ["--resume"]):
            status, _, err = cli_in_process(capsys, monkeypatch, "run",
                                            str(SCENES / "parallel.toml"), "--out", str(out),
                                            "--quiet", *LONG, *extra)
            assert status == 2, (extra, err)
            assert f"is in use by process {first.pid}" in err or (
                extra == [] and "holds the outputs" in err), err
            assert err.count("\n") == 1
        # refused from the lock alone, before the scene is read (a missing one here)
        status, _, err = cli_in_process(capsys, monkeypatch, "run",
                                        str(tmp_path / "no-such-scene.toml"), "--out",
                                        str(out), "--quiet", "--overwrite")
        assert status == 2 and f"is in use by process {first.pid}" in err, err
    finally:
        first.send_signal(signal.SIGINT)
        first.communicate(timeout=120)
    assert first.returncode == 130
    assert not (out / ".muscle-fenics.lock").exists()  # released on exit
    s = json.loads((out / "summary.json").read_text())
    assert s["status"] == "interrupted"  # the first run's outputs are its own


@pytest.mark.skipif(shutil.which("mpirun") is None, reason="no mpirun")
def test_a_folder_in_use_is_refused_on_two_ranks(tmp_path):
    """Rank 0 takes the lock and every rank learns the outcome: the 2-rank command ends with
    exit 2 and one line, no rank left waiting."""
    out = tmp_path / "o"
    first = _start(out)
    try:
        second = subprocess.run(
            ["mpirun", "--quiet", "--allow-run-as-root", "--oversubscribe", "-n", "2",
             *cli_command("run", str(SCENES / "parallel.toml"), "--out", str(out), "--quiet",
                          "--overwrite", *LONG)],
            capture_output=True, text=True, env=cli_env(), timeout=300)
    finally:
        first.send_signal(signal.SIGINT)
        first.communicate(timeout=120)
    lines = [x for x in second.stderr.splitlines() if x.strip()]
    assert second.returncode == 2, second.stderr
    assert len(lines) == 1 and f"is in use by process {first.pid}" in lines[0], lines


def test_a_lock_left_by_a_killed_run_is_stale(tmp_path, capsys, monkeypatch):
    out = tmp_path / "o"
    first = _start(out)
    os.kill(first.pid, signal.SIGKILL)
    first.communicate(timeout=60)
    assert (out / ".muscle-fenics.lock").exists()  # left behind, but no longer held
    status, _, err = cli_in_process(capsys, monkeypatch, "run", str(SCENES / "parallel.toml"),
                                    "--out", str(out), "--quiet", "--overwrite", "--set",
                                    "solver.t_end=0.01")
    assert status == 0, err
    assert not (out / ".muscle-fenics.lock").exists()


def test_register_into_a_finished_runs_folder_needs_overwrite(tmp_path, capsys):
    from muscle_fenics.apps.cli import main

    out = tmp_path / "o"
    assert main(["run", str(SCENES / "parallel.toml"), "--out", str(out), "--quiet",
                 "--set", "solver.t_end=0.01"]) == 0
    capsys.readouterr()
    assert main(["register", str(SCENES / "parallel.toml"), "--out", str(out), "--quiet",
                 "--target", "whatever.stl"]) == 2
    err = capsys.readouterr().err
    assert "holds the outputs of an earlier run" in err and err.count("\n") == 1


@pytest.mark.parametrize("args, expected", [
    (["--out", "/proc/x"], "--out /proc/x"),
    (["--out", "{tmp}/b", "--t-end", "-1"], "--t-end = -1.0: must be in (0, 10.0] s"),
    (["--out", "{tmp}/b", "--repeats", "0"], "--repeats = 0: must be >= 1"),
])
def test_bench_refuses_a_bad_folder_or_protocol_in_one_line(args, expected, tmp_path, capsys):
    from muscle_fenics.apps.cli import main

    status = main(["bench", *[a.format(tmp=tmp_path) for a in args]])
    err = capsys.readouterr().err
    assert status == 2 and expected in err and err.count("\n") == 1, err
    assert "Traceback" not in err


def _summary_and_leftovers(out):
    s = json.loads((out / "summary.json").read_text())
    return s, sorted(p.name for p in out.rglob("*.tmp"))


def test_a_full_disk_ends_the_run_with_a_summary_and_complete_indexes(tmp_path, capsys,
                                                                      monkeypatch):
    """A real full disk (a 400 kB tmpfs; skipped where it cannot be mounted): exit 1 with one
    line naming the file and ENOSPC, summary.json says failed, no .tmp left, and every step
    the series' indexes name is readable."""
    import shutil

    from conftest import assert_meshio_reads_the_series

    mount = tmp_path / "disk"
    mount.mkdir()
    if shutil.which("mount") is None or subprocess.run(
            ["mount", "-t", "tmpfs", "-o", "size=400k", "tmpfs", str(mount)],
            capture_output=True).returncode != 0:
        pytest.skip("no tmpfs can be mounted here")
    try:
        out = mount / "o"
        status, _, err = cli_in_process(
            capsys, monkeypatch, "run", str(SCENES / "pennate.toml"), "--out", str(out),
            "--quiet", *cli_sets([*TRILINEAR_20, "solver.t_end=1.0", "output.fields_every=1"]))
        assert status == 1, err
        lines = [line for line in err.splitlines() if "INFO" not in line]
        assert len(lines) == 1 and "ENOSPC" in lines[0] and str(out) in lines[0], lines
        s, leftovers = _summary_and_leftovers(out)
        assert s["status"] == "failed" and "ENOSPC" in s["message"] and leftovers == []
        shutil.copytree(out, tmp_path / "copy")  # read where there is room
        assert assert_meshio_reads_the_series(tmp_path / "copy", tmp_path / "elsewhere") > 0
    finally:
        subprocess.run(["umount", str(mount)], capture_output=True)
