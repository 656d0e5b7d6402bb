"""From a scene to a run: geometry → grid → models → stepper → outputs.

:func:`build` assembles exactly the models the scene names (the matrix always; fibers, tendon
springs, point and area loads and inertia when the scene asks for them) and returns a
:class:`Simulation`; :meth:`Simulation.run` steps it and writes forces.csv, summary.json,
fields.xdmf and, with fibers, fibers.xdmf into the output folder. The wire model has no grid
and runs through :func:`muscle_fenics.wire.run_wire`.
"""

from __future__ import annotations

import os
import time
from dataclasses import dataclass, field
from pathlib import Path

import dolfinx
import numpy as np
import ufl
from mpi4py import MPI

from muscle_fenics import architecture as arch
from muscle_fenics.activation import Activation, make_activation
from muscle_fenics.boundary import Boundary
from muscle_fenics.embedding import EmbeddingError
from muscle_fenics.fibers import Fibers, TendonSprings
from muscle_fenics.grid import Grid, Raster, rasterise
from muscle_fenics.hill import HillLaw
from muscle_fenics.materials import MatrixLaw
from muscle_fenics.matrix import Matrix
from muscle_fenics.membrane import Membrane, MembraneLaw, TriangleMesh, merge
from muscle_fenics.output import EmbeddedWriter, FieldsWriter, ForcesWriter, write_summary
from muscle_fenics.scene import GeometryKind, ModelKind, Scene, SceneError, Scheme, Tissue
from muscle_fenics.stepper import Physics, SolverOptions, StepFailure, Stepper
from muscle_fenics.surface import Surface, load_surface


def make_surface(scene: Scene) -> Surface:
    """The closed muscle surface the scene describes (m)."""
    g = scene.geometry
    if g.kind == GeometryKind.BOX:
        from muscle_fenics.meshes.box import box_surface

        return Surface(*box_surface(g.size))
    if g.kind == GeometryKind.MUSCLE:
        from muscle_fenics.meshes.cylinder import generalized_cylinder

        return Surface(
            *generalized_cylinder(
                g.length, g.belly_radius, g.tendon_radius, g.tendon_length, g.n_axial, g.n_around
            )
        )
    return load_surface(scene.surface_file, g.scale)


def tissue_classifier(scene: Scene, surface: Surface):
    """points -> True where tendon: the whole box for a tendon box; the first and last
    ``geometry.tendon_length`` along x for muscle and surface geometries."""
    g = scene.geometry
    if g.kind == GeometryKind.BOX:
        tendon = scene.materials.matrix == Tissue.TENDON
        return lambda p: np.full(len(p), tendon)
    lo, hi = surface.bounds
    tl = g.tendon_length
    return lambda p: (p[:, 0] < lo[0] + tl) | (p[:, 0] > hi[0] - tl)


def make_raster(scene: Scene, surface: Surface) -> Raster:
    """The scene's grid; with ``grid.align_tendons`` (muscle and surface geometries with
    tendons) the tendon–belly junctions are node planes of the lattice."""
    planes = None
    g = scene.geometry
    if scene.grid.align_tendons and g.kind != GeometryKind.BOX and g.tendon_length > 0:
        lo, hi = surface.bounds
        planes = (lo[0] + g.tendon_length, hi[0] - g.tendon_length)
    return rasterise(surface, scene.grid.cells, scene.grid.samples,
                     tissue_classifier(scene, surface), planes)


def make_morph(scene: Scene, surface: Surface) -> arch.Morph:
    """The template → belly morph: x between the tendons, cross-sections of radius r(x)."""
    g = scene.geometry
    lo, hi = surface.bounds
    x_a, x_b = lo[0] + g.tendon_length, hi[0] - g.tendon_length
    if g.kind == GeometryKind.MUSCLE:
        from muscle_fenics.meshes.cylinder import radius_profile

        def radius(x):
            return radius_profile(x - lo[0], g.length, g.belly_radius, g.tendon_radius,
                                  g.tendon_length)

        return arch.Morph(x_a, x_b, radius, scene.fibers.margin)
    return arch.Morph(x_a, x_b, _radius_from_surface(surface), scene.fibers.margin)


