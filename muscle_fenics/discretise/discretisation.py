"""The one factory of discretisations: a :class:`~muscle_fenics.model.muscle.Muscle` and the
numerical options → a :class:`Discretisation` (mesh, displacement space, where the matrix
energy is integrated and how the supports and the fibers are represented).

- ``embedded``: the rasterised lattice (muscle_fenics/discretise/grid.py), trilinear or triquadratic
  hexes (``grid.degree``), volume fractions at the deviatoric and volumetric Gauss rules, the
  fibers, springs and sheets embedded as discrete elements, the tendon extremities held by
  embedded anchors (the lattice does not conform to them);
- ``reference``: the conforming tetrahedral mesh of the same surface (muscle_fenics/
  reference.py), P2 (or P1), tissue per quadrature point, the fibers as a continuum, the
  springs and sheets embedded, the extremities held by nodal Dirichlet conditions.

Everything downstream (muscle_fenics/apps/simulation.py) asks the discretisation, never which one
it is.
"""

from __future__ import annotations

from dataclasses import dataclass

import dolfinx
import numpy as np

from muscle_fenics.core.options import (
    GridOptions,
    HexElement,
    ModelKind,
    ReferenceMesh,
    ReferenceOptions,
)
from muscle_fenics.discretise.fitting import fitted_node_shift, sheet_parts
from muscle_fenics.discretise.grid import Grid, rasterise, rule_degree
from muscle_fenics.laws.membrane import TriangleMesh, merge
from muscle_fenics.model import architecture as arch
from muscle_fenics.model.muscle import MembraneModel, Muscle
from muscle_fenics.physics.boundary import EndHolding
from muscle_fenics.physics.matrix import MaterialQuadrature


class DiscretisationError(ValueError):
    """A discretisation choice that does not fit the muscle; ``key`` and ``value`` name the
    option."""

    def __init__(self, key: str, value: object, reason: str):
        self.key, self.value, self.reason = key, value, reason
        super().__init__(f"{key} = {value!r}: {reason}")


@dataclass(frozen=True, slots=True)
class MeshSummary:
    """What the summary reports about a discretisation."""

    n_cells: int
    spacing: tuple[float, float, float]
    material_volume: float


@dataclass
class Discretisation:
    kind: ModelKind
    comm: object
    mesh: object
    V: object
    """The displacement space (vector Lagrange)."""
    quadrature: MaterialQuadrature
    cells: object
    """The mesh's cell data for outputs: ``DG0``, ``phi_cell`` (cell volume fraction per
    tissue), ``reference_centroid`` (a Grid or a ConformingGrid)."""
    summary: MeshSummary
    holding: EndHolding
    spacing: float
    """The mesh size h (sizes the anchors)."""
    embed_tolerance: float
    """How far outside the mesh embedded points may lie (a chordal mesh's surface; the
    slivers of material a lattice's samples miss)."""
    continuum_fibers: bool
    """Fibers as a continuum stress (True) or as embedded polylines (False)."""
    cut_cells: bool = False
    """Cells that hold material in part only (a rasterised lattice of a curved surface):
    their faces get the ghost penalty (muscle_fenics/embedded/ghost.py)."""

    def membrane_sheet(self, model: MembraneModel) -> TriangleMesh:
        """The sheets to embed: on the mesh's own faces where it conforms to the template
        sheets (the O-grid), else the model's triangles."""
        template = getattr(self.cells, "template", None)
        if template is None or model.template is None:
            return model.sheet
        degree = self.V.ufl_element().degree()
        return merge([TriangleMesh(*template.sheet(u, w, degree))
                      for _, u, w in arch.aponeurosis_faces(model.template)])

    @property
    def n_dofs(self) -> int:
        imap = self.V.dofmap.index_map
        return imap.size_global * self.V.dofmap.index_map_bs


def discretise(muscle: Muscle, kind: ModelKind, grid: GridOptions, reference: ReferenceOptions,
               comm) -> Discretisation:
    """The discretisation of ``muscle`` of the given kind (``embedded`` or ``reference``)."""
    if kind == ModelKind.REFERENCE:
        return _reference(muscle, reference, comm)
    if kind == ModelKind.EMBEDDED:
        return _embedded(muscle, grid, comm)
    raise DiscretisationError("model.kind", kind.value, "has no discretisation")


