"""Numerical choices as typed objects: how a muscle is discretised and how its steps are solved.

Each option is defined once, here, as a settings field (muscle_fenics/core/settings.py: default,
documentation, check): the scene schema's ``[grid]``, ``[reference]``, ``[solver]`` and
``[registration]`` sections are these dataclasses (``[solver]`` and ``[registration]`` add
the run's time grid and the target file), and the plan (muscle_fenics/config/describe.py) hands them
to the discretisation factory (muscle_fenics/discretise/discretisation.py), the solvers
(muscle_fenics/solve/, muscle_fenics/stepping/) and the registration, which read nothing else
of the scene. They validate in ``__post_init__``: a bad value raises
:class:`~muscle_fenics.core.settings.SettingError` naming the field.
"""

from __future__ import annotations

import enum
import typing
from dataclasses import dataclass

from muscle_fenics.core.settings import (
    OptionsTable,
    SettingError,
    between,
    check_fields,
    non_negative,
    one_of,
    positive,
    setting,
)


class ModelKind(str, enum.Enum):
    """``embedded``: the volumetric model (coarse rasterised grid, matrix, embedded fibers,
    springs, membrane); ``wire``: the classical 1D Hill line of action from origin to insertion
    (no FEM); ``reference``: the fine pure-FEM model (conforming tetrahedra, P2, the fibers as
    a continuum; see muscle_fenics/discretise/discretisation.py)."""

    EMBEDDED = "embedded"
    WIRE = "wire"
    REFERENCE = "reference"


class HexElement(str, enum.Enum):
    """The displacement element on the grid's hexes (``grid.element``).

    ``lagrange``: the tensor-product Lagrange hex of ``grid.degree`` (8 nodes trilinear, 27
    triquadratic). ``serendipity``: the 20-node quadratic hex (``degree = 2`` only; basix's
    serendipity element, DOLFINx's "S"; Abaqus' C3D20): the complete quadratic polynomials
    and the products x²y, x²z, … that make it quadratic along every edge, without the 6 face
    and 1 centre nodes of the triquadratic hex: 4 instead of 8 nodes per hex of a large
    lattice (0.58–0.62× the dofs on the shipped muscle's lattices) and 60 instead of 81 dofs
    per hex. Its dofs are vertex values and edge moments
    (basix's Legendre variant), not the values at the mid-side nodes."""

    LAGRANGE = "lagrange"
    SERENDIPITY = "serendipity"


class Volumetric(str, enum.Enum):
    """How the volumetric term K/2 (J-1)² is integrated on the hexes.

    ``reduced``: selective reduced integration, the volumetric term at one point per
    trilinear hex (2×2×2 per triquadratic one), the deviatoric one at the full rule
    (locking-free, the default); ``full``: everything at the
    deviatoric rule (the plain penalty; locks for K ≫ C10; kept for comparison).
    """

    REDUCED = "reduced"
    FULL = "full"


class Scheme(str, enum.Enum):
    """Time discretisation.

    ``linearized``: backward Euler with one Newton iteration per step (SOFA's implicit Euler);
    ``newton``: backward Euler iterated to convergence; ``quasistatic``: no inertia, each step
    an equilibrium at the step's load.
    """

    LINEARIZED = "linearized"
    NEWTON = "newton"
    QUASISTATIC = "quasistatic"


class PressureUpdate(str, enum.Enum):
    """How Newton's iterates carry the matrix's volumetric pressure p = K (J − 1)
    (muscle_fenics/solve/newton.py).

    ``displacement``: p of the displacement iterate (the residual of Π; PETSc's backtracking
    line search on its norm). ``mixed``: the mixed u–p form with p an unknown per volumetric
    point, eliminated point by point: p takes its Newton update from the iterate,
    p = K (J_k − 1 + J_k F_k⁻ᵀ : ∇Δu), the tangent's geometric term uses it, and the line
    search measures the residual with it; a converged step is the same solution (its final
    residual is that of Π). A full Newton step then does not raise the residual by K times
    its volume change's second-order term, which made the pennate reference creep
    (docs/findings.md "One truth: the references"). ``auto``: ``mixed`` on the reference,
    ``displacement`` on the embedded grid (where it saves 5-15 % of the iterations, the
    first step's most, at about the same time per step).
    """

    AUTO = "auto"
    MIXED = "mixed"
    DISPLACEMENT = "displacement"


