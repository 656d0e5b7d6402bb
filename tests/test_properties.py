"""Property-based tests of the readers (Hypothesis, seeded; a small example budget): any
generated input — activation CSV and .sto, EMG CSV, EMG settings, stream lines, a checkpoint
index, a scene value — is read into a valid object or refused by the reader's own error type
(which the command line turns into exit 2 with one line), never another exception."""

from __future__ import annotations

import json
import math
import tempfile
from pathlib import Path

import numpy as np
import pytest
from conftest import SCENES
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from muscle_fenics.config.scene import SceneError, load_scene
from muscle_fenics.run import checkpoint
from muscle_fenics.signals import activation as act
from muscle_fenics.signals import emg
from muscle_fenics.signals.live import StreamError, StreamFeed
from muscle_fenics.signals.opensim import StorageError, read_sto

pytestmark = pytest.mark.skip_in_parallel
BUDGET = settings(max_examples=60, deadline=None, derandomize=True,
                  suppress_health_check=[HealthCheck.too_slow])

numbers = st.one_of(st.floats(allow_nan=True, allow_infinity=True, width=64),
                    st.integers(-10, 10), st.sampled_from([0.0, 1.0, 0.5, 1e-300, -0.0]))
cells = st.one_of(numbers.map(repr), st.text(max_size=6), st.just(""))


def _file(text: str, suffix: str) -> Path:
    folder = Path(tempfile.mkdtemp())
    path = folder / f"f{suffix}"
    path.write_text(text)
    return path


def _rows(draw_rows):
    return "\n".join(",".join(r) for r in draw_rows)


@BUDGET
@given(header=st.sampled_from(["time_s,activation", "time_s,activation,x", "t,a", ""]),
       rows=st.lists(st.lists(cells, min_size=0, max_size=3), max_size=8),
       monotone=st.booleans())
def test_activation_csv(header, rows, monotone):
    if monotone:
        rows = [[repr(0.01 * i), r[1] if len(r) > 1 else "0.5"] for i, r in enumerate(rows)]
    try:
        a = act.from_file(_file(header + "\n" + _rows(rows), ".csv"))
    except act.ActivationFileError:
        return
    assert np.all(np.isfinite(a.times)) and np.all(np.diff(a.times) > 0)
    assert np.all((a.values >= 0) & (a.values <= 1))


@BUDGET
@given(n_rows=st.integers(0, 6), header_rows=st.one_of(st.none(), st.integers(-1, 8)),
       values=st.lists(numbers, min_size=12, max_size=12), labels=st.sampled_from(
           ["time\trf", "time\trf\tvl", "t\trf", "time"]))
def test_storage_activation(n_rows, header_rows, values, labels):
    head = ["excitations", "version=1"] + ([f"nRows={header_rows}"] if header_rows is not None
                                           else []) + ["endheader", labels]
    body = [f"{0.01 * i!r}\t{values[i]!r}" for i in range(n_rows)]
    path = _file("\n".join(head + body) + "\n", ".sto")
    try:
        a = act.from_storage(path, None)
    except (act.ActivationFileError, StorageError):
        return
    assert np.all(np.isfinite(a.times)) and np.all((a.values >= 0) & (a.values <= 1))
    _, data = read_sto(path)
    assert np.all(np.isfinite(data))


@BUDGET
@given(n=st.integers(0, 40), fs=st.sampled_from([500.0, 2000.0, 1e-3, 1e9]),
       jitter=st.sampled_from([0.0, 0.0, 1e-6, 0.3]), bad=st.one_of(st.none(), numbers),
       header=st.sampled_from(["time_s,ch", "time_s", "time_s,ch,ch2", ""]))
