"""Numerical stability at the extremes (issue 5 §4, first slice): every case either converges,
or cuts dt and recovers, or stops with a clear message; no NaN ever reaches an output file.
The outcome of each case is printed (``pytest -s``) and summarised in the README ("Envelope").
"""

from __future__ import annotations

import json

import numpy as np
import pytest
from conftest import SCENES

from muscle_fenics.scene import load_scene
from muscle_fenics.simulation import build

RAMP_1 = "activation.ramp={t0=0.0, t1=0.05, a0=0.0, a1=1.0}"
CASES = {
    # name: (scene, overrides, must converge)
    "activation 0": ("parallel", ["activation.constant=0.0"], True),
    "activation 1": ("parallel", ["activation.constant=1.0"], True),
    "0 → 1 within one step (linearized)": (
        "parallel", ["activation.ramp={t0=0.0, t1=0.001, a0=0.0, a1=1.0}"], True),
    "0 → 1 within one step (newton)": (
        "parallel", ["activation.ramp={t0=0.0, t1=0.001, a0=0.0, a1=1.0}",
                     "solver.scheme=newton"], True),
    "dt = 1e-5 s": ("parallel", [RAMP_1, "solver.dt=1e-5", "solver.t_end=2e-4"], True),
    "dt = 0.1 s (linearized)": ("parallel", [RAMP_1, "solver.dt=0.1", "solver.t_end=0.3"], True),
    "dt = 0.1 s (newton)": ("parallel", [RAMP_1, "solver.dt=0.1", "solver.t_end=0.3",
                                         "solver.scheme=newton"], True),
    "quasi-static a = 1": ("parallel", [RAMP_1, "solver.scheme=quasistatic", "solver.dt=0.01",
                                        "solver.t_end=0.1"], True),
    "1-hex grid": ("parallel", [RAMP_1, "grid.cells=1"], True),
    "10× stiff tendon": ("parallel", [RAMP_1, "materials.tendon={C10=3e6, C01=8e6, C20=8e7, "
                                      "C02=0.0, C11=0.0, K=2e10}"], True),
    "descending limb, λ_rest = 1.6": ("parallel", [RAMP_1, "fibers.rest_stretch=1.6"], False),
    "descending limb, λ_rest = 1.3 (newton)": (
        "parallel", [RAMP_1, "fibers.rest_stretch=1.3", "solver.scheme=newton"], False),
    "paper fv (eccentric pole), a = 1": (
        "bipennate", [RAMP_1, "fibers.force_velocity=paper"], False),
    "bipennate a = 1, paper membrane": ("bipennate", [RAMP_1], False),
    "large transverse pull (200 N)": (
        "muscle", ["boundary.loads=[{kind='point', position=[0.05, 0.0, 0.0], "
                   "force=[0.0, 200.0, 0.0]}]"], False),
}


@pytest.mark.skip_in_parallel
@pytest.mark.parametrize("name", list(CASES))
def test_extreme_case_converges_or_stops_cleanly(name, tmp_path):
    scene_name, overrides, must_converge = CASES[name]
    base = ["output.fields_every=0"]
    if not any(o.startswith("solver.t_end") for o in overrides):
        base.append("solver.t_end=0.1")
    sim = build(load_scene(SCENES / f"{scene_name}.toml", base + overrides))
    summary = sim.run(tmp_path, progress=False)
    forces = np.genfromtxt(tmp_path / "forces.csv", delimiter=",", names=True)
    forces = np.atleast_1d(forces)
    assert all(np.all(np.isfinite(forces[k])) for k in forces.dtype.names)
    on_disk = json.loads((tmp_path / "summary.json").read_text())
    assert on_disk["status"] == summary["status"]
    cut = int(np.sum(forces["dt_s"] < sim.scene.solver.dt * (1 - 1e-9)))
    print(f"\n[envelope] {name}: {summary['status']}, {summary['n_steps']} steps "
          f"({cut} cut back), peak {summary['peak_tendon_force_N']:.4g} N; "
          f"{summary['message'][:120]}")
    if must_converge:
        assert summary["status"] == "ok", summary["message"]
    else:
        assert summary["status"] in ("ok", "failed")
        if summary["status"] == "failed":
            assert "failed after" in summary["message"] or "Newton" in summary["message"]
    assert np.isfinite(summary["peak_tendon_force_N"])
    if name == "activation 0":  # no activation, no load: the muscle stays at rest
        assert summary["peak_tendon_force_N"] < 1e-9
    if name == "quasi-static a = 1":  # static: fv = 1 and fl <= 1, so at most F0
        assert 0.5 * sim.plan.F0 < summary["peak_tendon_force_N"] <= sim.plan.F0 * (1 + 1e-9)
