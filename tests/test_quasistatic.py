"""Quasi-static continuation (muscle_fenics/stepping/continuation.py) and the transverse patch
load: full activation from rest in one output step, the equilibrium a long damped dynamic run
settles to, sub-steps reported, bad patches rejected, 2 ranks equal serial."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import SCENES, run_rejected, serial_and_on_all_ranks

from muscle_fenics.apps.bench import TRILINEAR_20
from muscle_fenics.apps.simulation import build
from muscle_fenics.config.scene import load_scene

QUASISTATIC_A1 = ["activation.constant=1.0", "solver.scheme=quasistatic", "solver.t_end=0.05",
                  "solver.dt=0.01", "output.fields_every=0"]
PATCH = ('boundary.loads=[{kind = "patch", position = [0.05, 0.02, 0.0], radius = 0.01, '
         'force = [0.0, 2.0, 0.0]}]')


# continuation's physics, one rank (on two: test_quasistatic_patch_on_two_ranks_equals_serial)
@pytest.mark.skip_in_parallel
@pytest.mark.parametrize("scene", ["parallel", "pennate", "bipennate"])
def test_full_activation_from_rest_in_one_output_step(scene, tmp_out):
    """What plain cut-backs could not do (the activation 0 → 1 does not shrink with Δt):
    every output step converges, the first by several continuation sub-steps (pennate,
    bipennate)."""
    sim = build(load_scene(SCENES / f"{scene}.toml", [*TRILINEAR_20, *QUASISTATIC_A1]))
    summary = sim.run(tmp_out / scene, progress=False)
    assert summary["status"] == "ok", summary["message"]
    assert summary["n_steps"] == 5 and summary["quasistatic_substeps"] >= 5
    rows = np.loadtxt(tmp_out / scene / "forces.csv", delimiter=",", skiprows=1)
    if scene != "parallel":  # the parallel muscle reaches a = 1 from rest in one Newton solve
        assert rows[0, -1] > 1  # the first step needed sub-steps
    assert np.allclose(rows[:, 2], rows[-1, 2], rtol=1e-9)  # equilibrium: the same each step
    assert 0.1 * summary["F0_N"] < summary["final_tendon_force_N"] < summary["F0_N"]


@pytest.mark.skip_in_parallel  # as above
def test_continuation_reaches_the_damped_dynamic_equilibrium(tmp_out):
    """The quasi-static answer at a = 1 against `newton` with mass damping (α = 50 /s) run
    for 3 s from rest, settled: the same state to 1e-5."""
    q = build(load_scene(SCENES / "parallel.toml", QUASISTATIC_A1)).run(tmp_out / "q",
                                                                       progress=False)
    d = build(load_scene(SCENES / "parallel.toml", [
        "activation.constant=1.0", "solver.scheme=newton", "solver.t_end=3.0",
        "solver.dt=0.01", "solver.rayleigh_mass=50.0", "output.fields_every=0"])).run(
        tmp_out / "d", progress=False)
    assert q["status"] == d["status"] == "ok"
    assert np.isclose(q["final_tendon_force_N"], d["final_tendon_force_N"], rtol=1e-5)


def test_patch_load_spreads_its_force(tmp_out):
    """The patch's points carry the force in proportion to their areas: the sum of the
    embedded point loads is the patch force, and the pulled patch moves along it."""
    scene = load_scene(SCENES / "parallel.toml", [
        *QUASISTATIC_A1[1:], "activation.constant=0.0", PATCH, "solver.t_end=0.01"])
    sim = build(scene)
    patch = sim.muscle.supports.patches[0]
    assert np.isclose(patch.weights.sum(), 1.0)
    total = sum(np.asarray(p.force) for p in sim.muscle.supports.point_loads)
    assert np.allclose(total, [0.0, 2.0, 0.0], atol=1e-12)
    assert np.all(np.linalg.norm(patch.points - [0.05, 0.02, 0.0], axis=1) <= 0.01)
    sim.stepper.advance(0.0, 0.01)
    from muscle_fenics.run.probes import probe

    u = patch.displacement(probe(sim.u, patch.points))
    assert u[1] > 0 and abs(u[1]) > 5 * abs(u[0])


@pytest.mark.skip_in_parallel
@pytest.mark.parametrize("override, key", [
    ('boundary.loads=[{kind = "patch", position = [0.05, 0.02, 0.0], radius = -0.01}]',
     "boundary.loads[0].radius"),
    ('boundary.loads=[{kind = "patch", position = [0.05, 0.5, 0.0], radius = 0.01}]',
     "boundary.loads[0].position"),
], ids=["negative-radius", "position-off-the-muscle"])
def test_bad_patch_is_one_clear_line(override, key, tmp_path, capsys):
    err = run_rejected("parallel", override, tmp_path, capsys)
    assert key in err and err.count("\n") == 1, err


@pytest.mark.parallel_only
def test_quasistatic_patch_on_two_ranks_equals_serial():
    """The quasi-static continuation distributed takes the serial sub-steps to the serial
    forces."""
    sets = ["solver.scheme=quasistatic", "solver.dt=1.0", "solver.t_end=3.0",
            "boundary.ramp_start=1.0", "activation.constant=0.7", PATCH,
            "output.fields_every=0"]
    s, p = serial_and_on_all_ranks(SCENES / "parallel.toml", sets)
    assert np.array_equal(s["times"], p["times"])
    assert s["substeps_per_step"] == p["substeps_per_step"]  # the same sub-steps
    assert np.allclose(s["forces"], p["forces"], rtol=1e-7)