def test_emg_csv(n, fs, jitter, bad, header):
    rng = np.random.default_rng(n)
    t = np.arange(n) / fs + jitter * rng.random(n) / fs
    x = rng.standard_normal(n)
    if bad is not None and n:
        x[n // 2] = bad
    text = header + "\n" + "\n".join(f"{a!r},{b!r}" for a, b in zip(t, x, strict=True))
    try:
        t_r, x_r, _ = emg.read_record(_file(text, ".csv"), None)
    except emg.EmgError:
        return
    assert len(t_r) >= 16 and np.all(np.isfinite(x_r)) and np.all(np.diff(t_r) > 0)


@BUDGET
@given(lowpass=numbers, lo=numbers, hi=numbers, order=st.integers(-1, 14),
       rate=numbers, delay=numbers, dynamics=st.sampled_from(list(emg.Dynamics)))
def test_emg_settings(lowpass, lo, hi, order, rate, delay, dynamics):
    fs = 1000.0
    t = np.arange(0, 0.5, 1 / fs)
    x = np.sin(2 * np.pi * 90 * t) * (t > 0.2)
    try:
        p = emg.EmgProcessing(band=(float(lo), float(hi)), lowpass=float(lowpass),
                              order=order, dynamics=dynamics, rate=float(rate),
                              delay=float(delay))
        out = emg.process(t, x, p, mvc=1.0)
    except emg.EmgError:
        return
    assert np.all(np.isfinite(out.activation))
    assert np.all((out.activation >= 0) & (out.activation <= 1))


@BUDGET
@given(lines=st.lists(st.one_of(
    st.tuples(numbers, numbers).map(lambda p: f"{p[0]!r},{p[1]!r}"),
    st.text(max_size=8), st.just("time_s,value")), max_size=30),
    regular=st.integers(0, 60))
def test_stream_lines(lines, regular):
    lines = [f"{k / 1000.0!r},{math.sin(k)!r}" for k in range(regular)] + lines
    feed = StreamFeed(iter(lines), 1.0, emg.EmgProcessing(band=(20.0, 400.0), causal=True))
    try:
        for t in np.linspace(0.0, 0.1, 11):
            a = feed(float(t))
            assert 0.0 <= a <= 1.0
    except StreamError:
        return


FIELDS = sorted(checkpoint.FIELD_CHECKS)
json_values = st.recursive(
    st.one_of(st.none(), st.booleans(), st.integers(-3, 10**6), st.floats(allow_nan=False),
              st.text(max_size=10)),
    lambda inner: st.one_of(st.lists(inner, max_size=3),
                            st.dictionaries(st.text(max_size=6), inner, max_size=3)),
    max_leaves=6)


@BUDGET
@given(fields=st.dictionaries(st.sampled_from(FIELDS), json_values, max_size=len(FIELDS)),
       valid=st.booleans(), rows=st.integers(0, 5))
def test_checkpoint_index(fields, valid, rows):
    out = Path(tempfile.mkdtemp())
    (out / "checkpoint").mkdir()
    good = {"steps": 2, "t": 0.01, "rows": 2, "peak_N": 1.0, "final_N": 1.0, "n_ranks": 1,
            "scene_digest": "d", "live": False, "folder": "step_00000002",
            "files": {"rank_0.npz": "0" * 64}}
    meta = {**good, **fields} if valid else fields
    (out / "checkpoint" / "latest.json").write_text(json.dumps(meta))
    (out / "forces.csv").write_text("time_s\n" + "0.0\n" * rows)
    times = np.linspace(0.0, 0.1, 21)
    got, why = checkpoint._index(out, "d", 1, times, [out / "forces.csv"])
    assert (got is None) != (why is None)
    assert why is None or (isinstance(why, str) and why.startswith("--resume: "))


KEYS = ["grid.cells", "solver.dt", "solver.t_end", "fibers.n_fibers", "materials.muscle.K",
        "activation.constant", "membrane.thickness", "grid.offset", "solver.pressure",
        "solver.scheme", "tendon_springs.strain_at_max_force", "output.fields_every"]
toml_values = st.one_of(
    st.integers(-10**12, 10**12).map(str), st.floats(allow_nan=True, allow_infinity=True)
    .map(lambda f: "nan" if f != f else ("inf" if f == math.inf else
                                         ("-inf" if f == -math.inf else repr(f)))),
    st.sampled_from(['"newton"', '"mixed"', "true", '"x"', "[1, 2]", "[0.1, 0.2, 0.3]",
                     "{a = 1}", '""']))


@settings(max_examples=40, deadline=None, derandomize=True)
@given(key=st.sampled_from(KEYS), value=toml_values)
def test_scene_values(key, value):
    from muscle_fenics.config.describe import plan

    try:
        scene = load_scene(SCENES / "parallel.toml", [f"{key}={value}"])
        plan(scene)
    except SceneError as exc:
        assert "\n" not in str(exc)
