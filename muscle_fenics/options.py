"""Numerical choices as typed objects: how a muscle is discretised and how its steps are solved.

The scene file's ``[model]``, ``[grid]``, ``[reference]`` and ``[solver]`` sections are
translated into these once (muscle_fenics/describe.py); the discretisation factory
(muscle_fenics/discretisation.py) and the stepper read only these, never the scene schema.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass


class ModelKind(str, enum.Enum):
    """``embedded``: the volumetric model (coarse rasterised grid, matrix, embedded fibers,
    springs, membrane); ``wire``: the classical 1D Hill line of action from origin to insertion
    (no FEM); ``reference``: the fine pure-FEM model (conforming tetrahedra, P2, the fibers as
    a continuum; see muscle_fenics/discretisation.py)."""

    EMBEDDED = "embedded"
    WIRE = "wire"
    REFERENCE = "reference"


class Volumetric(str, enum.Enum):
    """How the volumetric term K/2 (J-1)² is integrated on the hexes.

    ``reduced``: selective reduced integration, the volumetric term at one point per hex, the
    deviatoric one at the full rule (locking-free, the default); ``full``: everything at the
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


@dataclass(frozen=True, slots=True)
class GridOptions:
    """The rasterised hexahedral grid of the embedded model.

    ``cells``: target hex count or [nx, ny, nz] (boxes); ``samples``: stratified samples per
    direction per Gauss sub-box (volume fractions); the displacement is trilinear
    (triquadratic hexes on the lattice were measured worse and 20–50× slower:
    docs/findings.md); ``quadrature_points``: Gauss points per direction of the deviatoric
    energy (2, or 3: the tissue-aware rule of the cut hexes);
    ``offset``: lattice shift in cell fractions; ``align_tendons``: tendon–belly junctions on
    node planes; ``align_sheets``: node planes on the flat aponeuroses normal to y or z (their
    axis' offset is then chosen); ``ghost_penalty``: γ/(μ0 h) of the ghost penalty on cut
    hexes' faces (muscle_fenics/ghost.py; 0: off) and ``ghost_band`` its φ_full (faces
    between hexes at least this full carry none); ``energy_sampling``: s of the mean-strain
    hexahedron's energy-sampling stabilisation of Ψ_dev (muscle_fenics/matrix.py; 1: the
    Gauss rule alone).
    """

    cells: int | tuple[int, int, int] = 18
    samples: int = 8
    quadrature_points: int = 2
    volumetric: Volumetric = Volumetric.REDUCED
    offset: tuple[float, float, float] = (0.0, 0.0, 0.0)
    align_tendons: bool = True
    ghost_penalty: float = 0.3
    energy_sampling: float = 1.0
    ghost_band: float = 0.5
    align_sheets: bool = True

    def __post_init__(self):
        if not 0.0 < self.ghost_band <= 1.0:
            raise ValueError(f"ghost_band = {self.ghost_band}: must be in (0, 1]")
        if not 0.0 < self.energy_sampling <= 1.0:
            raise ValueError(f"energy_sampling = {self.energy_sampling}: must be in (0, 1]")
        if self.energy_sampling < 1.0 and self.volumetric != Volumetric.REDUCED:
            raise ValueError(f"energy_sampling = {self.energy_sampling} samples Ψ_dev at the "
                             "one volumetric point per hex: it needs volumetric = 'reduced'")
        if self.quadrature_points not in (2, 3):
            raise ValueError(f"quadrature_points = {self.quadrature_points}: must be 2 or 3")
        if self.samples < 1:
            raise ValueError(f"samples = {self.samples}: must be >= 1")

    @property
    def deviatoric_points(self) -> int:
        """Gauss points per direction of Ψ_dev."""
        return self.quadrature_points

    @property
    def volumetric_points(self) -> int:
        """Gauss points per direction of Ψ_vol (1 for the one-point rule)."""
        if self.volumetric == Volumetric.FULL:
            return self.deviatoric_points
        return 1


