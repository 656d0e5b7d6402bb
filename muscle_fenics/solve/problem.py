"""The residual problem of one step: F(u) = 0 and its Jacobian, assembled; nothing of muscles.

The physics provides, in terms of the displacement u (a dolfinx Function):

- Π_int(u): the internal (stored) energy and Π_ext(u) the potential of UFL loads (dead
  tractions), as UFL forms;
- ρ(X): the mass density of the grid (None: no inertia is possible);
- vector terms (:class:`ResidualTerm`, and :class:`TangentTerm` where they have a tangent):
  further internal-force contributions r(u) assembled outside UFL (embedded fibers, springs,
  membranes, anchors, the ghost penalty);
- loads: residual terms that add external point loads (as −Jᵀf);
- Dirichlet conditions and an ``update(t)`` that sets time-dependent data.

The semi-discrete residual is  M ü + C u̇ + f(u) = 0,  f = ∂Π/∂u + vector terms, with Rayleigh
damping C = α M + β K(u). M is the row-sum lumped mass, m_i = ∫ ρ N_i dx per node and
component: the consistent mass ∫ ρ N_i N_j with ρ ∝ the Gauss-point volume fractions is
singular when a hex has few occupied Gauss points (measured: zero eigenvalues on the 20-hex
muscle grid), the lumped one never is (every kept hex has material, and N_i > 0 at its Gauss
points). The step's discrete residual, with u_n, v_n and Δt of the scheme
(muscle_fenics/stepping/stepper.py):

- quasi-static: f(u_{n+1}) = 0 (no mass is assembled);
- backward Euler: u̇ = (u_{n+1} − u_n)/Δt, ü = (u̇ − v_n)/Δt, i.e.
      M (u_{n+1} − u_n − Δt v_n)/Δt² + α M u̇ + β K(u_{n+1}) u̇ + f(u_{n+1}) = 0.
  The lumped terms enter the residual and the Jacobian's diagonal directly; the rest comes
  from ``ufl.derivative``.

The Jacobian's pattern is the FEM one extended once by the tangent terms' node pairs; rows
and columns of Dirichlet dofs hold the identity. :class:`Problem` also keeps the per-model
clocks (:attr:`Problem.cost`) and the state's version that the embedded terms cache by.
"""

from __future__ import annotations

import enum
import time
import typing
from dataclasses import dataclass, field

import dolfinx
import dolfinx.fem.petsc
import dolfinx.la
import numpy as np
import ufl
import ufl.algorithms

from muscle_fenics.core import petsc as mp
from muscle_fenics.core.options import Scheme, SolverOptions
from muscle_fenics.core.state import StepState


class ResidualTerm(typing.Protocol):
    """A residual contribution assembled outside UFL (point loads, embedded models):
    ``add_residual`` adds into the local (owned + ghost) residual array. ``name`` is the
    model it belongs to (the key of :attr:`Problem.cost`)."""

    name: str

    def add_residual(self, b_local: np.ndarray, state: StepState) -> None: ...


@typing.runtime_checkable
class TangentTerm(typing.Protocol):
    """A residual term with a tangent: the global node pairs its Jacobian blocks touch (to
    extend the sparsity pattern once), the Dirichlet mask of its rows and columns,
    ``add_jacobian`` (global indices, ADD; the problem assembles A afterwards) and
    ``bind_matrix`` (A assembled with its final pattern: the term may write its blocks in place
    from then on, :class:`muscle_fenics.core.petsc.BlockPattern`)."""

    name: str

    def add_residual(self, b_local: np.ndarray, state: StepState) -> None: ...

    def node_pairs(self) -> tuple[np.ndarray, np.ndarray]: ...

    def set_dirichlet_mask(self, constrained: typing.Callable[[np.ndarray], np.ndarray]
                           ) -> None: ...

    def add_jacobian(self, A, state: StepState) -> None: ...

    def bind_matrix(self, A) -> None: ...