def _radius_from_surface(surface: Surface, bins: int = 64):
    """r(x): largest distance of the surface's vertices from the x axis, per x bin (a surface
    file's muscle is assumed to lie along x, centred on the axis y = z = 0)."""
    v = surface.vertices
    lo, hi = surface.bounds
    edges = np.linspace(lo[0], hi[0], bins + 1)
    which = np.clip(np.searchsorted(edges, v[:, 0]) - 1, 0, bins - 1)
    r = np.zeros(bins)
    np.maximum.at(r, which, np.hypot(v[:, 1], v[:, 2]))
    centres = 0.5 * (edges[1:] + edges[:-1])
    return lambda x: np.interp(x, centres, r)


@dataclass(frozen=True, slots=True)
class FiberPlan:
    """Fiber count and force from the insertion area and the paper's density."""

    architecture: arch.Architecture
    insertion_area: float
    reference_area: float
    n_fibers: int
    F0: float


def plan_fibers(scene: Scene, morph: arch.Morph) -> FiberPlan:
    """Nbf = round(ρ A) with ρ = 150 fibers / the bipennate insertion area, F0 = Nbf × 1000/150
    N (both overridable), as in the paper."""
    f = scene.fibers
    a = arch.insertion_area(f.architecture, morph)
    a_ref = arch.insertion_area(arch.Architecture.BIPENNATE, morph)
    n = f.n_fibers or max(1, int(round(f.reference_fibers * a / a_ref)))
    F0 = f.max_isometric_force or f.reference_force * n / f.reference_fibers
    return FiberPlan(f.architecture, a, a_ref, n, F0)


def hill_law(scene: Scene) -> HillLaw:
    f = scene.fibers
    return HillLaw(fl_width=f.fl_width, max_contraction_velocity=f.max_contraction_velocity,
                   fv_shape=f.fv_shape, eccentric_max=f.eccentric_max,
                   force_length=f.force_length, force_velocity=f.force_velocity,
                   passive=f.passive)


def make_membrane_sheet(scene: Scene, morph: arch.Morph | None) -> TriangleMesh:
    """The aponeurosis: a triangle-mesh file (meshio, metres) or the architecture's template
    sheets (:func:`muscle_fenics.architecture.aponeurosis_sheets`), merged into one mesh."""
    m = scene.membrane
    if m.file is not None:
        import meshio

        path = scene.resolve(m.file)
        try:
            data = meshio.read(path)
        except Exception as exc:  # meshio raises many types
            raise SceneError("membrane.file", m.file, f"cannot read it ({exc})") from None
        tris = [c.data for c in data.cells if c.type == "triangle"]
        if not tris:
            raise SceneError("membrane.file", m.file, "has no triangles")
        return TriangleMesh(np.asarray(data.points, dtype=np.float64)[:, :3],
                            np.concatenate(tris).astype(np.int64))
    sheets = arch.aponeurosis_sheets(scene.fibers.architecture, morph, *m.resolution)
    return merge([TriangleMesh(p, t) for _, p, t in sheets])


def make_tendon_springs(scene: Scene, surface: Surface,
                        morph: arch.Morph) -> tuple[arch.FiberSet, float]:
    """Straight springs along x through each tendon (seeds spread over its cross-section) and
    the cross-section of one spring."""
    g, ts = scene.geometry, scene.tendon_springs
    lo, hi = surface.bounds
    r_t = float(morph.radius(lo[0] + 0.5 * g.tendon_length))
    seeds = arch.sunflower(ts.n_springs) * r_t * scene.fibers.margin
    lines = []
    for x0, x1 in ((lo[0], lo[0] + g.tendon_length), (hi[0] - g.tendon_length, hi[0])):
        eps = 1e-3 * (x1 - x0)
        xs = np.linspace(x0 + eps, x1 - eps, ts.segments + 1)
        for y, z in seeds:
            lines.append(np.column_stack([xs, np.full_like(xs, y), np.full_like(xs, z)]))
    area = ts.cross_section or np.pi * r_t ** 2 / ts.n_springs
    return arch.polylines(np.array(lines)), area


