"""Embedding operator J: exact for affine fields, virtual work, ownership, bad points."""

from __future__ import annotations

import dolfinx
import numpy as np
import pytest
from conftest import raster_for

from muscle_fenics.config.describe import make_surface
from muscle_fenics.config.scene import scene_from_dict
from muscle_fenics.core.petsc import ADD, REVERSE
from muscle_fenics.discretise.grid import Grid
from muscle_fenics.embedded.embedding import Embedding, EmbeddingError, q1_shape


@pytest.fixture(scope="module")
def space():
    from mpi4py import MPI

    scene = scene_from_dict({"grid": {"cells": 18, "samples": 2}})
    surface = make_surface(scene)
    grid = Grid(MPI.COMM_WORLD, raster_for(scene))
    return dolfinx.fem.VectorFunctionSpace(grid.mesh, ("Lagrange", 1)), surface


def _points(surface, n, seed=0):
    rng = np.random.default_rng(seed)
    lo, hi = surface.bounds
    p = rng.uniform(lo, hi, (4 * n, 3))
    return p[surface.inside(p)][:n]


def _quadratic(x):
    """A quadratic field (squares and cross terms) that P2 tetrahedra and both quadratic hexes
    represent exactly."""
    return np.stack([x[0] ** 2 + 3 * x[1] * x[2], x[1] - 2 * x[0] * x[2], x[2] ** 2 + x[0]])


def test_shape_functions_partition_unity_and_derivatives():
    xi = np.random.default_rng(0).uniform(0, 1, (50, 3))
    N, dN = q1_shape(xi)
    assert np.allclose(N.sum(axis=1), 1.0)
    eps = 1e-6
    for k in range(3):
        e = np.zeros(3)
        e[k] = eps
        fd = (q1_shape(xi + e)[0] - q1_shape(xi - e)[0]) / (2 * eps)
        assert np.allclose(fd, dN[:, :, k], atol=1e-9)


def test_J_reproduces_affine_fields_at_embedded_points(space):
    V, surface = space
    p = _points(surface, 500)
    emb = Embedding(V, p)
    A = np.array([[0.1, -0.2, 0.05], [0.3, 0.0, -0.1], [0.02, 0.4, 0.2]])
    c = np.array([1e-3, -2e-3, 5e-4])
    u = dolfinx.fem.Function(V)
    u.interpolate(lambda x: (A @ x) + c[:, None])
    got = emb.positions(u.x.array)
    expected = p[emb.owned] @ A.T + c
    assert np.max(np.abs(got - expected)) < 1e-12
    # every point is owned by exactly one rank
    assert V.mesh.comm.allreduce(len(emb.owned)) == len(p)


def test_virtual_work(space):
    """(Jᵀ f) · u = f · (J u) for random f and u (summed over ranks)."""
    V, surface = space
    comm = V.mesh.comm
    p = _points(surface, 300, seed=1)
    emb = Embedding(V, p)
    rng = np.random.default_rng(2)
    f_all = rng.standard_normal((len(p), 3))
    u = dolfinx.fem.Function(V)
    u.x.array[:] = rng.standard_normal(u.x.array.shape)
    u.x.scatter_forward()
    b = dolfinx.fem.Function(V)
    emb.add_forces(b.x.array, f_all[emb.owned])
    b.vector.ghostUpdate(addv=ADD, mode=REVERSE)  # ghost contributions onto their owners
    n_owned = V.dofmap.index_map.size_local * 3
    lhs = comm.allreduce(float(b.x.array[:n_owned] @ u.x.array[:n_owned]))
    rhs = comm.allreduce(float(np.sum(f_all[emb.owned] * emb.positions(u.x.array))))
    assert lhs == pytest.approx(rhs, rel=1e-12)


def test_points_outside_the_grid_are_reported(space):
    V, surface = space
    p = np.array([[0.05, 0.0, 0.0], [1.0, 2.0, 3.0], [-1.0, 0.0, 0.0]])
    with pytest.raises(EmbeddingError, match=r"2 of 3 fiber points lie outside the grid"):
        Embedding(V, p, what="fiber points")