@typing.runtime_checkable
class ReportingTerm(typing.Protocol):
    """A term that reports per-element values of a state (tensions, energies) for the
    step's report; evaluated at the accepted state, where its evaluation is cached."""

    def evaluations(self, state: StepState) -> dict[str, np.ndarray]: ...


class MassLumping(str, enum.Enum):
    """``row_sum``: m_i = ∫ ρ N_i (positive for Q1); ``diagonal`` (HRZ): the consistent mass
    diagonal scaled to the total mass (positive for P2, whose row sums are not)."""

    ROW_SUM = "row_sum"
    DIAGONAL = "diagonal"


@dataclass
class Physics:
    u: dolfinx.fem.Function
    energy: ufl.Form
    bcs: list
    update: typing.Callable[[float], None]
    mass_density: typing.Any = None
    vector_terms: list = field(default_factory=list)
    loads: list = field(default_factory=list)
    external_energy: typing.Any = None
    internal_force: typing.Any = None
    """The internal-force residual as a UFL form in the test function of u's space, or a
    callable (u_n, Δt) -> form for rate-dependent UFL terms (Δt is None when quasi-static);
    None: ``ufl.derivative`` of ``energy``."""
    mass_lumping: MassLumping = MassLumping.ROW_SUM
    mass_degree: int = 2
    """Quadrature degree of the mass density (that of its Quadrature coefficients)."""
    forms_name: str = "matrix"
    """What the UFL forms model, for the per-model cost (the reference: matrix + fibers)."""
    loads_at: typing.Callable[[float], np.ndarray] | None = None
    """The load vector at time t (activation, load scale, ...), for quasi-static
    continuation; with ``apply_loads`` (which sets it) and ``rest_loads`` (that of the
    rest state u = 0). None: ``update(t)`` only, no continuation."""
    apply_loads: typing.Callable[[np.ndarray], None] | None = None
    rest_loads: np.ndarray | None = None
    linearisation: tuple[dolfinx.fem.Function, dolfinx.fem.Function] | None = None
    """(u_l, u_p) of a residual in the mixed form (forms/mooney_rivlin.py): the point its
    pressure is linearised about and the previous one, whose pressure it carries. The problem
    keeps both equal to u (the residual is then that of Π), except while a Newton solve holds
    them at its iterates (:attr:`Problem.hold_linearisation`). None: no mixed form."""


def owned_bc_dofs(bcs) -> np.ndarray:
    """Local (unrolled) indices of the owned Dirichlet dofs."""
    owned = [np.zeros(0, dtype=np.int32)]
    for bc in bcs:
        dofs, first_ghost = bc.dof_indices()
        owned.append(dofs[:first_ghost])
    return np.concatenate(owned)


