"""The assembled SNES Jacobian against central finite differences of the SNES residual, for
every scheme (matrix, lumped inertia, Rayleigh damping, loads, Dirichlet rows, fibers, tendon
springs, membranes, anchors, the ghost penalty) and every discretisation (trilinear
grids with 2- and 3-point rules, triquadratic grids, shifted lattices, P2 tetrahedra, the Q2
O-grid)."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import SCENES, jacobian_errors
from mpi4py import MPI

from muscle_fenics.apps.simulation import build
from muscle_fenics.config.scene import load_scene

FIBERS = ["fibers.segments_per_fiber=5", "activation.constant=0.7"]


@pytest.mark.parametrize("scene, overrides", [
    ("muscle", ["solver.scheme=quasistatic"]),
    ("muscle", ["solver.scheme=newton", "solver.rayleigh_mass=20.0",
                "solver.rayleigh_stiffness=0.01"]),
    ("muscle", ["solver.scheme=linearized", "grid.volumetric=full"]),
    ("parallel", ["solver.scheme=quasistatic", *FIBERS]),
    ("bipennate", ["solver.scheme=newton", *FIBERS]),
    ("bipennate", ["solver.scheme=newton", "fibers.force_velocity=none", *FIBERS]),
    ("pennate", ["solver.scheme=linearized", "fibers.force_velocity=paper", "solver.dt=0.1",
                 *FIBERS]),
    ("bipennate", ["solver.scheme=newton", "membrane.enabled=true",
                   "membrane.youngs_modulus=2e8", *FIBERS]),
    # the reference's continuum springs: the collagen switch at λ = 1 (tension only) is
    # crossed by this random state's quadrature points, so these cases use the linear springs;
    # tests/test_fibers.py checks the tension-only form on both sides of it
    ("bipennate", ["model.kind=reference", "reference.cell_size=0.014", "solver.scheme=newton",
                   "reference.mesh=tetrahedra", "membrane.youngs_modulus=2e8",
                   "membrane.transverse_modulus=0", "tendon_springs.youngs_modulus=2e8",
                   "tendon_springs.law=linear", *FIBERS]),
    ("bipennate", ["model.kind=reference", "reference.cell_size=0.02", "solver.scheme=newton",
                   "reference.mesh=ogrid", "tendon_springs.law=linear", *FIBERS]),
    # the sheets' collagen term is C¹ at I4 = 1 (tension only): a triangle crossing it within
    # the differences' reach spoils them, so the assembled cases use the isotropic sheet and
    # tests/test_membrane.py checks the anisotropic kernel on both sides of the switch
    ("pennate", ["grid.quadrature_points=3", "grid.align_tendons=false",
                 "grid.offset=[0.3, 0.2, 0.1]", "membrane.transverse_modulus=0",
                 "solver.scheme=newton", *FIBERS]),
    ("bipennate", ["membrane.law=svk", "membrane.transverse_modulus=0", "solver.scheme=newton",
                   "grid.ghost_penalty=0", *FIBERS]),
    ("pennate", ["grid.degree=2", "grid.offset=[0.0, 0.3, 0.6]", "grid.align_sheets=false",
                 "membrane.transverse_modulus=0", "solver.scheme=newton", *FIBERS]),
], ids=["quasistatic", "newton-rayleigh", "linearized-full", "parallel-quasistatic",
        "bipennate-newton", "bipennate-fv-none", "pennate-paper-fv", "bipennate-membrane",
        "reference-p2-tetrahedra", "reference-q2-ogrid", "grid-27-points-shifted",
        "svk-membrane-no-ghost", "grid-q2-shifted"])
def test_jacobian_matches_central_differences(scene, overrides):
    # the O-grid's shell cells are 0.7 mm thick at the tendons: state and differences scaled
    # down there (the differences' truncation error grows as the cube of eps over cell size)
    amplitude = 1e-5 if "reference.mesh=ogrid" in overrides else 1e-4
    sim = build(load_scene(SCENES / f"{scene}.toml", overrides))
    st = sim.stepper
    sim.boundary.update(0.05)
    rng = np.random.default_rng(0)
    free = np.ones(st.x.array.shape, dtype=bool)
    for bc in sim.boundary.bcs:
        dofs, first_ghost = bc.dof_indices()
        free[dofs[:first_ghost]] = False
    x0 = st.x.copy()
    x0.array[:] = amplitude * rng.standard_normal(x0.array.shape) * free
    st.v_n.x.array[:] = 1e-3 * rng.standard_normal(st.v_n.x.array.shape)
    w = x0.copy()
    w.array[:] = rng.standard_normal(w.array.shape) * free

    # three ε: a sheet triangle whose collagen switch (I4 = 1, C¹) lies within the larger ε's
    # reach spoils those (measured on 2 ranks of the shipped 72-hex bipennate grid: 4.8e-5,
    # 1.0e-5, then 3.7e-11; with the isotropic sheet 1.7e-7, 1.7e-9, 3.7e-11)
    errors = jacobian_errors(st, x0, w, (1e-2 * amplitude, 1e-3 * amplitude, 1e-4 * amplitude),
                             sim.comm)
    assert min(errors) < 1e-6, errors


def test_the_mixed_forms_tangent_matches_central_differences_of_its_held_residual():
    """Inside a Newton solve in the mixed form (forms/mooney_rivlin.py) the residual is
    linearised at u_l with the pressure carried from u_p ≠ u_l: its Jacobian at u_l (the
    condensed mixed tangent, geometric term with the carried pressure) against central
    differences of that held residual; and at u_l the held residual is that of Π (the
    displacement form's, built separately)."""
    sets = ["model.kind=reference", "reference.cell_size=0.02", "solver.scheme=newton",
            "reference.mesh=ogrid", *FIBERS]
    sim = build(load_scene(SCENES / "bipennate.toml", [*sets, "solver.pressure=mixed"]))
    plain = build(load_scene(SCENES / "bipennate.toml", [*sets, "solver.pressure=displacement"]))
    for s in (sim, plain):
        s.boundary.update(0.05)
    st, problem = sim.stepper, sim.stepper.problem
    rng = np.random.default_rng(1)
    free = np.ones(st.x.array.shape, dtype=bool)
    for bc in sim.boundary.bcs:
        dofs, first_ghost = bc.dof_indices()
        free[dofs[:first_ghost]] = False
    x_p, x0, w = st.x.copy(), st.x.copy(), st.x.copy()
    x_p.array[:] = 1e-5 * rng.standard_normal(x0.array.shape) * free
    x0.array[:] = x_p.array + 1e-5 * rng.standard_normal(x0.array.shape) * free
    w.array[:] = rng.standard_normal(w.array.shape) * free
    problem.linearise_at(x_p)
    problem.hold_linearisation = True
    try:
        problem.linearise_at(x0)
        u_l, u_p = problem.linearisation
        assert np.max(np.abs(u_p.x.array - u_l.x.array)) > 1e-6  # the pressure is carried
        held = problem.b.duplicate()
        problem.residual(x0, held)
        errors = jacobian_errors(st, x0, w, (1e-7, 1e-8), sim.comm)
    finally:
        problem.hold_linearisation = False
    assert min(errors) < 1e-6, errors
    exact = plain.stepper.problem.b.duplicate()
    plain.stepper.problem.residual(x0, exact)
    scale = sim.comm.allreduce(float(np.max(np.abs(exact.array))), op=MPI.MAX)
    diff = sim.comm.allreduce(float(np.max(np.abs(held.array - exact.array))), op=MPI.MAX)
    assert diff <= 1e-10 * scale
