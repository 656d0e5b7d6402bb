"""The fine pure-FEM reference (``model.kind = "reference"``): the check of the coarse model.

The same muscle surface is meshed conformingly with tetrahedra (meshes/tetra.py, gmsh, cell
size ``reference.cell_size``), displacement in P2. Everything else is the embedded model's
physics stated as a continuum:

- matrix: the same Mooney–Rivlin law (forms/mooney_rivlin.py) and the same locking-free
  split as the coarse grid: Ψ_dev at the 4-point degree-2 rule, Ψ_vol at one point per
  tetrahedron (P2 displacement, one volume constraint per cell: the P2/P0 pair), tissue
  (muscle/tendon) by position at the quadrature points, no empty volume;
- fibers: direction a0 and density n_A at the quadrature points from the architecture's
  template curves (:func:`muscle_fenics.architecture.fiber_field`, exact flux N), the Hill law
  in UFL (forms/active_fiber.py) with fmax = F0 / Nbf, so a bundle of density n_A carries what
  the discrete fibers carry;
- tendon springs and aponeurosis: the embedded model's own line springs and SVK triangles,
  embedded in the P2 tetrahedra by the same mechanism (:mod:`muscle_fenics.embedded`), so that
  the reference differs from the embedded model only where the method does (a conforming
  fine mesh instead of a coarse one, fibers as a continuum instead of discrete lines). A band
  of 3D material standing in for the sheet was tried first: it stiffens a slab of the band's
  thickness, not a sheet (bipennate at h = 8 mm, 200 MPa membrane: 96 N against 219 N
  embedded on 640 hexes) and made the bipennate run fail at t ≈ 0.12 s with the paper's
  200 kPa;
- inertia: HRZ-lumped P2 mass (row sums of P2 masses are negative at vertices).

Boundary conditions, outputs and the stepper are the embedded model's. The reference is
MPI-parallel (gmsh meshes on rank 0; DOLFINx distributes; MUMPS LU).
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import basix
import dolfinx
import numpy as np
import ufl

from muscle_fenics import architecture as arch
from muscle_fenics.forms.active_fiber import active_virtual_work
from muscle_fenics.grid import QUADRATURE_DEGREE, TISSUES

CENTROID = np.array([[0.25, 0.25, 0.25]])


@dataclass(frozen=True, slots=True)
class MeshSummary:
    """What the summary reports about a discretisation (the coarse grid's Raster has the
    same attributes)."""

    n_cells: int
    spacing: tuple[float, float, float]
    material_volume: float


class TetGrid:
    """The reference mesh with per-quadrature-point tissue indicators (``phi``, Quadrature)
    and their cell values (``phi_cell``, DG0, at the centroid), as :class:`Grid` has them."""

    reference_centroid = CENTROID

    def __init__(self, comm, surface, cell_size: float, is_tendon):
        from muscle_fenics.meshes.tetra import tetrahedral_mesh

        self.comm = comm
        self.fields: dict[str, dolfinx.fem.Function] = {}
        """The Quadrature functions made by :meth:`quadrature_function`, by name."""
        self.mesh = tetrahedral_mesh(surface.vertices, surface.triangles, cell_size, comm)
        mesh = self.mesh
        qe = ufl.FiniteElement("Quadrature", mesh.ufl_cell(), degree=QUADRATURE_DEGREE,
                               quad_scheme="default")
        self.Q = dolfinx.fem.FunctionSpace(mesh, qe)
        self.QV = dolfinx.fem.FunctionSpace(mesh, ufl.VectorElement(
            "Quadrature", mesh.ufl_cell(), degree=QUADRATURE_DEGREE, quad_scheme="default"))
        self.DG0 = dolfinx.fem.FunctionSpace(mesh, ("DG", 0))
        self.points = quadrature_points(mesh)  # (local cells, q, 3)
        n_q = self.points.shape[1]
        tendon = is_tendon(self.points.reshape(-1, 3)).reshape(-1, n_q).astype(np.float64)
        tendon_c = is_tendon(physical_points(mesh, CENTROID)[:, 0]).astype(np.float64)
        self.phi, self.phi_cell = {}, {}
        for t, q_val, c_val in (("tendon", tendon, tendon_c), ("muscle", 1 - tendon,
                                                               1 - tendon_c)):
            self.phi[t] = self.quadrature_function(q_val, f"phi_{t}")
            f = dolfinx.fem.Function(self.DG0, name=f"phi_cell_{t}")
            f.x.array[self.DG0.dofmap.list.array[:len(c_val)]] = c_val
            f.x.scatter_forward()
            self.phi_cell[t] = f
        assert set(self.phi) == set(TISSUES)
        n_cells = comm.allreduce(mesh.topology.index_map(3).size_local)
        volume = comm.allreduce(dolfinx.fem.assemble_scalar(dolfinx.fem.form(1.0 * ufl.dx(mesh))))
        self.raster = MeshSummary(n_cells, (cell_size,) * 3, volume)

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


def physical_points(mesh, reference_points: np.ndarray) -> np.ndarray:
    """The reference points (q, 3) mapped into every local cell (owned and ghost):
    (cells, q, 3)."""
    imap = mesh.topology.index_map(3)
    cells = np.arange(imap.size_local + imap.num_ghosts, dtype=np.int32)
    x = dolfinx.fem.Expression(ufl.SpatialCoordinate(mesh), reference_points).eval(cells)
    return x.reshape(len(cells), len(reference_points), 3)


def quadrature_points(mesh) -> np.ndarray:
    """Physical points of the degree-2 rule in basix's order (that of the Quadrature
    element's dofs), (cells, q, 3)."""
    pts, _ = basix.make_quadrature(basix.CellType.tetrahedron, QUADRATURE_DEGREE)
    return physical_points(mesh, pts)