DYNAMIC_ATOL = 1e-6
"""Newton's default absolute tolerance in the dynamic schemes, N: 1 µN, 10⁻⁸ of the shipped
muscles' forces (48–160 N). A dynamic step's tangent holds M/Δt², so 1 µN leaves ≲ 10⁻¹² m.
Measured on the verification protocol against 10⁻⁹ N: Newton iterations parallel 90 → 69,
pennate 124 → 96, bipennate 116 → 86 (40 steps), the forces moved by ≤ 1.0·10⁻⁹ of the peak
and the 27 probes by ≤ 6·10⁻¹³ m (docs/findings.md "Newton's tolerance")."""
QUASISTATIC_ATOL = 1e-9
"""Newton's default absolute tolerance of ``quasistatic``, N: an equilibrium reached in one step
is checked against closed forms at 10⁻⁸ of loads of a few N."""


class Preconditioner(str, enum.Enum):
    """Preconditioner of the MINRES solves (symmetric ones only: MINRES needs an SPD one).

    ``auto`` picks ``lu`` (a direct factorisation, so that MINRES converges in one iteration;
    MUMPS on several ranks), chosen by measurement (README): with K/μ0 ≈ 1e4 the stiffness is
    too ill-conditioned for 50 SOR/Jacobi/GAMG-preconditioned MINRES iterations, and on the
    coarse grids that the method is about, LU is also the fastest per step. The iterative ones
    reproduce the paper's inexact setting (MINRES capped at 50 iterations).
    """

    AUTO = "auto"
    JACOBI = "jacobi"
    SOR = "sor"
    GAMG = "gamg"
    LU = "lu"


MAX_CELLS = 200_000
"""``grid.cells``' hard bound (≈ 700 k dofs, whose LU factor alone needs ≈ 90 GB); below it,
what a run may use is decided from the estimate of muscle_fenics/discretise/budget.py against the
machine."""


def cells_check(v):
    """``grid.cells``: a count within MAX_CELLS, or [nx, ny, nz] whose product is."""
    if isinstance(v, int):
        return between(1, MAX_CELLS, " (larger grids exceed the memory of this machine "
                       "class)")(v)
    if not all(n >= 1 for n in v):
        return "every entry must be >= 1"
    total = 1
    for n in v:
        total *= n
    return None if total <= MAX_CELLS else f"nx·ny·nz = {total} must be <= {MAX_CELLS}"


def _fraction_in_half_open(v):
    return None if 0.0 < v <= 1.0 else "must be in (0, 1]"


