"""Scene files: one TOML file describes one simulation.

A scene is read with :mod:`tomllib`, checked against the schema below and frozen into a
:class:`Scene`. Every value is in SI units (m, N, Pa, s, kg/m³): material constants are given
in Pa (the paper's N/cm² are converted once, in :mod:`muscle_fenics.materials`, for the
defaults). Any violation raises :class:`SceneError`, whose message names the key path and the
offending value, e.g. ``solver.dt = -0.001: must be > 0``.

The schema is the set of dataclasses below: each field is one key, its metadata holds the
documentation and the range check. Unknown keys, wrong types and out-of-range values are
errors; a missing key takes its default.

``--set section.key=value`` overrides (see :func:`apply_overrides`) parse ``value`` as a TOML
value (a bare word that is not valid TOML is taken as a string) and are validated the same way.
"""

from __future__ import annotations

import dataclasses
import enum
import tomllib
import types
import typing
from dataclasses import dataclass
from pathlib import Path

from muscle_fenics.architecture import Architecture
from muscle_fenics.emg import Dynamics
from muscle_fenics.hill import ForceLength, ForceVelocity
from muscle_fenics.materials import MUSCLE, TENDON, MatrixLaw
from muscle_fenics.membrane import MembraneForm
from muscle_fenics.mtu import WireTendon
from muscle_fenics.muscle import BoundaryKind, LoadKind
from muscle_fenics.options import (
    GridOptions,
    ModelKind,
    ReferenceOptions,
    RegistrationOptions,
    SolverOptions,
    cells_check,
)
from muscle_fenics.settings import (
    OptionsTable,
    SettingError,
    all_positive,
    between,
    non_negative,
    positive,
    setting,
    unit_interval,
)


class SceneError(SettingError):
    """A scene value that cannot be used; ``key`` is its full key path."""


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
"""``[grid]`` (muscle_fenics/options.py)."""


@dataclass(frozen=True, slots=True)
class LawSection:
    """One matrix law, in Pa (see :class:`muscle_fenics.materials.MatrixLaw`)."""

    C10: float = setting(0.0, "Pa (default: the paper's N/cm² value × 1e4)")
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
    """The 1D equilibrium muscle–tendon unit (``model.kind = "wire"``, muscle_fenics/mtu.py)."""

    tendon: WireTendon = setting(
        WireTendon.SCENE, "scene (linear, the scene's tendon stiffness: springs and matrix) | "
        "rigid")
    fiber_damping: float = setting(
        0.0, "β: a damping force β F0 λ̇/Vvm beside the Hill force (Millard's damped model; "
        "0: none)", lambda v: None if 0 <= v <= 10 else "must be in [0, 10]")


