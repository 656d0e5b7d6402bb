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
"""

from __future__ import annotations

import time
import typing

from muscle_fenics.core import petsc as mp
from muscle_fenics.core.options import Scheme, SolverOptions
from muscle_fenics.solve.problem import Problem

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
        if pc_type in mp.AMG:
            self.A.setNearNullSpace(mp.rigid_body_nullspace(problem.V))
        inexact = self.reuse and problem.dynamic

        def solver(one_iteration: bool):
            snes = mp.make_snes(
                problem.comm, one_iteration, options.newton_max_it, options.newton_rtol,
                options.newton_atol, options.pc_type, options.ksp_max_it,
                options.newton_forcing if inexact and not one_iteration else options.ksp_rtol,
                n_dofs, lag, self.reuse, options.petsc)
            snes.setFunction(self._F, problem.b)
            snes.setJacobian(self._J, self.A, self.P)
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

    def _rebuild_due(self, snes) -> bool:
        ksp = snes.getKSP()
        return (self._force_rebuild or not self._P_ready
                or ksp.getIterationNumber() > self.options.pc_rebuild_its
                or ksp.getConvergedReason() < 0)

    # -------------------------------------------------------------- solving
    def request_rebuild(self) -> None:
        """The next Jacobian evaluation refreshes a kept factorisation."""
        self._force_rebuild = True

    def solve(self, snes, x, predict: typing.Callable[[], None], linearized: bool) -> int:
        """Solve with ``snes`` from the initial guess that ``predict()`` puts into x (updated
        in place); returns the linear iterations. A linearized solve whose kept factorisation
        failed is predicted and solved again with a fresh one."""
        problem = self.problem
        ksp = snes.getKSP()
        lin_its = 0
        for retry in range(2 if self.reuse else 1):
            predict()
            charged = sum(problem.cost.values())
            t_solve = time.perf_counter()
            snes.solve(None, x)
            inside = sum(problem.cost.values()) - charged  # the callbacks' share
            problem.cost["solver"] = (problem.cost.get("solver", 0.0) + time.perf_counter()
                                      - t_solve - inside)
            lin_its += snes.getLinearSolveIterations()
            if not (linearized and self.reuse and ksp.getConvergedReason() < 0 and not retry):
                break
            self._force_rebuild = True  # a reused factorisation did not do: a fresh one
        return lin_its

    def warm_up(self, x) -> None:
        """Evaluate the residual and the Jacobian once at x (nothing moves)."""
        self._F(self.snes, x, self.problem.b)
        self._J(self.snes, x, self.A, self.A)
