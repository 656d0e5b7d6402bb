"""The literate demos run (quick variants) and check themselves. A demo runs as its script
in this process (``runpy``, as ``python demos/X.py`` would; no interpreter start-up);
the verification suite, which starts processes of its own, as a subprocess."""

from __future__ import annotations

import json
import runpy
import subprocess
import sys

import numpy as np
import pytest
from conftest import ROOT, cli_env


def _demo(name: str, *args: str, capsys, monkeypatch) -> str:
    """Run demos/``name`` with ``args`` as its command line; returns what it printed. A demo
    that ends with ``sys.exit`` must exit 0."""
    path = ROOT / "demos" / name
    monkeypatch.setattr(sys, "argv", [str(path), *args])
    capsys.readouterr()
    try:
        runpy.run_path(str(path), run_name="__main__")
    except SystemExit as exc:
        assert exc.code in (0, None), capsys.readouterr()
    return capsys.readouterr().out


@pytest.mark.skip_in_parallel
def test_foundation_checks_demo(capsys, monkeypatch):
    out = _demo("foundation_checks.py", "--quick", capsys=capsys, monkeypatch=monkeypatch)
    assert "| muscle | 1.3 |" in out
    assert "worst stretch error" in out


@pytest.mark.skip_in_parallel
def test_fig3_demo_quick(tmp_path, capsys, monkeypatch):
    _demo("fig3_architectures.py", "--quick", "--out", str(tmp_path), capsys=capsys,
          monkeypatch=monkeypatch)
    header = (tmp_path / "fig3.csv").read_text().splitlines()[0]
    for arch in ("parallel", "pennate", "bipennate"):
        assert f"shipped_{arch}_wire_N" in header and f"shipped_{arch}_coarse_N" in header
    assert (tmp_path / "fig3.png").stat().st_size > 10_000


@pytest.mark.slow
@pytest.mark.skip_in_parallel
def test_verification_suite_quick(tmp_path):
    proc = subprocess.run([sys.executable, str(ROOT / "benchmarks" / "verification.py"),
                           "--quick", "--arch", "parallel", "--jobs", "2", "--out", str(tmp_path)],
                          capture_output=True, text=True, env=cli_env())
    assert proc.returncode == 0, proc.stderr[-2000:]
    runs = json.loads((tmp_path / "verification_parallel.json").read_text())["runs"]
    refs = [r for r in runs.values() if r["kind"] == "reference"]
    assert {r["mesh"] for r in refs} == {"ogrid", "tetrahedra"}
    embedded = [r for r in runs.values() if r["kind"] == "embedded"]
    assert len(embedded) == 1 and np.all(np.isfinite(embedded[0]["forces"]))
    md = (tmp_path / "verification.md").read_text()
    assert "| embedded 18 |" in md and "| reference ogrid 14.5 mm |" in md


@pytest.mark.slow
@pytest.mark.skip_in_parallel
def test_register_rectus_femoris_demo_quick(tmp_path, capsys, monkeypatch):
    """The registration demo: the bipennate model onto the shipped target, then the burst on
    the registered scene; the registration's own tolerances are in test_registration.py,
    here it must close the gap to the target and run."""
    _demo("register_rectus_femoris.py", "--quick", "--out", str(tmp_path), capsys=capsys,
          monkeypatch=monkeypatch)
    out = json.loads((tmp_path / "demo.json").read_text())
    reg, run = out["registration"], out["run"]
    assert reg["min_det_F"] > 0 and reg["mean_backward_mm"] < 1.0
    assert abs(reg["volume_m3"] / reg["target_volume_m3"] - 1) < 0.02
    assert run["status"] == "ok" and run["peak_tendon_force_N"] > 0
    for name in ("registered.stl", "registered.toml", "registration.csv", "registration.png",
                 "fibers.xdmf", "membrane.xdmf", "placement.json"):
        assert (tmp_path / "registration" / name).is_file(), name


@pytest.mark.slow
@pytest.mark.skip_in_parallel
def test_fig4_demo_quick(tmp_path, capsys, monkeypatch):
    """The transverse stiffness rises with activation (parallel, a = 0, 0.5, 1), the secant
    and tangent stiffness agree at these small loads, and the figure is written."""
    _demo("fig4_transverse.py", "--quick", "--out", str(tmp_path), capsys=capsys,
          monkeypatch=monkeypatch)
    out = json.loads((tmp_path / "fig4.json").read_text())
    k = [r["secant_N_per_m"] for r in out["rows"]]
    assert np.all(np.diff(k) > 0), k
    for r in out["rows"]:
        assert np.isclose(r["tangent_N_per_m"], r["secant_N_per_m"], rtol=0.05)
    assert (tmp_path / "fig4.png").stat().st_size > 10_000
    assert (tmp_path / "fields_a1.0" / "fields.xdmf").is_file()


@pytest.mark.skip_in_parallel
def test_emg_to_force_demo_quick(tmp_path, capsys, monkeypatch):
    _demo("emg_to_force.py", "--quick", "--out", str(tmp_path), capsys=capsys,
          monkeypatch=monkeypatch)
    out = json.loads((tmp_path / "emg_to_force.json").read_text())
    assert out["envelope_correlation_offline"] >= 0.95 and out["status"] == "ok"
    assert out["envelope_lag_causal_s"] > out["envelope_lag_offline_s"]
    assert (tmp_path / "run" / "forces.sto").is_file()
    assert (tmp_path / "emg_to_force.png").stat().st_size > 10_000