ReferenceSection = ReferenceOptions
"""``[reference]`` (muscle_fenics/options.py)."""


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
        0.0, "F0 of the whole muscle, N (0: the reference force per fiber × Nbf)",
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
    enabled: bool = setting(False, "embed linear springs along the fiber paths in the tendons")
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
    """Raw EMG → activation (muscle_fenics/emg.py, where the defaults' sources are given)."""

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
    """``[solver]``: the run's time grid and the step's solve (muscle_fenics/options.py)."""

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
    (muscle_fenics/options.py), and the target."""

    target: str | None = setting(None, "closed target surface (meshio: STL, OBJ, PLY, VTK, "
                                 "VTU)")
    scale: float = setting(1.0, "factor from the target file's unit to m (1e-3 for mm)",
                           positive)


@dataclass(frozen=True, slots=True)
class Scene:
    """A validated, frozen scene. ``path`` is the file it came from (None if built in code)."""

    geometry: GeometrySection = setting(GeometrySection(), "[geometry]")
    model: ModelSection = setting(ModelSection(), "[model]")
    reference: ReferenceSection = setting(ReferenceSection(), "[reference]")
    wire: WireSection = setting(WireSection(), "[wire]")
    grid: GridSection = setting(GridSection(), "[grid]")
    materials: MaterialsSection = setting(MaterialsSection(), "[materials]")
    boundary: BoundarySection = setting(BoundarySection(), "[boundary]")
    fibers: FibersSection = setting(FibersSection(), "[fibers]")
    tendon_springs: TendonSpringsSection = setting(TendonSpringsSection(), "[tendon_springs]")
    membrane: MembraneSection = setting(MembraneSection(), "[membrane]")
    activation: ActivationSection = setting(ActivationSection(), "[activation]")
    solver: SolverSection = setting(SolverSection(), "[solver]")
    output: OutputSection = setting(OutputSection(), "[output]")
    registration: RegistrationSection = setting(RegistrationSection(), "[registration]")
    path: Path | None = None

    @property
    def boundary_kind(self) -> BoundaryKind:
        """The boundary kind in force (scenes may leave it to the geometry's default)."""
        if self.boundary.kind is not None:
            return self.boundary.kind
        if self.geometry.kind == GeometryKind.BOX:
            return BoundaryKind.ROLLER
        return BoundaryKind.FIXED_ENDS

    @property
    def ramp_time(self) -> float:
        b = self.boundary
        return max(self.solver.t_end - b.ramp_start, 0.0) if b.ramp_time is None \
            else b.ramp_time

    def resolve(self, name: str) -> Path:
        """A file named in the scene, relative to the scene file's folder."""
        p = Path(name)
        if not p.is_absolute() and self.path is not None:
            p = self.path.parent / p
        return p

    @property
    def surface_file(self) -> Path:
        return self.resolve(self.geometry.file)


# ------------------------------------------------------------------ generic validation
def _type_name(tp) -> str:
    if isinstance(tp, type) and issubclass(tp, enum.Enum):
        return " | ".join(repr(m.value) for m in tp)
    return getattr(tp, "__name__", str(tp))


def _convert(value, tp, path: str, length: int | None):
    """Convert a TOML value to the annotated type ``tp`` or raise SceneError."""
    if tp is OptionsTable:
        if not isinstance(value, dict):
            raise SceneError(path, value, "must be a table of option = value")
        pairs = []
        for k, v in value.items():
            if isinstance(v, dict | list) or v != v:
                raise SceneError(f"{path}.{k}", v, "must be a string, number or boolean")
            pairs.append((str(k), str(v).lower() if isinstance(v, bool) else str(v)))
        return OptionsTable(pairs)
    origin = typing.get_origin(tp)
    if origin in (typing.Union, types.UnionType):
        options = [a for a in typing.get_args(tp) if a is not type(None)]
        errors = []
        for option in options:
            try:
                return _convert(value, option, path, length)
            except SceneError as exc:
                errors.append(exc.reason)
        raise SceneError(path, value, " or ".join(errors))
    if origin is tuple:
        args = typing.get_args(tp)
        if not isinstance(value, list):
            if dataclasses.is_dataclass(args[0]):
                raise SceneError(path, value, f"must be an array of tables ([[{path}]])")
            raise SceneError(path, value, "must be an array")
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_convert(v, args[0], f"{path}[{i}]", None) for i, v in enumerate(value))
        if len(value) != len(args):
            raise SceneError(path, value, f"must be an array of {len(args)} numbers")
        return tuple(
            _convert(v, a, f"{path}[{i}]", None)
            for i, (v, a) in enumerate(zip(value, args, strict=True))
        )
    if dataclasses.is_dataclass(tp):
        if not isinstance(value, dict):
            raise SceneError(path, value, "must be a table")
        return _build(tp, value, path)
    if isinstance(tp, type) and issubclass(tp, enum.Enum):
        try:
            return tp(value)
        except ValueError:
            raise SceneError(path, value, f"must be one of {_type_name(tp)}") from None
    if tp is bool:
        if not isinstance(value, bool):
            raise SceneError(path, value, "must be true or false")
        return value
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise SceneError(path, value, "must be an integer")
        return value
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise SceneError(path, value, "must be a number")
        if value != value or value in (float("inf"), float("-inf")):
            raise SceneError(path, value, "must be finite")
        return float(value)
    if tp is str:
        if not isinstance(value, str):
            raise SceneError(path, value, "must be a string")
        return value
    raise TypeError(f"unsupported schema type {tp}")  # pragma: no cover


