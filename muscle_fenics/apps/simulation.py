"""From a plan to a run: discretisation → models → stepper → outputs.

:func:`build` translates a scene once (muscle_fenics/config/describe.py) and :func:`assemble` puts
together exactly the models the plan names on the discretisation the factory builds
(muscle_fenics/discretise/discretisation.py): the matrix always; fibers (embedded polylines, or a
continuum stress on the reference), tendon springs (embedded lines, or the template's springs as
a continuum on the reference), the aponeurosis, anchors for supports the
mesh does not conform to, point and area loads and inertia when asked for. It returns a
:class:`Simulation`; :meth:`Simulation.run` steps it and writes forces.csv, summary.json,
fields.xdmf and, with fibers or membranes, fibers.xdmf / membrane.xdmf into the output folder.
The wire model has no mesh and runs through :func:`muscle_fenics.apps.wire.run_wire`.
"""

from __future__ import annotations

import logging
import os
import time
from dataclasses import dataclass, field
from pathlib import Path

import dolfinx
import numpy as np
import ufl
from mpi4py import MPI

from muscle_fenics.config.describe import Plan
from muscle_fenics.config.describe import plan as describe_plan
from muscle_fenics.config.scene import Scene, SceneError
from muscle_fenics.core import petsc as mp
from muscle_fenics.core.files import OutputError, collectively
from muscle_fenics.core.options import (
    HexElement,
    ModelKind,
    PressureUpdate,
    ReferenceSprings,
    Scheme,
)
from muscle_fenics.discretise.discretisation import Discretisation, DiscretisationError, discretise
from muscle_fenics.embedded import ghost
from muscle_fenics.embedded.aponeurosis import Membrane, SheetEmbeddingError
from muscle_fenics.embedded.embedding import EmbeddingError
from muscle_fenics.embedded.fibers import Fibers, TendonSprings
from muscle_fenics.forms.active_fiber import active_virtual_work
from muscle_fenics.forms.tendon_springs import spring_energy
from muscle_fenics.laws.ellipticity import ellipticity_loss
from muscle_fenics.laws.materials import MatrixLaw
from muscle_fenics.model.muscle import FiberModel, Muscle, SpringModel
from muscle_fenics.physics.boundary import Boundary, LoadRegionError, PointLoadError
from muscle_fenics.physics.loads import Loads
from muscle_fenics.physics.matrix import TISSUES, Matrix
from muscle_fenics.run import checkpoint
from muscle_fenics.run.driver import Interrupts, drive
from muscle_fenics.run.observers import (
    Checkpoints,
    ForcesLog,
    LiveFeed,
    LoadLog,
    Pacing,
    ProgressBar,
    SeriesOutput,
)
from muscle_fenics.run.output import (
    LOAD_COLUMNS,
    EmbeddedWriter,
    FieldsWriter,
    ForcesWriter,
    RowsWriter,
    reserve_summary,
    write_summary,
)
from muscle_fenics.run.summary import FiberSummary, GridSetup, RunSummary, SolverStats
from muscle_fenics.run.timegrid import time_grid
from muscle_fenics.solve.problem import MassLumping, Physics
from muscle_fenics.stepping.stepper import Stepper