def test_J_reproduces_quadratic_fields_in_p2_tetrahedra(comm):
    """The reference's P2 tetrahedra: J interpolates exactly what P2 represents; a point
    just outside the mesh is taken by its nearest cell only within the tolerance."""
    mesh = dolfinx.mesh.create_box(comm, [[0, 0, 0], [0.03, 0.02, 0.01]], [3, 2, 2],
                                   dolfinx.mesh.CellType.tetrahedron)
    V = dolfinx.fem.VectorFunctionSpace(mesh, ("Lagrange", 2))
    rng = np.random.default_rng(4)
    p = rng.uniform([0, 0, 0], [0.03, 0.02, 0.01], (300, 3))
    u = dolfinx.fem.Function(V)
    u.interpolate(_quadratic)
    u.x.scatter_forward()
    emb = Embedding(V, p)
    assert emb.N.shape[1] == 10
    assert np.max(np.abs(emb.positions(u.x.array) - _quadratic(p[emb.owned].T).T)) < 1e-14
    assert comm.allreduce(len(emb.owned)) == len(p)
    outside = np.array([[0.0301, 0.01, 0.005]])
    with pytest.raises(EmbeddingError, match="farther than 5e-05"):
        Embedding(V, outside, tolerance=5e-5)
    near = Embedding(V, outside, tolerance=2e-4)
    assert comm.allreduce(len(near.owned)) == 1


@pytest.mark.parametrize("family, n_shape", [("Lagrange", 27), ("S", 20)])
def test_J_reproduces_quadratic_fields_in_quadratic_hexes(space, family, n_shape):
    """On the grid's hexes, triquadratic (27 nodes) and serendipity (20 nodes, whose edge
    dofs are moments, not point values): J evaluates the space's own basis in DOLFINx's
    cell-dof order, so a complete quadratic field, which both represent, is reproduced at
    the embedded points to round-off."""
    V1, surface = space
    V = dolfinx.fem.VectorFunctionSpace(V1.mesh, (family, 2))
    p = _points(surface, 400, seed=5)
    u = dolfinx.fem.Function(V)
    u.interpolate(_quadratic)
    u.x.scatter_forward()
    emb = Embedding(V, p)
    assert emb.N.shape[1] == n_shape
    assert np.max(np.abs(emb.positions(u.x.array) - _quadratic(p[emb.owned].T).T)) < 1e-14
    assert V.mesh.comm.allreduce(len(emb.owned)) == len(p)


@pytest.mark.skip_in_parallel  # in place only in a serial BAIJ matrix; 2 ranks keep the inserts
def test_blocks_written_in_place_give_the_inserts_matrix(monkeypatch):
    """The embedded terms' and the ghost penalty's Jacobian blocks written in place into the
    serial BAIJ matrix (:class:`BlockPattern`, every term bound after the first Jacobian) give
    PETSc's blocked inserts' matrix, entry for entry (triquadratic hexes: 27-node blocks)."""
    from conftest import SCENES

    import muscle_fenics.core.petsc as mp
    from muscle_fenics.apps.simulation import build
    from muscle_fenics.config.scene import load_scene

    def jacobian(bound: bool):
        sim = build(load_scene(SCENES / "bipennate.toml", [
            "grid.cells=18", "activation.constant=0.5", "fibers.segments_per_fiber=5"]))
        st = sim.stepper
        st.warm_up()  # the first Jacobian: A assembled with its final pattern, terms bound
        patterns = [t.elements._map().pattern if hasattr(t, "elements") else t._pattern
                    for t in st.problem.tangent_terms]
        A = st.solver.A
        assert len(patterns) == 5 and all(
            (p._slots[A.handle][1] is not None) == bound for p in patterns)
        st.x.array[:] = 1e-4 * np.random.default_rng(3).standard_normal(st.x.array.shape)
        st.problem.set_step(0.005, 0.005)
        st.problem.jacobian(st.x, A)
        return A.getValuesCSR()

    in_place = jacobian(True)
    monkeypatch.setattr(mp, "_BAIJ_ARRAY", None)
    inserts = jacobian(False)
    for a, b in zip(in_place, inserts, strict=True):
        np.testing.assert_array_equal(a, b)