def _build(cls, table: dict, prefix: str, base=None):
    """Build ``cls`` from ``table``; keys absent from the table keep ``base``'s values."""
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls) if f.name != "path"}
    unknown = sorted(set(table) - set(fields))
    if unknown:
        key = f"{prefix}.{unknown[0]}" if prefix else unknown[0]
        known = ", ".join(fields)
        raise SceneError(key, table[unknown[0]], f"unknown key (known here: {known})")
    kwargs = {}
    for name, f in fields.items():
        if name not in table:
            continue
        path = f"{prefix}.{name}" if prefix else name
        if dataclasses.is_dataclass(hints[name]) and isinstance(table[name], dict):
            value = _build(hints[name], table[name], path, base=f.default_factory())
        else:
            value = _convert(table[name], hints[name], path, f.metadata.get("length"))
        check = f.metadata.get("check")
        if check is not None and value is not None:
            reason = check(value)
            if reason:
                raise SceneError(path, table[name], reason)
        kwargs[name] = value
    try:
        return cls(**kwargs) if base is None else dataclasses.replace(base, **kwargs)
    except SceneError:
        raise
    except SettingError as exc:  # a check of the section's own dataclass (its fields' keys)
        path = f"{prefix}.{exc.key}" if prefix else exc.key
        raise SceneError(path, exc.value, exc.reason) from None


def _cross_checks(scene: Scene) -> None:
    """Checks that involve more than one key, section by section (the first failure is
    reported)."""
    _check_materials(scene)
    _check_lattice_and_supports(scene)
    _check_geometry_and_files(scene)
    _check_fibers_and_tendons(scene)
    _check_activation(scene)
    _check_models(scene)
    _check_sizes_and_loads(scene)


def _check_materials(scene: Scene) -> None:
    for tissue in ("muscle", "tendon"):
        section = getattr(scene.materials, tissue)
        try:
            section.law()
        except SettingError as exc:
            raise SceneError(f"materials.{tissue}.{exc.key}", exc.value, exc.reason) from None


def _check_lattice_and_supports(scene: Scene) -> None:
    g, b = scene.geometry, scene.boundary
    box = g.kind == GeometryKind.BOX
    if isinstance(scene.grid.cells, tuple) and not box:
        raise SceneError("grid.cells", list(scene.grid.cells), "[nx, ny, nz] is for box scenes")
    if scene.grid.align_tendons and scene.grid.offset[0] and not box and g.tendon_length > 0:
        raise SceneError("grid.offset", list(scene.grid.offset),
                         "the x node planes sit on the tendon–belly junctions "
                         "(grid.align_tendons = true): only y and z shift; set "
                         "grid.align_tendons = false to shift x")
    if box and any(scene.grid.offset):
        raise SceneError("grid.offset", list(scene.grid.offset),
                         "a box's lattice is laid on the box (its faces are the supports)")
    if b.kind in (BoundaryKind.ROLLER, BoundaryKind.CLAMPED) and not box:
        raise SceneError("boundary.kind", b.kind.value, "roller and clamped are for box scenes")
    if b.kind == BoundaryKind.FIXED_ENDS and box:
        raise SceneError("boundary.kind", b.kind.value, "a box takes roller or clamped")
    if b.stretch != 1.0 and not box:
        raise SceneError("boundary.stretch", b.stretch, "a prescribed stretch is for box scenes")


