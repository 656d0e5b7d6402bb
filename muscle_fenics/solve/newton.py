"""The Newton solve of one step's problem: SNES and KSP set up once, the factorisation rule.

Two solvers over the same :class:`muscle_fenics.solve.problem.Problem`: the scheme's
(``ksponly``, exactly one Newton iteration, for ``linearized``; ``newtonls`` otherwise) and,
for ``linearized`` with ``newton_fallback``, a Newton solver for the steps its safeguard
rejects. The linear solves are MINRES with a fresh factorisation per iteration, or, above
``REUSE_ABOVE`` dofs with ``pc_lag = 0`` and LU, right-preconditioned GMRES with a
factorisation of a separate matrix P kept across iterations and steps: P is refreshed from the
current Jacobian at the first solve, after a solve that took more than ``pc_rebuild_its``
iterations or failed, and when the scheme asks for it (:meth:`NewtonSolver.request_rebuild`).
With a kept factorisation the dynamic schemes' Newton iterations solve only to the constant
forcing term ``newton_forcing`` (inexact Newton); ``quasistatic`` solves exactly: its step's
first residual is the whole load, so Newton's relative tolerance is loose there and an
inexact last iterate stops just under it (measured: the P2 reference's uniaxial closed form
missed by 5e-8 on 2 ranks, docs/findings.md).

In the mixed form (``solver.pressure``, core/options.PressureUpdate) Newton's line search is
this module's (a line-search pre-check; PETSc's ``basic`` then takes the scaled step): along
x − λ y the residual with the pressure linearised at x must fall by the Armijo fraction, the
largest λ of 1, ½, ¼, … that does is kept, and the form is linearised at the new iterate,
where PETSc evaluates the residual, that of Π: its norm is the convergence test's. A scene's
``[solver.petsc] snes_linesearch_type`` replaces it: Newton then iterates the displacement
form (the residual of Π at every trial point).
"""

from __future__ import annotations

import time
import typing

import numpy as np

from muscle_fenics.core import petsc as mp
from muscle_fenics.core.options import Scheme, SolverOptions
from muscle_fenics.solve.problem import Problem

LINE_SEARCH_TRIALS = 12
"""Trials of the mixed form's line search (λ down to 2⁻¹¹)."""
ARMIJO = 1e-4
"""Sufficient decrease of the mixed form's line search (PETSc's bt default α)."""

REST_LINE_SEARCH = "cp"
"""The line search of a dynamic step that starts at rest (v_n = 0: the predictor is u_n, and
the step's whole motion is one Newton problem). PETSc's critical-point search looks for the
zero of F·δ along δ and accepts a full step that raises the residual norm, which the
volumetric term's second-order volume change (K/μ ≈ 1e4) does at the first iterate;
backtracking on the norm then takes λ ≈ 0.1–0.4 for many iterations. Measured on the first
step of the verification protocol (docs/findings.md "The first step from rest"). Where it does
not converge (measured: a sudden activation of the 12 mm bipennate reference in the
displacement form) the step is solved again by backtracking before Δt is cut. Later steps
keep backtracking (cp costs a second residual per iteration)."""

REUSE_ABOVE = 500
"""Global dofs above which (pc_lag = 0, LU) the factorisation is reused across Newton
iterations and steps by the rebuild rule; below, MINRES with a fresh factorisation per
iteration is within 3–10 % as fast and exact in one iteration (measured on the parallel
muscle: 162 / 438 / 816 / 1 635 dofs, 4.25 → 3.82, 6.08 → 5.91, 14.6 → 10.1, 59.1 → 26.4 ms
per step; docs/benchmarks.md "Solvers")."""


