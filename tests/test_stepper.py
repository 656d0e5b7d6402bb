"""Time stepping: backward Euler against its exact discrete solution, dt cut-back, failure,
and dynamic runs settling onto the quasi-static equilibrium."""

from __future__ import annotations

import json

import dolfinx
import numpy as np
import pytest
import ufl
from analytic import uniaxial
from conftest import SCENES, raster_for

from muscle_fenics.apps.bench import TRILINEAR_20
from muscle_fenics.apps.simulation import build
from muscle_fenics.config.scene import load_scene, scene_from_dict
from muscle_fenics.core.options import Scheme, SolverOptions
from muscle_fenics.discretise.grid import TISSUES, Grid
from muscle_fenics.embedded.embedding import Embedding
from muscle_fenics.laws.materials import MUSCLE
from muscle_fenics.solve.problem import Physics
from muscle_fenics.stepping.stepper import Stepper


class _ConstantPointForce:
    name = "point_loads"

    def __init__(self, V, point, force):
        self.emb = Embedding(V, np.array([point]))
        self.force = np.array([force])[: len(self.emb.owned)]

    def add_residual(self, b_local, state):
        self.emb.add_forces(b_local, -self.force)


@pytest.mark.parametrize("alpha", [0.0, 30.0])
def test_backward_euler_momentum_is_exact(comm, alpha):
    """No stiffness, no supports, a constant point force F on the muscle grid: backward Euler
    gives P_{n+1} (1 + α Δt) = P_n + Δt F for the linear momentum P = ∫ ρ φ u̇ and hence the
    centre of mass x_n = Δt Σ_k P_k / m, with m = ρ × material volume."""
    scene = scene_from_dict({"grid": {"cells": 18, "samples": 4}})
    raster = raster_for(scene)
    grid = Grid(comm, raster)
    V = dolfinx.fem.VectorFunctionSpace(grid.mesh, ("Lagrange", 1))
    u = dolfinx.fem.Function(V)
    zero = dolfinx.fem.Constant(grid.mesh, 0.0)
    energy = zero * ufl.inner(ufl.grad(u), ufl.grad(u)) * ufl.dx
    rho = 1060.0 * sum(grid.phi[2][t] for t in TISSUES)
    F = np.array([0.5, -1.0, 2.0])
    physics = Physics(u=u, energy=energy, bcs=[], update=lambda t: None, mass_density=rho,
                      loads=[_ConstantPointForce(V, [0.05, 0.004, 0.0], F)])
    dt = 1e-3
    stepper = Stepper(physics, SolverOptions(Scheme.LINEARIZED, rayleigh_mass=alpha), dt)
    dx = ufl.Measure("dx", domain=grid.mesh, metadata={"quadrature_degree": 2})
    m = 1060.0 * raster.material_volume
    P, x_cm = np.zeros(3), np.zeros(3)
    for n in range(10):
        stepper.advance(n * dt, (n + 1) * dt)
        P = (P + dt * F) / (1 + alpha * dt)
        x_cm = x_cm + dt * P / m
    got = np.array([comm.allreduce(dolfinx.fem.assemble_scalar(dolfinx.fem.form(rho * u[i] * dx)))
                    for i in range(3)]) / m
    assert np.allclose(got, x_cm, rtol=1e-9, atol=0)


def test_failed_steps_are_cut_back_and_recover():
    """A 50 % stretch in one quasi-static step with at most 4 Newton iterations fails: the
    continuation halves its load increment until it converges, reports one step of several
    sub-steps, and ends on the closed-form force."""
    scene = scene_from_dict({
        "geometry": {"kind": "box"}, "grid": {"cells": [3, 1, 1]},
        "boundary": {"stretch": 1.5},
        "solver": {"scheme": "quasistatic", "dt": 1.0, "t_end": 1.0, "newton_max_it": 4},
    })
    sim = build(scene)
    reports = sim.stepper.advance(0.0, 1.0)
    assert len(reports) == 1 and reports[0].cutbacks > 0 and reports[0].substeps > 1
    assert reports[-1].t == pytest.approx(1.0)
    P11, _ = uniaxial(1.5, MUSCLE)
    assert sim.tendon_forces()["insertion"] == pytest.approx(P11 * 1e-4, rel=1e-3)


@pytest.mark.skip_in_parallel
def test_a_run_that_cannot_recover_fails_cleanly_and_keeps_its_rows(tmp_path):
    """Crushing a box to 5 % of its length in 1 s (`newton`) with at most 4 Newton
    iterations and one cut-back per step: the early steps are written; the step that cannot
    converge ends the run with status "failed" and a message, and every row already written
    stays."""
    from muscle_fenics.apps.cli import main

    scene = tmp_path / "crush.toml"
    scene.write_text("\n".join([
        "[geometry]", 'kind = "box"', "[grid]", "cells = [3, 1, 1]",
        "[boundary]", "stretch = 0.05",
        "[solver]", 'scheme = "newton"', "dt = 0.02", "t_end = 1.0", "max_cutbacks = 1",
        "newton_max_it = 4",
    ]))
    status = main(["run", str(scene), "--out", str(tmp_path / "out"), "--quiet"])
    assert status == 1
    summary = json.loads((tmp_path / "out" / "summary.json").read_text())
    assert summary["status"] == "failed"
    assert "cut-backs" in summary["message"]
    rows = (tmp_path / "out" / "forces.csv").read_text().strip().splitlines()
    assert rows[0].startswith("time_s,activation,tendon_force_N")
    assert 2 <= len(rows) - 1 == summary["n_steps"] < 20
    values = np.array([[float(v) for v in r.split(",")] for r in rows[1:]])
    assert np.all(np.isfinite(values))