@dataclass(frozen=True, slots=True)
class GridOptions:
    """The rasterised hexahedral grid of the embedded model (``[grid]``). The displacement
    is trilinear or triquadratic (``degree``; docs/findings.md, "The budget's fourth pass");
    the ghost penalty is muscle_fenics/embedded/ghost.py, energy sampling
    muscle_fenics/physics/matrix.py."""

    cells: int | tuple[int, int, int] = setting(
        18, "target number of hexes (the rasteriser picks the spacing), or [nx, ny, nz] (box)",
        cells_check, 3)
    samples: int = setting(
        8, "sub-samples per direction in each Gauss point's sub-box (volume fractions)",
        between(1, 32))
    degree: int = setting(
        1, "displacement degree on the hexes: 1 (trilinear) | 2 (triquadratic: Ψ_dev at 3×3×3 "
        "points, Ψ_vol at 2×2×2; 3.5× the dofs of the same lattice, far more accurate per "
        "hex for pennate muscles)", one_of(1, 2))
    element: HexElement = setting(
        HexElement.LAGRANGE, "lagrange (tensor-product, 8 or 27 nodes) | serendipity (the "
        "20-node quadratic hex, degree = 2: 0.6× the dofs of the triquadratic one)")
    quadrature_points: int = setting(
        2, "Gauss points per direction of the deviatoric energy: 2 | 3 (finer in cut hexes; "
        "triquadratic hexes always take 3)", one_of(2, 3))
    volumetric: Volumetric = setting(Volumetric.REDUCED, "reduced (locking-free) | full")
    offset: tuple[float, float, float] = setting(
        (0.0, 0.0, 0.0), "shift of the lattice, in fractions of a cell per axis, each in [0, 1)",
        lambda v: None if all(0.0 <= x < 1.0 for x in v) else "every entry must be in [0, 1)",
        3)
    align_tendons: bool = setting(
        True, "make the tendon-belly junctions node planes (no hex holds both tissues)")
    ghost_penalty: float = setting(
        0.3, "γ/(μ0 h) of the ghost penalty tying the gradient across the faces of partly "
        "empty hexes (0: off)", non_negative)
    align_sheets: bool = setting(
        True, "put node planes on the flat aponeuroses normal to y or z (the bipennate "
        "central sheet): the lattice's shift along that axis is chosen for it")
    fit_sheets: bool = setting(
        False, "bend the lattice's y or z node layers onto the aponeuroses (curved, tilted) so "
        "that each sheet is a node surface (muscle_fenics/discretise/fitting.py)")
    ghost_second_derivatives: bool = setting(
        True, "on quadratic hexes, penalise the jump of the second derivatives too "
        "(h² γ w_F |[∇∇u]|²; without it the mid-side nodes of sliver hexes are held by "
        "nothing)")
    ghost_band: float = setting(
        0.5, "φ_full in (0, 1]: faces between hexes at least this full of material carry no "
        "ghost penalty (weight 1 − min φ / φ_full)", _fraction_in_half_open)
    energy_sampling: float = setting(
        1.0, "s in (0, 1]: Ψ_dev at each hex's mean strain plus s × (Gauss rule − one point) "
        "(Krysl's mean-strain hexahedron; 1: the Gauss rule alone; needs volumetric = "
        "'reduced')", _fraction_in_half_open)
    aspect: float = setting(
        1.0, "the hexes' x edge (along the muscle) over their y and z edges, in [0.2, 1]: "
        "< 1 resolves the taper and the series path along the muscle with as many hexes",
        between(0.2, 1.0))

    def __post_init__(self):
        check_fields(self)
        if isinstance(self.cells, tuple) and self.aspect != 1.0:
            raise SettingError("aspect", self.aspect,
                               f"shapes the hexes of a target count; cells = "
                               f"{list(self.cells)} fixes the lattice itself (set aspect = 1 "
                               "or give a target number of hexes)")
        if self.element == HexElement.SERENDIPITY and self.degree != 2:
            raise SettingError("element", self.element.value,
                               f"the serendipity hex is quadratic: it needs degree = 2 "
                               f"(degree = {self.degree})")
        if self.energy_sampling < 1.0 and self.degree != 1:
            raise SettingError("energy_sampling", self.energy_sampling,
                               "samples Ψ_dev at the trilinear hex's mean strain: it needs "
                               "degree = 1")
        if self.energy_sampling < 1.0 and self.volumetric != Volumetric.REDUCED:
            raise SettingError("energy_sampling", self.energy_sampling,
                               "samples Ψ_dev at the one volumetric point per hex: it needs "
                               "volumetric = 'reduced'")

    @property
    def deviatoric_points(self) -> int:
        """Gauss points per direction of Ψ_dev (at least degree + 1: the triquadratic hex's
        stiffness is exact for affine stress fields with 3)."""
        return max(self.quadrature_points, self.degree + 1)

    @property
    def volumetric_points(self) -> int:
        """Gauss points per direction of Ψ_vol: ``reduced``, one per hex (trilinear) or 2×2×2
        (triquadratic: eight volume constraints on its 81 dofs, the Q2/P1-like pair)."""
        if self.volumetric == Volumetric.FULL:
            return self.deviatoric_points
        return self.degree


