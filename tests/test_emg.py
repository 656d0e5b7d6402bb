"""EMG to activation (muscle_fenics/signals/emg.py), real time (live.py) and OpenSim storage files
(opensim.py): filters against closed forms, activation dynamics against their closed forms
and a hand recursion, causal lag, streaming = offline causal, .sto round trip, pacing, bad
records."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import SCENES, cli_in_process

from muscle_fenics.signals import emg
from muscle_fenics.signals.opensim import read_sto, write_sto
from muscle_fenics.signals.synthetic_emg import envelope_of_record, synthetic

FS = 2000.0


def test_band_pass_is_the_butterworth_design():
    """scipy's own frequency response of the chain's band-pass: −3 dB at both edges (each
    pass), flat inside; and a 100 Hz sine of amplitude A leaves the zero-phase band-pass
    with amplitude A |H(100 Hz)|², so its rectified, low-passed envelope is the mean of the
    rectified sampled sine, A |H|² (1/20) Σ_k |sin(2πk/20)| (2A|H|²/π in continuous time)."""
    from scipy import signal

    band, low = emg._sos(emg.EmgProcessing(), FS)
    w, h = signal.sosfreqz(band, worN=[20.0, 100.0, 450.0], fs=FS)
    assert np.allclose(np.abs(h), [2 ** -0.5, 1.0, 2 ** -0.5], atol=2e-3)
    _, hl = signal.sosfreqz(low, worN=[6.0], fs=FS)
    assert np.isclose(abs(hl[0]), 2 ** -0.5, atol=1e-6)
    t = np.arange(0, 4.0, 1 / FS)
    A = 0.7
    env = emg.envelope(A * np.sin(2 * np.pi * 100 * t), FS, emg.EmgProcessing())
    mid = env[len(t) // 4: 3 * len(t) // 4]
    sampled_mean = np.mean(np.abs(np.sin(2 * np.pi * np.arange(20) / 20)))
    assert np.allclose(mid, A * abs(h[1]) ** 2 * sampled_mean, rtol=2e-4)


def test_zajac_step_response_is_the_closed_form():
    """u = 1 from rest: a = 1 − exp(−t/τ_act); then u = 0: a = a₁ exp(−(t − t₁)/τ_deact)
    (Zajac's β makes the release rate 1/τ_deact at u = 0), to 1e-12."""
    h, tau_a, tau_d = 1e-3, 0.015, 0.05
    n = 200
    u = np.r_[np.ones(n), np.zeros(n)]
    a = emg.zajac(u, h, tau_a, tau_d)
    t = np.arange(2 * n) * h
    rise = 1 - np.exp(-t[: n + 1] / tau_a)
    assert np.max(np.abs(a[: n + 1] - rise)) < 1e-12
    fall = a[n] * np.exp(-(t[n:] - t[n]) / tau_d)
    assert np.max(np.abs(a[n:] - fall)) < 1e-12


def test_buchanan_recursion_by_hand():
    g1, g2, A = -0.5, -0.3, -1.5
    h, delay = 1e-3, 2e-3
    u = np.array([0.0, 1.0, 1.0, 0.5, 0.0, 0.0, 0.0])
    b1, b2 = g1 + g2, g1 * g2
    alpha = 1 + b1 + b2
    w = [0.0] * len(u)
    for k in range(len(u)):  # w_k = α u_{k−2} − β1 w_{k−1} − β2 w_{k−2}
        e = u[k - 2] if k >= 2 else 0.0
        w[k] = alpha * e - b1 * (w[k - 1] if k else 0.0) - b2 * (w[k - 2] if k > 1 else 0.0)
    expected = (np.exp(A * np.array(w)) - 1) / (np.exp(A) - 1)
    assert np.allclose(emg.buchanan(u, h, (g1, g2), delay, A), expected, rtol=0, atol=1e-15)
    # unit gain: a constant excitation settles to itself before the shape
    steady = emg.buchanan(np.full(400, 0.4), h, (-0.95, -0.95), 0.0, -1e-9)
    assert np.isclose(steady[-1], 0.4, rtol=1e-6)


def _record():
    t = np.arange(0.0, 2.0, 1 / FS)
    return t, synthetic(t, envelope_of_record(t), seed=3), envelope_of_record(t)


def _lag(x, ref):
    c = np.correlate(x - x.mean(), ref - ref.mean(), "full")
    return (np.argmax(c) - (len(ref) - 1)) / FS


def test_envelope_recovers_the_generator_and_causal_costs_a_lag():
    t, x, m = _record()
    offline = emg.process(t, x, emg.EmgProcessing(), mvc=1.0)
    causal = emg.process(t, x, emg.EmgProcessing(causal=True), mvc=1.0)
    assert np.corrcoef(offline.envelope, m)[0, 1] >= 0.95
    assert abs(_lag(offline.envelope, m)) <= 1 / FS
    assert 0.02 < _lag(causal.envelope, m) < 0.15  # the 6 Hz low-pass's group delay


def test_streaming_equals_the_causal_offline_chain():
    t, x, _ = _record()
    p = emg.EmgProcessing(causal=True)
    offline = emg.process(t, x, p, mvc=0.9)
    chain = emg.StreamingChain(FS, 0.9, p)
    rng = np.random.default_rng(0)
    k, out = 0, []
    while k < len(x):
        n = int(rng.integers(1, 40))
        chain.push(x[k:k + n])
        k += n
        out.append((k - 1, chain.a))
    idx, a = np.array(out).T
    assert np.allclose(a, offline.activation[idx.astype(int)], rtol=0, atol=1e-12)


def test_storage_round_trip(tmp_path):
    labels = ["time", "activation", "tendon_force"]
    data = np.column_stack([np.linspace(0, 1, 11), np.linspace(0, 1, 11) ** 2,
                            np.linspace(0, 100, 11)])
    write_sto(tmp_path / "f.sto", "test", labels, data)
    got_labels, got = read_sto(tmp_path / "f.sto")
    assert got_labels == labels and np.allclose(got, data, rtol=1e-10)
    text = (tmp_path / "f.sto").read_text().splitlines()
    assert "endheader" in text and "nRows=11" in text and text[text.index("endheader") + 1] \
        == "time\tactivation\ttendon_force"


@pytest.mark.skip_in_parallel
def test_run_writes_forces_sto_and_reads_an_opensim_activation(tmp_path):
    from muscle_fenics.apps.cli import main

    t = np.linspace(0, 0.1, 21)
    write_sto(tmp_path / "exc.sto", "excitations", ["time", "rf", "vl"],
              np.column_stack([t, np.clip(10 * t, 0, 1), 0.5 * t]))
    out = tmp_path / "o"
    assert main(["run", str(SCENES / "parallel.toml"), "--out", str(out), "--quiet",
                 "--set", f'activation.file="{tmp_path / "exc.sto"}"', "--set",
                 'activation.column="rf"', "--set", "solver.t_end=0.05"]) == 0
    labels, data = read_sto(out / "forces.sto")
    csv = np.loadtxt(out / "forces.csv", delimiter=",", skiprows=1)
    assert labels[:3] == ["time", "activation", "tendon_force"]
    assert np.allclose(data[:, 0], csv[:, 0]) and np.allclose(data[:, 2], csv[:, 2])
    assert np.allclose(data[:, 1], np.clip(10 * data[:, 0], 0, 1))


@pytest.mark.skip_in_parallel
def test_realtime_paces_the_steps(tmp_path, capsys, monkeypatch):
    """The test checks the pacing only (wall ≥ simulated time); the real-time factor and lag
    on a quiet core are a benchmark."""
    import json

    status, _, err = cli_in_process(
        capsys, monkeypatch, "run", str(SCENES / "emg_bipennate.toml"), "--out",
        str(tmp_path), "--quiet", "--realtime", "--set", "solver.t_end=0.25", "--set",
        "output.fields_every=0")
    assert status == 0, err
    s = json.loads((tmp_path / "summary.json").read_text())
    assert s["wall_s"] >= 0.25 * 0.99 and s["realtime_factor"] <= 1.02
    assert "worst_lag_s" in s


@pytest.mark.skip_in_parallel
def test_stream_on_standard_input(tmp_path, capsys, monkeypatch):
    t, x, _ = _record()
    lines = "\n".join(f"{a:.6f},{b:.6f}" for a, b in zip(t[:800], x[:800], strict=True))
    status, _, err = cli_in_process(
        capsys, monkeypatch, "run", str(SCENES / "emg_bipennate.toml"), "--out",
        str(tmp_path), "--quiet", "--stream", "--set", "solver.t_end=0.3", "--set",
        "activation.emg.mvc=0.9", "--set", "output.fields_every=0", stdin=lines)
    assert status == 0, err
    rows = np.loadtxt(tmp_path / "forces.csv", delimiter=",", skiprows=1)
    assert rows[-1, 1] > 0.05 and rows[-1, 2] > 0  # the burst from 0.2 s drives the muscle


BAD = [
    ("missing-column", "time_s,other\n", "activation.emg.column"),
    ("non-monotone", None, "does not increase"),
    ("nan", None, "not a finite number"),
    ("empty", "", "activation.emg.file"),
    ("band-above-nyquist", None, "Nyquist"),
    ("mvc-zero", None, "activation.emg.mvc"),
    # bounds relative to the record's rate, and sizes (the filters' design is singular far
    # below the rate; buchanan's resampling is sized by rate × duration)
    ("lowpass-1e-300", None, "activation.emg.lowpass = 1e-300"),
    ("band-1e-300", None, "activation.emg.band = [1e-300, 2e-300]"),
    ("rate-1e12", None, "activation.emg.rate = 1000000000000.0"),
    ("rate-1e-300", None, "activation.emg.rate = 1e-300"),
    ("delay-1e9", None, "activation.emg.delay = 1000000000.0"),
    ("lowpass-nan", None, "activation.emg.lowpass = nan"),
    # records that do not cover the run
    ("starts-at-1e6-s", None, "covers [1000000, 1000000.5] s"),
    ("shorter-than-the-run", None, "set solver.t_end <= 0.4995"),
]
SETS = {"lowpass-1e-300": ["activation.emg.lowpass=1e-300"],
        "band-1e-300": ["activation.emg.band=[1e-300, 2e-300]"],
        "rate-1e12": ["activation.emg.rate=1e12", 'activation.emg.dynamics="buchanan"'],
        "rate-1e-300": ["activation.emg.rate=1e-300", 'activation.emg.dynamics="buchanan"'],
        "delay-1e9": ["activation.emg.delay=1e9", 'activation.emg.dynamics="buchanan"'],
        "lowpass-nan": ["activation.emg.lowpass=nan"],
        "shorter-than-the-run": ["solver.t_end=0.8"]}


@pytest.mark.skip_in_parallel
@pytest.mark.parametrize("case, header, expected", BAD, ids=[b[0] for b in BAD])
def test_bad_emg_is_one_clear_line(case, header, expected, tmp_path, capsys):
    from muscle_fenics.apps.cli import main

    t = np.arange(0, 0.5, 1 / FS)
    x = np.sin(2 * np.pi * 80 * t)
    overrides = ["--set", "solver.t_end=0.45"]  # within the record
    for entry in SETS.get(case, []):
        overrides += ["--set", entry]
    if case == "starts-at-1e6-s":
        t = t + 1e6
    if case == "non-monotone":
        t[100] = t[99]
    if case == "nan":
        x[50] = np.nan
    if case == "band-above-nyquist":
        t = np.arange(0, 0.5, 1 / 500.0)
        x = np.sin(2 * np.pi * 80 * t)
    if case == "mvc-zero":
        (tmp_path / "mvc.csv").write_text("time_s,ch\n" + "\n".join(
            f"{a},0.0" for a in np.arange(0, 0.5, 1 / FS)))
        overrides += ["--set", 'activation.emg.mvc_file="mvc.csv"']
    path = tmp_path / "emg.csv"
    if header is not None and case == "empty":
        path.write_text("")
    else:
        body = "\n".join(f"{a!r},{b!r}" for a, b in zip(t, x, strict=True))
        path.write_text((header or "time_s,ch\n") + body)
    scene = tmp_path / "s.toml"
    base = (SCENES / "parallel.toml").read_text().replace(
        '[activation]\nfile = "emg_burst.csv"\n', "")
    scene.write_text(base + '\n[activation.emg]\nfile = "emg.csv"\ncolumn = "ch"\n')
    status = main(["check", str(scene), *overrides])
    err = capsys.readouterr().err
    assert status == 2, err
    assert expected in err and err.count("\n") == 1 and "Traceback" not in err, err


def test_c3d_analog_channel_is_read(tmp_path):
    """A C3D file's analog channel (written by ezc3d) comes back with its rate and values."""
    ezc3d = pytest.importorskip("ezc3d")
    from pathlib import Path

    c = ezc3d.c3d()
    c["parameters"]["POINT"]["RATE"]["value"] = [100]
    c["parameters"]["ANALOG"]["RATE"]["value"] = [2000]
    c["parameters"]["ANALOG"]["LABELS"]["value"] = ("RF", "VL")
    x = np.random.default_rng(0).standard_normal((1, 2, 4000))
    c["data"]["points"] = np.zeros((4, 0, 200))
    c["data"]["analogs"] = x
    path = Path(tmp_path) / "trial.c3d"
    c.write(str(path))
    t, y, name = emg.read_record(path, "VL")
    assert name == "VL" and np.isclose(emg.sampling_rate(t), 2000.0)
    assert np.allclose(y, x[0, 1]) and len(t) == 4000
