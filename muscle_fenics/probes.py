"""Displacements at given points, on any mesh (hexes or tetrahedra), on every rank.

Each point is evaluated by the lowest rank that holds it in an owned cell (DOLFINx's bounding
box tree, ``Function.eval``), then summed over ranks; points outside the mesh are NaN.
"""

from __future__ import annotations

import dolfinx
import numpy as np
from mpi4py import MPI

from muscle_fenics.embedding import locate


def probe(u: dolfinx.fem.Function, points: np.ndarray) -> np.ndarray:
    """u at ``points`` (n, 3) → (n, 3), identical on every rank (collective)."""
    mesh = u.function_space.mesh
    comm = mesh.comm
    points = np.ascontiguousarray(points, dtype=np.float64).reshape(-1, 3)
    cell, owner = locate(mesh, points)
    mine = np.flatnonzero(owner == comm.rank)
    out = np.zeros((len(points), 3))
    if len(mine):
        out[mine] = u.eval(points[mine], cell[mine])
    out = comm.allreduce(out, op=MPI.SUM)
    out[owner == comm.size] = np.nan
    return out
