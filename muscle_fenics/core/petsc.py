"""The one thin module that knows petsc4py 3.18's quirks.

- The SNES line search is set through the options database (3.18 has no ``getLineSearch``).
- ``stol = 0``: otherwise SNES may report CONVERGED_SNORM_RELATIVE on a wrong solution.
- MINRES that stops at its iteration cap must not abort SNES: ``setMaxKSPFailures`` is raised
  and the cap is treated as an inexact Newton step.
- Reasons are turned into names for messages.
- petsc4py has no access to a BAIJ matrix's value array: :class:`BlockPattern` reaches it
  through ``MatSeqBAIJGetArray`` (ctypes), so that the embedded terms' fixed blocks are added
  in place instead of through ``MatSetValuesBlocked``, which searches every block's column.
- DOLFINx 0.5.2 / FFCx 0.5.0 miscompute a cell integral that mixes quadrature rules of
  different degree when Quadrature-element coefficients are involved (measured: the residual of
  φ_m Ψ_dev dx₂ + φ̄_m Ψ_vol dx₁ + φ̄_t Ψ_vol dx₁ differs from the sum of its terms by 2e-4,
  relative). Forms are therefore split into one form per quadrature degree
  (:func:`split_by_quadrature_degree`) and the parts are assembled into one vector/matrix.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import itertools
from pathlib import Path

import dolfinx
import dolfinx.fem.petsc
import numba
import numpy as np
import ufl
from mpi4py import MPI
from petsc4py import PETSc

_prefix_counter = itertools.count()

JIT_PARAMS = {"cffi_extra_compile_args": ["-O2", "-w"], "timeout": 600}
"""Form compilation settings: the generated kernels' unused-variable warnings are silenced;
a process that finds another compiling the same form into the shared cache (two runs, or
test workers, started together on a cold cache) waits up to 600 s for it instead of FFCx's
10 s, after which it would fail with a TimeoutError."""

ORPHAN_AGE_S = 900.0
"""A form's C file in the JIT cache without its ``.c.cached`` marker this old is an orphan:
no compile takes that long here (the largest, the reference's, take about a minute)."""


def remove_orphaned_jit_files(created_after: float | None = None) -> list[str]:
    """Remove the JIT cache's orphaned C files: FFCx creates ``NAME.c`` before it compiles
    and ``NAME.c.cached`` after; a compile ended by SIGINT (a KeyboardInterrupt, which FFCx
    0.5's cleanup does not catch) or a kill leaves ``NAME.c`` alone, and every later
    process that needs the form waits the JIT timeout for it and fails (measured: two
    registration tests timed out after 600 s). ``created_after`` (a time.time()): those this
    command created (it was interrupted); None: those older than :data:`ORPHAN_AGE_S`.
    Returns the names removed."""
    import time

    import dolfinx.jit

    cache = Path(dolfinx.jit.get_parameters(JIT_PARAMS)["cache_dir"])
    removed = []
    if not cache.is_dir():
        return removed
    now = time.time()
    for c in cache.glob("libffcx_*.c"):
        try:
            if c.with_suffix(".c.cached").exists():
                continue
            made = c.stat().st_mtime
            if (made >= created_after) if created_after is not None \
                    else (now - made > ORPHAN_AGE_S):
                c.unlink()
                removed.append(c.name)
        except OSError:  # another process finished or removed it meanwhile
            continue
    return removed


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


def set_line_search(snes: PETSc.SNES, kind: str) -> None:
    """Newton's line search of ``snes`` (``newtonls``) set to ``kind``, one of
    ``LINE_SEARCHES``, between two solves. petsc4py 3.18 has no SNESLineSearch object: the
    type goes through the options database and ``setFromOptions``, which leaves every setting
    without an option as it is."""
    opts = PETSc.Options()
    key = f"{snes.getOptionsPrefix()}snes_linesearch_type"
    opts[key] = kind
    try:
        snes.setFromOptions()
    finally:
        del opts[key]


def snes_reason_name(reason: int) -> str:
    return SNES_REASONS.get(reason, str(reason))


def ksp_reason_name(reason: int) -> str:
    return KSP_REASONS.get(reason, str(reason))


MATRIX_TYPE = "baij"
"""Jacobians are block AIJ (3×3 blocks of the vector displacement): measured on the bipennate
coarse scene, DOLFINx's matrix assembly 0.68 → 0.28 ms and the embedded terms' block inserts
(``setValuesBlockedIJV``) 0.19 → 0.035 ms per call against AIJ; the 640-hex LU factorises
faster too (PETSc's LU 193 → 124 ms). AMG preconditioners get AIJ (PETSc 3.18's GAMG cannot
build its graph from BAIJ)."""
MUMPS_ABOVE = 700
"""Serial systems larger than this (global dofs) are factorised by MUMPS, smaller ones by
PETSc's own LU (``PETSC_LU_ORDERING``). Measured on the pennate scene's Jacobians (one
factorisation / one solve, ms; docs/benchmarks.md "Factorisations"): 537 dofs PETSc-RCM
6.0 / 0.12 against MUMPS 6.6 / 0.44; 948 dofs 25.7 / 0.52 against 14.4 / 0.83; 2 955 dofs
242 / 2.5 against 75 / 3.3 (PETSc's default nested dissection 497 ms); the 8k-dof P2
reference 0.65 s against 0.05 s."""
PETSC_LU_ORDERING = "rcm"
"""The ordering of PETSc's own LU: reverse Cuthill–McKee factorises the embedded model's
Jacobians 1.4–2× faster than PETSc's default nested dissection (537 dofs 6.0 against 11.0 ms,
1 635 dofs 84 against 136 ms; 162 dofs 0.6 against 0.8 ms)."""


PETSC_KEYS = ("ksp_type", "pc_type", "ksp_rtol", "ksp_atol", "ksp_max_it", "ksp_norm_type",
              "ksp_gmres_restart", "ksp_initial_guess_nonzero", "snes_linesearch_type")
"""The ``[solver.petsc]`` keys accepted as they are (besides those under PETSC_PREFIXES)."""
LINE_SEARCHES = ("bt", "basic", "cp", "l2")
"""The line searches of Newton (``newtonls``) a scene may choose (petsc4py 3.18 has no enum)."""
PETSC_PREFIXES = ("pc_factor_", "pc_gamg_", "pc_hypre_", "pc_mg_", "mg_levels_", "mg_coarse_",
                  "mat_mumps_", "pc_asm_", "sub_", "pc_sor_", "ksp_chebyshev_")
"""Families of ``[solver.petsc]`` keys passed through to PETSc (its manual pages document
them); everything else (snes_*, -prefixed names, typos) is refused."""
AMG = ("gamg", "hypre", "ml")
"""Preconditioners that get the rigid-body near-nullspace and an AIJ matrix."""


def petsc_option_problem(key: str, value: str) -> str | None:
    """Why ``key = value`` is not an acceptable ``[solver.petsc]`` entry (None: it is). The
    values of ksp_type and pc_type are checked against PETSc's types; the rest is checked by
    PETSc itself when a solver is set up with it (:func:`check_petsc_options`)."""
    import re

    if not re.fullmatch(r"[a-z][a-z0-9_]*", key):
        return "PETSc option names are lower-case words joined by _ (no leading -)"
    if key not in PETSC_KEYS and not key.startswith(PETSC_PREFIXES):
        return (f"not a documented solver.petsc key (documented: {', '.join(PETSC_KEYS)} and "
                f"the families {', '.join(k + '*' for k in PETSC_PREFIXES)})")
    if key == "snes_linesearch_type" and value not in LINE_SEARCHES:
        return f"not a PETSc line search of newtonls (one of {', '.join(LINE_SEARCHES)})"
    types = {"ksp_type": PETSc.KSP.Type, "pc_type": PETSc.PC.Type}
    if key in types:
        known = sorted(v for k, v in vars(types[key]).items()
                       if not k.startswith("_") and isinstance(v, str))
        if value not in known:
            return f"not a PETSc {key[:-5].upper()} type (one of {', '.join(known)})"
    if key in ("ksp_rtol", "ksp_atol"):
        try:
            if not 0 < float(value) < 1e30:
                return "must be a positive number"
        except ValueError:
            return "must be a number"
    if key in ("ksp_max_it", "ksp_gmres_restart"):
        if not value.isdigit() or not 1 <= int(value) <= 100_000:
            return "must be an integer in [1, 100000]"
    return None


def check_petsc_options(options: tuple[tuple[str, str], ...], pc: str = "lu") -> str | None:
    """Set up a KSP on a 2×2 SPD matrix with ``options`` under a scratch prefix, on the
    stepper's preconditioner ``pc`` unless the options name their own: PETSc's own complaint
    about a value, or None. Options PETSc does not use here are not detected."""
    prefix = f"mfcheck{next(_prefix_counter)}_"
    opts = PETSc.Options()
    opts[prefix + "pc_type"] = pc
    A = PETSc.Mat().createAIJ([2, 2], nnz=2, comm=PETSc.COMM_SELF)
    A.setValues([0, 1], [0, 1], [2.0, -1.0, -1.0, 2.0])
    A.assemble()
    ksp = PETSc.KSP().create(PETSc.COMM_SELF)
    try:
        for k, v in options:
            opts[prefix + k] = v
        ksp.setOptionsPrefix(prefix)
        ksp.setOperators(A)
        ksp.setFromOptions()
        ksp.setUp()
    except PETSc.Error as exc:
        return f"PETSc refuses it (error {exc.ierr})"
    finally:
        for k in {"pc_type", *(k for k, _ in options)}:
            del opts[prefix + k]
        ksp.destroy()
        A.destroy()
    return None


def make_snes(
    comm,
    one_iteration: bool,
    max_it: int,
    rtol: float,
    atol: float,
    pc: str,
    ksp_max_it: int,
    ksp_rtol: float,
    n_dofs: int = 0,
    pc_lag: int = 1,
    reuse: bool = False,
    extra: tuple[tuple[str, str], ...] = (),
    line_search: str = "bt",
) -> PETSc.SNES:
    """SNES with KSP MINRES.

    ``one_iteration``: SNES ``ksponly`` (exactly one Newton step, the linearized scheme);
    otherwise ``newtonls`` with the ``line_search`` (``bt``: backtracking; ``basic``: the full
    step, or the one a line-search pre-check scaled). ``pc`` is a PETSc PC type name
    (``lu`` uses MUMPS in parallel and above ``MUMPS_ABOVE`` dofs, PETSc's own LU for small
    serial systems, where it is faster). ``reuse``: GMRES, the preconditioner built from a
    separate matrix that the caller refreshes when it decides (the stepper's rebuild rule).
    ``extra``: ``[solver.petsc]`` options, applied last (they win).
    """
    snes = PETSc.SNES().create(comm)
    prefix = f"mf{next(_prefix_counter)}_"
    snes.setOptionsPrefix(prefix)
    opts = PETSc.Options()
    if one_iteration:
        opts[f"{prefix}snes_type"] = "ksponly"
    else:
        opts[f"{prefix}snes_type"] = "newtonls"
        opts[f"{prefix}snes_linesearch_type"] = line_search
    # pc_lag > 1: the factorisation is rebuilt every pc_lag-th Newton iteration (across steps),
    # GMRES then solves with the current Jacobian (MINRES needs the exact factor of a
    # symmetric operator to stay a direct solve)
    opts[f"{prefix}ksp_type"] = "minres" if pc_lag == 1 and not reuse else "gmres"
    if pc_lag > 1 and not reuse:
        opts[f"{prefix}snes_lag_preconditioner"] = pc_lag
        opts[f"{prefix}snes_lag_preconditioner_persists"] = True
    if reuse:  # right preconditioning: the tolerance is on the true residual, whatever the
        opts[f"{prefix}ksp_pc_side"] = "right"  # age of the factorisation
    opts[f"{prefix}pc_type"] = pc
    if pc == "sor":
        opts[f"{prefix}pc_sor_symmetric"] = None
    if pc == "lu" and (comm.size > 1 or n_dofs > MUMPS_ABOVE):
        opts[f"{prefix}pc_factor_mat_solver_type"] = "mumps"
    elif pc == "lu":
        opts[f"{prefix}pc_factor_mat_ordering_type"] = PETSC_LU_ORDERING
    for k, v in extra:
        opts[prefix + k] = v
    snes.setFromOptions()
    snes.setTolerances(rtol=rtol, atol=atol, stol=0.0, max_it=max_it)
    snes.setMaxKSPFailures(max(1, max_it))
    ksp = snes.getKSP()
    ksp.setTolerances(rtol=ksp_rtol, atol=0.0, max_it=ksp_max_it)
    ksp.setNormType(PETSc.KSP.NormType.UNPRECONDITIONED if reuse
                    else PETSc.KSP.NormType.PRECONDITIONED)
    ksp.setFromOptions()
    for key in list(opts.getAll()):
        if key.startswith(prefix):
            del opts[key]
    return snes


def effective_pc(pc: str, extra: tuple[tuple[str, str], ...]) -> str:
    """The PC type a solver ends up with: ``[solver.petsc]``'s pc_type if given."""
    return dict(extra).get("pc_type", pc)


def rigid_body_nullspace(V) -> PETSc.NullSpace:
    """The six rigid-body modes of a vector Lagrange space (translations, rotations about the
    axes through the origin), orthonormalised: the near-nullspace AMG needs for elasticity."""
    import dolfinx.la

    imap, bs = V.dofmap.index_map, V.dofmap.index_map_bs
    n = imap.size_local
    x = V.tabulate_dof_coordinates()[:n]
    basis = [dolfinx.la.create_petsc_vector(imap, bs) for _ in range(6)]
    modes = np.zeros((6, n, 3))
    for k in range(3):
        modes[k, :, k] = 1.0
    modes[3, :, 0], modes[3, :, 1] = -x[:, 1], x[:, 0]
    modes[4, :, 1], modes[4, :, 2] = -x[:, 2], x[:, 1]
    modes[5, :, 0], modes[5, :, 2] = x[:, 2], -x[:, 0]
    for b, m in zip(basis, modes, strict=True):
        b.array[:] = m.ravel()
    dolfinx.la.orthonormalize(basis)
    return PETSc.NullSpace().create(vectors=basis, comm=V.mesh.comm)


LOGGED_EVENTS = ("SNESFunctionEval", "SNESJacobianEval", "PCSetUp", "KSPSolve", "MatSolve",
                 "MatLUFactorNum", "MatMult")


def start_event_log() -> None:
    """PETSc's event log on (its overhead is a few µs per event)."""
    PETSc.Log.begin()


def event_times(comm) -> dict[str, float]:
    """Seconds spent in :data:`LOGGED_EVENTS` so far, the slowest rank's."""
    return {name: comm.allreduce(float(PETSc.Log.Event(name).getPerfInfo()["time"]), op=MAX)
            for name in LOGGED_EVENTS}


def ksp_capped(reason: int) -> bool:
    """The linear solve stopped at its iteration cap (not converged)."""
    return reason == PETSc.KSP.ConvergedReason.DIVERGED_MAX_IT


def ksp_failed_hard(reason: int) -> bool:
    """A linear solve failure that is not merely the iteration cap (breakdown, NaN, ...)."""
    return reason < 0 and reason != PETSc.KSP.ConvergedReason.DIVERGED_MAX_IT


NORM_INFINITY = PETSc.NormType.NORM_INFINITY
SAME_NONZERO_PATTERN = PETSc.Mat.Structure.SAME_NONZERO_PATTERN
LOR = MPI.LOR
MAX = MPI.MAX
ADD = PETSc.InsertMode.ADD
INSERT = PETSc.InsertMode.INSERT
REVERSE = PETSc.ScatterMode.REVERSE
FORWARD = PETSc.ScatterMode.FORWARD


def split_by_quadrature_degree(form: ufl.Form) -> list[ufl.Form]:
    """The integrals of ``form`` grouped into one form per quadrature degree (see above)."""
    groups: dict = {}
    for itg in form.integrals():
        key = (itg.integral_type(), itg.metadata().get("quadrature_degree"))
        groups.setdefault(key, []).append(itg)
    return [ufl.Form(itgs) for _, itgs in sorted(groups.items(), key=lambda kv: str(kv[0]))]


class SplitForm:
    """A UFL form compiled as one DOLFINx form per quadrature degree, assembled as their sum."""

    def __init__(self, form: ufl.Form, jit_params=None):
        self.parts = [
            dolfinx.fem.form(part, jit_params=jit_params or JIT_PARAMS)
            for part in split_by_quadrature_degree(form)
        ]

    def create_vector(self) -> PETSc.Vec:
        return dolfinx.fem.petsc.create_vector(self.parts[0])

    def assemble_scalar(self) -> float:
        """The rank-local value of a functional (reduce it over ranks)."""
        return sum(dolfinx.fem.assemble_scalar(p) for p in self.parts)

    def create_matrix(self, mat_type: str = MATRIX_TYPE) -> PETSc.Mat:
        return dolfinx.fem.petsc.create_matrix(self.parts[0], mat_type)

    def assemble_vector(self, b: PETSc.Vec) -> None:
        """b += Σ parts (local, ghosts not accumulated)."""
        for part in self.parts:
            dolfinx.fem.petsc.assemble_vector(b, part)

    def assemble_matrix(self, A: PETSc.Mat, bcs) -> None:
        """A += Σ parts with the rows and columns of Dirichlet dofs zeroed and *nothing* on
        their diagonal (not finalised): the caller adds the BC diagonal together with any other
        diagonal term in one ``setDiagonal`` (DOLFINx's Python ``assemble_matrix`` inserts it
        dof by dof after a flush, per part: 80 µs per call measured on 20 hexes, more than the
        one-point volumetric kernel itself)."""
        for part in self.parts:
            dolfinx.cpp.fem.petsc.assemble_matrix(
                A, part, dolfinx.cpp.fem.pack_constants(part),
                dolfinx.cpp.fem.pack_coefficients(part), bcs)

    def apply_lifting(self, b: PETSc.Vec, bcs, x0: PETSc.Vec, scale: float) -> None:
        for part in self.parts:
            dolfinx.fem.petsc.apply_lifting(b, [part], [bcs], x0=[x0], scale=scale)


def create_extended_matrix(form, index_map, rows_global, cols_global,
                           mat_type: str = MATRIX_TYPE) -> PETSc.Mat:
    """The matrix of ``form`` with the extra node-pair blocks (global node indices) added to
    its sparsity pattern, so that embedded terms never allocate in the Newton loop.

    Pairs whose row and column are both on this rank (owned or ghost) are inserted into the
    DOLFINx pattern; under MPI the others are left for PETSc to allocate at the first assembly
    (``MAT_NEW_NONZERO_ALLOCATION_ERR`` off), which happens once since the pairs never change.
    """
    import numpy as np

    pattern = dolfinx.fem.create_sparsity_pattern(form)
    n_local = index_map.size_local + index_map.num_ghosts
    global_of_local = index_map.local_to_global(np.arange(n_local, dtype=np.int32))
    order = np.argsort(global_of_local)
    pos_r = np.searchsorted(global_of_local[order], rows_global)
    pos_c = np.searchsorted(global_of_local[order], cols_global)
    pos_r = np.minimum(pos_r, n_local - 1)
    pos_c = np.minimum(pos_c, n_local - 1)
    ok = (global_of_local[order][pos_r] == rows_global) & \
        (global_of_local[order][pos_c] == cols_global)
    lr = order[pos_r[ok]].astype(np.int32)
    lc = order[pos_c[ok]].astype(np.int32)
    for r in np.unique(lr):
        pattern.insert(np.array([r], dtype=np.int32), np.unique(lc[lr == r]))
    pattern.assemble()
    A = dolfinx.cpp.la.petsc.create_matrix(form.mesh.comm, pattern, mat_type)
    if not np.all(ok) or form.mesh.comm.size > 1:
        A.setOption(PETSc.Mat.Option.NEW_NONZERO_ALLOCATION_ERR, False)
    return A


def _baij_array_functions():
    """(MatSeqBAIJGetArray, MatSeqBAIJRestoreArray) of the PETSc library petsc4py runs on, or
    None where it cannot be found (the blocked inserts are then used)."""
    for name in ("petsc_real", "petsc"):
        path = ctypes.util.find_library(name)
        if path is None:
            continue
        try:
            lib = ctypes.CDLL(path)
            get, restore = lib.MatSeqBAIJGetArray, lib.MatSeqBAIJRestoreArray
        except (OSError, AttributeError):
            continue
        for f in (get, restore):
            f.argtypes = [ctypes.c_void_p, ctypes.POINTER(ctypes.POINTER(ctypes.c_double))]
            f.restype = ctypes.c_int
        return get, restore
    return None


_BAIJ_ARRAY = _baij_array_functions() if PETSc.ScalarType == np.float64 else None


class BlockPattern:
    """A fixed set of 3×3 node-pair blocks that a term adds to every Jacobian: block k at
    (``rows[k]``, ``cols[k]``) (global node indices), in the CSR order of (``rowmap``,
    ``indptr``, ``indices``) that ``setValuesBlockedIJV`` takes; the values (blocks, 9), each
    block row-major.

    :meth:`add` inserts them with ``MatSetValuesBlocked`` (ADD), which searches every block's
    column in its row: ≈ 80 ns a block, 9.2 ms per Jacobian for the 62 000 embedded and 50 000
    ghost-penalty blocks of the shipped pennate scene (72 serendipity hexes; a compiled loop
    over the slots: 1.8 ms, docs/findings.md). Once :meth:`bind` has seen a sequential
    BAIJ matrix assembled (its pattern final: the embedded pairs are part of it from the
    start, :func:`create_extended_matrix`), the blocks' slots in its value array are known and
    :meth:`add` writes there in place (BAIJ stores a block column-major). Under MPI the rows
    are split into diagonal and off-diagonal parts: the inserts stay."""

    def __init__(self, rowmap, indptr, indices, rows, cols):
        self.rowmap = np.asarray(rowmap, dtype=np.int32)
        self.indptr = np.asarray(indptr, dtype=np.int32)
        self.indices = np.asarray(indices, dtype=np.int32)
        self.rows = np.asarray(rows, dtype=np.int64)
        self.cols = np.asarray(cols, dtype=np.int64)
        self._slots: dict[int, tuple] = {}
        """Mat handle -> (the Mat, kept so that its address is not reused; the slots; the
        number of blocks of its value array)."""

    def bind(self, A) -> None:
        """Find the blocks' slots in A's value array (A sequential BAIJ, bs 3, assembled);
        anything else keeps the inserts."""
        if A.handle in self._slots:
            return
        slots, n_blocks = None, 0
        if (_BAIJ_ARRAY is not None and A.getType() == PETSc.Mat.Type.SEQBAIJ
                and A.getBlockSize() == 3 and A.assembled and len(self.rows)):
            ia, ja = A.getRowIJ(symmetric=False, compressed=True)
            n = A.getSize()[1] // 3
            keys = np.repeat(np.arange(len(ia) - 1, dtype=np.int64), np.diff(ia)) * n + ja
            want = self.rows * n + self.cols
            pos = np.minimum(np.searchsorted(keys, want), len(keys) - 1)
            if np.all(keys[pos] == want):
                slots, n_blocks = pos, len(ja)
        self._slots[A.handle] = (A, slots, n_blocks)

    def add(self, A, values: np.ndarray) -> None:
        """A += the blocks with these values (ADD; A is assembled afterwards)."""
        bound = self._slots.get(A.handle)
        if bound is None or bound[1] is None:
            A.setValuesBlockedIJV(self.indptr, self.indices, values.reshape(-1), addv=ADD,
                                  rowmap=self.rowmap)
            return
        get, restore = _BAIJ_ARRAY
        ptr = ctypes.POINTER(ctypes.c_double)()
        handle = ctypes.c_void_p(A.handle)
        if get(handle, ctypes.byref(ptr)) != 0:
            raise RuntimeError("MatSeqBAIJGetArray failed")
        try:
            _add_blocks(np.ctypeslib.as_array(ptr, shape=(9 * bound[2],)), bound[1],
                        np.ascontiguousarray(values, dtype=np.float64).reshape(-1, 9))
        finally:
            restore(handle, ctypes.byref(ptr))


@numba.njit(cache=True)
def _add_blocks(array, slots, values):
    """array[block slots[k]] += values[k] (row-major) into BAIJ's column-major blocks."""
    for k in range(len(slots)):
        base = 9 * slots[k]
        for a in range(3):
            for b in range(3):
                array[base + 3 * b + a] += values[k, 3 * a + b]
