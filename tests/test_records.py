"""Records and streams that drive a run: the one rule. A record must cover the run [0, t_end]
(an EMG record is never extrapolated: refused with one line naming it; an activation table is
held at its ends, as documented: run with a warning in summary.json and on stderr); a file
that holds fewer samples than its header says, a non-finite time or value, a stream whose
rate cannot be measured or changes are refused with one line naming the file, row or line;
a stream that stalls ends at SIGTERM with status ``interrupted`` and is not resumed."""

from __future__ import annotations

import json
import signal
import subprocess
import time

import numpy as np
import pytest
from conftest import SCENES, cli_command, cli_env, cli_in_process

from muscle_fenics.signals.opensim import write_sto

pytestmark = pytest.mark.skip_in_parallel
FS = 2000.0


def _check(args, capsys):
    status, _, err = cli_in_process(capsys, None, *args)
    return status, err


def _one_line(status, err, expected):
    assert status == 2, err
    assert expected in err and err.count("\n") == 1 and "Traceback" not in err, err


def _emg_scene(tmp_path, record: str) -> str:
    base = (SCENES / "parallel.toml").read_text().replace(
        '[activation]\nfile = "emg_burst.csv"\n', "")
    scene = tmp_path / "s.toml"
    scene.write_text(base + f'\n[activation.emg]\nfile = "{record}"\nmvc = 1.0\n')
    return str(scene)


