"""Interrupted runs: SIGINT and SIGTERM end the run at the next step boundary with every output
closed and readable, summary.json saying "interrupted", exit 130 / 143, no traceback."""

from __future__ import annotations

import json
import signal
import subprocess
import time

import numpy as np
import pytest
from conftest import SCENES, assert_meshio_reads_the_series, cli_command, cli_env

from muscle_fenics.run.series import read_series


@pytest.mark.skip_in_parallel
@pytest.mark.parametrize("sig, code", [(signal.SIGINT, 130), (signal.SIGTERM, 143)],
                         ids=["SIGINT", "SIGTERM"])
def test_signal_ends_the_run_cleanly(sig, code, tmp_path):
    out = tmp_path / "out"
    proc = subprocess.Popen(cli_command(
        "run", str(SCENES / "parallel.toml"), "--out", str(out), "--quiet",
        "--set", "solver.t_end=100.0", "--set", "output.fields_every=5"),
        env=cli_env(), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.time() + 120
    while time.time() < deadline:  # wait until more than 20 steps are written (+ the header)
        rows = (out / "forces.csv").read_text().count("\n") if (out / "forces.csv").exists() \
            else 0
        if rows > 21:
            break
        time.sleep(0.2)
    proc.send_signal(sig)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == code, err
    lines = [x for x in err.strip().splitlines() if not x.startswith("muscle-fenics: warning:")]
    assert "Traceback" not in err and len(lines) == 1, err  # the activation file covers 1 s
    summary = json.loads((out / "summary.json").read_text())
    assert summary["status"] == "interrupted" and sig.name in summary["message"]
    forces = np.loadtxt(out / "forces.csv", delimiter=",", skiprows=1)
    assert len(forces) == summary["n_steps"] > 20
    for name in ("fields", "fibers"):
        series = read_series(out / f"{name}.xdmf")
        assert len(series.points) > 0 and len(series.times) >= 2
        assert series.times[-1] <= summary["t_reached_s"] + 1e-12
    assert assert_meshio_reads_the_series(out, tmp_path / "elsewhere") >= 4
    assert (out / "forces.sto").read_text().count("\n") >= len(forces)


def test_a_signal_inside_an_extension_import_is_an_interrupt():
    """A SIGTERM landing while dolfinx's C++ module initialises comes back as an ImportError
    caused by the handler's exception (found by the robustness campaign at 0.75 s): the
    command reports the signal, not a traceback."""
    from muscle_fenics.apps import cli

    try:
        try:
            raise cli._Terminated
        except cli._Terminated as inner:
            raise ImportError("initialization failed") from inner
    except ImportError as exc:
        assert cli._signal_behind(exc) == ("SIGTERM", 143)
    assert cli._signal_behind(ImportError("no module named x")) is None


def test_a_compile_cut_short_leaves_no_orphan_in_the_jit_cache(tmp_path, monkeypatch):
    """FFCx creates NAME.c before compiling and NAME.c.cached after; a SIGINT (which its
    cleanup does not catch) or a kill leaves NAME.c alone and every later process waits the
    JIT timeout for it. The command removes those it created when a signal ends it, and
    before building those older than ORPHAN_AGE_S; finished and failed compiles stay."""
    import os

    from muscle_fenics.core import petsc as mp

    monkeypatch.setattr(mp, "JIT_PARAMS", {**mp.JIT_PARAMS, "cache_dir": str(tmp_path)})
    now = time.time()
    for name in ("done", "young", "old", "mine"):
        (tmp_path / f"libffcx_forms_{name}.c").write_text("")
    (tmp_path / "libffcx_forms_done.c.cached").write_text("")
    (tmp_path / "libffcx_forms_failed.c.failed").write_text("")
    os.utime(tmp_path / "libffcx_forms_old.c", (now - 2 * mp.ORPHAN_AGE_S,) * 2)
    for name in ("done", "young", "mine"):
        os.utime(tmp_path / f"libffcx_forms_{name}.c", (now - 60,) * 2)
    os.utime(tmp_path / "libffcx_forms_mine.c", (now + 1,) * 2)
    assert mp.remove_orphaned_jit_files() == ["libffcx_forms_old.c"]
    assert mp.remove_orphaned_jit_files(created_after=now) == ["libffcx_forms_mine.c"]
    left = sorted(p.name for p in tmp_path.iterdir())
    assert left == ["libffcx_forms_done.c", "libffcx_forms_done.c.cached",
                    "libffcx_forms_failed.c.failed", "libffcx_forms_young.c"]


@pytest.mark.skip_in_parallel
def test_a_signal_while_the_outputs_are_opened_ends_the_run_as_interrupted(tmp_path,
                                                                        monkeypatch):
    """SIGINT after summary.json and forces.csv exist, before the first step: the run ends at
    its first step boundary, and its summary says interrupted (it must not stay "running")."""
    import os

    from muscle_fenics.apps.simulation import Simulation, build
    from muscle_fenics.config.scene import load_scene

    opened = Simulation._observers

    def observers_then_signal(self, *args):
        result = opened(self, *args)
        os.kill(os.getpid(), signal.SIGINT)
        return result

    monkeypatch.setattr(Simulation, "_observers", observers_then_signal)
    sim = build(load_scene(SCENES / "parallel.toml", ["solver.t_end=0.02"]))
    summary = sim.run(tmp_path, progress=False)
    assert summary["status"] == "interrupted" and "SIGINT" in summary["message"]
    assert summary["n_steps"] == 0
    assert json.loads((tmp_path / "summary.json").read_text())["status"] == "interrupted"