@dataclass
class Simulation:
    plan: Plan
    disc: Discretisation
    u: dolfinx.fem.Function
    boundary: Boundary
    stepper: Stepper
    models: list[str]
    setup_s: float
    loads: Loads
    fibers: Fibers | None = None
    membrane: Membrane | None = None
    warnings: list[str] = field(default_factory=list)

    @property
    def muscle(self) -> Muscle:
        return self.plan.muscle

    @property
    def comm(self):
        return self.disc.comm

    @property
    def n_dofs(self) -> int:
        return self.disc.n_dofs

    def tendon_forces(self) -> dict[str, float]:
        """Tendon forces of the last accepted step (N, positive in tension)."""
        f = self.stepper.accepted_internal_force
        return self.boundary.end_forces(self.stepper.internal_force() if f is None else f,
                                        self.u.x.array)

    def run(self, out: Path, progress: bool = True, feed=None, realtime: bool = False,
            resume: bool = False) -> dict:
        """Step from 0 to t_end, writing outputs as it goes; returns the summary. ``feed``:
        t -> activation consumed before each step (muscle_fenics/signals/live.py); ``realtime``:
        steps paced to the wall clock, lags reported. ``resume``: continue the run in ``out``
        from its last checkpoint (muscle_fenics/run/checkpoint.py); otherwise this run's own
        output files are removed from ``out`` first (the command line refuses a folder
        holding another run unless told to overwrite it). From before the first output is
        touched, SIGINT and SIGTERM end the run at a step boundary (the first one at the
        latest) with every output complete and the summary saying so."""
        stop = Interrupts()
        try:
            return self._run(Path(out), progress, feed, realtime, resume, stop)
        finally:
            stop.restore()  # a signal from here on no longer lands inside the outputs

    def _run(self, out: Path, progress: bool, feed, realtime: bool, resume: bool,
             stop: Interrupts) -> dict:
        comm, p = self.comm, self.plan
        times = time_grid(p.t_end, p.dt)
        n_target = len(times) - 1
        at = None
        if resume:
            if feed is not None or realtime:
                raise checkpoint.CheckpointError("--resume: a live feed (--realtime, --stream) "
                                                 "cannot be resumed")
            rows = [out / "forces.csv"] + ([out / "loads.csv"] if self.boundary.has_load_curve
                                           else [])
            at, arrays = checkpoint.load(out, comm, p.digest, times, rows)
            self.stepper.restore(arrays)
        else:
            if comm.rank == 0:
                out.mkdir(parents=True, exist_ok=True)
                clear_outputs(out)
            comm.barrier()
        collectively(comm, lambda: reserve_summary(out / "summary.json", comm, p.source),
                     out / "summary.json")
        observers, log, pacer = self._observers(out, times, at, feed, realtime,
                                                progress and comm.rank == 0 and not realtime)
        mp.start_event_log()
        events_before = mp.event_times(comm)
        t_start = time.perf_counter()
        outcome = drive(self.stepper, times, at.steps if at else 0, observers, stop, comm,
                        resumed=at is not None)
        wall = time.perf_counter() - t_start
        done = log.rows - (at.rows if at else 0)
        message = outcome.message or "completed"
        if outcome.status == "interrupted":
            message = (f"interrupted by {outcome.signal} at t = {float(times[outcome.k]):.6g} s "
                       f"after {log.rows} steps; every output is complete to there and "
                       + ("the run, driven live, cannot be resumed (its causal chain's "
                          "activation came with the clock)" if feed is not None or realtime
                          else "the run can be continued with --resume"))
        events = mp.event_times(comm)
        st = self.stepper
        n_segments = len(self.fibers.fibers.segments) if self.fibers else 0
        stats = SolverStats(
            petsc_events_s={k: v - events_before[k] for k, v in events.items()},
            preconditioner_rebuilds=st.solver.total_rebuilds,
            capped_linear_solves=st.total_capped, factorisation_reused=st.solver.reuse,
            newton_fallbacks=st.total_fallbacks, quasistatic_substeps=st.total_substeps,
            cost_ms_per_step=st.cost_per_step(done))
        summary = RunSummary(
            scene=p.source, model=p.model.value, models=self.models,
            n_cells=self.disc.summary.n_cells, n_dofs=self.n_dofs, dt_s=p.t_end / n_target,
            requested_dt_s=p.dt, activation=self.muscle.activation.describe(),
            status=outcome.status, message=message, n_steps=log.rows,
            t_reached_s=float(times[min(outcome.k, n_target)]), wall_s=wall,
            steps_per_s=done / wall if wall > 0 else 0.0,
            newton_iterations=st.total_newton, ksp_iterations=st.total_ksp,
            final_tendon_force_N=log.final, peak_tendon_force_N=log.peak,
            parts=(self.grid_setup(), FiberSummary.of(self.muscle.fibers, n_segments), stats),
            pacing=None if pacer is None else pacer.report(
                float(times[min(log.rows, n_target)]), p.dt,
                log.rows / wall if wall > 0 else 0.0),
            resumed_at_s=at.t if at else None).to_dict()
        try:
            collectively(comm, lambda: write_summary(out / "summary.json", summary, comm),
                         out / "summary.json")
        except OutputError as exc:  # the run's status, said where it still can be
            summary["status"] = "failed"
            summary["message"] = f"{summary['message']}; the summary cannot be written: {exc}"
        if outcome.error is not None and os.environ.get("MUSCLE_FENICS_DEBUG"):
            raise outcome.error
        return summary

    def _observers(self, out: Path, times, at, feed, realtime: bool, bar: bool):
        """The run's observers in the order they act, its ForcesLog and its Pacer (None)."""
        comm, p = self.comm, self.plan
        until = None if at is None else at.t
        log = ForcesLog(ForcesWriter(out / "forces.csv", comm, None if at is None else at.rows),
                        self.boundary.end_forces, self.loads.activation_at,
                        *((at.rows, at.peak_N, at.final_N) if at else ()))
        embedded = []
        if self.fibers:
            embedded.append(EmbeddedWriter(out / "fibers.xdmf", self.fibers.lines, "line",
                                           "tension_N", "fiber_tension_N", comm, until))
        if self.membrane:
            embedded.append(EmbeddedWriter(out / "membrane.xdmf", self.membrane.elements,
                                           "triangle", "strain_energy_J", "membrane_energy_J",
                                           comm, until))
        series = SeriesOutput(FieldsWriter(out / "fields.xdmf", self.disc.cells, self.u, until),
                              embedded, self.u, p.fields_every, len(times) - 1,
                              lambda: self.stepper.accepted_evaluations)
        observers = []
        pacer = None
        if realtime:
            from muscle_fenics.signals.live import Pacer

            self.stepper.warm_up()  # the compiled kernels load before the clock starts
            pacer = Pacer()
            observers.append(Pacing(pacer))
        if feed is not None:
            observers.append(LiveFeed(feed, self.loads, comm, self.warnings))
        observers += [log, series]
        if self.boundary.has_load_curve:
            observers.append(LoadLog(RowsWriter(out / "loads.csv", LOAD_COLUMNS, comm,
                                                None if at is None else at.rows),
                                     self.boundary))
        if bar:
            observers.append(ProgressBar(len(times) - 1 - (at.steps if at else 0)))
        observers.append(Checkpoints(out, comm, self.stepper, times, p.checkpoint_every, log,
                                     comm.size, p.digest, feed is not None or realtime))
        return observers, log, pacer

    def grid_setup(self) -> GridSetup:
        """The summary's set-up part (ranks, scheme, element, grid, volumes)."""
        p, s = self.plan, self.disc.summary
        return GridSetup(
            n_ranks=self.comm.size, scheme=p.solver.scheme.value, t_end_s=p.t_end,
            preconditioner=self.stepper.options.pc_type,
            displacement_degree=self.disc.V.ufl_element().degree(),
            displacement_element=(HexElement.SERENDIPITY if self.disc.V.ufl_element().family()
                                  == "S" else HexElement.LAGRANGE).value,
            volumetric=p.grid.volumetric.value,
            grid_spacing_m=[float(h) for h in s.spacing],
            surface_volume_m3=self.muscle.surface.volume,
            material_volume_m3=s.material_volume, setup_s=self.setup_s,
            warnings=self.warnings)


