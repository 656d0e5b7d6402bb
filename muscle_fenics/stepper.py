"""Time stepping: knows residuals in rates, nothing of muscles.

The physics provides, in terms of the displacement u (a dolfinx Function):

- Π(u): the potential energy (internal minus the potential of UFL loads), as a UFL form;
- ρ(X): the mass density of the grid (None: no inertia is possible);
- vector terms: callables that add further residual contributions r(u) (point loads; later
  embedded fibers) into the local residual array, with optional Jacobian contributions;
- Dirichlet conditions and an ``update(t)`` that sets time-dependent data.

The semi-discrete residual is  M ü + C u̇ + f(u) = 0,  f = ∂Π/∂u + vector terms, with Rayleigh
damping C = α M + β K(u). The stepper discretises it:

- ``quasistatic``: f(u_{n+1}) = 0 (no mass matrix is built);
- backward Euler (``linearized``, ``newton``): u̇ = (u_{n+1} − u_n)/Δt,
  ü = (u̇ − v_n)/Δt, i.e.
      M (u_{n+1} − u_n − Δt v_n)/Δt² + α M u̇ + β K(u_{n+1}) u̇ + f(u_{n+1}) = 0,
  solved with one Newton iteration (``linearized``, SOFA's implicit Euler) or to convergence
  (``newton``). v_{n+1} = u̇.

Every step's SNES and KSP reasons are checked; a failed step is retried with Δt halved, up to
``max_cutbacks`` times, after which :class:`StepFailure` is raised and the state is that of the
last accepted step.
"""

from __future__ import annotations

import typing
from dataclasses import dataclass, field

import dolfinx
import dolfinx.fem.petsc
import numpy as np
import ufl

from muscle_fenics import petsc as mp
from muscle_fenics.scene import Preconditioner, Scheme


class StepFailure(RuntimeError):
    """A step that did not converge even after the allowed dt cut-backs."""


class VectorTerm(typing.Protocol):
    """A residual contribution assembled outside UFL (point loads, embedded models)."""

    def add_residual(self, b_local: np.ndarray) -> None: ...


@dataclass
class Physics:
    u: dolfinx.fem.Function
    energy: ufl.Form
    bcs: list
    update: typing.Callable[[float], None]
    mass_density: typing.Any = None
    vector_terms: list = field(default_factory=list)


@dataclass(frozen=True, slots=True)
class SolverOptions:
    scheme: Scheme
    pc: Preconditioner = Preconditioner.AUTO
    ksp_max_it: int = 50
    ksp_rtol: float = 1e-8
    newton_max_it: int = 25
    newton_rtol: float = 1e-9
    newton_atol: float = 1e-9
    max_cutbacks: int = 6
    rayleigh_mass: float = 0.0
    rayleigh_stiffness: float = 0.0

    @property
    def pc_type(self) -> str:
        if self.pc != Preconditioner.AUTO:
            return self.pc.value
        return "lu"


@dataclass(frozen=True, slots=True)
class StepReport:
    t: float
    dt: float
    newton_iterations: int
    ksp_iterations: int
    cutbacks: int