class ReferenceMesh(str, enum.Enum):
    """The reference's conforming mesh. ``ogrid``: structured hexahedra of the typical muscle
    (a body of revolution), conforming to the aponeuroses, the fiber region's outer boundary
    and the tendon–belly junctions (muscle_fenics/meshes/ogrid.py); ``tetrahedra``: gmsh
    tetrahedra of any closed surface (the sheets embedded, not conforming); ``auto``: the
    O-grid where the muscle is the generated typical muscle, tetrahedra otherwise."""

    AUTO = "auto"
    OGRID = "ogrid"
    TETRAHEDRA = "tetrahedra"


class ReferenceSprings(str, enum.Enum):
    """The tendon springs on the reference. ``continuum``: the template's springs as a
    stiffness density along x over their region (forms/tendon_springs.py), which converges
    under refinement; ``discrete``: the embedded model's own line springs, whose share of the
    tendon's stiffness fades as the mesh refines below their spacing (1D inclusions in 3D).
    Springs from a file are discrete either way."""

    CONTINUUM = "continuum"
    DISCRETE = "discrete"


@dataclass(frozen=True, slots=True)
class ReferenceOptions:
    """The conforming reference (``[reference]``): mesh kind, cell size, displacement
    degree."""

    cell_size: float = setting(
        0.006, "cell size of the reference mesh, m (the O-grid at 6 mm: 4 cells across the "
        "template square, within 0.1 / 0.4 / 0.9 % of 4.5 mm in peak force: parallel / "
        "pennate / bipennate)",
        lambda v: None if v >= 1e-3 else "must be >= 0.001 m (the O-grid has 34 k dofs at "
        "4.5 mm, ≈ 3e6 at 1 mm: beyond this machine class)")
    degree: int = setting(2, "displacement degree (2: P2 tetrahedra with one volume constraint "
                          "per cell, Q2 hexahedra with eight)", one_of(1, 2))
    mesh: ReferenceMesh = setting(ReferenceMesh.AUTO, "auto | ogrid (structured hexahedra of "
                                  "the typical muscle) | tetrahedra (gmsh, any surface)")
    springs: ReferenceSprings = setting(
        ReferenceSprings.CONTINUUM, "continuum (the template's tendon springs as a stiffness "
        "density: converges under refinement) | discrete (the embedded model's line springs)")

    def __post_init__(self):
        check_fields(self)