def build(scene: Scene, comm=None, plan: Plan | None = None) -> Simulation:
    """The simulation of ``scene`` (its ``plan`` if already translated): translated once, then
    :func:`assemble`; what can only fail once embedded is reported as a :class:`SceneError`
    naming the scene key."""
    p = plan or describe_plan(scene)
    try:
        return assemble(p, comm)
    except SheetEmbeddingError as exc:
        m = scene.membrane
        raise SceneError("membrane.file" if m.file else "membrane.enabled", m.file or True,
                         str(exc)) from None
    except PointLoadError as exc:
        raise SceneError("boundary.loads", "point", str(exc)) from None
    except EmbeddingError as exc:
        raise SceneError("grid.cells", scene.grid.cells, str(exc)) from None
    except DiscretisationError as exc:
        raise SceneError(exc.key, exc.value, exc.reason) from None
    except LoadRegionError as exc:
        load = scene.boundary.loads[exc.index]
        raise SceneError(f"boundary.loads[{exc.index}].region_min", list(load.region_min),
                         str(exc)) from None


def assemble(plan: Plan, comm=None) -> Simulation:
    """Assemble the models the plan names on its discretisation (see the module docstring)."""
    comm = comm or MPI.COMM_WORLD
    t0 = time.perf_counter()
    muscle = plan.muscle
    disc = discretise(muscle, plan.model, plan.grid, plan.reference, comm)
    V = disc.V
    u = dolfinx.fem.Function(V, name="displacement")
    matrix = Matrix(disc.quadrature, muscle.laws)
    held = "tendon" if muscle.tendon_planes is not None else "muscle"
    boundary = Boundary(muscle.supports, V, u, disc.holding, muscle.surface, disc.spacing,
                        3.0 * muscle.laws[held].shear_modulus, disc.embed_tolerance)
    if boundary.has_point_loads and disc.continuum_fibers:
        raise SceneError("boundary.loads", "point", "point loads are not supported by the "
                         "reference model (area loads are)")
    models = ["matrix"]
    warnings: list[str] = list(muscle.activation.warnings) + law_warnings(muscle.laws)
    vector_terms = []
    fibers = None
    loads_now = Loads(muscle.activation, boundary, disc.mesh)
    continuum = []  # terms (u_n, Δt, v) -> form of the reference's continua
    dynamic = plan.solver.scheme != Scheme.QUASISTATIC
    if muscle.fibers is not None:
        fm = muscle.fibers
        if disc.continuum_fibers:
            continuum.append(_continuum_fibers(disc, fm, u, loads_now.a))
        else:
            fibers = Fibers(V, fm.fibers, fm.law, fm.F0, loads_now.activation,
                            fm.rest_stretch,
                            linearize_rates=plan.solver.scheme == Scheme.LINEARIZED,
                            tolerance=disc.embed_tolerance)
            vector_terms.append(fibers)
            warnings.extend(thin_support_warnings(disc, fibers.lines.emb, "fiber points"))
        models.append("fibers")
    if muscle.springs is not None:
        s = muscle.springs
        if disc.continuum_fibers and s.region is not None and \
                plan.reference.springs == ReferenceSprings.CONTINUUM:
            continuum.append(_continuum_springs(disc, s, u))
        else:
            vector_terms.append(TendonSprings(V, s.springs, s.youngs_modulus, s.cross_section,
                                              s.law, disc.embed_tolerance))
        models.append("tendon_springs")
    membrane = None
    if muscle.membrane is not None:
        membrane = Membrane(V, disc.membrane_sheet(muscle.membrane), muscle.membrane.law,
                            disc.embed_tolerance)
        vector_terms.append(membrane)
        models.append("membrane")
    if boundary.anchors is not None:
        vector_terms.extend(boundary.vector_terms())
        models.append("supports")
    gp = plan.grid.ghost_penalty
    if disc.cut_cells and gp > 0:
        vector_terms.append(ghost.on_discretisation(disc, muscle.laws["muscle"].shear_modulus,
                                                    gp, plan.grid.ghost_band,
                                                    plan.grid.ghost_second_derivatives))
        models.append("ghost_penalty")
    loads = []
    if boundary.has_point_loads:
        loads.append(_PointLoads(boundary))
        models.append("point_loads")
    v = ufl.TestFunction(V)
    pressure = plan.solver.pressure
    mixed = pressure == PressureUpdate.MIXED or (pressure == PressureUpdate.AUTO
                                                 and plan.model == ModelKind.REFERENCE)
    linearisation = (dolfinx.fem.Function(V, name="u_l"), dolfinx.fem.Function(V, name="u_p")) \
        if mixed else None

    def internal_force(u_n, dt):
        form = matrix.internal_force(u, v, linearisation)
        for term in continuum:
            form = form + term(u_n, dt, v)
        return form

    physics = Physics(
        u=u, energy=matrix.energy(u), internal_force=internal_force, bcs=boundary.bcs,
        update=loads_now.update,
        mass_density=matrix.mass_density(muscle.density) if dynamic else None,
        mass_degree=disc.quadrature.degree,
        mass_lumping=MassLumping.DIAGONAL if V.ufl_element().degree() > 1
        else MassLumping.ROW_SUM,
        loads=loads, external_energy=boundary.external_energy(), vector_terms=vector_terms,
        forms_name="matrix" if not continuum else "matrix+continua",
        loads_at=loads_now.at, apply_loads=loads_now.apply, rest_loads=np.array(Loads.REST),
        linearisation=linearisation,
    )
    if physics.external_energy is not None:
        models.append("area_loads")
    if physics.mass_density is not None:
        models.append("inertia")
    stepper = Stepper(physics, plan.solver, plan.dt)
    boundary.update(0.0)
    return Simulation(plan, disc, u, boundary, stepper, models, time.perf_counter() - t0,
                      loads_now, fibers, membrane, warnings)


