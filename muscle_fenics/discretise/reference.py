"""The conforming tetrahedral discretisation of the fine pure-FEM reference (``model.kind =
"reference"``), the check of the coarse model.

The same muscle surface is meshed conformingly with tetrahedra (meshes/tetra.py, gmsh, cell
size ``reference.cell_size``), displacement in P2. Everything else is the embedded model's
physics stated as a continuum:

- matrix: the same Mooney–Rivlin law (forms/mooney_rivlin.py) and the same locking-free
  split as the coarse grid: Ψ_dev at the 4-point degree-2 rule, Ψ_vol at one point per
  tetrahedron (P2 displacement, one volume constraint per cell: the P2/P0 pair), tissue
  (muscle/tendon) by position at the quadrature points, no empty volume;
- fibers: direction a0 and density n_A at the quadrature points from the architecture's
  template curves (:func:`muscle_fenics.model.architecture.fiber_field`, exact flux N), the Hill law
  in UFL (forms/active_fiber.py) with fmax = F0 / Nbf, so a bundle of density n_A carries what
  the discrete fibers carry;
- tendon springs and aponeurosis: the embedded model's own line springs and SVK triangles,
  embedded in the P2 tetrahedra by the same mechanism (:mod:`muscle_fenics.embedded.elements`), so
  that
  the reference differs from the embedded model only where the method does (a conforming
  fine mesh instead of a coarse one, fibers as a continuum instead of discrete lines). A band
  of 3D material standing in for the sheet was tried first: it stiffens a slab of the band's
  thickness, not a sheet (bipennate at h = 8 mm, 200 MPa membrane: 96 N against 219 N
  embedded on 640 hexes) and made the bipennate run fail at t ≈ 0.12 s with the paper's
  200 kPa;
- inertia: HRZ-lumped P2 mass (row sums of P2 masses are negative at vertices).

Boundary conditions, outputs and the stepper are the embedded model's; the factory
(muscle_fenics/discretise/discretisation.py) builds it, muscle_fenics/apps/simulation.py assembles
it. The
reference is MPI-parallel (gmsh meshes on rank 0; DOLFINx distributes; MUMPS LU).
"""

from __future__ import annotations

from dataclasses import dataclass

import basix
import dolfinx
import numpy as np
import ufl

from muscle_fenics.core import petsc as mp
from muscle_fenics.physics.matrix import TISSUES

CENTROID = np.array([[0.25, 0.25, 0.25]])
HEX_CENTROID = np.array([[0.5, 0.5, 0.5]])