@dataclass
class Simulation:
    scene: Scene
    surface: Surface
    grid: Grid
    u: dolfinx.fem.Function
    boundary: Boundary
    stepper: Stepper
    models: list[str]
    setup_s: float
    activation: Activation
    fibers: Fibers | None = None
    plan: FiberPlan | None = None
    membrane: Membrane | None = None
    warnings: list[str] = field(default_factory=list)

    @property
    def n_dofs(self) -> int:
        imap = self.u.function_space.dofmap.index_map
        return imap.size_global * 3

    def tendon_forces(self) -> dict[str, float]:
        """Tendon forces of the last accepted step (N, positive in tension)."""
        f = self.stepper.accepted_internal_force
        return self.boundary.end_forces(self.stepper.internal_force() if f is None else f)

    def run(self, out: Path, progress: bool = True) -> dict:
        """Step from 0 to t_end, writing outputs as it goes; returns the summary."""
        comm = self.grid.comm
        out = Path(out)
        if comm.rank == 0:
            out.mkdir(parents=True, exist_ok=True)
        comm.barrier()
        scene, solver = self.scene, self.scene.solver
        n_target = max(1, round(solver.t_end / solver.dt))
        times = np.linspace(0.0, solver.t_end, n_target + 1)
        forces = ForcesWriter(out / "forces.csv", comm)
        fields = FieldsWriter(out / "fields.xdmf", self.grid, self.u)
        embedded_out = []
        if self.fibers:
            fib = self.fibers
            embedded_out.append(EmbeddedWriter(out / "fibers.xdmf", fib.lines, "line",
                                               "tension_N", lambda: fib.last_tension, comm))
        if self.membrane:
            mem = self.membrane
            embedded_out.append(EmbeddedWriter(out / "membrane.xdmf", mem.elements, "triangle",
                                               "strain_energy_J", mem.last_energy, comm))
        summary = self._summary_base()
        peak, final, n_steps, status, message = 0.0, 0.0, 0, "ok", ""
        bar = _progress(n_target, progress and comm.rank == 0)
        t_start = time.perf_counter()
        try:
            fields.write(0.0)
            for w in embedded_out:
                w.write(0.0, self.u.x.array)
            for k in range(n_target):
                reports = self.stepper.advance(float(times[k]), float(times[k + 1]))
                for rep in reports:
                    f = self.boundary.end_forces(rep.internal_force)
                    final = f["insertion"]
                    peak = max(peak, abs(final))
                    forces.row({
                        "time_s": rep.t, "activation": self.activation(rep.t),
                        "tendon_force_N": f["insertion"], "origin_force_N": f["origin"],
                        "newton_iterations": rep.newton_iterations,
                        "ksp_iterations": rep.ksp_iterations, "dt_s": rep.dt,
                    })
                    n_steps += 1
                every = scene.output.fields_every
                if every and ((k + 1) % every == 0 or k + 1 == n_target):
                    fields.write(float(times[k + 1]))
                    for w in embedded_out:
                        w.write(float(times[k + 1]), self.u.x.array)
                if bar:
                    bar.update(1)
        except StepFailure as exc:
            status, message = "failed", str(exc)
        except Exception as exc:  # the run must end with a summary whatever went wrong
            status, message = "failed", f"{type(exc).__name__}: {exc}"
            if os.environ.get("MUSCLE_FENICS_DEBUG"):
                raise
        finally:
            wall = time.perf_counter() - t_start
            if bar:
                bar.close()
            forces.close()
            fields.close()
            for w in embedded_out:
                w.close()
            summary.update(
                n_steps=n_steps, wall_s=wall, steps_per_s=n_steps / wall if wall > 0 else 0.0,
                newton_iterations=self.stepper.total_newton,
                ksp_iterations=self.stepper.total_ksp,
                final_tendon_force_N=final, peak_tendon_force_N=peak,
                cost_ms_per_step=self.stepper.cost_per_step(n_steps),
                status=status, message=message or "completed",
            )
            write_summary(out / "summary.json", summary, comm)
        return summary

    def _summary_base(self) -> dict:
        s, r = self.scene, self.grid.raster
        return {
            "scene": str(s.path) if s.path else None,
            "n_cells": r.n_cells,
            "n_dofs": self.n_dofs,
            "n_ranks": self.grid.comm.size,
            "models": self.models,
            "scheme": s.solver.scheme.value,
            "dt_s": s.solver.dt,
            "t_end_s": s.solver.t_end,
            "preconditioner": self.stepper.options.pc_type,
            "volumetric": s.grid.volumetric.value,
            "grid_spacing_m": [float(h) for h in r.spacing],
            "surface_volume_m3": self.surface.volume,
            "material_volume_m3": r.material_volume,
            "setup_s": self.setup_s,
            "activation": self.activation.describe(),
            "warnings": self.warnings,
            **_fiber_summary(self.plan, self.fibers),
        }