def _continuum_fibers(disc: Discretisation, fm: FiberModel, u, a_t):
    """The fibers as a continuum on the reference: direction and density at the deviatoric
    quadrature points (muscle_fenics/discretise/reference.py), the Hill law in UFL
    (forms/active_fiber.py), fmax = F0 / Nbf; returns (u_n, Δt, v) -> residual form."""
    from muscle_fenics.discretise.reference import averaged_fiber_field

    grid = disc.cells
    a0, density = averaged_fiber_field(fm.field, disc.mesh, grid.points, grid.degree)
    a0_f = grid.quadrature_function(a0, "fiber_direction", True)
    n_f = grid.quadrature_function(density, "fiber_density")
    dx_d, _ = disc.quadrature.measures()
    F = ufl.Identity(3) + ufl.grad(u)
    fmax = fm.F0 / fm.n_fibers

    def term(u_n, dt, v):
        F_n = ufl.Identity(3) + ufl.grad(u_n)
        return active_virtual_work(F, F_n, a0_f, n_f, fm.law, a_t, fmax, dt, v,
                                   fm.rest_stretch) * dx_d

    return term


def _continuum_springs(disc: Discretisation, springs: SpringModel, u):
    """The template's tendon springs as a continuum on the reference: the stiffness density
    n_A E A along x at the deviatoric quadrature points (n_A averaged as the fibers' density
    is), Ψ_s of forms/tendon_springs.py; returns (u_n, Δt, v) -> residual form."""
    from muscle_fenics.discretise.reference import averaged_fiber_field

    grid = disc.cells
    a0, density = averaged_fiber_field(springs.region.field, disc.mesh, grid.points,
                                       grid.degree)
    a0_s = grid.quadrature_function(a0, "spring_direction", True)
    k_s = grid.quadrature_function(density * springs.youngs_modulus * springs.cross_section,
                                   "spring_stiffness")
    dx_d, _ = disc.quadrature.measures()
    energy = spring_energy(ufl.Identity(3) + ufl.grad(u), a0_s, k_s, springs.law) * dx_d

    def term(u_n, dt, v):
        return ufl.derivative(energy, u, v)

    return term