# the schemes' physics, one rank (on two: tests/test_cli.py, tests/test_fibers.py)
@pytest.mark.skip_in_parallel
@pytest.mark.parametrize("scheme", ["linearized", "newton"])
def test_dynamic_runs_settle_on_the_quasistatic_equilibrium(scheme):
    """The shipped demo (transverse pull, damped): after the load stops growing, both backward
    Euler schemes end on the force of the quasi-static solution of the same load."""
    overrides = [f"solver.scheme={scheme}", "solver.t_end=0.4", "solver.dt=0.004",
                 "boundary.ramp_time=0.1", "solver.rayleigh_mass=60.0"]
    dyn = build(load_scene(SCENES / "muscle.toml", overrides))
    n = 100
    for k in range(n):
        dyn.stepper.advance(k * 0.004, (k + 1) * 0.004)
    static = build(load_scene(SCENES / "muscle.toml", [
        "solver.scheme=quasistatic", "solver.t_end=0.4", "solver.dt=0.02",
        "boundary.ramp_time=0.1"]))
    for k in range(5):
        static.stepper.advance(k * 0.02, (k + 1) * 0.02)
    assert dyn.tendon_forces()["insertion"] == pytest.approx(
        static.tendon_forces()["insertion"], rel=1e-4)


def test_predictor_is_the_parabola_through_the_last_three_states():
    """Newton's dynamic predictor is u_n + Δt v_n + Δt² a_n, a_n = (v_n − v_{n−1}) / Δt the
    last step's change of velocity: after the first step from rest a_n = 0 (a prescribed
    ramp starts at once: v_1 − v_0 is an impulse); after the third it is the parabola
    through the last three states, 3 u_3 − 3 u_2 + u_1. Checked on the shipped demo (a
    transverse pull ramped over 0.1 s, damped)."""
    scene = load_scene(SCENES / "muscle.toml", ["solver.scheme=newton", "solver.dt=0.005",
                                                "output.fields_every=0"])
    sim = build(scene)
    st, h = sim.stepper, 0.005
    states = [sim.u.x.array.copy()]
    for k in range(3):
        st.advance(k * h, (k + 1) * h)
        states.append(sim.u.x.array.copy())
        if k == 0:
            assert np.abs(st.a_n.x.array).max() == 0.0
    _, u1, u2, u3 = states
    assert np.abs(u3 - u2).max() > 0.0
    v2, v3 = (u2 - u1) / h, (u3 - u2) / h
    np.testing.assert_allclose(st.v_n.x.array, v3, rtol=0, atol=1e-12 * np.abs(v3).max())
    np.testing.assert_allclose(st.a_n.x.array, (v3 - v2) / h, rtol=0,
                               atol=1e-9 * np.abs(v3 - v2).max() / h)
    st._predict(h, False)
    quadratic = 3.0 * u3 - 3.0 * u2 + u1  # the parabola through (t1, u1), (t2, u2), (t3, u3)
    n = len(st.x.array)
    np.testing.assert_allclose(st.x.array, quadratic[:n], rtol=0, atol=1e-9 * np.abs(u3).max())


@pytest.mark.slow
@pytest.mark.skip_in_parallel  # a scheme's trajectory; 2 ranks = serial is tested apart
def test_linearized_fallbacks_complete_a_fine_bipennate_grid():
    """The verification protocol on the bipennate 168-hex grid, `linearized`: its ramp needs
    Newton fallbacks (from `newton`'s extrapolating predictor, then from u_n where that fails:
    from the predictor alone they once diverged at t = 0.115 s); the run completes, and its
    peak force is `newton`'s on the same grid within 0.5 % (the linearized scheme's time
    discretisation)."""
    from muscle_fenics.apps.bench import run_protocol

    # with the paper's fiber density (F0 = 1000 N): at the shipped 378 N (25 N/cm²) the ramp
    # needs no fallback on this grid (measured: one iteration on each of its 26 steps)
    grid = [*TRILINEAR_20, "grid.cells=150", "solver.t_end=0.13", "fibers.specific_tension=0"]
    lin = run_protocol("bipennate", [*grid, "solver.scheme=linearized"])
    new = run_protocol("bipennate", [*grid, "solver.scheme=newton"])
    assert lin["status"] == new["status"] == "ok", lin["message"]
    assert max(lin["newton_per_step"]) > 1  # some steps fell back on Newton
    assert lin["peak_N"] == pytest.approx(new["peak_N"], rel=5e-3)