class ReferenceMesh(str, enum.Enum):
    """The reference's conforming mesh. ``ogrid``: structured hexahedra of the typical muscle
    (a body of revolution), conforming to the aponeuroses, the fiber region's outer boundary
    and the tendon–belly junctions (muscle_fenics/meshes/ogrid.py); ``tetrahedra``: gmsh
    tetrahedra of any closed surface (the sheets embedded, not conforming); ``auto``: the
    O-grid where the muscle is the generated typical muscle, tetrahedra otherwise."""

    AUTO = "auto"
    OGRID = "ogrid"
    TETRAHEDRA = "tetrahedra"


@dataclass(frozen=True, slots=True)
class ReferenceOptions:
    """The conforming reference: mesh kind, cell size (m), displacement degree (1, 2)."""

    cell_size: float = 0.006
    degree: int = 2
    mesh: ReferenceMesh = ReferenceMesh.AUTO

    def __post_init__(self):
        if not self.cell_size > 0:
            raise ValueError(f"cell_size = {self.cell_size}: must be > 0")
        if self.degree not in (1, 2):
            raise ValueError(f"degree = {self.degree}: must be 1 or 2")


@dataclass(frozen=True, slots=True)
class SolverOptions:
    """Time scheme, linear solver and Newton settings of the stepper (see stepper.py)."""

    scheme: Scheme
    pc: Preconditioner = Preconditioner.AUTO
    ksp_max_it: int = 50
    ksp_rtol: float = 1e-8
    newton_forcing: float = 1e-4
    """Relative tolerance of the linear solves inside Newton (``newton``, the linearized
    scheme's fallback) when the factorisation is kept: a constant forcing term, inexact
    Newton; the one linearized solve, ``quasistatic`` and fresh factorisations use
    ``ksp_rtol``."""
    newton_max_it: int = 25
    newton_rtol: float = 1e-9
    newton_atol: float = 1e-9
    max_cutbacks: int = 6
    rayleigh_mass: float = 0.0
    rayleigh_stiffness: float = 0.0
    max_residual_growth: float = 3.0
    pc_lag: int = 1
    """1: a fresh factorisation at every Newton iteration (MINRES); N > 1: every N-th (GMRES);
    0: automatic by size (the stepper's REUSE_ABOVE and rebuild rule)."""
    newton_fallback: bool = True
    """A linearized step that the residual-growth safeguard rejects is solved by Newton
    (with the models' exact laws) before Δt is cut."""
    rebuild_its: int = 12
    """With a reused factorisation: rebuild it after a solve that took more iterations."""
    petsc: tuple[tuple[str, str], ...] = ()
    """``[solver.petsc]``: PETSc options for the stepper's solvers (validated keys)."""

    @property
    def pc_type(self) -> str:
        if self.pc != Preconditioner.AUTO:
            return self.pc.value
        return "lu"


class Prealign(str, enum.Enum):
    """How a registration target is first placed (muscle_fenics/registration.py): ``none``,
    where it lies (it must overlap the generic muscle); ``principal_axes``, the centroid,
    principal axes and radii of gyration of the two solids matched."""

    NONE = "none"
    PRINCIPAL_AXES = "principal_axes"


@dataclass(frozen=True, slots=True)
class RegistrationOptions:
    """Settings of the registration (see the module docstring); stiffness as (β0, β1)."""

    stages: int = 6
    stiffness: tuple[float, float] = (0.3, 300.0)
    icp_iterations: int = 3
    symmetric: bool = True
    prealign: Prealign = Prealign.PRINCIPAL_AXES
    poisson_ratio: float = 0.3
    newton_max_it: int = 40

    def __post_init__(self):
        if self.stages < 1:
            raise ValueError(f"stages = {self.stages}: must be >= 1")
        b0, b1 = self.stiffness
        if not (0 < b0 <= b1):
            raise ValueError(f"stiffness = {list(self.stiffness)}: need 0 < β0 <= β1")
        if self.icp_iterations < 1:
            raise ValueError(f"icp_iterations = {self.icp_iterations}: must be >= 1")
        if not 0 <= self.poisson_ratio < 0.5:
            raise ValueError(f"poisson_ratio = {self.poisson_ratio}: must be in [0, 0.5)")

    def stage_stiffness(self) -> list[float]:
        """β per stage (geometric from β0 to β1)."""
        b0, b1 = self.stiffness
        n = self.stages
        return [b0 * (b1 / b0) ** (k / (n - 1)) if n > 1 else b1 for k in range(n)]