def _fiber_summary(plan: FiberPlan | None, fibers: Fibers | None) -> dict:
    if plan is None:
        return {"n_fibers": 0, "n_segments": 0, "F0_N": 0.0, "insertion_area_m2": 0.0}
    return {"architecture": plan.architecture.value, "n_fibers": plan.n_fibers,
            "n_segments": len(fibers.fibers.segments) if fibers else 0, "F0_N": plan.F0,
            "insertion_area_m2": plan.insertion_area,
            "reference_insertion_area_m2": plan.reference_area}


def _progress(total: int, enabled: bool):
    if not enabled:
        return None
    from tqdm import tqdm

    return tqdm(total=total, unit="step", desc="muscle-fenics", leave=False, mininterval=0.5)


def make_solver_options(scene: Scene) -> SolverOptions:
    solver = scene.solver
    lag = solver.pc_lag or (10 if scene.model.kind == ModelKind.REFERENCE else 1)
    return SolverOptions(
        scheme=solver.scheme, pc=solver.pc, ksp_max_it=solver.ksp_max_it,
        ksp_rtol=solver.ksp_rtol, newton_max_it=solver.newton_max_it,
        newton_rtol=solver.newton_rtol, newton_atol=solver.newton_atol,
        max_cutbacks=solver.max_cutbacks, rayleigh_mass=solver.rayleigh_mass,
        rayleigh_stiffness=solver.rayleigh_stiffness,
        max_residual_growth=solver.max_residual_growth, pc_lag=lag,
    )


def build(scene: Scene, comm=None) -> Simulation:
    """Assemble the models the scene names: on its rasterised grid (``embedded``), or on the
    tetrahedral reference mesh (``reference``, :mod:`muscle_fenics.reference`)."""
    if scene.model.kind == ModelKind.REFERENCE:
        from muscle_fenics.reference import build_reference

        return build_reference(scene, comm)

    comm = comm or MPI.COMM_WORLD
    t0 = time.perf_counter()
    surface = make_surface(scene)
    grid = Grid(comm, make_raster(scene, surface))
    V = dolfinx.fem.VectorFunctionSpace(grid.mesh, ("Lagrange", 1))
    u = dolfinx.fem.Function(V, name="displacement")
    matrix = Matrix(grid, matrix_laws(scene), scene.grid.volumetric)
    boundary = Boundary(scene, V, u)
    energy = matrix.energy(u)
    models = ["matrix"]
    build_warnings: list[str] = []
    activation = make_activation(scene)
    vector_terms = []
    fibers, plan = None, None
    morph = make_morph(scene, surface) if scene.geometry.kind != GeometryKind.BOX else None
    if scene.fibers.architecture is not None:
        plan = plan_fibers(scene, morph)
        fiber_set = arch.make_fibers(plan.architecture, plan.n_fibers,
                                     scene.fibers.segments_per_fiber, morph)
        outside = ~surface.inside(fiber_set.points)
        if np.any(outside):
            p = fiber_set.points[np.flatnonzero(outside)[0]]
            raise SceneError(
                "fibers.margin", scene.fibers.margin,
                f"{int(outside.sum())} of {len(outside)} fiber points lie outside the muscle "
                f"surface, e.g. at ({p[0]:.4g}, {p[1]:.4g}, {p[2]:.4g}) m",
            )
        fibers = Fibers(V, fiber_set, hill_law(scene), plan.F0, activation,
                        scene.fibers.rest_stretch,
                        linearize_rates=scene.solver.scheme == Scheme.LINEARIZED)
        vector_terms.append(fibers)
        models.append("fibers")
        build_warnings.extend(thin_support_warnings(grid, fibers.lines.emb, "fiber points"))
    supports, membrane = embedded_supports(scene, V, surface, morph, models)
    vector_terms += supports
    loads = []
    if boundary.has_point_loads:
        loads.append(_PointLoads(boundary))
        models.append("point_loads")
    solver = scene.solver
    dynamic = solver.scheme != Scheme.QUASISTATIC
    physics = Physics(
        u=u, energy=energy, internal_force=matrix.internal_force(u, ufl.TestFunction(V)),
        bcs=boundary.bcs, update=boundary.update,
        mass_density=matrix.mass_density(scene.materials.density) if dynamic else None,
        loads=loads, external_energy=boundary.external_energy(), vector_terms=vector_terms,
    )
    sim = finish_simulation(scene, surface, grid, u, boundary, physics, models, t0,
                            activation, fibers, plan, membrane)
    sim.warnings.extend(build_warnings)
    return sim


