"""Displacements at given points, on any mesh (hexes or tetrahedra), on every rank.

Each point is evaluated by the lowest rank that holds it in an owned cell (DOLFINx's bounding
box tree, ``Function.eval``), then summed over ranks; points outside the mesh are NaN.
"""

from __future__ import annotations

import dolfinx
import dolfinx.geometry
import numpy as np
from mpi4py import MPI


def probe(u: dolfinx.fem.Function, points: np.ndarray) -> np.ndarray:
    """u at ``points`` (n, 3) → (n, 3), identical on every rank (collective)."""
    mesh = u.function_space.mesh
    comm = mesh.comm
    points = np.ascontiguousarray(points, dtype=np.float64).reshape(-1, 3)
    tree = dolfinx.geometry.BoundingBoxTree(mesh, mesh.topology.dim)
    colliding = dolfinx.geometry.compute_colliding_cells(
        mesh, dolfinx.geometry.compute_collisions(tree, points), points)
    n_owned = mesh.topology.index_map(mesh.topology.dim).size_local
    cell = np.full(len(points), -1, dtype=np.int32)
    for p in range(len(points)):
        links = colliding.links(p)
        links = links[links < n_owned]
        if len(links):
            cell[p] = links.min()
    have = np.where(cell >= 0, comm.rank, comm.size).astype(np.int32)
    owner = np.empty_like(have)
    comm.Allreduce(have, owner, op=MPI.MIN)
    mine = np.flatnonzero(owner == comm.rank)
    out = np.zeros((len(points), 3))
    if len(mine):
        out[mine] = u.eval(points[mine], cell[mine])
    out = comm.allreduce(out, op=MPI.SUM)
    out[owner == comm.size] = np.nan
    return out
