"""Time stepping over a step problem: the schemes and their step control; nothing of muscles.

The residual M ü + C u̇ + f(u) = 0 is discretised by the step problem
(muscle_fenics/solve/problem.py) with this stepper's u_n, v_n and Δt:

- ``quasistatic``: f(u_{n+1}) = 0, each step an equilibrium at the step's loads, reached by
  continuation in the load (muscle_fenics/stepping/continuation.py) where the physics gives
  a load vector;
- backward Euler (``linearized``, ``newton``): u̇ = (u_{n+1} − u_n)/Δt, ü = (u̇ − v_n)/Δt,
  solved with one Newton iteration from u_n (``linearized``, SOFA's implicit Euler) or to
  convergence from the predictor u_n + Δt v_n + Δt² a_n (``newton``; a_n = (v_n − v_{n−1})
  / Δt_{n−1}, the last accepted step's change of velocity, 0 from rest); v_{n+1} = u̇. With
  equal steps the predictor is 3 u_n − 3 u_{n−1} + u_{n−2}, the parabola through the last
  three states (v_n, a backward difference, is the velocity half a step back); on 656 hexes
  of the verification protocol it takes 152 Newton iterations instead of u_n + Δt v_n's 184
  (pennate) and 127 instead of 148 (bipennate; docs/findings.md). The first step from rest
  sets a_n = 0 (its change of velocity is an impulse where a prescribed motion starts at
  once); Newton's line search there is the critical-point one
  (muscle_fenics/solve/newton.REST_LINE_SEARCH), backtracking elsewhere. ``quasistatic``'s
  continuation keeps its secant predictor.

Every step's SNES and KSP reasons are checked. A ``linearized`` step is also rejected when it
leaves a residual more than ``max_residual_growth`` (3) times the one it started from (or than
``SAFEGUARD_FLOOR``, 1 µN, whichever is larger): the one Newton step has then left the region
where the linearisation holds (with K/μ ≈ 1e4 a sound step may still raise the residual norm
by up to ≈2×, measured on the demo); with ``newton_fallback`` the rejected step is then solved
by Newton with the models' exact laws, first from ``newton``'s predictor and, if that
fails, from u_n as the step itself. From the predictor the fallback needs fewer iterations
than from u_n (fibers at rest rate, the volumetric term's linearisation defect), e.g. through
the relaxation after an EMG burst: the shipped pennate scene on 70–81 serendipity hexes took
427 instead of 1 587 Newton iterations and no Δt cut-back instead of 40 (4.3× the step
rate); but the predictor carries the linearized scheme's velocities, and from it alone the
fallback failed on some steps of the paper-density pennate 656-hex grid (17 cut-backs), where
the retry from u_n completes every step (docs/findings.md "The linearized scheme's
fallback"). A failed step is retried with Δt halved, up to ``max_cutbacks`` times, after
which :class:`StepFailure` is raised and the state is that of the last accepted step.
"""

from __future__ import annotations

import numpy as np
from mpi4py import MPI

from muscle_fenics.core import petsc as mp
from muscle_fenics.core.options import Scheme, SolverOptions
from muscle_fenics.solve.newton import NewtonSolver
from muscle_fenics.solve.problem import Physics, Problem, ReportingTerm
from muscle_fenics.stepping.continuation import Continuation
from muscle_fenics.stepping.report import Attempt, StepFailure, StepReport

SAFEGUARD_FLOOR = 1e-6
"""Residuals below this (N) are not held against a linearized step: near an equilibrium the one
iteration's remainder may exceed a residual that was already at round-off level (measured:
0.8 → 3 nN on the parallel muscle at rest)."""


