"""Linear solver configurations: ``[solver.petsc]`` (validated, passed through), AMG with the
rigid-body near-nullspace, the reused factorisation with its rebuild rule, and Krylov
failures reported with PETSc's reason.

Each configuration must give the converged Newton solution of the default (a fresh LU
factorisation per iteration) to the solver tolerances, serially and on two ranks."""

from __future__ import annotations

import json

import numpy as np
import pytest
from conftest import SCENES, run_rejected
from mpi4py import MPI

from muscle_fenics.apps.bench import TRILINEAR_20
from muscle_fenics.apps.simulation import build
from muscle_fenics.config.scene import load_scene

# Newton to 1e-10 N: on 2 ranks the residual's round-off floor is ≈ 6e-11 N on 300 hexes
# (measured), so 1e-11 converged only by luck
NEWTON = ["solver.scheme=\"newton\"", "solver.dt=0.005", "solver.t_end=0.04",
          "activation.ramp={t0=0.0, t1=0.04, a0=0.0, a1=0.6}", "output.fields_every=0",
          "solver.newton_rtol=1e-10", "solver.newton_atol=1e-10"]


def _forces(scene, sets, out):
    sim = build(load_scene(SCENES / scene, [*NEWTON, *sets]))
    summary = sim.run(out, progress=False)
    assert summary["status"] == "ok", summary["message"]
    f = None
    if MPI.COMM_WORLD.rank == 0:
        rows = np.loadtxt(out / "forces.csv", delimiter=",", skiprows=1)
        f = rows[np.isin(np.round(rows[:, 0] / 0.005, 9) % 1, 0.0), 2]  # the 5 ms steps
    return MPI.COMM_WORLD.bcast(f, root=0), summary, sim


@pytest.mark.slow
def test_a_reused_factorisation_gives_the_fresh_one_s_solution(tmp_out):
    """120 hexes (≈ 800 dofs, above REUSE_ABOVE): the factorisation is reused and rebuilt
    by the iteration count; the converged forces equal those of pc_lag = 1."""
    from muscle_fenics.solve.newton import REUSE_ABOVE

    exact, _, _ = _forces("parallel.toml", ["grid.cells=120", "solver.pc_lag=1"],
                          tmp_out / "exact")
    reused, summary, sim = _forces("parallel.toml", ["grid.cells=120"], tmp_out / "reused")
    assert sim.n_dofs > REUSE_ABOVE and sim.stepper.solver.reuse
    assert summary["preconditioner_rebuilds"] < summary["newton_iterations"]
    assert np.max(np.abs(reused - exact)) <= 1e-8 * np.max(np.abs(exact))


@pytest.mark.parametrize("petsc", [
    '{ksp_type="cg", pc_type="gamg", ksp_rtol=1e-12, ksp_max_it=2000}',
    '{ksp_type="gmres", pc_type="hypre", ksp_rtol=1e-12, ksp_max_it=2000}',
    '{ksp_type="minres", pc_type="lu", pc_factor_mat_solver_type="mumps"}',
], ids=["cg+gamg", "gmres+hypre", "minres+mumps"])
def test_petsc_options_give_lus_solution(petsc, tmp_out):
    """A box in uniaxial stretch (48 → 240 dofs): AMG (with the near-nullspace) and MUMPS
    chosen through [solver.petsc] converge to the default's forces."""
    sets = ["grid.cells=[6, 2, 2]", "solver.scheme=\"quasistatic\""]  # no Δt in the answer
    exact, _, _ = _forces("uniaxial.toml", sets, tmp_out / "lu")
    other, summary, sim = _forces("uniaxial.toml", [*sets, f"solver.petsc={petsc}"],
                                  tmp_out / "other")
    assert np.max(np.abs(other - exact)) <= 1e-7 * np.max(np.abs(exact))
    if "gamg" in petsc or "hypre" in petsc:
        assert sim.stepper.solver.A.getNearNullSpace().getVecs()  # the rigid-body modes are on


@pytest.mark.skip_in_parallel
@pytest.mark.parametrize("cells", [18, 80, 150])
def test_the_factorisation_by_size(cells):
    """Serial LU: PETSc's own with reverse Cuthill–McKee up to MUMPS_ABOVE dofs, MUMPS above
    (the measured crossover, petsc.py)."""
    from muscle_fenics.core.petsc import MUMPS_ABOVE

    sim = build(load_scene(SCENES / "pennate.toml", [*NEWTON, *TRILINEAR_20,
                                                      f"grid.cells={cells}"]))
    sim.stepper.warm_up()
    sim.stepper.advance(0.0, 0.005)  # PETSc sets the PC up at the first solve
    pc = sim.stepper.solver.snes.getKSP().getPC()
    expected = "mumps" if sim.n_dofs > MUMPS_ABOVE else "petsc"
    assert pc.getFactorSolverType() == expected