def _check_geometry_and_files(scene: Scene) -> None:
    g, b = scene.geometry, scene.boundary
    if g.kind == GeometryKind.MUSCLE:
        if g.tendon_radius > g.belly_radius:
            raise SceneError("geometry.tendon_radius", g.tendon_radius,
                             f"must be <= geometry.belly_radius = {g.belly_radius}")
        if 2 * g.tendon_length >= g.length:
            raise SceneError("geometry.tendon_length", g.tendon_length,
                             f"two tendons must be shorter than geometry.length = {g.length}")
    if g.kind == GeometryKind.SURFACE:
        if not g.file:
            raise SceneError("geometry.file", g.file, "a surface scene needs a surface file")
        if not scene.surface_file.is_file():
            raise SceneError("geometry.file", g.file, f"no such file ({scene.surface_file})")
    for i, name in enumerate(g.tendon_files):
        if g.kind != GeometryKind.SURFACE:
            raise SceneError("geometry.tendon_files", list(g.tendon_files),
                             "tendon surfaces are for surface geometries")
        if not scene.resolve(name).is_file():
            raise SceneError(f"geometry.tendon_files[{i}]", name,
                             f"no such file ({scene.resolve(name)})")
    for key, name in (("fibers.file", scene.fibers.file),
                      ("tendon_springs.file", scene.tendon_springs.file),
                      ("boundary.ends_file", b.ends_file),
                      ("registration.target", scene.registration.target)):
        if name is not None and not scene.resolve(name).is_file():
            raise SceneError(key, name, f"no such file ({scene.resolve(name)})")


def _check_fibers_and_tendons(scene: Scene) -> None:
    b = scene.boundary
    if scene.fibers.file is not None and scene.fibers.architecture is None:
        raise SceneError("fibers.file", scene.fibers.file,
                         "set fibers.architecture too (the fibers' label and conventions)")
    if scene.fibers.file is not None and scene.model.kind == ModelKind.REFERENCE:
        raise SceneError("fibers.file", scene.fibers.file,
                         "the reference's continuum fibers come from the architecture's "
                         "template; a fiber file runs on the embedded model")
    ts = scene.tendon_springs
    if ts.enabled and ts.cross_section > 0 and ts.strain_at_max_force > 0:
        raise SceneError("tendon_springs.cross_section", ts.cross_section,
                         "conflicts with tendon_springs.strain_at_max_force = "
                         f"{ts.strain_at_max_force:g} (which derives the cross-section from "
                         "F0): set one of them to 0")
    if ts.file is not None and ts.enabled and ts.cross_section == 0:
        raise SceneError("tendon_springs.cross_section", 0.0,
                         "springs from a file need their cross-section (m²) and "
                         "tendon_springs.strain_at_max_force = 0")
    if ts.enabled and ts.strain_at_max_force > 0 and scene.fibers.architecture is None:
        raise SceneError("tendon_springs.strain_at_max_force", ts.strain_at_max_force,
                         "derives the tendon from the fibers' F0, and the scene has no "
                         "fibers: set it to 0 and give tendon_springs.cross_section")
    if any(b.insertion_displacement) and scene.boundary_kind != BoundaryKind.FIXED_ENDS:
        raise SceneError("boundary.insertion_displacement", list(b.insertion_displacement),
                         "is for fixed_ends (a box takes boundary.stretch)")
    if b.ends_file is not None and scene.boundary_kind != BoundaryKind.FIXED_ENDS:
        raise SceneError("boundary.ends_file", b.ends_file, "is for fixed_ends")


def _check_activation(scene: Scene) -> None:
    act = scene.activation
    given = [k for k in ("constant", "ramp", "file", "emg") if getattr(act, k) is not None]
    if len(given) > 1:
        raise SceneError(f"activation.{given[1]}", getattr(act, given[1]),
                         f"give one activation source, not {' and '.join(given)}")
    if act.ramp is not None and act.ramp.t1 < act.ramp.t0:
        raise SceneError("activation.ramp.t1", act.ramp.t1,
                         f"must be >= activation.ramp.t0 = {act.ramp.t0}")
    if act.file is not None and not scene.resolve(act.file).is_file():
        raise SceneError("activation.file", act.file, f"no such file ({scene.resolve(act.file)})")
    if act.emg is not None:
        for key in ("file", "mvc_file"):
            name = getattr(act.emg, key)
            if name and not scene.resolve(name).is_file():
                raise SceneError(f"activation.emg.{key}", name,
                                 f"no such file ({scene.resolve(name)})")