class ConformingGrid:
    """A mesh that conforms to the muscle's surface, with per-quadrature-point tissue
    indicators (``phi``, Quadrature, degree ``degree``), their cell values (``phi_cell``,
    DG0, at the centroid) and Quadrature functions of other data (:meth:`quadrature_function`:
    the continuum fibers' direction and density), as :class:`muscle_fenics.discretise.grid.Grid`
    has its
    fractions. Built by :meth:`tetrahedra` (gmsh) or :meth:`ogrid` (structured hexes)."""

    def __init__(self, comm, mesh, degree: int, is_tendon, centroid: np.ndarray):
        self.comm = comm
        self.mesh = mesh
        self.degree = degree
        self.reference_centroid = centroid
        self.fields: dict[str, dolfinx.fem.Function] = {}
        """The Quadrature functions made by :meth:`quadrature_function`, by name."""
        qe = ufl.FiniteElement("Quadrature", mesh.ufl_cell(), degree=degree,
                               quad_scheme="default")
        self.Q = dolfinx.fem.FunctionSpace(mesh, qe)
        self.QV = dolfinx.fem.FunctionSpace(mesh, ufl.VectorElement(
            "Quadrature", mesh.ufl_cell(), degree=degree, quad_scheme="default"))
        self.DG0 = dolfinx.fem.FunctionSpace(mesh, ("DG", 0))
        self.points = quadrature_points(mesh, degree)  # (local cells, q, 3)
        n_q = self.points.shape[1]
        tendon = is_tendon(self.points.reshape(-1, 3)).reshape(-1, n_q).astype(np.float64)
        tendon_c = is_tendon(physical_points(mesh, centroid)[:, 0]).astype(np.float64)
        self.phi, self.phi_cell = {}, {}
        for t, q_val, c_val in (("tendon", tendon, tendon_c), ("muscle", 1 - tendon,
                                                               1 - tendon_c)):
            self.phi[t] = self.quadrature_function(q_val, f"phi_{t}")
            f = dolfinx.fem.Function(self.DG0, name=f"phi_cell_{t}")
            f.x.array[self.DG0.dofmap.list.array[:len(c_val)]] = c_val
            f.x.scatter_forward()
            self.phi_cell[t] = f
        assert set(self.phi) == set(TISSUES)
        self.n_cells = comm.allreduce(mesh.topology.index_map(3).size_local)
        self.volume = comm.allreduce(dolfinx.fem.assemble_scalar(
            dolfinx.fem.form(1.0 * ufl.dx(mesh), jit_params=mp.JIT_PARAMS)))

    @classmethod
    def tetrahedra(cls, comm, surface, cell_size: float, is_tendon) -> ConformingGrid:
        """gmsh tetrahedra of ``surface`` (muscle_fenics/meshes/tetra.py); Ψ_dev at the
        4-point rule."""
        from muscle_fenics.meshes.tetra import tetrahedral_mesh

        mesh = tetrahedral_mesh(surface.vertices, surface.triangles, cell_size, comm)
        return cls(comm, mesh, TET_DEGREE, is_tendon, CENTROID)

    @classmethod
    def ogrid(cls, comm, morph, x0: float, x1: float, cell_size: float, is_tendon
              ) -> ConformingGrid:
        """The structured O-grid of the morph's body of revolution from x0 to x1
        (muscle_fenics/meshes/ogrid.py) with curved 27-node hexes, conforming to the
        template's sheets, the fiber region's outer boundary and the tendon–belly junctions;
        Ψ_dev at the 3×3×3 rule. ``grid.template`` then gives the template sheets on its
        faces."""
        from muscle_fenics.meshes.ogrid import ogrid, stations

        h = cell_size
        xs, n_b = stations(x0, morph.x_a, morph.x_b, x1, h, BELLY_MULTIPLE)
        r_b = float(np.max(morph.radius(xs)))
        n = max(2, 2 * int(round(0.5 * morph.margin * r_b * np.pi / 2 / h)))
        n_shell = max(1, int(round((1 - morph.margin) * r_b / h)))
        ref = basix.create_element(basix.ElementFamily.P, basix.CellType.hexahedron, 2,
                                   basix.LagrangeVariant.gll_warped).points
        pts, cells, _, _ = ogrid(xs, morph.radius, n, n_shell, morph.margin, ref)
        mesh = _mesh_from_cells(comm, pts, cells, 2)
        grid = cls(comm, mesh, HEX_DEGREE, is_tendon, HEX_CENTROID)
        grid.template = OGridTemplate(xs, n, morph)
        return grid

    def quadrature_function(self, values: np.ndarray, name: str, vector: bool = False):
        """A Quadrature function from (local cells, q) or (local cells, q, 3) values."""
        space = self.QV if vector else self.Q
        f = dolfinx.fem.Function(space, name=name)
        n = len(values)
        dofs = space.dofmap.list.array.reshape(-1, values.shape[1])[:n]
        if vector:
            arr = f.x.array.reshape(-1, 3)
            arr[dofs.ravel()] = values.reshape(-1, 3)
        else:
            f.x.array[dofs.ravel()] = values.ravel()
        f.x.scatter_forward()
        self.fields[name] = f
        return f


TET_DEGREE = 2
"""The deviatoric rule on the tetrahedra (4 points)."""
HEX_DEGREE = 4
"""The deviatoric rule on the O-grid's hexes (3×3×3 points)."""
BELLY_MULTIPLE = 5
"""The O-grid's belly cell count is a multiple of this: the template's u = 0.4, 0.6 (where
the pennate sheets end) are stations."""


@dataclass(frozen=True)
class OGridTemplate:
    """The O-grid's resolution in template space, for the sheets as mesh faces."""

    stations: np.ndarray
    n: int
    morph: object

    def sheet(self, u_range: tuple[float, float], w: float, subdivide: int):
        """The template sheet w = const over u ∈ u_range as triangles on mesh faces: points
        (k, 3), triangles (t, 3), on the face's geometry nodes (each face split into
        subdivide² sub-quads: 2 for quadratic hexes, whose corners are then the face's
        nodes, which lie on the morphed sheet)."""
        m = self.morph
        u_st = (self.stations - m.x_a) / (m.x_b - m.x_a)
        u = u_st[(u_st >= u_range[0] - 1e-9) & (u_st <= u_range[1] + 1e-9)]
        s = np.arange(subdivide) / subdivide
        u = np.concatenate([(u[:-1, None] + s[None, :] * np.diff(u)[:, None]).ravel(), u[-1:]])
        v = np.arange(self.n * subdivide + 1) / (self.n * subdivide)
        U, V = np.meshgrid(u, v, indexing="ij")
        pts = m(np.stack([U, V, np.full_like(U, w)], -1)).reshape(-1, 3)
        idx = np.arange(U.size).reshape(U.shape)
        a, b, c, e = idx[:-1, :-1], idx[1:, :-1], idx[:-1, 1:], idx[1:, 1:]
        tris = np.concatenate([np.stack([a, b, e], -1).reshape(-1, 3),
                               np.stack([a, e, c], -1).reshape(-1, 3)])
        return pts, tris


