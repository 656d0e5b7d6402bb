"""Scene files: one TOML file describes one simulation.

A scene is read with :mod:`tomllib`, checked against the schema below and frozen into a
:class:`Scene`. Every value is in SI units (m, N, Pa, s, kg/m³): material constants are given
in Pa (the paper's N/cm² are converted once, in :mod:`muscle_fenics.laws.materials`, for the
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

from muscle_fenics.config.sections import (
    ActivationSection,
    BoundarySection,
    FibersSection,
    GeometryKind,
    GeometrySection,
    GridSection,
    LoadSection,
    MaterialsSection,
    MembraneSection,
    ModelSection,
    OutputSection,
    ReferenceSection,
    RegistrationSection,
    SolverSection,
    TendonSpringsSection,
    WireSection,
)
from muscle_fenics.core.options import ModelKind
from muscle_fenics.core.settings import OptionsTable, SettingError, setting
from muscle_fenics.model.muscle import BoundaryKind, LoadKind


class SceneError(SettingError):
    """A scene value that cannot be used; ``key`` is its full key path."""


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
        if len(options) == 1:  # X | None: X's own error, naming the inner key
            return _convert(value, options[0], path, length)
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
