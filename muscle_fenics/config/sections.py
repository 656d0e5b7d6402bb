"""The scene schema's sections: each dataclass one ``[section]`` of a scene file, each field
one key with its default, documentation and check (muscle_fenics/core/settings.py). The numerical
sections ``[grid]``, ``[reference]``, ``[solver]`` and ``[registration]`` are the option
classes of muscle_fenics/core/options.py (``[solver]`` and ``[registration]`` with the run's time
grid and the target file added); :class:`muscle_fenics.config.scene.Scene` composes them all.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass

from muscle_fenics.core.options import (
    GridOptions,
    ModelKind,
    ReferenceOptions,
    RegistrationOptions,
    SolverOptions,
    cells_check,
)
from muscle_fenics.core.settings import (
    all_positive,
    between,
    non_negative,
    positive,
    setting,
    unit_interval,
)
from muscle_fenics.laws.hill import ForceLength, ForceVelocity
from muscle_fenics.laws.materials import MUSCLE, TENDON, MatrixLaw
from muscle_fenics.laws.membrane import MembraneForm
from muscle_fenics.laws.mtu import WireTendon
from muscle_fenics.laws.springs import SpringLaw
from muscle_fenics.model.architecture import Architecture
from muscle_fenics.model.muscle import BoundaryKind, LoadKind
from muscle_fenics.signals.emg import Dynamics


# ------------------------------------------------------------------ conventions (enums)
class GeometryKind(str, enum.Enum):
    """Where the muscle surface comes from.

    ``muscle``: the paper's typical muscle, a generalized cylinder made by
    :mod:`muscle_fenics.meshes.cylinder`; ``box``: an axis-aligned box for verification;
    ``surface``: any closed triangle surface file that meshio reads (STL, OBJ, VTK, PLY).
    """

    MUSCLE = "muscle"
    BOX = "box"
    SURFACE = "surface"


class Tissue(str, enum.Enum):
    """Which matrix law a region uses (the paper's muscle and tendon parameter sets)."""

    MUSCLE = "muscle"
    TENDON = "tendon"


# ------------------------------------------------------------------ field checks
def _strain_at_max_force(v):
    return None if v == 0 or 0.005 <= v <= 0.3 else "must be 0 (off) or in [0.005, 0.3]"


# ------------------------------------------------------------------ sections
@dataclass(frozen=True, slots=True)
class GeometrySection:
    kind: GeometryKind = setting(GeometryKind.MUSCLE, "muscle | box | surface")
    size: tuple[float, float, float] = setting(
        (0.03, 0.01, 0.01), "box edge lengths [x, y, z] in m (box)", all_positive, 3
    )
    length: float = setting(0.10, "muscle length along x, tendon tip to tendon tip, m", positive)
    belly_radius: float = setting(0.02, "largest radius of the belly, m", positive)
    tendon_radius: float = setting(0.0085, "radius of the tendons, m", positive)
    tendon_length: float = setting(
        0.015,
        "length of tendon tissue at each end along x, m (muscle, surface; 0 = all belly)",
        non_negative,
    )
    n_axial: int = setting(64, "surface rings along the muscle", between(4, 4096))
    n_around: int = setting(48, "surface vertices around each ring", between(6, 4096))
    file: str = setting("", "closed triangle surface file read with meshio (surface)")
    scale: float = setting(1.0, "factor from the surface file's unit to m (1e-3 for mm)", positive)
    tendon_files: tuple[str, ...] = setting(
        (), "closed surfaces (meshio, m after geometry.scale) of the tendon regions: tissue "
        "inside any of them is tendon (surface; instead of geometry.tendon_length)")


GridSection = GridOptions
"""``[grid]`` (muscle_fenics/core/options.py)."""


@dataclass(frozen=True, slots=True)
class LawSection:
    """One matrix law, in Pa (see :class:`muscle_fenics.laws.materials.MatrixLaw`)."""

    C10: float = setting(0.0, "Pa (defaults: the tendon's the paper's N/cm² values × 1e4; the "
                         "muscle's their Yeoh form, C10 + C01 and C20 + C02 + C11, strongly "
                         "elliptic: the paper's own, demos/scenes/paper/, is not past 35 % "
                         "strain)")
    C01: float = setting(0.0, "Pa")
    C20: float = setting(0.0, "Pa")
    C02: float = setting(0.0, "Pa")
    C11: float = setting(0.0, "Pa")
    K: float = setting(0.0, "bulk penalty, Pa", positive)

    def law(self) -> MatrixLaw:
        return MatrixLaw(self.C10, self.C01, self.C20, self.C02, self.C11, self.K)


def _law_section(law: MatrixLaw) -> LawSection:
    return LawSection(law.C10, law.C01, law.C20, law.C02, law.C11, law.K)


@dataclass(frozen=True, slots=True)
class MaterialsSection:
    matrix: Tissue = setting(Tissue.MUSCLE, "law of a box: muscle | tendon (box only)")
    density: float = setting(1060.0, "mass density, kg/m³", positive)
    muscle: LawSection = setting(_law_section(MUSCLE), "muscle belly law (Pa)")
    tendon: LawSection = setting(_law_section(TENDON), "tendon law (Pa)")


@dataclass(frozen=True, slots=True)
class LoadSection:
    kind: LoadKind = setting(LoadKind.POINT, "point | area | patch")
    position: tuple[float, float, float] = setting((0.0, 0.0, 0.0), "point, m (point, patch)",
                                                None, 3)
    force: tuple[float, float, float] = setting((0.0, 0.0, 0.0), "force, N (point, patch)", None,
                                             3)
    radius: float = setting(0.01, "radius of the patch on the muscle surface, m (patch)",
                         positive)
    region_min: tuple[float, float, float] = setting(
        (-1e30, -1e30, -1e30), "lower corner of the faces' region, m (area)", None, 3
    )
    region_max: tuple[float, float, float] = setting(
        (1e30, 1e30, 1e30), "upper corner of the faces' region, m (area)", None, 3
    )
    traction: tuple[float, float, float] = setting(
        (0.0, 0.0, 0.0), "traction on the reference faces, Pa (area)", None, 3
    )


@dataclass(frozen=True, slots=True)
class BoundarySection:
    kind: BoundaryKind | None = setting(
        None, "roller | clamped (box) | fixed_ends (muscle, surface; the default there)"
    )
    stretch: float = setting(1.0, "stretch λ imposed at x max (box)", positive)
    ramp_time: float | None = setting(
        None, "time over which stretch and loads grow linearly from 0, s (default: from "
        "ramp_start to t_end)",
        non_negative,
    )
    ramp_start: float = setting(
        0.0, "time at which stretch and loads start to grow, s (0 before)", non_negative)
    end_depth: float = setting(
        0.0, "depth of the fixed region at each end beyond the extreme node plane, m",
        non_negative,
    )
    loads: tuple[LoadSection, ...] = setting((), "[[boundary.loads]] tables")
    ends_file: str | None = setting(
        None, "CSV end,x,y,z,area_m2 (end: origin | insertion): the held points of fixed_ends "
        "on a rasterised grid, instead of the end caps at the x extremes")
    insertion_displacement: tuple[float, float, float] = setting(
        (0.0, 0.0, 0.0), "displacement of the held insertion end (fixed_ends), m, reached "
        "over ramp_time: the muscle–tendon unit stretched or sheared through its tendons",
        None, 3)


@dataclass(frozen=True, slots=True)
class ModelSection:
    kind: ModelKind = setting(ModelKind.EMBEDDED, "embedded | wire | reference")


@dataclass(frozen=True, slots=True)
class WireSection:
    """The 1D equilibrium muscle–tendon unit (``model.kind = "wire"``,
    muscle_fenics/laws/mtu.py)."""

    tendon: WireTendon = setting(
        WireTendon.SCENE, "scene (linear, the scene's tendon stiffness: springs and matrix) | "
        "rigid")
    fiber_damping: float = setting(
        0.0, "β: a damping force β F0 λ̇/Vvm beside the Hill force (Millard's damped model; "
        "0: none)", lambda v: None if 0 <= v <= 10 else "must be in [0, 10]")


ReferenceSection = ReferenceOptions
"""``[reference]`` (muscle_fenics/core/options.py)."""


def _fiber_count(v):
    if v > 100_000:
        return "must be <= 100000"
    return None if v >= 0 else "must be >= 0 (0: from the insertion area and fiber density)"


@dataclass(frozen=True, slots=True)
class FibersSection:
    architecture: Architecture | None = setting(
        None, "parallel | pennate | bipennate (absent: no fibers)"
    )
    segments_per_fiber: int = setting(20, "equal segments per fiber", between(1, 10_000))
    n_fibers: int = setting(
        0, "number of fibers Nbf (0: insertion area × the reference density)", _fiber_count
    )
    max_isometric_force: float = setting(
        0.0, "F0 of the whole muscle, N (0: from specific_tension, else the reference force "
        "per fiber × Nbf)", non_negative,
    )
    specific_tension: float = setting(
        0.0, "σ0, Pa: F0 = σ0 × PCSA, PCSA = the belly's volume over the fibers' mean optimal "
        "length (template fibers; 0: max_isometric_force or the reference density)",
        non_negative,
    )
    reference_fibers: int = setting(150, "the paper's bipennate fiber count", between(1, 100_000))
    reference_force: float = setting(1000.0, "the paper's bipennate F0, N", positive)
    margin: float = setting(
        0.92, "fibers fill this fraction of the muscle's radius", lambda v: None
        if 0 < v <= 1 else "must be in (0, 1]",
    )
    force_length: ForceLength = setting(ForceLength.GAUSSIAN, "gaussian | none")
    force_velocity: ForceVelocity = setting(ForceVelocity.BOUNDED, "bounded | paper | none")
    fl_width: float = setting(0.5, "b of the Gaussian force-length curve", positive)
    max_contraction_velocity: float = setting(10.0, "Vvm, optimal lengths per s", positive)
    fv_shape: float = setting(0.3, "Vsh of the force-velocity hyperbola", positive)
    eccentric_max: float = setting(
        1.3, "fv for fast lengthening (bounded branch)",
        lambda v: None if v > 1 else "must be > 1",
    )
    passive: bool = setting(False, "passive fiber force (off in the paper)")
    rest_stretch: float = setting(
        1.0, "fiber stretch λ = L/Lc0 in the rest state (1: Lc0 = the initial length, the "
        "paper; > 1 starts the fibers on the descending limb)", positive)
    file: str | None = setting(
        None, "polylines (meshio line cells, m) instead of the architecture's template fibers, "
        "each resampled to segments_per_fiber (embedded model)")


@dataclass(frozen=True, slots=True)
class TendonSpringsSection:
    enabled: bool = setting(False, "embed springs along x in the tendons")
    law: SpringLaw = setting(
        SpringLaw.TENSION_ONLY, "tension_only (collagen, slack in compression: FEBio's fibers, "
        "OpenSim's tendon) | linear (T = E A (λ − 1) in compression too: the paper's)")
    youngs_modulus: float = setting(
        1.2e9, "Pa (human tendon, Maganaris & Paul 1999; the paper's: 200e3)", positive)
    strain_at_max_force: float = setting(
        0.049, "tendon strain at the fibers' F0 (OpenSim's 0.049; humans 0.02-0.06): the "
        "springs get the cross-section that, with the tendon matrix, stretches each tendon "
        "this much at F0 (0: give tendon_springs.cross_section)", _strain_at_max_force)
    cross_section: float = setting(
        0.0, "m² per spring, with strain_at_max_force = 0 (0 too: the tendon's cross-section "
        "shared by the springs, the paper's)", non_negative,
    )
    n_springs: int = setting(24, "springs per tendon", between(1, 10_000))
    segments: int = setting(4, "segments per spring", between(1, 10_000))
    file: str | None = setting(
        None, "polylines (meshio line cells, m) instead of straight springs along x (needs "
        "tendon_springs.cross_section)")


@dataclass(frozen=True, slots=True)
class MembraneSection:
    """The aponeurosis: the architecture's sheets (pennate, bipennate) or a triangle file."""

    enabled: bool = setting(False, "embed the aponeurosis membrane(s)")
    youngs_modulus: float = setting(200e3, "Pa, along the line of action (the paper: 200 kPa)",
                                 positive)
    transverse_modulus: float = setting(
        0.0, "Pa, across it (0: equal to youngs_modulus, an isotropic sheet)", non_negative)
    law: MembraneForm = setting(MembraneForm.NEO_HOOKEAN, "neo_hookean (compression-stable) | svk "
                             "(St Venant–Kirchhoff, the paper's Hookean sheet)")
    poisson_ratio: float = setting(0.3, "plane-stress Poisson ratio, in [0, 0.5)",
                                lambda v: None if 0 <= v < 0.5 else "must be in [0, 0.5)")
    thickness: float = setting(1e-3, "m (the paper: 1 mm)", positive)
    resolution: tuple[int, int] = setting((12, 6), "[n_u, n_v] triangle-grid cells per sheet",
                                       lambda v: cells_check(list(v)), length=2)
    file: str | None = setting(None, "triangle-mesh file (meshio) instead of the template sheets")


@dataclass(frozen=True, slots=True)
class RampSection:
    t0: float = setting(0.0, "s", non_negative)
    t1: float = setting(0.1, "s", non_negative)
    a0: float = setting(0.0, "activation at t <= t0", unit_interval)
    a1: float = setting(1.0, "activation at t >= t1", unit_interval)


def _pair_increasing(v):
    return None if 0 < v[0] < v[1] else "must be [low, high] with 0 < low < high"


@dataclass(frozen=True, slots=True)
class EmgSection:
    """Raw EMG → activation (muscle_fenics/signals/emg.py, where the defaults' sources are
    given)."""

    file: str = setting("", "raw EMG: CSV (time_s, channels...), OpenSim .sto/.mot or C3D ('': "
                     "none, the samples come from run --stream)")
    column: str | None = setting(None, "the channel (default: the first)")
    mvc: float = setting(0.0, "the MVC envelope peak, in the record's unit (0: from mvc_file, "
                      "else the record's own peak, with a warning)", non_negative)
    mvc_file: str | None = setting(None, "an MVC recording of the same channel")
    band: tuple[float, float] = setting((20.0, 450.0), "band-pass Butterworth edges, Hz",
                                     _pair_increasing, 2)
    lowpass: float = setting(6.0, "envelope low-pass cut-off, Hz", positive)
    order: int = setting(4, "Butterworth order of both filters", between(1, 12))
    causal: bool = setting(False, "forward filters only (what a live stream allows); false: "
                        "zero-phase")
    dynamics: Dynamics = setting(Dynamics.ZAJAC, "zajac | buchanan | none")
    activation_time: float = setting(0.015, "τ_act of zajac, s", positive)
    deactivation_time: float = setting(0.050, "τ_deact of zajac, s", positive)
    gamma: tuple[float, float] = setting((-0.95, -0.95), "γ1, γ2 of buchanan (at rate)", None, 2)
    delay: float = setting(0.010, "electromechanical delay of buchanan, s", non_negative)
    shape_factor: float = setting(-1.5, "A of buchanan, in (-3, 0)")
    rate: float = setting(1000.0, "buchanan's sampling rate, Hz", positive)


@dataclass(frozen=True, slots=True)
class ActivationSection:
    """Exactly one source: ``constant``, ``ramp`` (a table), ``file`` (CSV time_s,activation
    or an OpenSim .sto/.mot column, linearly interpolated, held constant outside its range)
    or ``emg`` (a raw EMG record processed to activation)."""

    constant: float | None = setting(None, "a(t) = constant, in [0, 1] (default 0)", unit_interval)
    ramp: RampSection | None = setting(None, "{t0, t1, a0, a1}: linear from a0 to a1")
    file: str | None = setting(None, "CSV with columns time_s,activation, or OpenSim .sto/.mot")
    column: str | None = setting(None, "the column of a .sto/.mot file (default: the first "
                              "after time)")
    emg: EmgSection | None = setting(None, "[activation.emg]: raw EMG processed to activation")


@dataclass(frozen=True, slots=True)
class SolverSection(SolverOptions):
    """``[solver]``: the run's time grid and the step's solve (muscle_fenics/core/options.py)."""

    dt: float = setting(1e-3, "time step, s", positive)
    t_end: float = setting(0.1, "end time, s", positive)


@dataclass(frozen=True, slots=True)
class OutputSection:
    fields_every: int = setting(
        1, "write fields.xdmf every this many steps (0: only the initial state)", non_negative
    )
    checkpoint_every: int = setting(
        0, "write a checkpoint every this many steps, for `run --resume` (0: only when "
        "interrupted)", non_negative)


@dataclass(frozen=True, slots=True)
class RegistrationSection(RegistrationOptions):
    """``muscle-fenics register``: the generic model deformed onto a target surface
    (muscle_fenics/core/options.py), and the target."""

    target: str | None = setting(None, "closed target surface (meshio: STL, OBJ, PLY, VTK, "
                                 "VTU)")
    scale: float = setting(1.0, "factor from the target file's unit to m (1e-3 for mm)",
                           positive)