def test_petscs_lu_and_mumps_give_the_same_steps(tmp_out):
    """The pennate scene on 88 hexes (537 dofs: PETSc's LU by default) with MUMPS instead, and
    with PETSc's default ordering (nested dissection): the same Newton solutions."""
    sets = [*TRILINEAR_20, "grid.cells=80", "solver.t_end=0.02"]
    rcm, _, sim = _forces("pennate.toml", sets, tmp_out / "rcm")
    assert MPI.COMM_WORLD.size > 1 or sim.stepper.solver.snes.getKSP().getPC() \
        .getFactorSolverType() == "petsc"
    for name, petsc in (("mumps", '{pc_factor_mat_solver_type="mumps"}'),  # on the default LU
                        ("nd", '{pc_factor_mat_ordering_type="nd"}')):
        other, _, _ = _forces("pennate.toml", [*sets, f"solver.petsc={petsc}"],
                              tmp_out / name)
        assert np.max(np.abs(other - rcm)) <= 1e-9 * np.max(np.abs(rcm)), name


@pytest.mark.skip_in_parallel
def test_the_line_search_is_a_scene_choice(tmp_out):
    """``snes_linesearch_type`` reaches Newton: the critical-point search converges to the
    backtracking one's forces (docs/benchmarks.md "Line searches" compares their cost)."""
    sets = [*TRILINEAR_20, "solver.t_end=0.02"]
    bt, _, _ = _forces("pennate.toml", sets, tmp_out / "bt")
    cp, _, sim = _forces("pennate.toml", [*sets, 'solver.petsc={snes_linesearch_type="cp"}'],
                         tmp_out / "cp")
    assert np.max(np.abs(cp - bt)) <= 1e-9 * np.max(np.abs(bt))
    from petsc4py import PETSc

    view = tmp_out / "snes.txt"
    viewer = PETSc.Viewer().createASCII(str(view))
    sim.stepper.solver.snes.view(viewer)
    viewer.destroy()
    assert "type: cp" in view.read_text()


def test_the_first_step_from_rest_takes_the_critical_point_search(tmp_out):
    """The first step from rest (the predictor is u_n) is solved with the critical-point line
    search, later steps backtrack: the forces equal those of backtracking throughout (a scene's
    explicit ``bt``), the first step takes fewer Newton iterations, the solver is left with bt."""
    sets = [*TRILINEAR_20, "solver.t_end=0.015"]
    bt, _, _ = _forces("pennate.toml", [*sets, 'solver.petsc={snes_linesearch_type="bt"}'],
                       tmp_out / "bt")
    rest, _, sim = _forces("pennate.toml", sets, tmp_out / "rest")
    assert np.max(np.abs(rest - bt)) <= 1e-8 * np.max(np.abs(bt))
    its = {}
    if MPI.COMM_WORLD.rank == 0:
        for name in ("bt", "rest"):
            its[name] = np.loadtxt(tmp_out / name / "forces.csv", delimiter=",",
                                   skiprows=1)[:, 4]
    its = MPI.COMM_WORLD.bcast(its, root=0)
    assert its["rest"][0] < its["bt"][0]
    assert np.array_equal(its["rest"][1:], its["bt"][1:])
    from petsc4py import PETSc

    snes = sim.stepper.solver.snes
    view = tmp_out / "snes.txt"
    viewer = PETSc.Viewer().createASCII(str(view), comm=snes.comm)
    snes.view(viewer)
    viewer.destroy()
    MPI.COMM_WORLD.barrier()
    assert "type: bt" in view.read_text()


@pytest.mark.skip_in_parallel
@pytest.mark.parametrize("entry, why", [
    ('{snes_type="ngmres"}', "not a documented solver.petsc key"),
    ('{snes_linesearch_type="sideways"}', "not a PETSc line search"),
    ('{pc_type="ludicrous"}', "not a PETSc PC type"),
    ('{ksp_rtol=-1}', "must be a positive number"),
    ('{ksp_max_it=0}', "must be an integer"),
    ('{pc_type="gamg", pc_gamg_type="nonsense"}', "PETSc refuses it"),
    ('{"-ksp_type"="cg"}', "lower-case words"),
    ('"cg"', "must be a table"),
])
def test_bad_petsc_entries_are_one_line(entry, why, tmp_path, capsys):
    err = run_rejected("parallel", f"solver.petsc={entry}", tmp_path, capsys)
    assert why in err and "solver.petsc" in err