def test_a_c3d_file_cut_short_is_refused(tmp_path, capsys):
    ezc3d = pytest.importorskip("ezc3d")
    c = ezc3d.c3d()
    c["parameters"]["POINT"]["RATE"]["value"] = [100]
    c["parameters"]["ANALOG"]["RATE"]["value"] = [FS]
    c["parameters"]["ANALOG"]["LABELS"]["value"] = ("RF",)
    c["data"]["points"] = np.zeros((4, 0, 60))
    c["data"]["analogs"] = np.random.default_rng(0).standard_normal((1, 1, 1200))
    whole = tmp_path / "whole.c3d"
    c.write(str(whole))
    data = whole.read_bytes()
    (tmp_path / "cut.c3d").write_bytes(data[: len(data) // 2])
    status, err = _check(["check", _emg_scene(tmp_path, "cut.c3d"), "--set",
                          "solver.t_end=0.1"], capsys)
    _one_line(status, err, "its header says 60 (the file is cut short)")
    status, err = _check(["check", _emg_scene(tmp_path, "whole.c3d"), "--set",
                          "solver.t_end=0.5"], capsys)
    assert status == 0, err


@pytest.mark.parametrize("case, expected", [
    ("time-inf", "data row 3, column 'time': inf is not a finite number"),
    ("value-nan", "data row 2, column 'rf': nan is not a finite number"),
    ("rows-cut", "holds 5 rows, its header says nRows=21"),
])
def test_a_bad_storage_file_is_one_line_naming_the_row(case, expected, tmp_path, capsys):
    t = np.linspace(0, 0.1, 21)
    data = np.column_stack([t, 0.5 * np.ones_like(t)])
    path = tmp_path / "a.sto"
    write_sto(path, "excitations", ["time", "rf"], data)
    lines = path.read_text().splitlines()
    first = lines.index("time\trf") + 1
    if case == "time-inf":
        lines[first + 2] = "inf\t0.5"
    if case == "value-nan":
        lines[first + 1] = "0.005\tnan"
    if case == "rows-cut":
        lines = lines[: first + 5]
    path.write_text("\n".join(lines) + "\n")
    status, err = _check(["check", str(SCENES / "parallel.toml"), "--set",
                          f'activation.file="{path}"', "--set", "solver.t_end=0.1"], capsys)
    _one_line(status, err, expected)


def test_an_activation_csv_with_an_infinite_time_blames_the_time(tmp_path, capsys):
    path = tmp_path / "a.csv"
    path.write_text("time_s,activation\n0,0.1\ninf,0.2\n")
    status, err = _check(["check", str(SCENES / "parallel.toml"), "--set",
                          f'activation.file="{path}"'], capsys)
    _one_line(status, err, "row 3: time inf is not a finite number")


def test_an_activation_table_that_does_not_cover_the_run_is_held_with_a_warning(
        tmp_path, capsys, monkeypatch):
    path = tmp_path / "a.csv"
    path.write_text("time_s,activation\n0.01,0.2\n0.02,0.4\n")
    out = tmp_path / "o"
    status, _, err = cli_in_process(
        capsys, monkeypatch, "run", str(SCENES / "parallel.toml"), "--out", str(out),
        "--quiet", "--set", f'activation.file="{path}"', "--set", "solver.t_end=0.03",
        "--set", "output.fields_every=0")
    assert status == 0, err
    warning = ("does not cover the run [0, 0.03] s: held at a = 0.2 before its first sample "
               "at 0.01 s and a = 0.4 after its last sample at 0.02 s")
    assert warning in err
    s = json.loads((out / "summary.json").read_text())
    assert any(warning in w for w in s["warnings"]), s["warnings"]
    rows = np.loadtxt(out / "forces.csv", delimiter=",", skiprows=1)
    assert np.isclose(rows[-1, 1], 0.4)


def _stream(tmp_path, capsys, monkeypatch, lines: str, t_end: float = 0.05):
    """The EMG scene driven by ``lines`` on standard input: (exit status, stderr, summary)."""
    out = tmp_path / "o"
    status, _, err = cli_in_process(
        capsys, monkeypatch, "run", str(SCENES / "emg_bipennate.toml"), "--out", str(out),
        "--quiet", "--stream", "--set", f"solver.t_end={t_end}", "--set",
        "activation.emg.mvc=0.9", "--set", "output.fields_every=0", stdin=lines)
    summary = json.loads((out / "summary.json").read_text()) \
        if (out / "summary.json").exists() else None
    return status, err, summary


def _samples(n, fs=FS, t0=0.0):
    t = t0 + np.arange(n) / fs
    x = 0.3 * np.sin(2 * np.pi * 90 * t)
    return "".join(f"{a!r},{b!r}\n" for a, b in zip(t, x, strict=True))


@pytest.mark.parametrize("case, expected", [
    ("empty", "the stream ended after 0 of the 16 samples"),
    ("one-sample", "the stream ended after 1 of the 16 samples"),
    ("two-samples-1-ns-apart", "the stream's first 16 samples are not uniformly spaced"),
    ("a-gap", "stream line 41: time 0.0245 is 0.005 s after the last sample; the stream runs "
              "at 2000 Hz"),
])
def test_a_stream_whose_rate_cannot_be_measured_fails_naming_why(case, expected, tmp_path,
                                                                capsys, monkeypatch):
    lines = {"empty": "", "one-sample": "0.0,0.1\n",
             "two-samples-1-ns-apart": "0.0,0.1\n1e-9,0.1\n" + _samples(40, t0=0.001),
             "a-gap": _samples(40) + _samples(40, t0=0.0245)}[case]
    status, err, summary = _stream(tmp_path, capsys, monkeypatch, lines)
    assert status == 1, err
    assert "Traceback" not in err
    assert summary["status"] == "failed" and expected in summary["message"], summary["message"]


def test_a_stream_that_ends_before_the_run_holds_its_last_value_with_a_warning(
        tmp_path, capsys, monkeypatch):
    status, err, summary = _stream(tmp_path, capsys, monkeypatch, _samples(60), t_end=0.05)
    assert status == 0, err
    assert summary["status"] == "ok"
    assert any("the EMG stream ended at t = 0.0295 s" in w for w in summary["warnings"])
    assert "the EMG stream ended at t = 0.0295 s" in err


def test_a_stalled_stream_ends_at_sigterm(tmp_path, capsys, monkeypatch):
    """The stream's source sends 20 ms of samples and stalls (its pipe stays open): SIGTERM
    ends the run, which waits inside the line read, with status interrupted and its outputs
    (measured: well under a second from the signal to the exit)."""
    out = tmp_path / "o"
    proc = subprocess.Popen(cli_command(
        "run", str(SCENES / "emg_bipennate.toml"), "--out", str(out), "--quiet", "--stream",
        "--set", "solver.t_end=0.2", "--set", "activation.emg.mvc=0.9", "--set",
        "output.fields_every=0"), stdin=subprocess.PIPE, stdout=subprocess.PIPE,
        stderr=subprocess.PIPE, text=True, env=cli_env())
    proc.stdin.write(_samples(40))
    proc.stdin.flush()
    deadline = time.monotonic() + 240
    while not (out / "forces.csv").exists() or len(
            (out / "forces.csv").read_text().splitlines()) < 3:  # stepping, then stalled
        assert proc.poll() is None and time.monotonic() < deadline, proc.communicate()
        time.sleep(0.2)
    time.sleep(0.5)
    t0 = time.monotonic()
    proc.send_signal(signal.SIGTERM)
    try:
        _, err = proc.communicate(timeout=30)
    finally:
        proc.kill()
    ended = time.monotonic() - t0
    assert proc.returncode == 143, err
    s = json.loads((out / "summary.json").read_text())
    assert s["status"] == "interrupted" and "cannot be resumed" in s["message"], s["message"]
    print(f"SIGTERM to exit: {ended:.3f} s")
    assert ended < 5.0, ended
    # its checkpoint says it ran live: a resume (which would run the offline chain on) is
    # refused with one line
    status, _, err = cli_in_process(
        capsys, monkeypatch, "run", str(SCENES / "emg_bipennate.toml"), "--out", str(out),
        "--quiet", "--resume", "--set", "solver.t_end=0.2", "--set", "activation.emg.mvc=0.9",
        "--set", "output.fields_every=0")
    assert status == 2 and "was driven live" in err, err
    assert err.count("\n") == 1