class NewtonSolver:
    """SNES over a :class:`Problem` with the factorisation rule (see the module docstring)."""

    def __init__(self, problem: Problem, options: SolverOptions):
        self.problem = problem
        self.options = options
        n_dofs = problem.n_dofs
        pc_type = mp.effective_pc(options.pc_type, options.petsc)
        self.reuse = options.pc_lag == 0 and n_dofs > REUSE_ABOVE and pc_type in ("lu",
                                                                                 "cholesky")
        lag = max(options.pc_lag, 1)
        mat_type = "aij" if pc_type in mp.AMG else mp.MATRIX_TYPE
        self.A = problem.create_matrix(mat_type)
        self.P = problem.create_matrix(mat_type) if self.reuse else self.A
        self._P_ready = False
        self._force_rebuild = False
        self.total_rebuilds = 0
        self._trial = self._trial_b = None  # the mixed line search's work vectors
        self._mixed = []  # the solvers that iterate the mixed form
        self._backtracking = []  # the displacement form's solvers with PETSc's bt
        if pc_type in mp.AMG:
            self.A.setNearNullSpace(mp.rigid_body_nullspace(problem.V))
        inexact = self.reuse and problem.dynamic

        def solver(one_iteration: bool):
            mixed = problem.linearisation is not None and not one_iteration \
                and "snes_linesearch_type" not in dict(options.petsc)
            snes = mp.make_snes(
                problem.comm, one_iteration, options.newton_max_it, options.newton_rtol,
                options.absolute_tolerance, options.pc_type, options.ksp_max_it,
                options.newton_forcing if inexact and not one_iteration else options.ksp_rtol,
                n_dofs, lag, self.reuse, options.petsc, "basic" if mixed else "bt")
            snes.setFunction(self._F, problem.b)
            snes.setJacobian(self._J, self.A, self.P)
            if mixed:
                snes.setLineSearchPreCheck(self._mixed_line_search, (snes,))
                self._mixed.append(snes)
            elif not one_iteration and "snes_linesearch_type" not in dict(options.petsc):
                self._backtracking.append(snes)
            return snes

        one = options.scheme == Scheme.LINEARIZED
        self.snes = solver(one)
        """The scheme's solver (one iteration for ``linearized``)."""
        self.snes_newton = solver(False) if one and options.newton_fallback else None
        """The linearized scheme's Newton fallback (None: none)."""

    # -------------------------------------------------------------- PETSc callbacks
    def _F(self, snes, x, b) -> None:
        self.problem.residual(x, b)

    def _J(self, snes, x, A, P) -> None:
        self.problem.jacobian(x, A)
        if P.handle == A.handle or not self._rebuild_due(snes):
            return  # P untouched: PETSc keeps the factorisation of the last rebuild
        t = time.perf_counter()
        if self._P_ready:
            A.copy(P, structure=mp.SAME_NONZERO_PATTERN)
        else:
            self.problem.jacobian(x, P)  # the same routine: the same pattern
            self._P_ready = True
        self._force_rebuild = False
        self.total_rebuilds += 1
        self.problem.clock("solver", t)

    def _mixed_line_search(self, x, y, snes) -> None:
        """The mixed form's backtracking (module docstring): y scaled in place by λ."""
        problem = self.problem
        if self._trial is None:
            self._trial, self._trial_b = x.duplicate(), problem.b.duplicate()
        trial, b = self._trial, self._trial_b
        f0 = snes.getFunctionNorm()
        lam, best = 1.0, None
        for _ in range(LINE_SEARCH_TRIALS):
            x.copy(trial)
            trial.axpy(-lam, y)
            self._F(snes, trial, b)
            f = b.norm()
            if np.isfinite(f) and f <= (1.0 - ARMIJO * lam) * f0:
                break
            if np.isfinite(f) and (best is None or f < best[1]):
                best = (lam, f)
            lam *= 0.5
        else:  # no sufficient decrease: the best trial (Newton's tolerance decides)
            lam = best[0] if best is not None else lam
        if lam != 1.0:
            y.scale(lam)
        x.copy(trial)
        trial.axpy(-1.0, y)
        problem.linearise_at(trial)

    def _rebuild_due(self, snes) -> bool:
        ksp = snes.getKSP()
        return (self._force_rebuild or not self._P_ready
                or ksp.getIterationNumber() > self.options.pc_rebuild_its
                or ksp.getConvergedReason() < 0)

    # -------------------------------------------------------------- solving
    def request_rebuild(self) -> None:
        """The next Jacobian evaluation refreshes a kept factorisation."""
        self._force_rebuild = True

    def solve(self, snes, x, predict: typing.Callable[[], None], linearized: bool,
              from_rest: bool = False) -> tuple[int, int]:
        """Solve with ``snes`` from the initial guess that ``predict()`` puts into x (updated
        in place); returns the Newton and the linear iterations. A linearized solve whose kept
        factorisation failed is predicted and solved again with a fresh one. ``from_rest``:
        the step starts at rest (its predictor is u_n); the displacement form's backtracking is
        then replaced by the critical-point line search (``REST_LINE_SEARCH``), and where that
        does not converge the step is solved again by backtracking."""
        ksp = snes.getKSP()
        if from_rest and any(snes is s for s in self._backtracking):
            mp.set_line_search(snes, REST_LINE_SEARCH)
            try:
                lin_its = self._solve_once(snes, x, predict)
            finally:
                mp.set_line_search(snes, "bt")
            its = snes.getIterationNumber()
            if snes.getConvergedReason() > 0 and np.isfinite(x.norm()):
                return its, lin_its
            self._force_rebuild = True  # as the backtracking solve from rest: a fresh factor
            lin_its += self._solve_once(snes, x, predict)
            return its + snes.getIterationNumber(), lin_its
        lin_its = 0
        for retry in range(2 if self.reuse else 1):
            lin_its += self._solve_once(snes, x, predict)
            if not (linearized and self.reuse and ksp.getConvergedReason() < 0 and not retry):
                break
            self._force_rebuild = True  # a reused factorisation did not do: a fresh one
        return snes.getIterationNumber(), lin_its

    def _solve_once(self, snes, x, predict: typing.Callable[[], None]) -> int:
        """One SNES solve from predict()'s x; its linear iterations."""
        problem = self.problem
        predict()
        charged = sum(problem.cost.values())
        t_solve = time.perf_counter()
        held = any(snes is m for m in self._mixed)
        if held:  # the first residual (and its tolerance) is that of Π
            problem.linearise_at(x)
        problem.hold_linearisation = held
        try:
            snes.solve(None, x)
        finally:
            problem.hold_linearisation = False
            if held:  # u_l = u_p = u again: outside a solve the residual is that of Π
                problem.linearise_at(x)
        inside = sum(problem.cost.values()) - charged  # the callbacks' share
        problem.cost["solver"] = (problem.cost.get("solver", 0.0) + time.perf_counter()
                                  - t_solve - inside)
        return snes.getLinearSolveIterations()

    def warm_up(self, x) -> None:
        """Evaluate the residual and the Jacobian once at x (nothing moves)."""
        self._F(self.snes, x, self.problem.b)
        self._J(self.snes, x, self.A, self.A)