def constrained_nodes(V, bcs):
    """fn(global nodes (n,)) -> (n, 3) bool: which components are Dirichlet dofs."""
    owned = owned_bc_dofs(bcs)
    local = V.dofmap.index_map.local_to_global(owned // 3) * 3 + owned % 3
    keys = np.unique(np.concatenate(V.mesh.comm.allgather(local)))

    def constrained(nodes):
        k = nodes[:, None] * 3 + np.arange(3)[None, :]
        return np.isin(k, keys)

    return constrained


class Problem:
    """F(x) and J(x) of one step of the physics under a scheme (quasi-static or backward
    Euler with u_n, v_n, Δt), assembled into PETSc objects; see the module docstring."""

    def __init__(self, physics: Physics, options: SolverOptions, dt: float):
        self.physics = physics
        self.scheme = options.scheme
        self.rayleigh_mass = options.rayleigh_mass
        u = physics.u
        V = u.function_space
        self.V = V
        mesh = V.mesh
        self.comm = mesh.comm
        v = ufl.TestFunction(V)
        du = ufl.TrialFunction(V)
        self.u_n = dolfinx.fem.Function(V, name="u_n")
        self.v_n = dolfinx.fem.Function(V, name="v_n")
        self.dt = dolfinx.fem.Constant(mesh, float(dt))
        self.dynamic = dynamic = options.scheme != Scheme.QUASISTATIC
        f_int = physics.internal_force
        if f_int is not None and not isinstance(f_int, ufl.Form):  # (u_n, Δt) -> form
            f_int = f_int(self.u_n, self.dt if dynamic else None)
        if f_int is None:
            f_int = ufl.derivative(physics.energy, u, v)
        else:
            f_int = ufl.replace(f_int, {f_int.arguments()[0]: v})
        residual = f_int
        if physics.external_energy is not None:
            residual = residual - ufl.derivative(physics.external_energy, u, v)
        if dynamic:
            if physics.mass_density is None:
                raise ValueError("a dynamic scheme needs a mass density")
            self.mass = self._lumped_mass(physics, V, v)
            rate = (u - self.u_n) / self.dt
            if options.rayleigh_stiffness > 0:
                # β K(u) u̇: the directional derivative of f_int along a placeholder, then the
                # placeholder replaced by the rate (UFL differentiates only along coefficients)
                w = dolfinx.fem.Function(V)
                damping = ufl.algorithms.expand_derivatives(ufl.derivative(f_int, u, w))
                residual += options.rayleigh_stiffness * ufl.replace(damping, {w: rate})
        else:
            self.mass = None
        self._bc_mask = np.ones(V.dofmap.index_map.size_local * V.dofmap.index_map_bs)
        self._bc_mask[owned_bc_dofs(physics.bcs)] = 0.0
        jacobian = ufl.derivative(residual, u, du)
        self.R = mp.SplitForm(residual)
        self.Jf = mp.SplitForm(jacobian)
        self.f_int_form = mp.SplitForm(f_int)
        self.tangent_terms = [t for t in physics.vector_terms if isinstance(t, TangentTerm)]
        if self.tangent_terms:
            constrained = constrained_nodes(V, physics.bcs)
            for term in self.tangent_terms:
                term.set_dirichlet_mask(constrained)
        self.n_dofs = V.dofmap.index_map.size_global * V.dofmap.index_map_bs
        self.b = self.R.create_vector()
        self._bc_check = u.vector.copy()
        self.f_int = self.f_int_form.create_vector()
        self._diagonal_vec = None
        self.t_new = 0.0
        self.version = 0
        """Bumped whenever u, u_n, v_n, Δt, t or the physics' data change: the embedded
        terms reuse their evaluation while it holds (:class:`StepState`)."""
        self.linearisation = physics.linearisation
        self.hold_linearisation = False
        """Inside a Newton solve in the mixed form: the residual at trial points keeps the
        pressure linearised at the iterate (:meth:`linearise_at` moves it)."""
        self.iterated = False
        """A linearized step is being solved by Newton (its fallback): terms use exact laws."""
        self.residual_norms: list[float] = []
        self.cost: dict[str, float] = {}
        """Wall time (s) spent per model since construction: ``matrix`` (the UFL forms:
        matrix energy, loads, damping, BC lifting), each vector term by its ``name``,
        ``inertia`` (the lumped mass terms) and ``solver`` (SNES and the linear solves)."""

    def clock(self, name: str, t0: float) -> float:
        """Charge the time since ``t0`` to ``name``; returns now."""
        now = time.perf_counter()
        self.cost[name] = self.cost.get(name, 0.0) + now - t0
        return now

    def _lumped_mass(self, physics, V, v):
        """The lumped mass vector (owned + ghosts current), see ``Physics.mass_lumping``."""
        mesh = V.mesh
        dx = ufl.Measure("dx", domain=mesh, metadata={"quadrature_degree": physics.mass_degree})
        if physics.mass_lumping == MassLumping.ROW_SUM:
            form = mp.SplitForm(physics.mass_density * ufl.dot(ufl.as_vector((1, 1, 1)), v) * dx)
            mass = form.create_vector()
            form.assemble_vector(mass)
            mass.ghostUpdate(addv=mp.ADD, mode=mp.REVERSE)
        else:
            # the rule of the density's Quadrature coefficients: the diagonal ∫ ρ N_i² is
            # positive wherever material is
            M = dolfinx.fem.petsc.assemble_matrix(dolfinx.fem.form(
                physics.mass_density * ufl.inner(ufl.TrialFunction(V), v) * dx,
                jit_params=mp.JIT_PARAMS))
            M.assemble()
            mass = dolfinx.la.create_petsc_vector(V.dofmap.index_map, V.dofmap.index_map_bs)
            M.getDiagonal(mass)
            M.destroy()
            total = self.comm.allreduce(dolfinx.fem.assemble_scalar(
                dolfinx.fem.form(physics.mass_density * dx, jit_params=mp.JIT_PARAMS)))
            mass.scale(3.0 * total / mass.sum())
        mass.ghostUpdate(addv=mp.INSERT, mode=mp.FORWARD)
        return mass

    def create_matrix(self, mat_type: str = mp.MATRIX_TYPE):
        """The Jacobian matrix: the FEM pattern extended by the tangent terms' node pairs."""
        if not self.tangent_terms:
            return self.Jf.create_matrix(mat_type)
        imap = self.V.dofmap.index_map
        rows, cols = [], []
        for term in self.tangent_terms:
            r, c = term.node_pairs()
            rows.append(r)
            cols.append(c)
        return mp.create_extended_matrix(self.Jf.parts[0], imap, np.concatenate(rows),
                                         np.concatenate(cols), mat_type)

    def step_state(self) -> StepState:
        dynamic = self.dynamic
        return StepState(self.physics.u.x.array, self.u_n.x.array,
                         float(self.dt.value) if dynamic else None, self.t_new, self.version,
                         self.v_n.x.array if dynamic else None,
                         self.iterated or self.scheme != Scheme.LINEARIZED)

    def set_step(self, t: float, h: float, loads=None) -> None:
        """Δt = h, the step's time t and the physics' data at t (or the given load vector)."""
        self.dt.value = h
        self.t_new = t
        self.version += 1
        if loads is None:
            self.physics.update(t)
        else:
            self.physics.apply_loads(loads)

    def set_state(self, x) -> None:
        """u := x (ghosts updated), unless it is there already (SNES evaluates J at the x of
        the last F)."""
        u = self.physics.u
        n = len(x.array)
        if np.array_equal(u.x.array[:n], x.array):
            return
        x.ghostUpdate(addv=mp.INSERT, mode=mp.FORWARD)
        x.copy(u.vector)
        u.x.scatter_forward()
        self.version += 1

    def linearise_at(self, x) -> None:
        """The mixed form linearised at x: u_p := u_l (held) or x, then u_l := x."""
        if self.linearisation is None:
            return
        x.ghostUpdate(addv=mp.INSERT, mode=mp.FORWARD)
        u_l, u_p = self.linearisation
        (u_l.vector if self.hold_linearisation else x).copy(u_p.vector)
        x.copy(u_l.vector)
        u_l.x.scatter_forward()
        u_p.x.scatter_forward()

    def _sync_linearisation(self) -> None:
        """u_l = u_p := u unless a Newton solve holds them: the residual is then that of Π."""
        if self.linearisation is None or self.hold_linearisation:
            return
        n = len(self.physics.u.vector.array)
        if not np.array_equal(self.linearisation[0].x.array[:n], self.physics.u.x.array[:n]):
            self.linearise_at(self.physics.u.vector)

    def residual(self, x, b) -> None:
        """b := F(x) (Dirichlet rows: x − g)."""
        t = time.perf_counter()
        self.set_state(x)
        self._sync_linearisation()
        with b.localForm() as bl:
            bl.set(0.0)
        self.R.assemble_vector(b)
        name = self.physics.forms_name
        t = self.clock(name, t)
        terms = self.physics.vector_terms + self.physics.loads
        if terms:
            state = self.step_state()
            with b.localForm() as bl:
                for term in terms:
                    term.add_residual(bl.array, state)
                    t = self.clock(term.name, t)
        if self._bcs_violated(x):
            self.Jf.apply_lifting(b, self.physics.bcs, x, -1.0)
        b.ghostUpdate(addv=mp.ADD, mode=mp.REVERSE)
        t = self.clock(name, t)
        if self.mass is not None:
            self._add_lumped_inertia(b)
            t = self.clock("inertia", t)
        dolfinx.fem.petsc.set_bc(b, self.physics.bcs, x, -1.0)
        self.residual_norms.append(b.norm())
        self.clock(name, t)

    def _bcs_violated(self, x) -> bool:
        """Whether x differs from the prescribed values on some Dirichlet dof (only then does
        the lifting term −J(g − x) contribute; it costs a matrix assembly)."""
        z = self._bc_check
        with z.localForm() as zl:
            zl.set(0.0)
        dolfinx.fem.petsc.set_bc(z, self.physics.bcs, x, -1.0)
        return self.comm.allreduce(z.norm(mp.NORM_INFINITY) > 0.0, op=mp.LOR)

    def _add_lumped_inertia(self, b) -> None:
        """b += M (u − u_n − h v_n)/h² + α M (u − u_n)/h on the owned entries."""
        h, alpha = float(self.dt.value), self.rayleigh_mass
        n = len(self.mass.array)
        du = self.physics.u.x.array[:n] - self.u_n.x.array[:n]
        accel = (du - h * self.v_n.x.array[:n]) / h**2
        b.array[:] += self.mass.array * (accel + alpha * du / h)

    def _diagonal(self):
        """What the Jacobian's diagonal receives on top of the assembled forms: 1 on the
        constrained rows (their identity) and the lumped M (1/h² + α/h) on the free ones."""
        if self._diagonal_vec is None:
            self._diagonal_vec = dolfinx.fem.petsc.create_vector(self.R.parts[0])
        d = self._diagonal_vec
        d.array[:] = 1.0 - self._bc_mask
        if self.mass is not None:
            h = float(self.dt.value)
            d.array[:] += (1.0 / h**2 + self.rayleigh_mass / h) * self._bc_mask \
                * self.mass.array
        return d

    def jacobian(self, x, A) -> None:
        """A := J(x), assembled."""
        t = time.perf_counter()
        self.set_state(x)
        self._sync_linearisation()
        A.zeroEntries()
        name = self.physics.forms_name
        self.Jf.assemble_matrix(A, self.physics.bcs)
        t = self.clock(name, t)
        if self.tangent_terms:
            state = self.step_state()
            for term in self.tangent_terms:
                term.add_jacobian(A, state)
                t = self.clock(term.name, t)
        A.assemble()
        t = self.clock(name, t)
        A.setDiagonal(self._diagonal(), addv=mp.ADD)
        A.assemble()
        for term in self.tangent_terms:  # A's pattern is final: blocks in place from now on
            term.bind_matrix(A)
        self.clock("inertia" if self.mass is not None else name, t)

    def internal_force(self) -> np.ndarray:
        """f_int(u) = ∂Π_int/∂u + internal vector terms at the current state (no loads, no
        inertia, no BCs), as the local array (owned + ghosts, ghosts current)."""
        t = time.perf_counter()
        self._sync_linearisation()
        f = self.f_int
        with f.localForm() as fl:
            fl.set(0.0)
        self.f_int_form.assemble_vector(f)
        t = self.clock(self.physics.forms_name, t)
        if self.physics.vector_terms:
            state = self.step_state()
            with f.localForm() as fl:
                for term in self.physics.vector_terms:
                    term.add_residual(fl.array, state)
                    t = self.clock(term.name, t)
        f.ghostUpdate(addv=mp.ADD, mode=mp.REVERSE)
        f.ghostUpdate(addv=mp.INSERT, mode=mp.FORWARD)
        with f.localForm() as fl:
            return fl.array.copy()