THIN_SUPPORT = 1e-3
"""Cell volume fraction below which embedded points are reported as nearly unsupported."""


def thin_support_warnings(grid: Grid, emb, what: str) -> list[str]:
    """A warning (also logged) when embedded points lie in hexes whose material fraction is
    below :data:`THIN_SUPPORT`: their forces then act on nodes that almost no matrix holds (the
    stiffness there scales with the fraction), and quasi-static or Newton solves may stall."""
    import logging

    phi = sum(grid.phi_cell[t].x.array for t in grid.phi_cell)
    cell_phi = phi[grid.DG0.dofmap.list.array[emb.cells]]
    thin = grid.comm.allreduce(int(np.sum(cell_phi < THIN_SUPPORT)))
    if thin == 0:
        return []
    lowest = grid.comm.allreduce(float(cell_phi.min(initial=np.inf)), op=MPI.MIN)
    msg = (f"{thin} {what} lie in hexes whose material fraction is below {THIN_SUPPORT:g} "
           f"(lowest {lowest:.3g}): almost no matrix holds them; refine or shift the grid "
           f"(grid.cells) or move the fibers inward (fibers.margin)")
    logging.getLogger("muscle_fenics").warning(msg)
    return [msg]


def matrix_laws(scene: Scene) -> dict[str, MatrixLaw]:
    return {"muscle": scene.materials.muscle.law(), "tendon": scene.materials.tendon.law()}


def embedded_supports(scene: Scene, V, surface: Surface, morph, models: list[str],
                      tolerance: float = 0.0) -> tuple[list, Membrane | None]:
    """The tendon springs and the aponeurosis the scene names, embedded in V (the coarse
    grid or the reference's tetrahedra; ``tolerance``: see :class:`Embedding`); appends their
    names to ``models``."""
    terms, membrane = [], None
    if scene.tendon_springs.enabled:
        springs, area = make_tendon_springs(scene, surface, morph)
        terms.append(TendonSprings(V, springs, scene.tendon_springs.youngs_modulus, area,
                                   tolerance))
        models.append("tendon_springs")
    if scene.membrane.enabled:
        m = scene.membrane
        law = MembraneLaw(m.youngs_modulus, m.poisson_ratio, m.thickness)
        try:
            membrane = Membrane(V, make_membrane_sheet(scene, morph), law, tolerance)
        except EmbeddingError as exc:
            raise SceneError("membrane.file" if m.file else "membrane.enabled",
                             m.file or True, str(exc)) from None
        except ValueError as exc:  # degenerate triangles
            raise SceneError("membrane.file" if m.file else "membrane.resolution",
                             m.file or list(m.resolution), str(exc)) from None
        terms.append(membrane)
        models.append("membrane")
    return terms, membrane


def finish_simulation(scene, surface, grid, u, boundary, physics, models, t0, activation,
                      fibers, plan, membrane) -> Simulation:
    """The stepper and the Simulation of assembled physics (embedded or reference)."""
    if physics.external_energy is not None:
        models.append("area_loads")
    if physics.mass_density is not None:
        models.append("inertia")
    stepper = Stepper(physics, make_solver_options(scene), scene.solver.dt)
    boundary.update(0.0)
    return Simulation(scene, surface, grid, u, boundary, stepper, models,
                      time.perf_counter() - t0, activation, fibers, plan, membrane)


class _PointLoads:
    """Point loads as a residual vector term (−s(t) Jᵀ f; no stiffness)."""

    name = "point_loads"

    def __init__(self, boundary: Boundary):
        self.boundary = boundary

    def add_residual(self, b_local: np.ndarray, state) -> None:
        self.boundary.add_point_loads(b_local)
