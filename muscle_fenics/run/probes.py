"""Displacements at given points, on any mesh (hexes or tetrahedra), on every rank.

Each point is evaluated by the lowest rank that holds it in an owned cell (DOLFINx's bounding
box tree, ``Function.eval``), then summed over ranks; points outside the mesh are NaN.
"""

from __future__ import annotations

import dolfinx
import numpy as np
from mpi4py import MPI

from muscle_fenics.embedded.embedding import locate


def probe(u: dolfinx.fem.Function, points: np.ndarray, tolerance: float = 0.0) -> np.ndarray:
    """u at ``points`` (n, 3) → (n, 3), identical on every rank (collective). On curved
    (quadratic-geometry) cells, or with a ``tolerance`` (points up to that far outside the mesh
    taken by their nearest cell, :class:`muscle_fenics.embedded.embedding.Embedding`), the points
    are
    pulled back by :mod:`muscle_fenics.embedded.embedding` and u evaluated from its basis:
    ``Function.eval`` pulls back with DOLFINx's own Newton, which fails silently near the
    O-grid's straight-angle corners (measured: probe errors of tens of millimetres)."""
    mesh = u.function_space.mesh
    comm = mesh.comm
    points = np.ascontiguousarray(points, dtype=np.float64).reshape(-1, 3)
    if mesh.geometry.cmap.degree > 1 or tolerance > 0:
        from muscle_fenics.embedded.embedding import Embedding

        emb = Embedding(u.function_space, points, what="probe points", tolerance=tolerance)
        out = np.zeros((len(points), 3))
        out[emb.owned] = emb.positions(u.x.array)
        return comm.allreduce(out, op=MPI.SUM)
    cell, owner = locate(mesh, points)
    mine = np.flatnonzero(owner == comm.rank)
    out = np.zeros((len(points), 3))
    if len(mine):
        out[mine] = u.eval(points[mine], cell[mine])
    out = comm.allreduce(out, op=MPI.SUM)
    out[owner == comm.size] = np.nan
    return out


def max_principal_strain(u: dolfinx.fem.Function, points: np.ndarray) -> np.ndarray:
    """The largest eigenvalue of the Green–Lagrange strain E = ½(FᵀF − I) at ``points``
    (n, 3) → (n,), from the displacement's own gradient (∇u interpolated into the
    discontinuous space of the displacement's degree: exact for affine cells, as the lattice's
    cubes), identical on every rank (collective); NaN outside the mesh."""
    import ufl

    mesh = u.function_space.mesh
    degree = u.function_space.ufl_element().degree()
    family = "DQ" if mesh.topology.cell_name() == "hexahedron" else "DG"
    T = dolfinx.fem.TensorFunctionSpace(mesh, (family, degree))
    g = dolfinx.fem.Function(T)
    g.interpolate(dolfinx.fem.Expression(ufl.grad(u), T.element.interpolation_points()))
    comm = mesh.comm
    points = np.ascontiguousarray(points, dtype=np.float64).reshape(-1, 3)
    cell, owner = locate(mesh, points)
    mine = np.flatnonzero(owner == comm.rank)
    G = np.zeros((len(points), 9))
    if len(mine):
        G[mine] = g.eval(points[mine], cell[mine])
    G = comm.allreduce(G, op=MPI.SUM).reshape(-1, 3, 3)
    F = np.eye(3) + G
    e = np.linalg.eigvalsh(0.5 * (np.einsum("nki,nkj->nij", F, F) - np.eye(3)))[:, -1]
    e[owner == comm.size] = np.nan
    return e