class Stepper:
    """Discretises the physics' residual in time and solves each step with SNES + MINRES."""

    def __init__(self, physics: Physics, options: SolverOptions, dt: float, jit_params=None):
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
        f_int = ufl.derivative(physics.energy, u, v)
        residual = f_int
        dynamic = options.scheme != Scheme.QUASISTATIC
        if dynamic:
            if physics.mass_density is None:
                raise ValueError("a dynamic scheme needs a mass density")
            dx = ufl.Measure("dx", domain=mesh, metadata={"quadrature_degree": 2})
            rate = (u - self.u_n) / self.dt
            accel = (rate - self.v_n) / self.dt
            rho = physics.mass_density
            residual += rho * ufl.dot(accel, v) * dx
            if options.rayleigh_mass > 0:
                residual += options.rayleigh_mass * rho * ufl.dot(rate, v) * dx
            if options.rayleigh_stiffness > 0:
                residual += options.rayleigh_stiffness * ufl.derivative(f_int, u, rate)
        jacobian = ufl.derivative(residual, u, du)
        self.R = mp.SplitForm(residual, jit_params)
        self.Jf = mp.SplitForm(jacobian, jit_params)
        self.f_int_form = mp.SplitForm(f_int, jit_params)
        self.A = self.Jf.create_matrix()
        self.b = self.R.create_vector()
        self.x = u.vector.copy()
        self.f_int = self.f_int_form.create_vector()
        one = options.scheme == Scheme.LINEARIZED
        self.snes = mp.make_snes(
            self.comm, one, options.newton_max_it, options.newton_rtol, options.newton_atol,
            options.pc_type, options.ksp_max_it, options.ksp_rtol,
        )
        self.snes.setFunction(self._F, self.b)
        self.snes.setJacobian(self._J, self.A, self.A)
        self.total_newton = 0
        self.total_ksp = 0

    # -------------------------------------------------------------- PETSc callbacks
    def _set_state(self, x) -> None:
        u = self.physics.u
        x.ghostUpdate(addv=mp.INSERT, mode=mp.FORWARD)
        x.copy(u.vector)
        u.x.scatter_forward()

    def _F(self, snes, x, b) -> None:
        self._set_state(x)
        with b.localForm() as bl:
            bl.set(0.0)
        self.R.assemble_vector(b)
        if self.physics.vector_terms:
            with b.localForm() as bl:
                for term in self.physics.vector_terms:
                    term.add_residual(bl.array)
        self.Jf.apply_lifting(b, self.physics.bcs, x, -1.0)
        b.ghostUpdate(addv=mp.ADD, mode=mp.REVERSE)
        dolfinx.fem.petsc.set_bc(b, self.physics.bcs, x, -1.0)

    def _J(self, snes, x, A, P) -> None:
        self._set_state(x)
        A.zeroEntries()
        self.Jf.assemble_matrix(A, self.physics.bcs)
        A.assemble()

    # -------------------------------------------------------------- stepping
    def internal_force(self) -> np.ndarray:
        """f_int(u) = ∂Π/∂u + vector terms at the current state, local array (no BCs)."""
        f = self.f_int
        with f.localForm() as fl:
            fl.set(0.0)
        self.f_int_form.assemble_vector(f)
        if self.physics.vector_terms:
            with f.localForm() as fl:
                for term in self.physics.vector_terms:
                    term.add_residual(fl.array)
        f.ghostUpdate(addv=mp.ADD, mode=mp.REVERSE)
        f.ghostUpdate(addv=mp.INSERT, mode=mp.FORWARD)
        with f.localForm() as fl:
            return fl.array.copy()

    def _try(self, t: float, h: float) -> tuple[bool, str, int, int]:
        self.dt.value = h
        self.physics.update(t)
        # predictor: u_n + h v_n (the secant of the last step; u_n from rest)
        self.u_n.vector.copy(self.x)
        if self.options.scheme != Scheme.LINEARIZED:
            self.x.axpy(h, self.v_n.vector)
        self.snes.solve(None, self.x)
        reason = self.snes.getConvergedReason()
        its = self.snes.getIterationNumber()
        ksp = self.snes.getKSP()
        lin_its = self.snes.getLinearSolveIterations()
        finite = bool(np.isfinite(self.x.norm()))
        if not finite:
            return False, "the solution became NaN/inf", its, lin_its
        if self.options.scheme == Scheme.LINEARIZED:
            kr = ksp.getConvergedReason()
            if mp.ksp_failed_hard(kr):
                return False, f"MINRES failed ({mp.ksp_reason_name(kr)})", its, lin_its
            return True, "", max(its, 1), lin_its
        if reason <= 0:
            return False, f"Newton did not converge ({mp.snes_reason_name(reason)})", its, lin_its
        return True, "", its, lin_its

    def advance(self, t0: float, t1: float) -> list[StepReport]:
        """Advance from t0 (the last accepted state) to t1, cutting dt back on failure."""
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
            self._set_state(self.x)
            u, u_n, v_n = self.physics.u, self.u_n, self.v_n
            v_n.x.array[:] = (u.x.array - u_n.x.array) / h  # ghosts of both are current
            u_n.x.array[:] = u.x.array
            self.total_newton += its
            self.total_ksp += lin
            t += h
            reports.append(StepReport(t, h, its, lin, cuts))
        return reports