def _mesh_from_cells(comm, points: np.ndarray, cells: np.ndarray, degree: int):
    """A DOLFINx hex mesh of geometry degree ``degree`` from rank 0's points and cells
    (DOLFINx node order)."""
    if comm.rank != 0:
        points = np.zeros((0, 3))
        cells = np.zeros((0, cells.shape[1]), dtype=np.int64)
    domain = ufl.Mesh(ufl.VectorElement("Lagrange", "hexahedron", degree))
    return dolfinx.mesh.create_mesh(comm, cells, points, domain)


def physical_points(mesh, reference_points: np.ndarray) -> np.ndarray:
    """The reference points (q, 3) mapped into every local cell (owned and ghost):
    (cells, q, 3)."""
    imap = mesh.topology.index_map(3)
    cells = np.arange(imap.size_local + imap.num_ghosts, dtype=np.int32)
    x = dolfinx.fem.Expression(ufl.SpatialCoordinate(mesh), reference_points).eval(cells)
    return x.reshape(len(cells), len(reference_points), 3)


def _basix_cell(mesh):
    return {"tetrahedron": basix.CellType.tetrahedron,
            "hexahedron": basix.CellType.hexahedron}[mesh.topology.cell_name()]


def quadrature_points(mesh, degree: int) -> np.ndarray:
    """Physical points of the degree's rule in basix's order (that of the Quadrature
    element's dofs), (cells, q, 3)."""
    pts, _ = basix.make_quadrature(_basix_cell(mesh), degree)
    return physical_points(mesh, pts)


SUBSAMPLING_DEGREE = 10
"""Degree of the fine rule (74 points per tetrahedron, 6³ per hexahedron) that averages the
fiber density."""


def averaged_fiber_field(field, mesh, points, degree: int):
    """(a0, n_A) per quadrature point of the degree's rule, (cells, q, 3) and (cells, q), of
    the fiber
    ``field`` (points -> (a0, n_A), :meth:`muscle_fenics.model.muscle.FiberModel.field`): n_A is the
    density averaged over the fine-rule points nearest to each quadrature point,
    n̄_q = Σ_{f→q} w_f n_A(x_f) / w_q, so that Σ_q w_q n̄_q = ∫ n_A to the fine rule's accuracy
    although n_A jumps at the fibers' region boundary (sampled at the 4 points alone, the
    fiber content of the parallel muscle scatters by +12/+6/−2/−3 % at h = 10/6/4/3 mm);
    a0 is the density-weighted mean direction there (the point's own where no fiber is)."""
    cell = _basix_cell(mesh)
    qp, qw = basix.make_quadrature(cell, degree)
    fp, fw = basix.make_quadrature(cell, SUBSAMPLING_DEGREE)
    nearest = np.argmin(np.linalg.norm(fp[:, None, :] - qp[None, :, :], axis=2), axis=1)
    xf = physical_points(mesh, fp)
    n_cells = len(xf)
    a0_f, n_f = field(xf.reshape(-1, 3))
    a0_f, n_f = a0_f.reshape(n_cells, len(fp), 3), n_f.reshape(n_cells, len(fp))
    a0_q, _ = field(points.reshape(-1, 3))
    a0 = a0_q.reshape(n_cells, len(qp), 3)
    density = np.zeros((n_cells, len(qp)))
    for q in range(len(qp)):
        sel = nearest == q
        wn = fw[sel] * n_f[:, sel]  # (cells, f)
        density[:, q] = wn.sum(axis=1) / qw[q]
        direction = np.einsum("cf,cfd->cd", wn, a0_f[:, sel])
        norm = np.linalg.norm(direction, axis=1)
        has = norm > 0
        a0[has, q] = direction[has] / norm[has, None]
    return a0, density
