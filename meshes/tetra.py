"""Conforming tetrahedral mesh of a closed muscle surface with gmsh (the reference model's mesh).

The surface triangles become a discrete gmsh surface; ``classifySurfaces`` + ``createGeometry``
reparametrise it so that gmsh remeshes it at the target size h (it is not tied to the input
triangles), a volume is bounded by it and meshed with tetrahedra of size h (Delaunay, then
gmsh's optimiser). The model is built on rank 0 only and distributed by DOLFINx.
"""

from __future__ import annotations

import numpy as np
from mpi4py import MPI


def tetrahedral_mesh(vertices: np.ndarray, triangles: np.ndarray, size: float,
                     comm: MPI.Comm = MPI.COMM_WORLD, feature_angle_deg: float = 40.0):
    """DOLFINx tetrahedral mesh (P1 geometry) of the closed surface, cell size ≈ ``size``."""
    import dolfinx.io.gmshio
    import gmsh

    gmsh.initialize()
    gmsh.option.setNumber("General.Terminal", 0)
    gmsh.model.add("muscle")
    if comm.rank == 0:
        s = gmsh.model.addDiscreteEntity(2)
        n = len(vertices)
        gmsh.model.mesh.addNodes(2, s, np.arange(1, n + 1),
                                 np.ascontiguousarray(vertices, dtype=np.float64).ravel())
        gmsh.model.mesh.addElementsByType(s, 2, [], (np.asarray(triangles) + 1).ravel())
        gmsh.model.mesh.classifySurfaces(np.deg2rad(feature_angle_deg), True, False, np.pi)
        gmsh.model.mesh.createGeometry()
        surfaces = [e[1] for e in gmsh.model.getEntities(2)]
        loop = gmsh.model.geo.addSurfaceLoop(surfaces)
        gmsh.model.geo.addVolume([loop])
        gmsh.model.geo.synchronize()
        gmsh.model.addPhysicalGroup(3, [e[1] for e in gmsh.model.getEntities(3)], 1)
        gmsh.option.setNumber("Mesh.MeshSizeMin", 0.5 * size)
        gmsh.option.setNumber("Mesh.MeshSizeMax", size)
        gmsh.option.setNumber("Mesh.MeshSizeFromCurvature", 0)
        gmsh.option.setNumber("Mesh.Optimize", 1)
        gmsh.model.mesh.generate(3)
    try:
        mesh, _, _ = dolfinx.io.gmshio.model_to_mesh(gmsh.model, comm, 0, gdim=3)
    finally:
        gmsh.finalize()
    return mesh
