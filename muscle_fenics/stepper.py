"""Time stepping: knows residuals in rates, nothing of muscles.

The physics provides, in terms of the displacement u (a dolfinx Function):

- Π_int(u): the internal (stored) energy and Π_ext(u) the potential of UFL loads (dead
  tractions), as UFL forms;
- ρ(X): the mass density of the grid (None: no inertia is possible);
- vector terms: objects that add further internal-force contributions r(u) (later: embedded
  fibers, springs, membranes) into the local residual array;
- loads: objects that add external point loads (as −Jᵀf) into the local residual array;
- Dirichlet conditions and an ``update(t)`` that sets time-dependent data.

The semi-discrete residual is  M ü + C u̇ + f(u) = 0,  f = ∂Π/∂u + vector terms, with Rayleigh
damping C = α M + β K(u). M is the row-sum lumped mass, m_i = ∫ ρ N_i dx per node and
component: the consistent mass ∫ ρ N_i N_j with ρ ∝ the Gauss-point volume fractions is
singular when a hex has few occupied Gauss points (measured: zero eigenvalues on the 20-hex
muscle grid), the lumped one never is (every kept hex has material, and N_i > 0 at its Gauss
points). The stepper discretises the residual:

- ``quasistatic``: f(u_{n+1}) = 0 (no mass is assembled);
- backward Euler (``linearized``, ``newton``): u̇ = (u_{n+1} − u_n)/Δt,
  ü = (u̇ − v_n)/Δt, i.e.
      M (u_{n+1} − u_n − Δt v_n)/Δt² + α M u̇ + β K(u_{n+1}) u̇ + f(u_{n+1}) = 0,
  solved with one Newton iteration (``linearized``, SOFA's implicit Euler) or to convergence
  (``newton``). v_{n+1} = u̇. The lumped terms enter the residual and the Jacobian's diagonal
  directly; the rest comes from ``ufl.derivative``.

Every step's SNES and KSP reasons are checked. A ``linearized`` step is also rejected when it
leaves a residual more than ``max_residual_growth`` (3) times the one it started from (or than
1000 × ``newton_atol``, whichever is larger): the one
Newton step has then left the region where the linearisation holds (with K/μ ≈ 1e4 a sound
step may still raise the residual norm by up to ≈2×, measured on the demo). A failed step is
retried with Δt halved, up to
``max_cutbacks`` times, after which :class:`StepFailure` is raised and the state is that of the
last accepted step.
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

from muscle_fenics import petsc as mp
from muscle_fenics.options import Scheme, SolverOptions
from muscle_fenics.state import StepState

REUSE_ABOVE = 500
"""Global dofs above which (pc_lag = 0, LU) the factorisation is reused across Newton
iterations and steps by the rebuild rule of :meth:`Stepper._rebuild_due`; below, MINRES with
a fresh factorisation per iteration is within 3–10 % as fast and exact in one iteration
(measured on the parallel muscle: 162 / 438 / 816 / 1 635 dofs, 4.25 → 3.82, 6.08 → 5.91,
14.6 → 10.1, 59.1 → 26.4 ms per step; docs/benchmarks.md "Solvers")."""
EASY_ITERATIONS = 5
"""A continuation sub-step converged in at most this many Newton iterations doubles Δλ."""

MIN_FRACTION = 2.0 ** -16
"""The smallest continuation sub-step Δλ (of one quasi-static step's load change)."""

SAFEGUARD_FLOOR = 1e3
"""Residuals below this many times ``newton_atol`` (1 µN by default) are not held against a
linearized step: near an equilibrium the one iteration's remainder may exceed a residual that
was already at round-off level (measured: 0.8 → 3 nN on the parallel muscle at rest)."""


class StepFailure(RuntimeError):
    """A step that did not converge even after the allowed dt cut-backs."""


class VectorTerm(typing.Protocol):
    """A residual contribution assembled outside UFL (point loads, embedded models).

    ``add_residual`` adds into the local (owned + ghost) residual array. Terms with a tangent
    also provide ``node_pairs()`` (global node pairs their Jacobian blocks touch, to extend the
    sparsity pattern once), ``set_dirichlet_mask(fn)`` and ``add_jacobian(A, state)``.
    ``name`` is the model it belongs to (the key of :attr:`Stepper.cost`).
    """

    name: str

    def add_residual(self, b_local: np.ndarray, state: StepState) -> None: ...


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


@dataclass(frozen=True, slots=True, eq=False)
class StepReport:
    t: float
    dt: float
    newton_iterations: int
    ksp_iterations: int
    cutbacks: int
    internal_force: np.ndarray
    """f_int of the accepted state (local array), for reactions."""
    u: np.ndarray
    """The accepted displacement (local array, ghosts current), for reactions."""
    substeps: int = 1
    """Continuation sub-steps of a quasi-static step (1 for the dynamic schemes)."""


class Stepper:
    """Discretises the physics' residual in time and solves each step with SNES + MINRES."""

    def __init__(self, physics: Physics, options: SolverOptions, dt: float):
        self.physics = physics
        self.options = options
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
        dynamic = options.scheme != Scheme.QUASISTATIC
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
        self._bc_mask = self._bc_owned_mask(V, physics.bcs)
        jacobian = ufl.derivative(residual, u, du)
        self.R = mp.SplitForm(residual)
        self.Jf = mp.SplitForm(jacobian)
        self.f_int_form = mp.SplitForm(f_int)
        self.jacobian_terms = [t for t in physics.vector_terms if hasattr(t, "add_jacobian")]
        n_dofs = V.dofmap.index_map.size_global * V.dofmap.index_map_bs
        pc_type = mp.effective_pc(options.pc_type, options.petsc)
        # pc_lag 0 (auto): above REUSE_ABOVE dofs the factorisation is reused across Newton
        # iterations and steps and rebuilt by the measured iteration count (_rebuild_due)
        self.reuse = options.pc_lag == 0 and n_dofs > REUSE_ABOVE and pc_type in ("lu",
                                                                                 "cholesky")
        lag = max(options.pc_lag, 1)
        mat_type = "aij" if pc_type in mp.AMG else mp.MATRIX_TYPE
        self.A = self._create_matrix(mat_type)
        self.P = self._create_matrix(mat_type) if self.reuse else self.A
        self._P_ready = False
        self._force_rebuild = False
        self.total_rebuilds = 0
        self.total_capped = 0
        if pc_type in mp.AMG:
            self.A.setNearNullSpace(mp.rigid_body_nullspace(V))
        if self.jacobian_terms:
            constrained = self._constrained_nodes(V, physics.bcs)
            for term in self.jacobian_terms:
                term.set_dirichlet_mask(constrained)
        self.b = self.R.create_vector()
        self.x = u.vector.copy()
        self._bc_check = u.vector.copy()
        self.f_int = self.f_int_form.create_vector()
        # inexact Newton (a constant forcing term) only for the dynamic schemes' iterations on
        # a kept factorisation: a quasi-static step's first residual is the whole load, so
        # rtol × it is loose and the last iterate must not stop just under it (measured: the
        # P2 reference's uniaxial closed form missed by 5e-8 on 2 ranks, docs/findings.md)
        inexact = self.reuse and dynamic

        def solver(one_iteration: bool):
            snes = mp.make_snes(
                self.comm, one_iteration, options.newton_max_it, options.newton_rtol,
                options.newton_atol, options.pc_type, options.ksp_max_it,
                options.newton_forcing if inexact and not one_iteration else options.ksp_rtol,
                n_dofs, lag, self.reuse, options.petsc)
            snes.setFunction(self._F, self.b)
            snes.setJacobian(self._J, self.A, self.P)
            return snes

        one = options.scheme == Scheme.LINEARIZED
        self.snes = solver(one)
        self.snes_newton = solver(False) if one and options.newton_fallback else None
        self._iterated = False
        self.total_fallbacks = 0
        self.total_substeps = 0
        self._equilibrium_loads = (None if physics.rest_loads is None
                                   else np.asarray(physics.rest_loads, dtype=np.float64))
        self._fraction = 1.0
        self._last_step = None
        self.t_new = 0.0
        self._version = 0
        self.accepted_internal_force = None
        self.total_newton = 0
        self.total_ksp = 0
        self._residual_norms: list[float] = []
        self._diagonal_vec = None
        self.cost: dict[str, float] = {}
        """Wall time (s) spent per model since construction: ``matrix`` (the UFL forms:
        matrix energy, loads, damping, BC lifting), each vector term by its ``name``,
        ``inertia`` (the lumped mass terms) and ``solver`` (SNES and the linear solves)."""

    def _clock(self, name: str, t0: float) -> float:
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
                physics.mass_density * ufl.inner(ufl.TrialFunction(V), v) * dx))
            M.assemble()
            mass = dolfinx.la.create_petsc_vector(V.dofmap.index_map, V.dofmap.index_map_bs)
            M.getDiagonal(mass)
            M.destroy()
            total = self.comm.allreduce(dolfinx.fem.assemble_scalar(
                dolfinx.fem.form(physics.mass_density * dx)))
            mass.scale(3.0 * total / mass.sum())
        mass.ghostUpdate(addv=mp.INSERT, mode=mp.FORWARD)
        return mass

    def _create_matrix(self, mat_type: str = mp.MATRIX_TYPE):
        """The Jacobian matrix: the FEM pattern extended by the embedded terms' node pairs."""
        if not self.jacobian_terms:
            return self.Jf.create_matrix(mat_type)
        imap = self.V.dofmap.index_map
        rows, cols = [], []
        for term in self.jacobian_terms:
            r, c = term.node_pairs()
            rows.append(r)
            cols.append(c)
        return mp.create_extended_matrix(self.Jf.parts[0], imap, np.concatenate(rows),
                                         np.concatenate(cols), mat_type)

    @staticmethod
    def _owned_bc_dofs(bcs) -> np.ndarray:
        """Local (unrolled) indices of the owned Dirichlet dofs."""
        owned = [np.zeros(0, dtype=np.int32)]
        for bc in bcs:
            dofs, first_ghost = bc.dof_indices()
            owned.append(dofs[:first_ghost])
        return np.concatenate(owned)

    @classmethod
    def _constrained_nodes(cls, V, bcs):
        """fn(global nodes (n,)) -> (n, 3) bool: which components are Dirichlet dofs."""
        owned = cls._owned_bc_dofs(bcs)
        local = V.dofmap.index_map.local_to_global(owned // 3) * 3 + owned % 3
        keys = np.unique(np.concatenate(V.mesh.comm.allgather(local)))

        def constrained(nodes):
            k = nodes[:, None] * 3 + np.arange(3)[None, :]
            return np.isin(k, keys)

        return constrained

    def _step_state(self) -> StepState:
        dynamic = self.options.scheme != Scheme.QUASISTATIC
        return StepState(self.physics.u.x.array, self.u_n.x.array,
                         float(self.dt.value) if dynamic else None, self.t_new, self._version,
                         self.v_n.x.array if dynamic else None,
                         self._iterated or self.options.scheme != Scheme.LINEARIZED)

    def warm_up(self) -> None:
        """Evaluate the residual and the Jacobian once at the current state (nothing moves),
        so that the compiled kernels are loaded or compiled before a timed run, then clear
        the clocks."""
        self._F(self.snes, self.x, self.b)
        self._J(self.snes, self.x, self.A, self.A)
        self._residual_norms.clear()
        self.cost.clear()

    def snapshot(self) -> dict[str, np.ndarray]:
        """The state the next step needs, as local arrays (ghosts included; for a checkpoint,
        muscle_fenics/checkpoint.py): u, u_n, v_n, the accepted internal force, the
        continuation's last loads, fraction and secant, the iteration totals."""
        empty = np.zeros(0)
        # the next step rebuilds a reused factorisation, here and in a run resumed from this
        # snapshot (which starts without one): both then solve with the same factors
        self._force_rebuild = True
        last = self._last_step
        loads = self._equilibrium_loads
        f = self.accepted_internal_force
        return {
            "u": self.physics.u.x.array.copy(), "u_n": self.u_n.x.array.copy(),
            "v_n": self.v_n.x.array.copy(),
            "internal_force": empty if f is None else np.asarray(f),
            "equilibrium_loads": empty if loads is None else np.asarray(loads),
            "fraction": np.array([self._fraction]),
            "last_du": empty if last is None else last[0],
            "last_dL": empty if last is None else np.asarray(last[1]),
            "totals": np.array([self.total_newton, self.total_ksp, self.total_fallbacks,
                                self.total_substeps, self._version], dtype=np.int64),
        }

    def restore(self, arrays: dict[str, np.ndarray]) -> None:
        """Back to a :meth:`snapshot` (same partition)."""
        u = self.physics.u
        for name, f in (("u", u), ("u_n", self.u_n), ("v_n", self.v_n)):
            if arrays[name].shape != f.x.array.shape:
                raise ValueError(f"checkpoint array {name} has {arrays[name].shape[0]} "
                                 f"entries, this rank {f.x.array.shape[0]}")
            f.x.array[:] = arrays[name]
        f_int = arrays["internal_force"]
        self.accepted_internal_force = f_int.copy() if f_int.size else None
        loads = arrays["equilibrium_loads"]
        self._equilibrium_loads = loads.copy() if loads.size else None
        self._fraction = float(arrays["fraction"][0])
        du = arrays["last_du"]
        self._last_step = (du.copy(), arrays["last_dL"].copy()) if du.size else None
        (self.total_newton, self.total_ksp, self.total_fallbacks, self.total_substeps,
         version) = (int(v) for v in arrays["totals"])
        self._version = version + 1  # no cache of this process matches
        self.physics.u.vector.copy(self.x)

    def cost_per_step(self, n_steps: int) -> dict[str, float]:
        """:attr:`cost` in ms per step over ``n_steps`` (set-up excluded), the slowest rank's,
        largest first (collective)."""
        n = max(n_steps, 1)
        keys = sorted(set().union(*self.comm.allgather(set(self.cost))))
        worst = {k: self.comm.allreduce(self.cost.get(k, 0.0), op=mp.MAX) for k in keys}
        return {k: 1e3 * v / n for k, v in sorted(worst.items(), key=lambda kv: -kv[1])}

    # -------------------------------------------------------------- PETSc callbacks
    def _set_state(self, x) -> None:
        u = self.physics.u
        n = len(x.array)
        if np.array_equal(u.x.array[:n], x.array):
            return  # already there (SNES evaluates J at the x of the last F)
        x.ghostUpdate(addv=mp.INSERT, mode=mp.FORWARD)
        x.copy(u.vector)
        u.x.scatter_forward()
        self._version += 1

    def _F(self, snes, x, b) -> None:
        t = time.perf_counter()
        self._set_state(x)
        with b.localForm() as bl:
            bl.set(0.0)
        self.R.assemble_vector(b)
        t = self._clock(self.physics.forms_name, t)
        terms = self.physics.vector_terms + self.physics.loads
        if terms:
            state = self._step_state()
            with b.localForm() as bl:
                for term in terms:
                    term.add_residual(bl.array, state)
                    t = self._clock(term.name, t)
        if self._bcs_violated(x):
            self.Jf.apply_lifting(b, self.physics.bcs, x, -1.0)
        b.ghostUpdate(addv=mp.ADD, mode=mp.REVERSE)
        t = self._clock(self.physics.forms_name, t)
        if self.mass is not None:
            self._add_lumped_inertia(b)
            t = self._clock("inertia", t)
        dolfinx.fem.petsc.set_bc(b, self.physics.bcs, x, -1.0)
        self._residual_norms.append(b.norm())
        self._clock(self.physics.forms_name, t)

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
        h, alpha = float(self.dt.value), self.options.rayleigh_mass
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
            d.array[:] += (1.0 / h**2 + self.options.rayleigh_mass / h) * self._bc_mask \
                * self.mass.array
        return d

    @classmethod
    def _bc_owned_mask(cls, V, bcs) -> np.ndarray:
        """1 on the owned free dofs, 0 on the owned Dirichlet ones."""
        mask = np.ones(V.dofmap.index_map.size_local * V.dofmap.index_map_bs)
        mask[cls._owned_bc_dofs(bcs)] = 0.0
        return mask

    def _J(self, snes, x, A, P) -> None:
        self._assemble_jacobian(x, A)
        if P.handle == A.handle or not self._rebuild_due(snes):
            return  # P untouched: PETSc keeps the factorisation of the last rebuild
        t = time.perf_counter()
        if self._P_ready:
            A.copy(P, structure=mp.SAME_NONZERO_PATTERN)
        else:
            self._assemble_jacobian(x, P)  # the same routine: the same pattern
            self._P_ready = True
        self._force_rebuild = False
        self.total_rebuilds += 1
        self._clock("solver", t)

    def _rebuild_due(self, snes) -> bool:
        """Reuse rule: the preconditioner is rebuilt from the current Jacobian at the first
        solve, after a solve that took more than ``rebuild_its`` iterations or failed, and
        when a step asks for it (a capped solve is retried with a fresh factorisation)."""
        ksp = snes.getKSP()
        return (self._force_rebuild or not self._P_ready
                or ksp.getIterationNumber() > self.options.rebuild_its
                or ksp.getConvergedReason() < 0)

    def _assemble_jacobian(self, x, A) -> None:
        t = time.perf_counter()
        self._set_state(x)
        A.zeroEntries()
        self.Jf.assemble_matrix(A, self.physics.bcs)
        t = self._clock(self.physics.forms_name, t)
        if self.jacobian_terms:
            state = self._step_state()
            for term in self.jacobian_terms:
                term.add_jacobian(A, state)
                t = self._clock(term.name, t)
        A.assemble()
        t = self._clock(self.physics.forms_name, t)
        A.setDiagonal(self._diagonal(), addv=mp.ADD)
        A.assemble()
        self._clock("inertia" if self.mass is not None else self.physics.forms_name, t)

    # -------------------------------------------------------------- stepping
    def internal_force(self) -> np.ndarray:
        """f_int(u) = ∂Π_int/∂u + internal vector terms at the current state (no loads, no
        inertia, no BCs), as the local array (owned + ghosts, ghosts current). After each
        accepted step it is kept as ``accepted_internal_force`` (rates of that step)."""
        t = time.perf_counter()
        f = self.f_int
        with f.localForm() as fl:
            fl.set(0.0)
        self.f_int_form.assemble_vector(f)
        t = self._clock(self.physics.forms_name, t)
        if self.physics.vector_terms:
            state = self._step_state()
            with f.localForm() as fl:
                for term in self.physics.vector_terms:
                    term.add_residual(fl.array, state)
                    t = self._clock(term.name, t)
        f.ghostUpdate(addv=mp.ADD, mode=mp.REVERSE)
        f.ghostUpdate(addv=mp.INSERT, mode=mp.FORWARD)
        with f.localForm() as fl:
            return fl.array.copy()

    def _try(self, t: float, h: float) -> tuple[bool, str, int, int]:
        ok, why, its, lin = self._attempt(t, h)
        if ok or self.snes_newton is None:
            return ok, why, its, lin
        # the one iteration was rejected: solve the same step by Newton before cutting Δt
        self._iterated = True
        try:
            ok, why_newton, its_n, lin_n = self._attempt(t, h, self.snes_newton)
        finally:
            self._iterated = False
            self._version += 1
        if ok:
            self.total_fallbacks += 1
            return True, "", its + its_n, lin + lin_n
        return False, f"{why}; Newton fallback: {why_newton}", its + its_n, lin + lin_n

    def _set_step(self, t: float, h: float, loads=None) -> None:
        """Δt = h, the step's time t and the physics' data at t (or the given load vector)."""
        self.dt.value = h
        self.t_new = t
        self._version += 1
        if loads is None:
            self.physics.update(t)
        else:
            self.physics.apply_loads(loads)

    def _predict(self, h: float, linearized: bool) -> None:
        """x := the predictor u_n + h v_n (the secant of the last step; u_n from rest), or u_n
        for the linearized scheme."""
        self._residual_norms.clear()
        self.u_n.vector.copy(self.x)
        if not linearized:
            self.x.axpy(h, self.v_n.vector)

    def first_newton_system(self, t: float, h: float):
        """(A, r): the Jacobian and the right-hand side −F of the first Newton iteration of
        the step to t with Δt = h from the last accepted state (``newton``'s predictor),
        assembled, not solved; for studies of the linear solver
        (benchmarks/saddle_point.py)."""
        self._set_step(t, h)
        self._predict(h, False)
        self._F(self.snes, self.x, self.b)
        self._assemble_jacobian(self.x, self.A)
        r = self.b.copy()
        r.scale(-1.0)
        return self.A, r

    def _attempt(self, t: float, h: float, snes=None, loads=None
                 ) -> tuple[bool, str, int, int]:
        """One solve of the step to t with Δt = h by ``snes`` (default: the scheme's), with
        the physics' data at t (or the given load vector: continuation)."""
        snes = snes or self.snes
        linearized = snes is self.snes and self.options.scheme == Scheme.LINEARIZED
        self._set_step(t, h, loads)
        ksp = snes.getKSP()
        lin_its = 0
        for retry in range(2 if self.reuse else 1):
            self._predict(h, linearized)
            charged = sum(self.cost.values())
            t_solve = time.perf_counter()
            snes.solve(None, self.x)
            inside = sum(self.cost.values()) - charged  # the callbacks' share
            self.cost["solver"] = (self.cost.get("solver", 0.0) + time.perf_counter()
                                   - t_solve - inside)
            lin_its += snes.getLinearSolveIterations()
            if not (linearized and self.reuse and ksp.getConvergedReason() < 0 and not retry):
                break
            self._force_rebuild = True  # a reused factorisation did not do: a fresh one
        reason = snes.getConvergedReason()
        its = snes.getIterationNumber()
        finite = bool(np.isfinite(self.x.norm()))
        if not finite:
            return False, "the solution became NaN/inf", its, lin_its
        if linearized:
            kr = ksp.getConvergedReason()
            if mp.ksp_failed_hard(kr) or (mp.ksp_capped(kr) and self.reuse):
                return False, (f"the linear solve failed ({mp.ksp_reason_name(kr)} after "
                               f"{ksp.getIterationNumber()} iterations)"), its, lin_its
            if mp.ksp_capped(kr):
                self.total_capped += 1  # the paper's inexact setting: counted, reported
            # safeguard: the one Newton step must not multiply the residual (0: off)
            growth = self.options.max_residual_growth
            if growth > 0:
                before = self._residual_norms[0]
                self._F(snes, self.x, self.b)
                after = self._residual_norms[-1]
                if not np.isfinite(after):
                    return False, "the residual became NaN/inf", its, lin_its
                floor = SAFEGUARD_FLOOR * self.options.newton_atol
                if after > growth * max(before, floor):
                    return False, (f"the linearized step increased the residual "
                                   f"({before:.3g} -> {after:.3g} N)"), its, lin_its
            return True, "", max(its, 1), lin_its
        if reason <= 0:
            kr = ksp.getConvergedReason()
            return False, (f"Newton did not converge ({mp.snes_reason_name(reason)}; the last "
                           f"linear solve: {mp.ksp_reason_name(kr)} after "
                           f"{ksp.getIterationNumber()} iterations)"), its, lin_its
        return True, "", its, lin_its

    def advance(self, t0: float, t1: float) -> list[StepReport]:
        """Advance from t0 (the last accepted state) to t1: a dynamic scheme in time steps,
        cutting dt back on failure; ``quasistatic`` (with a load vector) by continuation."""
        if self.options.scheme == Scheme.QUASISTATIC and self.physics.loads_at is not None:
            return [self._continuation(t0, t1)]
        reports = []
        t, h, cuts = t0, t1 - t0, 0
        while t < t1 - 1e-12 * max(abs(t1), 1.0):
            h = min(h, t1 - t)
            ok, why, its, lin = self._try(t + h, h)
            if not ok:
                cuts += 1
                self.physics.u.x.array[:] = self.u_n.x.array
                if cuts > self.options.max_cutbacks:
                    raise StepFailure(
                        f"step to t = {t + h:.6g} s failed after {cuts - 1} dt cut-backs "
                        f"(last dt = {h:.3g} s): {why}"
                    )
                h *= 0.5
                continue
            self._accept(h)
            self.total_newton += its
            self.total_ksp += lin
            t += h
            reports.append(StepReport(t, h, its, lin, cuts, self.accepted_internal_force,
                                      self.physics.u.x.array.copy()))
        return reports

    def _accept(self, h: float) -> None:
        self._set_state(self.x)
        # the internal force of the accepted state, with its rates (before u_n moves on)
        self.accepted_internal_force = self.internal_force()
        u, u_n, v_n = self.physics.u, self.u_n, self.v_n
        v_n.x.array[:] = (u.x.array - u_n.x.array) / h  # ghosts of both are current
        u_n.x.array[:] = u.x.array
        self._version += 1

    def _continuation(self, t0: float, t1: float) -> StepReport:
        """The equilibrium of the loads at t1 from the last one (loads L0) by continuation in
        λ: loads L0 + λ (L1 − L0), sub-steps Δλ doubled after an easy solve (≤
        ``EASY_ITERATIONS`` Newton iterations) and halved on failure, down to
        ``MIN_FRACTION``. A sub-step is not a time step: one report per call, with its
        sub-steps."""
        L0, L1 = self._equilibrium_loads, np.asarray(self.physics.loads_at(t1), dtype=float)
        dL = L1 - L0
        lam, h = 0.0, 1.0 if np.allclose(dL, 0.0, rtol=0, atol=1e-15) else self._fraction
        # predictor du/dλ: the last step's change, scaled to this step's load change (the
        # secant of the load path), then each sub-step's own secant
        self.v_n.x.array[:] = 0.0
        prev = self._last_step
        if prev is not None and float(np.dot(prev[1], dL)) > 0:
            self.v_n.x.array[:] = prev[0] * (float(np.dot(prev[1], dL))
                                             / float(np.dot(prev[1], prev[1])))
        u_start = self.physics.u.x.array.copy()
        its_total = lin_total = failures = substeps = 0
        while lam < 1.0 - 1e-12:
            h = min(h, 1.0 - lam)
            ok, why, its, lin = self._attempt(t1, h, loads=L0 + (lam + h) * (L1 - L0))
            its_total += its
            lin_total += lin
            if not ok:
                failures += 1
                self.physics.u.x.array[:] = self.u_n.x.array
                if h * 0.5 < MIN_FRACTION:
                    self.physics.apply_loads(L0 + lam * (L1 - L0))
                    raise StepFailure(
                        f"quasi-static continuation to t = {t1:.6g} s stopped at λ = "
                        f"{lam:.4g} of the load step after {failures} sub-step cut-backs "
                        f"(last Δλ = {h:.3g}): {why}")
                h *= 0.5
                continue
            self._accept(h)  # v_n: du/dλ, the next sub-step's predictor u + Δλ du/dλ
            lam += h
            substeps += 1
            if its <= EASY_ITERATIONS:
                h = min(2.0 * h, 1.0)
        self._fraction = h
        self._equilibrium_loads = L1
        self._last_step = (self.physics.u.x.array - u_start, dL)
        self.total_newton += its_total
        self.total_ksp += lin_total
        self.total_substeps += substeps
        return StepReport(t1, t1 - t0, its_total, lin_total, failures,
                          self.accepted_internal_force, self.physics.u.x.array.copy(),
                          substeps)