def _check_models(scene: Scene) -> None:
    g = scene.geometry
    if scene.fibers.architecture is not None and g.kind == GeometryKind.BOX:
        raise SceneError("fibers.architecture", scene.fibers.architecture.value,
                         "fiber architectures need a muscle or surface geometry")
    if scene.tendon_springs.enabled and g.kind == GeometryKind.BOX:
        raise SceneError("tendon_springs.enabled", True,
                         "tendon springs need a muscle or surface geometry")
    mem = scene.membrane
    if mem.enabled and mem.file is None:
        arch = scene.fibers.architecture
        if arch is None or arch.value == "parallel":
            raise SceneError("membrane.enabled", True,
                             f"the {arch.value if arch else 'fiberless'} scene has no template "
                             "aponeurosis (pennate, bipennate); give membrane.file")
    if mem.file is not None and not scene.resolve(mem.file).is_file():
        raise SceneError("membrane.file", mem.file, f"no such file ({scene.resolve(mem.file)})")
    if scene.model.kind == ModelKind.WIRE and scene.fibers.architecture is None:
        raise SceneError("model.kind", "wire",
                         "the wire model takes its F0 from [fibers] (set fibers.architecture)")


def _check_sizes_and_loads(scene: Scene) -> None:
    b = scene.boundary
    if scene.solver.dt > scene.solver.t_end:
        raise SceneError("solver.dt", scene.solver.dt,
                         f"must be <= solver.t_end = {scene.solver.t_end}")
    if scene.solver.t_end / scene.solver.dt > MAX_STEPS:
        raise SceneError("solver.dt", scene.solver.dt,
                         f"gives {scene.solver.t_end / scene.solver.dt:.3g} steps to t_end = "
                         f"{scene.solver.t_end}: at most {MAX_STEPS:.0e}")
    if scene.fibers.n_fibers * scene.fibers.segments_per_fiber > MAX_SEGMENTS:
        raise SceneError("fibers.segments_per_fiber", scene.fibers.segments_per_fiber,
                         f"× fibers.n_fibers = {scene.fibers.n_fibers} gives more than "
                         f"{MAX_SEGMENTS:.0e} segments")
    for i, load in enumerate(b.loads):
        if load.kind == LoadKind.AREA and any(
            lo >= hi for lo, hi in zip(load.region_min, load.region_max, strict=False)
        ):
            raise SceneError(f"boundary.loads[{i}].region_max", list(load.region_max),
                             "must exceed region_min in every direction")


MAX_STEPS = 10_000_000
"""Steps a run may take (forces.csv alone would pass a gigabyte above this)."""
MAX_SEGMENTS = 2_000_000
"""Fiber segments (measured: 300 k segments cost 180 ms a step; benchmarks/scaling.py)."""


def scene_from_dict(data: dict, path: Path | None = None) -> Scene:
    """Validate a parsed TOML document and return the frozen scene."""
    scene = _build(Scene, data, "")
    scene = dataclasses.replace(scene, path=path)
    _cross_checks(scene)
    return scene


def parse_override(text: str) -> tuple[list[str], object]:
    """``"solver.dt=1e-3"`` -> (["solver", "dt"], 0.001). Bare words become strings."""
    if "=" not in text:
        raise SceneError("--set", text, "must look like section.key=value")
    key, raw = text.split("=", 1)
    key, raw = key.strip(), raw.strip()
    parts = key.split(".")
    if not key or any(not p for p in parts):
        raise SceneError("--set", text, "must look like section.key=value")
    try:
        value = tomllib.loads(f"v = {raw}")["v"]
    except tomllib.TOMLDecodeError:
        value = raw
    return parts, value


def apply_overrides(data: dict, overrides: typing.Sequence[str]) -> dict:
    """Return a copy of ``data`` with each ``section.key=value`` override applied."""
    import copy

    data = copy.deepcopy(data)
    for text in overrides:
        parts, value = parse_override(text)
        node = data
        for i, part in enumerate(parts[:-1]):
            child = node.setdefault(part, {})
            if not isinstance(child, dict):
                raise SceneError(".".join(parts[: i + 1]), child, "is not a table")
            node = child
        sources = ("constant", "ramp", "file", "emg")
        if len(parts) == 2 and parts[0] == "activation" and parts[1] in sources:
            for other in sources:  # an activation given on the command line replaces the scene's
                node.pop(other, None)
        node[parts[-1]] = value
    return data