@dataclass(frozen=True, slots=True)
class SolverOptions:
    """Time scheme, linear solver and Newton settings of a step's solve and its scheme
    (``[solver]`` without its time grid; muscle_fenics/solve/, muscle_fenics/stepping/)."""

    scheme: Scheme = setting(Scheme.LINEARIZED, "linearized | newton | quasistatic")
    pc: Preconditioner = setting(Preconditioner.AUTO, "auto | jacobi | sor | gamg | lu")
    ksp_max_it: int = setting(50, "MINRES iteration cap (the paper: 50)", between(1, 100_000))
    pc_lag: int = setting(
        0, "rebuild the LU factorisation every pc_lag-th Newton iteration, across steps, and "
        "solve with GMRES (1: every iteration, MINRES; 0: automatic — every iteration up to "
        "500 dofs, above that reused until a solve takes more than pc_rebuild_its iterations)",
        between(0, 1000))
    pc_rebuild_its: int = setting(
        12, "with a reused factorisation (pc_lag = 0, > 500 dofs): rebuild it after a GMRES "
        "solve that took more iterations", between(1, 1000))
    petsc: OptionsTable = setting(
        OptionsTable(), "[solver.petsc]: PETSc options of the step's solvers, e.g. "
        "{ksp_type = \"cg\", pc_type = \"gamg\"} (keys: ksp_type, pc_type, ksp_rtol, ksp_atol, "
        "ksp_max_it, ksp_norm_type, ksp_gmres_restart, ksp_initial_guess_nonzero and the "
        "families pc_factor_*, pc_gamg_*, pc_hypre_*, pc_mg_*, mg_levels_*, mg_coarse_*, "
        "mat_mumps_*, pc_asm_*, sub_*, pc_sor_*, ksp_chebyshev_*)")
    ksp_rtol: float = setting(1e-8, "MINRES relative tolerance (the paper: 1e-8)", positive)
    newton_forcing: float = setting(
        1e-4, "relative tolerance of Newton's linear solves with a kept factorisation in the "
        "dynamic schemes (inexact Newton; the linearized step, quasistatic and fresh "
        "factorisations solve to ksp_rtol)", between(1e-14, 0.5))
    newton_max_it: int = setting(25, "Newton iteration cap (newton, quasistatic)",
                                 between(1, 1000))
    newton_rtol: float = setting(1e-9, "Newton relative residual tolerance (of the step's "
                                 "first residual)", positive)
    newton_atol: float | None = setting(
        None, "Newton absolute residual tolerance, N (default: 1e-6 for newton and the "
        "linearized scheme's fallback, 1e-9 for quasistatic)", positive)
    max_cutbacks: int = setting(6, "times a failed step is retried with dt halved",
                                between(0, 50))
    rayleigh_mass: float = setting(0.0, "Rayleigh damping α (C = αM + βK), 1/s", non_negative)
    rayleigh_stiffness: float = setting(0.0, "Rayleigh damping β, s", non_negative)
    max_residual_growth: float = setting(
        3.0, "a linearized step that multiplies the residual by more is rejected (0: off)",
        non_negative)
    newton_fallback: bool = setting(
        True, "a rejected linearized step is solved by Newton before dt is cut back")
    pressure: PressureUpdate = setting(
        PressureUpdate.AUTO, "auto | mixed | displacement: how Newton updates the matrix's "
        "volumetric pressure (mixed: as an unknown per volumetric point, the same solution; "
        "auto: mixed on the reference, displacement on the embedded grid)")

    def __post_init__(self):
        check_fields(self)

    @property
    def pc_type(self) -> str:
        if self.pc != Preconditioner.AUTO:
            return self.pc.value
        return "lu"

    @property
    def absolute_tolerance(self) -> float:
        """Newton's absolute residual tolerance (N): ``newton_atol``, or by the scheme
        (``DYNAMIC_ATOL``, ``QUASISTATIC_ATOL``)."""
        if self.newton_atol is not None:
            return self.newton_atol
        return QUASISTATIC_ATOL if self.scheme == Scheme.QUASISTATIC else DYNAMIC_ATOL


class Prealign(str, enum.Enum):
    """How a registration target is first placed (muscle_fenics/apps/registration.py): ``none``,
    where it lies (it must overlap the generic muscle); ``principal_axes``, the centroid,
    principal axes and radii of gyration of the two solids matched."""

    NONE = "none"
    PRINCIPAL_AXES = "principal_axes"


def _stiffness_pair(v):
    return None if 0 < v[0] <= v[1] else "must be [β0, β1] with 0 < β0 <= β1"


@dataclass(frozen=True, slots=True)
class RegistrationOptions:
    """Settings of the registration (muscle_fenics/apps/registration.py; ``[registration]``
    without its target file); stiffness as (β0, β1)."""

    prealign: Prealign = setting(Prealign.PRINCIPAL_AXES, "none | principal_axes")
    stages: int = setting(6, "stiffness stages", between(1, 100))
    stiffness: tuple[float, float] = setting(
        (0.3, 300.0), "[β0, β1]: attraction stiffness per unit area of the first and last "
        "stage, in units of μ0/h (geometric in between)", _stiffness_pair, 2)
    icp_iterations: int = setting(3, "closest-point updates (solves) per stage",
                                  between(1, 100))
    symmetric: bool = setting(True, "also pull the target's vertices onto the generic surface")
    poisson_ratio: float = setting(
        0.3, "ν of the compressible neo-Hookean regulariser (each tissue's μ0)",
        lambda v: None if 0 <= v < 0.5 else "must be in [0, 0.5)")

    newton_max_it: typing.ClassVar[int] = 40
    """Newton iteration cap of one stage's solve (not a scene key)."""

    def __post_init__(self):
        check_fields(self)

    def stage_stiffness(self) -> list[float]:
        """β per stage (geometric from β0 to β1)."""
        b0, b1 = self.stiffness
        n = self.stages
        return [b0 * (b1 / b0) ** (k / (n - 1)) if n > 1 else b1 for k in range(n)]