@pytest.mark.skip_in_parallel
def test_a_diverged_krylov_solve_is_reported_with_petscs_reason(tmp_path):
    """Newton with a Krylov solve that cannot converge fails with PETSc's reason; the
    linearized scheme's capped solves (the paper's inexact setting) are counted."""
    sim = build(load_scene(SCENES / "parallel.toml", [
        *NEWTON, 'solver.petsc={ksp_type="cg", pc_type="jacobi", ksp_max_it=1}',
        "solver.max_cutbacks=0"]))
    s = sim.run(tmp_path / "n", progress=False)
    assert s["status"] == "failed" and "DIVERGED_MAX_IT after 1 iterations" in s["message"]
    sim = build(load_scene(SCENES / "parallel.toml", [
        "solver.t_end=0.01", "solver.dt=0.005", "output.fields_every=0", "activation.constant=0.5",
        'solver.petsc={pc_type="jacobi", ksp_max_it=2}', "solver.max_residual_growth=0"]))
    s = sim.run(tmp_path / "l", progress=False)
    assert s["capped_linear_solves"] >= 1
    assert json.loads((tmp_path / "l" / "summary.json").read_text())["capped_linear_solves"] \
        == s["capped_linear_solves"]


def test_petsc_options_survive_a_written_scene():
    """A registered scene is written back as TOML (muscle_fenics/apps/personalise.py): the
    [solver.petsc] table round-trips, and an empty one writes nothing."""
    import tomllib

    from muscle_fenics.config.scene import dumps_toml, scene_from_dict, scene_to_dict

    for sets in (['solver.petsc={ksp_type="cg", ksp_rtol=1e-10}'], []):
        s = load_scene(SCENES / "parallel.toml", sets)
        text = dumps_toml(scene_to_dict(s))
        again = scene_from_dict(tomllib.loads(text), s.path)
        assert again.solver == s.solver and ("[solver.petsc]" in text) == bool(sets)


def test_the_mixed_split_eliminates_to_the_reference_jacobian():
    """benchmarks/saddle_point.py's u–p saddle point (pressure per volumetric point, γ = 10 μ
    left in the displacement block) is the reference's Newton system: eliminating the
    pressure gives A to round-off, and the Schur-fieldsplit solve gives LU's δu to the
    solver tolerance (serial and on 2 ranks: the nest's per-rank numbering)."""
    import importlib.util

    from conftest import ROOT

    spec = importlib.util.spec_from_file_location("saddle_point",
                                                  ROOT / "benchmarks" / "saddle_point.py")
    sp = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(sp)
    h = 0.014
    sim, A, r = sp.newton_system("tetrahedra", h)
    x_lu, _ = sp.lu(A, r)
    A00, Bt, B, C, S = sp.blocks(sim, A, 10.0, h)
    assert sp.elimination_error(A, A00, Bt, B, C) < 1e-12
    out = sp.fieldsplit(A, r, x_lu, A00, Bt, B, C, S, "lu")
    assert out["reason"].startswith("CONVERGED") and out["error_vs_lu"] < 1e-6
    assert out["iterations"] < 60  # the augmented split's Schur preconditioner works


@pytest.mark.slow
# the mixed form on two ranks: the references' two-rank tests (tests/test_reference.py)
@pytest.mark.skip_in_parallel
def test_the_mixed_form_converges_to_the_displacement_forms_solution_in_fewer_iterations(
        tmp_out):
    """The reference under a sudden activation (a = 0.3 from t = 0, the bipennate O-grid at
    12 mm, where PETSc's critical-point line search cut Δt back, docs/findings.md): Newton
    in the mixed form (the reference's default) reaches the displacement form's forces to
    the Newton tolerance, with fewer iterations (measured: 25 against 57 in 4 steps, where
    the displacement form's first step from rest diverges under `cp` and is solved again by
    backtracking; 27 against 43 before the first step took `cp`)."""
    # the continuum springs in tension only (the default): with tendon_springs.law = linear
    # they lose ellipticity past ≈ 2–3 % compression, which this sudden activation reaches in
    # parts of the tendons, and there the two Newton paths ended 1.3 % apart (docs/findings.md
    # "The references' tendon springs")
    # F0 = 1000 N (the paper's bipennate muscle, where the 27 against 43 were measured): with
    # the shipped 378 N the displacement form cuts its first step back, and the two runs then
    # integrate different time steps
    sets = ["model.kind=reference", "reference.mesh=ogrid", "reference.cell_size=0.012",
            "solver.t_end=0.02", "activation.constant=0.3", "fibers.specific_tension=0",
            "fibers.max_isometric_force=1000"]
    steps = {}
    for pressure in ("mixed", "displacement"):
        f, summary, sim = _forces("bipennate.toml", [*sets, f"solver.pressure={pressure}"],
                                  tmp_out / pressure)
        steps[pressure] = (f, sim.stepper.total_newton)
    (f_m, its_m), (f_d, its_d) = steps["mixed"], steps["displacement"]
    assert len(f_m) == len(f_d) == 4
    assert np.max(np.abs(f_m - f_d)) <= 1e-8 * np.max(np.abs(f_d))
    assert its_m < its_d