SUBSAMPLING_DEGREE = 10
"""Degree of the fine rule (74 points per tetrahedron) that averages the fiber density."""


def averaged_fiber_field(arch_, morph, n_fibers, mesh, points):
    """(a0, n_A) per degree-2 quadrature point, (cells, q, 3) and (cells, q): n_A is the
    density averaged over the fine-rule points nearest to each quadrature point,
    n̄_q = Σ_{f→q} w_f n_A(x_f) / w_q, so that Σ_q w_q n̄_q = ∫ n_A to the fine rule's accuracy
    although n_A jumps at the fibers' region boundary (sampled at the 4 points alone, the
    fiber content of the parallel muscle scatters by +12/+6/−2/−3 % at h = 10/6/4/3 mm);
    a0 is the density-weighted mean direction there (the point's own where no fiber is)."""
    qp, qw = basix.make_quadrature(basix.CellType.tetrahedron, QUADRATURE_DEGREE)
    fp, fw = basix.make_quadrature(basix.CellType.tetrahedron, SUBSAMPLING_DEGREE)
    nearest = np.argmin(np.linalg.norm(fp[:, None, :] - qp[None, :, :], axis=2), axis=1)
    xf = physical_points(mesh, fp)
    n_cells = len(xf)
    a0_f, n_f = arch.fiber_field(arch_, morph, n_fibers, xf.reshape(-1, 3))
    a0_f, n_f = a0_f.reshape(n_cells, len(fp), 3), n_f.reshape(n_cells, len(fp))
    a0_q, _ = arch.fiber_field(arch_, morph, n_fibers, points.reshape(-1, 3))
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


def build_reference(scene, comm=None):
    """The reference Simulation of ``scene`` (see the module docstring)."""
    from mpi4py import MPI

    from muscle_fenics.activation import make_activation
    from muscle_fenics.boundary import Boundary
    from muscle_fenics.matrix import Matrix, measures
    from muscle_fenics.scene import GeometryKind, SceneError, Scheme
    from muscle_fenics.simulation import (
        embedded_supports,
        finish_simulation,
        hill_law,
        make_morph,
        make_surface,
        matrix_laws,
        plan_fibers,
        tissue_classifier,
    )
    from muscle_fenics.stepper import MassLumping, Physics

    comm = comm or MPI.COMM_WORLD
    t0 = time.perf_counter()
    surface = make_surface(scene)
    grid = TetGrid(comm, surface, scene.reference.cell_size, tissue_classifier(scene, surface))
    mesh = grid.mesh
    V = dolfinx.fem.VectorFunctionSpace(mesh, ("Lagrange", scene.reference.degree))
    u = dolfinx.fem.Function(V, name="displacement")
    matrix = Matrix(grid, matrix_laws(scene), scene.grid.volumetric)
    boundary = Boundary(scene, V, u)
    if boundary.has_point_loads:
        raise SceneError("boundary.loads", "point", "point loads are not supported by the "
                         "reference model (area loads are)")
    activation = make_activation(scene)
    models = ["matrix"]
    dx2, _ = measures(mesh)
    F = ufl.Identity(3) + ufl.grad(u)
    plan, morph, fiber_term = None, None, None
    if scene.geometry.kind != GeometryKind.BOX:
        morph = make_morph(scene, surface)
    if scene.fibers.architecture is not None:
        plan = plan_fibers(scene, morph)
        a0, density = averaged_fiber_field(plan.architecture, morph, plan.n_fibers, mesh,
                                           grid.points)
        a0_f = grid.quadrature_function(a0, "fiber_direction", True)
        n_f = grid.quadrature_function(density, "fiber_density")
        law = hill_law(scene)
        a_t = dolfinx.fem.Constant(mesh, 0.0)
        fmax = plan.F0 / plan.n_fibers

        def fiber_term(u_n, dt, v):
            F_n = ufl.Identity(3) + ufl.grad(u_n)
            return active_virtual_work(F, F_n, a0_f, n_f, law, a_t, fmax, dt, v,
                                       scene.fibers.rest_stretch) * dx2

        models.append("fibers")
    else:
        a_t = None
    # the mesh's chords cut inside the surface: points up to half a cell outside are embedded
    vector_terms, membrane = embedded_supports(scene, V, surface, morph, models,
                                               0.5 * scene.reference.cell_size)
    v = ufl.TestFunction(V)

    def internal_force(u_n, dt):
        form = matrix.internal_force(u, v)
        return form if fiber_term is None else form + fiber_term(u_n, dt, v)

    def update(t, a_t=a_t):
        boundary.update(t)
        if a_t is not None:
            a_t.value = float(activation(t))

    dynamic = scene.solver.scheme != Scheme.QUASISTATIC
    physics = Physics(
        u=u, energy=matrix.energy(u), internal_force=internal_force, bcs=boundary.bcs,
        update=update, mass_density=matrix.mass_density(scene.materials.density)
        if dynamic else None, external_energy=boundary.external_energy(),
        mass_lumping=MassLumping.DIAGONAL, loads=[], vector_terms=vector_terms,
        forms_name="matrix" if fiber_term is None else "matrix+fibers",
    )
    return finish_simulation(scene, surface, grid, u, boundary, physics, models, t0,
                             activation, None, plan, membrane)