OUTPUT_FILES = ("forces.csv", "forces.sto", "loads.csv", "summary.json", "fields.xdmf",
                "fibers.xdmf", "membrane.xdmf", "fields.bin", "fibers.bin", "membrane.bin")
"""What a run writes (the .bin files: series of earlier versions); removed from the folder
before it starts, with :data:`OUTPUT_FOLDERS`."""
OUTPUT_FOLDERS = ("fields.h5d", "fibers.h5d", "membrane.h5d", checkpoint.FOLDER)
"""The series' HDF5 folders (muscle_fenics/run/series.py) and the checkpoints."""


def run_outputs(out: Path) -> list[str]:
    """The names of a run's outputs present in ``out``."""
    return [n for n in (*OUTPUT_FILES, *OUTPUT_FOLDERS) if (out / n).exists()]


def clear_outputs(out: Path) -> None:
    """Remove a run's own outputs (and only those) from ``out``."""
    import shutil

    for name in OUTPUT_FILES:
        (out / name).unlink(missing_ok=True)
        (out / (name + ".tmp")).unlink(missing_ok=True)
    for name in OUTPUT_FOLDERS:
        shutil.rmtree(out / name, ignore_errors=True)


THIN_SUPPORT = 1e-3
"""Cell volume fraction below which embedded points are reported as nearly unsupported."""


def law_warnings(laws: dict[str, MatrixLaw]) -> list[str]:
    """One warning per matrix law (``materials.<tissue>``) that loses strong ellipticity within
    the deformations an active muscle reaches (muscle_fenics/laws/ellipticity.py)."""
    out = []
    for tissue, law in laws.items():
        loss = ellipticity_loss(law)
        if loss is not None:
            out.append(f"materials.{tissue}: the matrix law is not strongly elliptic beyond "
                       f"{loss.describe()} (C01, C02 or C11 < 0): past it the matrix can "
                       f"localise, and a fine grid's solution depends on its cells (the "
                       f"law's Yeoh form C10 + C01, C20 + C02 + C11 is elliptic everywhere)")
    return out


def thin_support_warnings(disc: Discretisation, emb, what: str) -> list[str]:
    """A warning (also logged) when embedded points lie in cells whose material fraction is
    below :data:`THIN_SUPPORT`: their forces then act on nodes that almost no matrix holds (the
    stiffness there scales with the fraction), and quasi-static or Newton solves may stall."""
    cells = disc.cells
    phi = sum(cells.phi_cell[t].x.array for t in TISSUES)
    cell_phi = phi[cells.DG0.dofmap.list.array[emb.cells]]
    comm = disc.comm
    thin = comm.allreduce(int(np.sum(cell_phi < THIN_SUPPORT)))
    if thin == 0:
        return []
    lowest = comm.allreduce(float(cell_phi.min(initial=np.inf)), op=MPI.MIN)
    msg = (f"{thin} {what} lie in hexes whose material fraction is below {THIN_SUPPORT:g} "
           f"(lowest {lowest:.3g}): almost no matrix holds them; refine or shift the grid "
           f"(grid.cells, grid.offset) or move the fibers inward (fibers.margin)")
    logging.getLogger("muscle_fenics").warning(msg)
    return [msg]


class _PointLoads:
    """Point loads as a residual vector term (−s(t) Jᵀ f; no stiffness)."""

    name = "point_loads"

    def __init__(self, boundary: Boundary):
        self.boundary = boundary

    def add_residual(self, b_local: np.ndarray, state) -> None:
        self.boundary.add_point_loads(b_local)