def load_scene(path: str | Path, overrides: typing.Sequence[str] = ()) -> Scene:
    """Read, override and validate a scene file."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8-sig")
    except OSError as exc:
        raise SceneError("", str(path), f"cannot read scene file {path}: {exc.strerror}") from None
    except UnicodeDecodeError as exc:
        raise SceneError("", str(path), f"{path} is not UTF-8 text (byte {exc.start})") from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise SceneError("", str(path), f"{path} is not valid TOML: {exc}") from None
    return scene_from_dict(apply_overrides(data, overrides), path.resolve())


def schema_markdown() -> str:
    """The scene keys as a markdown table (key, default, meaning), from the schema itself."""
    rows = ["| key | default | meaning |", "|---|---|---|"]

    def walk(cls, prefix, base):
        for f in dataclasses.fields(cls):
            if f.name == "path":
                continue
            hints = typing.get_type_hints(cls)
            value = getattr(base, f.name)
            key = f"{prefix}.{f.name}" if prefix else f.name
            if dataclasses.is_dataclass(hints[f.name]):
                walk(hints[f.name], key, value)
                continue
            if key == "boundary.loads":
                walk(LoadSection, "boundary.loads[]", LoadSection())
                continue
            shown = value.value if isinstance(value, enum.Enum) else value
            if isinstance(shown, OptionsTable):
                shown = dict(shown)
            elif isinstance(shown, tuple):
                shown = list(shown)
            doc = f.metadata.get("doc", "").replace("|", "\\|")
            rows.append(f"| `{key}` | `{shown!r}` | {doc} |".replace("`None`", "—"))

    walk(Scene, "", Scene())
    return "\n".join(rows)


def scene_to_dict(scene: Scene) -> dict:
    """The scene as a TOML-ready table (every key, enums as their values, None left out);
    ``scene_from_dict(scene_to_dict(s))`` is ``s``."""

    def table(obj) -> dict:
        out = {}
        for f in dataclasses.fields(obj):
            if f.name == "path":
                continue
            v = getattr(obj, f.name)
            if v is None:
                continue
            if dataclasses.is_dataclass(v):
                out[f.name] = table(v)
            elif isinstance(v, OptionsTable):
                if v:
                    out[f.name] = dict(v)
            elif isinstance(v, tuple) and v and dataclasses.is_dataclass(v[0]):
                out[f.name] = [table(x) for x in v]
            elif isinstance(v, enum.Enum):
                out[f.name] = v.value
            elif isinstance(v, tuple):
                out[f.name] = [x.value if isinstance(x, enum.Enum) else x for x in v]
            else:
                out[f.name] = v
        return out

    return table(scene)


def dumps_toml(data: dict, header: str = "") -> str:
    """A table of tables (values: str, bool, int, float, lists of them, arrays of tables)
    as TOML text."""

    def value(v) -> str:
        if isinstance(v, bool):
            return "true" if v else "false"
        if isinstance(v, str):
            return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
        if isinstance(v, float):
            return repr(v)
        if isinstance(v, (list, tuple)):
            return "[" + ", ".join(value(x) for x in v) + "]"
        return str(v)

    lines = [header] if header else []

    def emit(prefix: str, t: dict, array: bool = False):
        scalars = {k: v for k, v in t.items() if not isinstance(v, dict)
                   and not (isinstance(v, list) and v and isinstance(v[0], dict))}
        if prefix:
            lines.append(f"\n[[{prefix}]]" if array else f"\n[{prefix}]")
        lines.extend(f"{k} = {value(v)}" for k, v in scalars.items())
        for k, v in t.items():
            name = f"{prefix}.{k}" if prefix else k
            if isinstance(v, dict):
                emit(name, v)
            elif isinstance(v, list) and v and isinstance(v[0], dict):
                for item in v:
                    emit(name, item, array=True)

    emit("", data)
    return "\n".join(lines).lstrip("\n") + "\n"