def raster_of(muscle: Muscle, options: GridOptions):
    """The lattice of ``muscle`` for ``options`` (with the fractions of both Gauss rules)."""
    rules = [options.deviatoric_points]
    if options.volumetric_points > 1 and options.volumetric_points not in rules:
        rules.append(options.volumetric_points)
    planes = muscle.tendon_planes if options.align_tendons else None
    pinned = ()
    if options.align_sheets and muscle.membrane is not None:
        pinned = planar_sheets(muscle.membrane.sheet, float(np.max(np.ptp(
            muscle.surface.vertices, axis=0))))
        for axis, c in pinned:
            if options.offset[axis] != 0.0:
                raise DiscretisationError(
                    "grid.offset", list(options.offset),
                    f"the {'xyz'[axis]} node planes sit on the flat aponeurosis at "
                    f"{'xyz'[axis]} = {c:.4g} m (grid.align_sheets = true): only the other "
                    "axes shift; set grid.align_sheets = false to shift it")
    fit = None
    if options.fit_sheets and muscle.membrane is not None:
        sheet = muscle.membrane.sheet

        def fit(origin, spacing, shape):
            return fitted_node_shift(sheet, origin, spacing, shape)

    raster = rasterise(muscle.surface, options.cells, options.samples, muscle.is_tendon,
                       planes, options.offset, tuple(rules), pinned, options.aspect, fit)
    if raster.n_cells == 0 or not raster.material_volume > 0:
        raise DiscretisationError("grid.cells", options.cells,
                                  f"the lattice holds no material ({raster.n_cells} hexes)")
    return raster


def planar_sheets(sheet: TriangleMesh, size: float) -> tuple[tuple[int, float], ...]:
    """(axis, coordinate) of the sheet's connected parts that are planes normal to the y or
    the z axis (flat to 1e-6 of the muscle's size; the bipennate template's central
    aponeurosis), at most one per axis (the largest part)."""
    best: dict[int, tuple[int, float]] = {}
    for part in sheet_parts(sheet):
        pts = part.points
        for axis in (1, 2):
            if np.ptp(pts[:, axis]) <= 1e-6 * size and len(pts) > best.get(axis, (0, 0.0))[0]:
                best[axis] = (len(pts), float(np.mean(pts[:, axis])))
    return tuple((axis, c) for axis, (_, c) in sorted(best.items()))


def _embedded(muscle: Muscle, options: GridOptions, comm) -> Discretisation:
    raster = raster_of(muscle, options)
    grid = Grid(comm, raster)
    family = "S" if options.element == HexElement.SERENDIPITY else "Lagrange"
    V = dolfinx.fem.VectorFunctionSpace(grid.mesh, (family, options.degree))
    m_d, m_v = options.deviatoric_points, options.volumetric_points
    phi_v = grid.phi_cell if m_v == 1 else grid.phi[m_v]
    quadrature = MaterialQuadrature(grid.mesh, rule_degree(m_d), grid.phi[m_d],
                                    rule_degree(m_v), phi_v, options.energy_sampling,
                                    grid.phi_cell if options.degree == 2 else None)
    summary = MeshSummary(raster.n_cells, tuple(float(h) for h in raster.spacing),
                          raster.material_volume)
    holding = EndHolding.NODES if muscle.box else EndHolding.ANCHORS
    h = float(np.min(raster.spacing))
    # a hex whose material is a sliver thinner than the samples' spacing is dropped: points
    # of that sliver (a cap's corner, measured with lattice offsets) go to the nearest hex
    tolerance = h / options.samples
    return Discretisation(ModelKind.EMBEDDED, comm, grid.mesh, V, quadrature, grid, summary,
                          holding, h, tolerance, False, not muscle.box)


def _reference(muscle: Muscle, options: ReferenceOptions, comm) -> Discretisation:
    from muscle_fenics.discretise.reference import ConformingGrid

    kind = options.mesh
    if kind == ReferenceMesh.AUTO:
        kind = ReferenceMesh.OGRID if muscle.revolution else ReferenceMesh.TETRAHEDRA
    if kind == ReferenceMesh.OGRID:
        if not muscle.revolution:
            raise DiscretisationError("reference.mesh", kind.value,
                                      "the O-grid meshes the generated typical muscle only "
                                      "(geometry.kind = 'muscle'); use 'tetrahedra'")
        lo, hi = muscle.surface.bounds
        grid = ConformingGrid.ogrid(comm, muscle.morph, lo[0], hi[0], options.cell_size,
                                    muscle.is_tendon)
        # Ψ_vol at 2×2×2 points, tissue exact per hex (the junctions are node planes)
        quadrature = MaterialQuadrature(grid.mesh, grid.degree, grid.phi, 2, grid.phi_cell)
    else:
        grid = ConformingGrid.tetrahedra(comm, muscle.surface, options.cell_size,
                                         muscle.is_tendon)
        quadrature = MaterialQuadrature(grid.mesh, grid.degree, grid.phi, 1, grid.phi_cell)
    V = dolfinx.fem.VectorFunctionSpace(grid.mesh, ("Lagrange", options.degree))
    summary = MeshSummary(grid.n_cells, (options.cell_size,) * 3, grid.volume)
    # the mesh's chords cut inside the surface: points up to half a cell outside are embedded
    return Discretisation(ModelKind.REFERENCE, comm, grid.mesh, V, quadrature, grid, summary,
                          EndHolding.NODES, options.cell_size, 0.5 * options.cell_size, True)