class Stepper:
    """Discretises the physics' residual in time and solves each step (see the docstring)."""

    def __init__(self, physics: Physics, options: SolverOptions, dt: float):
        self.physics = physics
        self.options = options
        self.problem = Problem(physics, options, dt)
        self.solver = NewtonSolver(self.problem, options)
        self.x = physics.u.vector.copy()
        self.continuation = Continuation(physics.rest_loads)
        self.accepted_internal_force = None
        """f_int of the last accepted state with its rates (None before the first step)."""
        self.accepted_evaluations: dict[str, np.ndarray] = {}
        """What the vector terms report of the last accepted state (StepReport.evaluations)."""
        self.total_newton = 0
        self.total_ksp = 0
        self.total_fallbacks = 0
        self.total_substeps = 0
        self.total_capped = 0
        self.a_n = physics.u.copy()
        """The last accepted step's change of velocity over its Δt (the predictor's)."""
        self.a_n.name = "a_n"
        self.a_n.x.array[:] = 0.0

    @property
    def u_n(self):
        return self.problem.u_n

    @property
    def v_n(self):
        return self.problem.v_n

    @property
    def cost(self) -> dict[str, float]:
        """Wall time (s) per model since construction (:attr:`Problem.cost`)."""
        return self.problem.cost

    def internal_force(self) -> np.ndarray:
        """f_int at the current state (:meth:`Problem.internal_force`)."""
        return self.problem.internal_force()

    def warm_up(self) -> None:
        """Evaluate the residual and the Jacobian once at the current state (nothing moves),
        so that the compiled kernels are loaded or compiled before a timed run, then clear
        the clocks."""
        self.solver.warm_up(self.x)
        self.problem.residual_norms.clear()
        self.problem.cost.clear()

    def reset_to(self, u: np.ndarray) -> None:
        """u := u_n := the given local array (a state to restart from; v_n kept, a_n = 0)."""
        self.physics.u.x.array[:] = u
        self.u_n.x.array[:] = u
        self.a_n.x.array[:] = 0.0
        self.problem.version += 1

    def cost_per_step(self, n_steps: int) -> dict[str, float]:
        """:attr:`cost` in ms per step over ``n_steps`` (set-up excluded), the slowest rank's,
        largest first (collective)."""
        comm = self.problem.comm
        n = max(n_steps, 1)
        keys = sorted(set().union(*comm.allgather(set(self.cost))))
        worst = {k: comm.allreduce(self.cost.get(k, 0.0), op=mp.MAX) for k in keys}
        return {k: 1e3 * v / n for k, v in sorted(worst.items(), key=lambda kv: -kv[1])}

    # -------------------------------------------------------------- checkpoint arrays
    def snapshot(self) -> dict[str, np.ndarray]:
        """The state the next step needs, as local arrays (ghosts included; for a checkpoint,
        muscle_fenics/run/checkpoint.py): u, u_n, v_n, the accepted internal force, the
        continuation's last loads, fraction and secant, the iteration totals."""
        empty = np.zeros(0)
        # the next step rebuilds a reused factorisation, here and in a run resumed from this
        # snapshot (which starts without one): both then solve with the same factors
        self.solver.request_rebuild()
        f = self.accepted_internal_force
        return {
            "u": self.physics.u.x.array.copy(), "u_n": self.u_n.x.array.copy(),
            "v_n": self.v_n.x.array.copy(), "a_n": self.a_n.x.array.copy(),
            "internal_force": empty if f is None else np.asarray(f),
            **self.continuation.arrays(),
            "totals": np.array([self.total_newton, self.total_ksp, self.total_fallbacks,
                                self.total_substeps, self.problem.version], dtype=np.int64),
        }

    def restore(self, arrays: dict[str, np.ndarray]) -> None:
        """Back to a :meth:`snapshot` (same partition)."""
        u = self.physics.u
        self.a_n.x.array[:] = 0.0  # a checkpoint written before a_n: the linear predictor
        fields = [("u", u), ("u_n", self.u_n), ("v_n", self.v_n)]
        for name, f in fields + ([("a_n", self.a_n)] if "a_n" in arrays else []):
            if arrays[name].shape != f.x.array.shape:
                raise ValueError(f"checkpoint array {name} has {arrays[name].shape[0]} "
                                 f"entries, this rank {f.x.array.shape[0]}")
            f.x.array[:] = arrays[name]
        f_int = arrays["internal_force"]
        self.accepted_internal_force = f_int.copy() if f_int.size else None
        self.continuation.restore(arrays)
        (self.total_newton, self.total_ksp, self.total_fallbacks, self.total_substeps,
         version) = (int(v) for v in arrays["totals"])
        self.problem.version = version + 1  # no cache of this process matches
        self.physics.u.vector.copy(self.x)

    # -------------------------------------------------------------- stepping
    def _try(self, t: float, h: float) -> Attempt:
        first = self.attempt(t, h)
        if first.ok or self.solver.snes_newton is None:
            return first
        # the one iteration was rejected: solve the same step by Newton before cutting Δt,
        # from newton's predictor, then (if that fails) from u_n
        self.problem.iterated = True
        its, lin = first.newton, first.linear
        try:
            for from_u_n in (False, True):
                fallback = self.attempt(t, h, self.solver.snes_newton, from_u_n=from_u_n)
                its, lin = its + fallback.newton, lin + fallback.linear
                self.problem.version += 1
                if fallback.ok:
                    break
        finally:
            self.problem.iterated = False
            self.problem.version += 1
        if fallback.ok:
            self.total_fallbacks += 1
            return Attempt(True, "", its, lin)
        return Attempt(False, f"{first.why}; Newton fallback: {fallback.why}", its, lin)

    def _predict(self, h: float, linearized: bool) -> None:
        """x := the predictor u_n + h v_n + h² a_n (dynamic) or u_n + h v_n (quasi-static:
        the continuation's secant; u_n from rest), or u_n for the linearized scheme."""
        self.problem.residual_norms.clear()
        self.u_n.vector.copy(self.x)
        if not linearized:
            self.x.axpy(h, self.v_n.vector)
            if self.problem.dynamic:
                self.x.axpy(h * h, self.a_n.vector)

    def first_newton_system(self, t: float, h: float):
        """(A, r): the Jacobian and the right-hand side −F of the first Newton iteration of
        the step to t with Δt = h from the last accepted state (``newton``'s predictor),
        assembled, not solved; for studies of the linear solver
        (benchmarks/saddle_point.py)."""
        problem, A = self.problem, self.solver.A
        problem.set_step(t, h)
        self._predict(h, False)
        problem.residual(self.x, problem.b)
        problem.jacobian(self.x, A)
        r = problem.b.copy()
        r.scale(-1.0)
        return A, r

    def attempt(self, t: float, h: float, snes=None, loads=None,
                from_u_n: bool | None = None) -> Attempt:
        """One solve of the step to t with Δt = h by ``snes`` (default: the scheme's), with
        the physics' data at t (or the given load vector: continuation), from u_n or from
        ``newton``'s predictor (default: u_n for ``linearized``, the predictor otherwise)."""
        solver, problem = self.solver, self.problem
        snes = snes or solver.snes
        linearized = snes is solver.snes and self.options.scheme == Scheme.LINEARIZED
        problem.set_step(t, h, loads)
        ksp = snes.getKSP()
        if from_u_n is None:
            from_u_n = self.options.scheme == Scheme.LINEARIZED
        its, lin_its = solver.solve(snes, self.x, lambda: self._predict(h, from_u_n),
                                    linearized, from_rest=self._at_rest())
        reason = snes.getConvergedReason()
        if not np.isfinite(self.x.norm()):
            return Attempt(False, "the solution became NaN/inf", its, lin_its)
        if linearized:
            return self._safeguard(snes, its, lin_its)
        if reason <= 0:
            kr = ksp.getConvergedReason()
            return Attempt(False, (f"Newton did not converge ({mp.snes_reason_name(reason)}; "
                                   f"the last linear solve: {mp.ksp_reason_name(kr)} after "
                                   f"{ksp.getIterationNumber()} iterations)"), its, lin_its)
        return Attempt(True, "", its, lin_its)

    def _at_rest(self) -> bool:
        """A dynamic step from rest: v_n = 0 and a_n = 0 on every rank (the predictor is u_n)."""
        if not self.problem.dynamic:
            return False
        still = not (np.any(self.v_n.x.array) or np.any(self.a_n.x.array))
        return self.problem.comm.allreduce(still, op=MPI.LAND)

    def _safeguard(self, snes, its: int, lin_its: int) -> Attempt:
        """Whether a linearized step's one iteration is accepted (see the docstring)."""
        ksp = snes.getKSP()
        kr = ksp.getConvergedReason()
        reuse = self.solver.reuse
        if mp.ksp_failed_hard(kr) or (mp.ksp_capped(kr) and reuse):
            return Attempt(False, (f"the linear solve failed ({mp.ksp_reason_name(kr)} after "
                                   f"{ksp.getIterationNumber()} iterations)"), its, lin_its)
        if mp.ksp_capped(kr):
            self.total_capped += 1  # the paper's inexact setting: counted, reported
        # the one Newton step must not multiply the residual (0: off)
        growth = self.options.max_residual_growth
        if growth > 0:
            problem = self.problem
            before = problem.residual_norms[0]
            problem.residual(self.x, problem.b)
            after = problem.residual_norms[-1]
            if not np.isfinite(after):
                return Attempt(False, "the residual became NaN/inf", its, lin_its)
            if after > growth * max(before, SAFEGUARD_FLOOR):
                return Attempt(False, (f"the linearized step increased the residual "
                                       f"({before:.3g} -> {after:.3g} N)"), its, lin_its)
        return Attempt(True, "", max(its, 1), lin_its)

    def advance(self, t0: float, t1: float) -> list[StepReport]:
        """Advance from t0 (the last accepted state) to t1: a dynamic scheme in time steps,
        cutting dt back on failure; ``quasistatic`` (with a load vector) by continuation."""
        if self.options.scheme == Scheme.QUASISTATIC and self.physics.loads_at is not None:
            report = self.continuation.step(self, t0, t1)
            self.total_newton += report.newton_iterations
            self.total_ksp += report.ksp_iterations
            self.total_substeps += report.substeps
            return [report]
        reports = []
        t, h, cuts = t0, t1 - t0, 0
        while t < t1 - 1e-12 * max(abs(t1), 1.0):
            h = min(h, t1 - t)
            result = self._try(t + h, h)
            if not result.ok:
                cuts += 1
                self.physics.u.x.array[:] = self.u_n.x.array
                if cuts > self.options.max_cutbacks:
                    raise StepFailure(
                        f"step to t = {t + h:.6g} s failed after {cuts - 1} dt cut-backs "
                        f"(last dt = {h:.3g} s): {result.why}"
                    )
                h *= 0.5
                continue
            self.accept(h)
            self.total_newton += result.newton
            self.total_ksp += result.linear
            t += h
            reports.append(StepReport(t, h, result.newton, result.linear, cuts,
                                      self.accepted_internal_force,
                                      self.physics.u.x.array.copy(),
                                      evaluations=self.accepted_evaluations))
        return reports

    def accept(self, h: float) -> None:
        """The solved state becomes u_n (v_n its rate over h); its internal force, with its
        rates (before u_n moves on), is kept as ``accepted_internal_force``."""
        problem = self.problem
        problem.set_state(self.x)
        self.accepted_internal_force = problem.internal_force()
        state = problem.step_state()  # the accepted state: the terms' cached evaluations
        self.accepted_evaluations = {
            k: v for term in self.physics.vector_terms if isinstance(term, ReportingTerm)
            for k, v in term.evaluations(state).items()}
        u, u_n, v_n = self.physics.u, self.u_n, self.v_n
        v = (u.x.array - u_n.x.array) / h  # ghosts of both are current
        # from rest (v_n = 0) the first step's change of velocity is an impulse, not an
        # acceleration to extrapolate (a prescribed ramp starts at once): a_n = 0 then
        # (the array, not v_n.vector.norm(): PETSc caches a norm, and writes through x.array
        # do not invalidate it)
        moving = self.problem.comm.allreduce(float(np.abs(v_n.x.array).max(initial=0.0)),
                                             op=mp.MAX) > 0.0
        self.a_n.x.array[:] = (v - v_n.x.array) / h if moving else 0.0
        v_n.x.array[:] = v
        u_n.x.array[:] = u.x.array
        problem.version += 1
