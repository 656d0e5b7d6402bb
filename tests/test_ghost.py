"""The ghost penalty on cut hexes (muscle_fenics/embedded/ghost.py): consistent for affine fields,
symmetric positive semi-definite, absent between full hexes, and what it is for: Newton on a
fine rasterised grid without crawling line searches."""

from __future__ import annotations

import dolfinx
import numpy as np
import pytest
from conftest import SCENES

from muscle_fenics.apps.bench import TRILINEAR_20
from muscle_fenics.apps.simulation import build
from muscle_fenics.config.scene import load_scene
from muscle_fenics.core.state import StepState
from muscle_fenics.embedded.ghost import GhostPenalty


def _penalty(sim, fraction_values=None):
    cells = sim.disc.cells
    fraction = dolfinx.fem.Function(cells.DG0)
    fraction.x.array[:] = sum(cells.phi_cell[t].x.array for t in cells.phi_cell) \
        if fraction_values is None else fraction_values
    return GhostPenalty(sim.disc.V, fraction, 5.0e4, sim.disc.spacing, 1.0)


@pytest.fixture(scope="module")
def muscle():
    return build(load_scene(SCENES / "parallel.toml", ["grid.cells=40"]))


def test_affine_fields_carry_no_penalty(muscle):
    """[∇u] = 0 across every face for u = A X + c: G u = 0 (rigid motions and homogeneous
    strains are untouched), while a non-affine field is penalised."""
    V = muscle.disc.V
    g = _penalty(muscle)
    u = dolfinx.fem.Function(V)
    A = np.array([[0.1, -0.2, 0.05], [0.3, 0.0, -0.1], [0.02, 0.4, 0.2]])
    u.interpolate(lambda X: A @ X + np.array([1e-3, -2e-3, 5e-4])[:, None])
    b = np.zeros_like(u.x.array)
    g.add_residual(b, StepState(u.x.array, u.x.array, None, 0.0))
    comm = V.mesh.comm
    assert comm.allreduce(float(np.abs(b).max()), op=max_op()) < 1e-9
    u.interpolate(lambda X: np.stack([X[0] ** 2, X[1] * X[2], np.sin(50 * X[0])]))
    b[:] = 0.0
    g.add_residual(b, StepState(u.x.array, u.x.array, None, 0.0))
    assert comm.allreduce(float(np.abs(b).max()), op=max_op()) > 1e-6


def test_quadratic_fields_carry_no_penalty_on_triquadratic_hexes():
    """On triquadratic hexes the penalty includes the jump of the second derivatives: a global
    quadratic field (continuous first and constant second derivatives) carries none, a
    quadratic field bent at a lattice plane does."""
    sim = build(load_scene(SCENES / "parallel.toml", ["grid.cells=40", "grid.degree=2"]))
    V = sim.disc.V
    g = _penalty(sim)
    comm = V.mesh.comm
    u = dolfinx.fem.Function(V)
    u.interpolate(lambda X: np.stack([X[0] ** 2 + X[1] * X[2], 3 * X[1] ** 2 - X[0] * X[1],
                                      X[2] ** 2 + 0.5 * X[0]]))
    b = np.zeros_like(u.x.array)
    g.add_residual(b, StepState(u.x.array, u.x.array, None, 0.0))
    smooth = comm.allreduce(float(np.abs(b).max()), op=max_op())
    # bent at the node plane x = X_k: the first derivatives stay continuous there, the second
    # jump
    nodes = np.unique(np.round(sim.disc.mesh.geometry.x[:, 0], 9))
    plane = comm.allreduce(float(nodes[len(nodes) // 2]), op=max_op())
    u.interpolate(lambda X: np.stack([np.maximum(X[0] - plane, 0.0) ** 2, 0 * X[0],
                                      0 * X[0]]))
    b[:] = 0.0
    g.add_residual(b, StepState(u.x.array, u.x.array, None, 0.0))
    bent = comm.allreduce(float(np.abs(b).max()), op=max_op())
    assert smooth < 1e-9 * bent and bent > 1e-6, (smooth, bent)


def max_op():
    from mpi4py import MPI

    return MPI.MAX


@pytest.mark.skip_in_parallel
def test_penalty_is_symmetric_positive_semidefinite(muscle):
    from scipy.sparse import csr_matrix

    g = _penalty(muscle)
    ai, aj, av = g.G.getValuesCSR()
    G = csr_matrix((av, aj, ai), shape=g.G.getSize()).toarray()
    assert np.allclose(G, G.T, atol=1e-12 * np.abs(G).max())
    assert np.linalg.eigvalsh(G).min() > -1e-9 * np.abs(G).max()


def test_no_penalty_between_hexes_at_least_half_full(muscle, comm):
    """Between hexes at least half full the penalty is zero and adds nothing to the
    Jacobian's pattern (its node pairs are those of its nonzero blocks only)."""
    n = len(muscle.disc.cells.phi_cell["muscle"].x.array)
    g = _penalty(muscle, np.full(n, 0.5))
    assert g.G.norm() == 0.0
    assert comm.allreduce(len(g.node_pairs()[0])) == 0
    g = _penalty(muscle, np.full(n, 0.25))
    assert g.G.norm() > 0.0
    assert comm.allreduce(len(g.node_pairs()[0])) > 0


def test_boxes_have_no_cut_hexes():
    sim = build(load_scene(SCENES / "uniaxial.toml"))
    assert "ghost_penalty" not in sim.models


@pytest.mark.skip_in_parallel
def test_fine_grid_newton_does_not_crawl():
    """The pennate muscle on 88 hexes, the verification protocol's first 20 ms: with the
    penalty no step is cut back and, after the first (which starts every fiber at the
    optimum, where fl' = 0: measured 19 iterations), Newton takes at most 8 iterations per
    5 ms step (measured 6, 7, 6); without it steps are cut back."""
    # measured with the paper's tendon; with the shipped 1.2 GPa tendon one of the steps takes
    # 13 iterations (no cut-back)
    base = [*TRILINEAR_20, "solver.scheme=newton", "solver.dt=0.005", "solver.t_end=0.02",
            "activation.ramp={t0=0.0, t1=0.1, a0=0.0, a1=0.5}", "grid.cells=80",
            "tendon_springs.youngs_modulus=200e3", "tendon_springs.strain_at_max_force=0",
            "fibers.specific_tension=0"]  # and the paper's fiber density (F0 = 820 N)
    its = {}
    for gp in (0.3, 0.0):
        sim = build(load_scene(SCENES / "pennate.toml", [*base, f"grid.ghost_penalty={gp}"]))
        reports = [r for k in range(4) for r in sim.stepper.advance(0.005 * k, 0.005 * (k + 1))]
        its[gp] = [(r.newton_iterations, r.cutbacks) for r in reports]
    assert all(c == 0 for _, c in its[0.3]) and len(its[0.3]) == 4, its
    assert all(n <= 8 for n, _ in its[0.3][1:]), its
    assert any(c for _, c in its[0.0]), its
