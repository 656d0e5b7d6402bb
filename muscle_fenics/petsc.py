"""The one thin module that knows petsc4py 3.18's quirks.

- The SNES line search is set through the options database (3.18 has no ``getLineSearch``).
- ``stol = 0``: otherwise SNES may report CONVERGED_SNORM_RELATIVE on a wrong solution.
- MINRES that stops at its iteration cap must not abort SNES: ``setMaxKSPFailures`` is raised
  and the cap is treated as an inexact Newton step.
- Reasons are turned into names for messages.
"""

from __future__ import annotations

import itertools

from petsc4py import PETSc

_prefix_counter = itertools.count()

SNES_REASONS = {
    getattr(PETSc.SNES.ConvergedReason, k): k
    for k in dir(PETSc.SNES.ConvergedReason)
    if not k.startswith("_")
}
KSP_REASONS = {
    getattr(PETSc.KSP.ConvergedReason, k): k
    for k in dir(PETSc.KSP.ConvergedReason)
    if not k.startswith("_")
}


def snes_reason_name(reason: int) -> str:
    return SNES_REASONS.get(reason, str(reason))


def ksp_reason_name(reason: int) -> str:
    return KSP_REASONS.get(reason, str(reason))


def make_snes(
    comm,
    one_iteration: bool,
    max_it: int,
    rtol: float,
    atol: float,
    pc: str,
    ksp_max_it: int,
    ksp_rtol: float,
) -> PETSc.SNES:
    """SNES with KSP MINRES.

    ``one_iteration``: SNES ``ksponly`` (exactly one Newton step, the linearized scheme);
    otherwise ``newtonls`` with a backtracking line search. ``pc`` is a PETSc PC type name
    (``lu`` uses MUMPS in parallel, PETSc's own LU in serial).
    """
    snes = PETSc.SNES().create(comm)
    prefix = f"mf{next(_prefix_counter)}_"
    snes.setOptionsPrefix(prefix)
    opts = PETSc.Options()
    if one_iteration:
        opts[f"{prefix}snes_type"] = "ksponly"
    else:
        opts[f"{prefix}snes_type"] = "newtonls"
        opts[f"{prefix}snes_linesearch_type"] = "bt"
    opts[f"{prefix}ksp_type"] = "minres"
    opts[f"{prefix}pc_type"] = pc
    if pc == "sor":
        opts[f"{prefix}pc_sor_symmetric"] = None
    if pc == "lu" and comm.size > 1:
        opts[f"{prefix}pc_factor_mat_solver_type"] = "mumps"
    snes.setFromOptions()
    snes.setTolerances(rtol=rtol, atol=atol, stol=0.0, max_it=max_it)
    snes.setMaxKSPFailures(max(1, max_it))
    ksp = snes.getKSP()
    ksp.setTolerances(rtol=ksp_rtol, atol=0.0, max_it=ksp_max_it)
    ksp.setNormType(PETSc.KSP.NormType.PRECONDITIONED)
    ksp.setFromOptions()
    for key in list(opts.getAll()):
        if key.startswith(prefix):
            del opts[key]
    return snes


def ksp_failed_hard(reason: int) -> bool:
    """A linear solve failure that is not merely the iteration cap (breakdown, NaN, ...)."""
    return reason < 0 and reason != PETSc.KSP.ConvergedReason.DIVERGED_ITS


ADD = PETSc.InsertMode.ADD
INSERT = PETSc.InsertMode.INSERT
REVERSE = PETSc.ScatterMode.REVERSE
FORWARD = PETSc.ScatterMode.FORWARD
