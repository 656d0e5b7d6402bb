"""The scene translated, once, into typed objects: the :class:`~muscle_fenics.model.muscle.Muscle`
and the numerical choices (:mod:`muscle_fenics.core.options`) of a :class:`Plan`.

This is the one translation of the scene schema for the layers below; everything after it
(the discretisation factory, the physics, the solvers, the outputs) reads the plan. Of the
applications above it, the CLI reads scenes, personalise writes them, autores keys its cache
by them. Scene values
that can only be judged once built (fiber points outside the surface, an unreadable
activation file, degenerate sheets) are reported here as :class:`SceneError`, naming the key.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from muscle_fenics.config.scene import MAX_SEGMENTS, Scene, SceneError
from muscle_fenics.config.sections import GeometryKind, Tissue
from muscle_fenics.core.options import (
    GridOptions,
    ModelKind,
    ReferenceOptions,
    RegistrationOptions,
    SolverOptions,
)
from muscle_fenics.core.settings import SettingError
from muscle_fenics.laws.hill import HillLaw
from muscle_fenics.laws.membrane import MembraneLaw, TriangleMesh, merge
from muscle_fenics.laws.mtu import MuscleTendonUnit, WireTendon
from muscle_fenics.model import architecture as arch
from muscle_fenics.model.muscle import (
    AreaLoad,
    FiberModel,
    HeldPoints,
    LoadKind,
    MembraneModel,
    Muscle,
    PatchLoad,
    PointLoad,
    SpringModel,
    Supports,
    patch_points,
    radius_from_surface,
    spring_region,
    tendon_classifier,
    tendon_cross_section,
    tendon_springs,
)
from muscle_fenics.model.surface import (
    Surface,
    SurfaceError,
    SurfaceSpanError,
    load_surface,
    mesh_cells,
    read_mesh_file,
)
from muscle_fenics.model.tendon import Tendon, matrix_youngs_modulus, spring_cross_section
from muscle_fenics.signals import activation as act
from muscle_fenics.signals import emg
from muscle_fenics.signals.opensim import StorageError


@dataclass(frozen=True)
class Plan:
    """What to build and how to run it."""

    muscle: Muscle
    model: ModelKind
    grid: GridOptions
    reference: ReferenceOptions
    solver: SolverOptions
    dt: float
    t_end: float
    fields_every: int
    source: str | None = None
    """The scene file (for the summary)."""
    checkpoint_every: int = 0
    digest: str = ""
    """sha256 of the translated scene: a resumed run must be the same run."""
    wire: MuscleTendonUnit | None = None
    """The 1D muscle–tendon unit (``model.kind = "wire"`` only)."""


SPAN = (1e-3, 10.0)
"""Plausible largest extent of a muscle, m: a surface outside it has the wrong unit
(``geometry.scale``) or is not a muscle."""


def make_surface(scene: Scene) -> Surface:
    """The closed muscle surface the scene describes (m), checked to be finite and of a
    muscle's size (:data:`SPAN`)."""
    g = scene.geometry
    try:
        surface = _make_surface(scene)
        lo, hi = surface.bounds
        span = float(np.max(hi - lo)) if np.all(np.isfinite([lo, hi])) else float("nan")
    except SurfaceSpanError as exc:
        span = exc.span
    except SurfaceError as exc:
        raise SceneError("geometry.file", g.file, str(exc)) from None
    if not SPAN[0] <= span <= SPAN[1]:
        key, value = {GeometryKind.BOX: ("geometry.size", list(g.size)),
                      GeometryKind.MUSCLE: ("geometry.length", g.length)}.get(
                          g.kind, ("geometry.scale", g.scale))
        raise SceneError(key, value, f"the muscle surface spans {span:.3g} m; a muscle spans "
                         f"{SPAN[0]:g} to {SPAN[1]:g} m (is the unit right? geometry.scale "
                         "converts a surface file's unit to m)")
    length = float(hi[0] - lo[0])
    if g.kind != GeometryKind.BOX and not g.tendon_files and 2 * g.tendon_length >= length:
        raise SceneError("geometry.tendon_length", g.tendon_length,
                         f"two tendons of this length do not fit the muscle's {length:.4g} m "
                         "along x (0: all belly)")
    return surface


def _make_surface(scene: Scene) -> Surface:
    g = scene.geometry
    if g.kind == GeometryKind.BOX:
        from muscle_fenics.meshes.box import box_surface

        return Surface(*box_surface(g.size))
    if g.kind == GeometryKind.MUSCLE:
        from muscle_fenics.meshes.cylinder import generalized_cylinder

        return Surface(
            *generalized_cylinder(
                g.length, g.belly_radius, g.tendon_radius, g.tendon_length, g.n_axial, g.n_around
            )
        )
    return load_surface(scene.surface_file, g.scale, SPAN)


def tissue_classifier(scene: Scene, surface: Surface):
    """points -> True where tendon (see :func:`muscle_fenics.model.muscle.tendon_classifier`), or
    inside one of ``geometry.tendon_files``."""
    g = scene.geometry
    if g.kind == GeometryKind.BOX:
        return tendon_classifier(surface, 0.0, scene.materials.matrix == Tissue.TENDON)
    if g.tendon_files:
        regions = []
        for i, name in enumerate(g.tendon_files):
            try:
                regions.append(load_surface(scene.resolve(name), g.scale))
            except SurfaceError as exc:
                raise SceneError(f"geometry.tendon_files[{i}]", name, str(exc)) from None
        return lambda p: np.any([r.inside(p) for r in regions], axis=0)
    return tendon_classifier(surface, g.tendon_length)


END_INSET = 1e-3
"""Fraction of the muscle's length by which all-belly fibers stop short of the end caps."""


def make_morph(scene: Scene, surface: Surface) -> arch.Morph:
    """The template → belly morph: x between the tendons, cross-sections of radius r(x). With
    no tendon (``geometry.tendon_length = 0``) the fibers end at the end caps, inset by
    :data:`END_INSET` of the length so that their end points lie inside the surface."""
    g = scene.geometry
    lo, hi = surface.bounds
    inset = max(g.tendon_length, END_INSET * (hi[0] - lo[0]))
    x_a, x_b = lo[0] + inset, hi[0] - inset
    if g.kind == GeometryKind.MUSCLE:
        from muscle_fenics.meshes.cylinder import radius_profile

        def radius(x):
            return radius_profile(x - lo[0], g.length, g.belly_radius, g.tendon_radius,
                                  g.tendon_length)

        return arch.Morph(x_a, x_b, radius, scene.fibers.margin)
    return arch.Morph(x_a, x_b, radius_from_surface(surface), scene.fibers.margin)


def hill_law(scene: Scene) -> HillLaw:
    f = scene.fibers
    return HillLaw(fl_width=f.fl_width, max_contraction_velocity=f.max_contraction_velocity,
                   fv_shape=f.fv_shape, eccentric_max=f.eccentric_max,
                   force_length=f.force_length, force_velocity=f.force_velocity,
                   passive=f.passive)


def make_activation(scene: Scene) -> act.Activation:
    a = scene.activation
    if a.file is not None:
        path = scene.resolve(a.file)
        try:
            if path.suffix.lower() in (".sto", ".mot"):
                activation = act.from_storage(path, a.column)
            else:
                activation = act.from_file(path)
        except (act.ActivationFileError, StorageError) as exc:
            key = getattr(exc, "key", "activation.file")
            raise SceneError(key, str(path), getattr(exc, "reason", str(exc))) from None
        return activation.held_outside(scene.solver.t_end)
    if a.emg is not None:
        return emg_activation(scene)
    if a.ramp is not None:
        return act.ramp(a.ramp.t0, a.ramp.t1, a.ramp.a0, a.ramp.a1)
    return act.constant(0.0 if a.constant is None else a.constant)


def emg_processing(scene: Scene) -> emg.EmgProcessing:
    e = scene.activation.emg
    try:
        return emg.EmgProcessing(e.band, e.lowpass, e.order, e.causal, e.dynamics,
                                 e.activation_time, e.deactivation_time, e.gamma, e.delay,
                                 e.shape_factor, e.rate)
    except emg.EmgError as exc:
        raise SceneError(exc.key, exc.value, exc.reason) from None


def emg_feed(scene: Scene, stream=None):
    """The real-time feed of ``[activation.emg]`` (muscle_fenics/signals/live.py): the record
    replayed through the causal chain, or ``stream``'s ``time_s,value`` lines; the MVC as
    given, or the causal envelope peak of the MVC record."""
    from muscle_fenics.signals import live

    e = scene.activation.emg
    p = emg_processing(scene)
    mvc = e.mvc or None
    try:
        if mvc is None and e.mvc_file:
            tm, xm, _ = emg.read_record(scene.resolve(e.mvc_file), e.column,
                                        "activation.emg.mvc_file")
            causal = dataclasses.replace(p, causal=True)
            mvc = float(np.max(emg.envelope(xm, emg.sampling_rate(tm), causal)))
        if mvc is None:
            raise SceneError("activation.emg.mvc", 0.0, "a real-time run needs the MVC: give "
                             "activation.emg.mvc or activation.emg.mvc_file")
        if stream is not None:
            return live.StreamFeed(iter(stream), mvc, p)
        t, x, _ = _driving_record(scene)
        return live.replay_feed(t, x, mvc, p)
    except (emg.EmgError, StorageError) as exc:
        raise SceneError(exc.key, exc.value, exc.reason) from None


def _driving_record(scene: Scene):
    """(times, samples, channel) of ``activation.emg.file``, which must cover the run."""
    e = scene.activation.emg
    path = scene.resolve(e.file)
    t, x, name = emg.read_record(path, e.column)
    emg.covers(t, scene.solver.t_end, "activation.emg.file", path)
    return t, x, name


def emg_activation(scene: Scene) -> act.Activation:
    """``[activation.emg]``: the record processed by muscle_fenics/signals/emg.py."""
    e = scene.activation.emg
    p = emg_processing(scene)
    if not e.file:
        a = act.Activation([0.0], [0.0], "EMG stream (run --stream)")
        a.stream_only = True
        return a
    try:
        t, x, name = _driving_record(scene)
        mvc_record = None
        if e.mvc_file:
            tm, xm, _ = emg.read_record(scene.resolve(e.mvc_file), e.column,
                                        "activation.emg.mvc_file")
            mvc_record = (tm, xm)
        out = emg.process(t, x, p, e.mvc or None, mvc_record)
    except (emg.EmgError, StorageError) as exc:
        raise SceneError(exc.key, exc.value, exc.reason) from None
    source = (f"EMG {Path(e.file).name}:{name} ({len(t)} samples at "
              f"{emg.sampling_rate(t):.0f} Hz, MVC {out.mvc:.4g}, {p.dynamics.value}"
              f"{', causal' if p.causal else ''})")
    return act.Activation(out.activation_times, np.clip(out.activation, 0.0, 1.0), source,
                          out.warnings)


def fiber_model(scene: Scene, surface: Surface, morph: arch.Morph) -> FiberModel:
    """Nbf = round(ρ A) with ρ = 150 fibers / the bipennate insertion area, F0 = Nbf × 1000/150
    N, as in the paper, or F0 = σ0 × PCSA (``fibers.specific_tension``; PCSA = the belly's
    volume over the fibers' mean optimal length), or given; the polylines checked to lie
    inside the surface."""
    f = scene.fibers
    if f.file is not None:
        fibers = read_polylines(scene, "fibers.file", f.file, f.segments_per_fiber)
        n = fibers.n_fibers
        if f.n_fibers and f.n_fibers != n:
            raise SceneError("fibers.n_fibers", f.n_fibers,
                             f"fibers.file {f.file!r} holds {n} fibers")
        area = reference = 0.0
    else:
        area = arch.insertion_area(f.architecture, morph)
        reference = arch.insertion_area(arch.Architecture.BIPENNATE, morph)
        n = f.n_fibers or max(1, int(round(f.reference_fibers * area / reference)))
        if n * f.segments_per_fiber > MAX_SEGMENTS:
            raise SceneError("fibers.reference_fibers", f.reference_fibers,
                             f"gives {n} fibers × {f.segments_per_fiber} segments, more than "
                             f"{MAX_SEGMENTS:.0e}")
        fibers = arch.make_fibers(f.architecture, n, f.segments_per_fiber, morph)
    pcsa = 0.0
    if f.file is None and morph is not None:  # the belly's volume over the mean Lc0
        pcsa = arch.belly_volume(morph) / (rest_fiber_geometry(fibers)[0] / f.rest_stretch)
    F0 = f.max_isometric_force or f.reference_force * n / f.reference_fibers
    if f.specific_tension > 0:
        if f.max_isometric_force > 0:
            raise SceneError("fibers.specific_tension", f.specific_tension,
                             f"gives F0, and so does fibers.max_isometric_force = "
                             f"{f.max_isometric_force:g}: give one of them")
        if pcsa <= 0:
            raise SceneError("fibers.specific_tension", f.specific_tension,
                             "needs the template's fibers in a muscle's belly for the PCSA "
                             "(fibers.file or a box has none): give fibers.max_isometric_force")
        F0 = f.specific_tension * pcsa
    outside = ~surface.inside(fibers.points)
    if np.any(outside):
        p = fibers.points[np.flatnonzero(outside)[0]]
        raise SceneError(
            "fibers.margin", f.margin,
            f"{int(outside.sum())} of {len(outside)} fiber points lie outside the muscle "
            f"surface, e.g. at ({p[0]:.4g}, {p[1]:.4g}, {p[2]:.4g}) m",
        )
    return FiberModel(f.architecture, fibers, hill_law(scene), F0, n, f.rest_stretch, morph,
                      area, reference, pcsa)


def read_polylines(scene: Scene, key: str, name: str, segments: int) -> arch.FiberSet:
    """Polylines from a meshio file's line cells (chained through shared points), each
    resampled to ``segments`` equal segments."""
    try:
        points, lines = mesh_cells(read_mesh_file(scene.resolve(name)), "line", name)
        chains = arch.chain_segments(points, lines)
    except (SurfaceError, ValueError) as exc:
        raise SceneError(key, name, str(exc)) from None
    return arch.polylines(np.array([arch.resample(c[None], segments)[0] for c in chains]))


def membrane_sheet(scene: Scene, morph: arch.Morph | None) -> TriangleMesh:
    """The aponeurosis: a triangle-mesh file (meshio, metres) or the architecture's template
    sheets (:func:`muscle_fenics.model.architecture.aponeurosis_sheets`), merged into one mesh."""
    m = scene.membrane
    if m.file is not None:
        try:
            points, triangles = mesh_cells(read_mesh_file(scene.resolve(m.file)), "triangle",
                                           m.file)
        except SurfaceError as exc:
            raise SceneError("membrane.file", m.file, str(exc)) from None
        return TriangleMesh(points, triangles)
    sheets = arch.aponeurosis_sheets(scene.fibers.architecture, morph, *m.resolution)
    return merge([TriangleMesh(p, t) for _, p, t in sheets])


def membrane_model(scene: Scene, morph) -> MembraneModel:
    m = scene.membrane
    sheet = membrane_sheet(scene, morph)
    from muscle_fenics.laws.membrane import reference_geometry

    try:
        reference_geometry(sheet.points, sheet.triangles)
    except ValueError as exc:  # degenerate triangles
        raise SceneError("membrane.file" if m.file else "membrane.resolution",
                         m.file or list(m.resolution), str(exc)) from None
    try:
        law = MembraneLaw(m.youngs_modulus, m.poisson_ratio, m.thickness,
                          m.transverse_modulus or None, m.law)
    except SettingError as exc:  # the law's field names are the section's keys
        raise SceneError(f"membrane.{exc.key}", exc.value, exc.reason) from None
    return MembraneModel(sheet, law, None if m.file else scene.fibers.architecture)


def supports(scene: Scene, surface: Surface) -> Supports:
    b = scene.boundary
    points, areas, patches = [], [], []
    for i, ld in enumerate(b.loads):
        if ld.kind == LoadKind.POINT:
            points.append(PointLoad(ld.position, ld.force))
        elif ld.kind == LoadKind.PATCH:
            try:
                p, w = patch_points(surface, ld.position, ld.radius)
            except ValueError as exc:
                raise SceneError(f"boundary.loads[{i}].position", list(ld.position),
                                 str(exc)) from None
            patches.append(PatchLoad(ld.position, ld.radius, ld.force, p, w))
            points.extend(PointLoad(tuple(x), tuple(wk * np.asarray(ld.force)))
                          for x, wk in zip(p, w, strict=True))
        else:
            areas.append(AreaLoad(ld.region_min, ld.region_max, ld.traction))
    held = None if b.ends_file is None else read_held_points(scene)
    return Supports(scene.boundary_kind, b.stretch, scene.ramp_time, b.end_depth,
                    tuple(points), tuple(areas), held, b.ramp_start, tuple(patches),
                    tuple(float(d) for d in b.insertion_displacement))


def read_held_points(scene: Scene) -> HeldPoints:
    """``boundary.ends_file``: CSV with header end,x,y,z,area_m2 (end: origin | insertion)."""
    name = scene.boundary.ends_file
    key = "boundary.ends_file"
    try:
        text = scene.resolve(name).read_text(encoding="utf-8-sig")
    except (OSError, UnicodeDecodeError) as exc:
        raise SceneError(key, name, f"cannot read it ({exc})") from None
    rows = [r.strip() for r in text.splitlines() if r.strip()]
    if not rows or [c.strip() for c in rows[0].split(",")] != ["end", "x", "y", "z", "area_m2"]:
        raise SceneError(key, name, "the header must be end,x,y,z,area_m2")
    ends: dict[str, list] = {"origin": [], "insertion": []}
    for i, row in enumerate(rows[1:], start=2):
        cells = [c.strip() for c in row.split(",")]
        try:
            values = [float(c) for c in cells[1:]]
        except ValueError:
            values = []
        if len(cells) != 5 or cells[0] not in ends or len(values) != 4 \
                or not np.all(np.isfinite(values)) or values[3] <= 0:
            raise SceneError(key, name, f"line {i} ({row!r}) is not origin|insertion,x,y,z,"
                             "area_m2 with finite numbers and an area > 0")
        ends[cells[0]].append(values)
    for end, rows_ in ends.items():
        if not rows_:
            raise SceneError(key, name, f"has no {end} points")
    o, s = np.array(ends["origin"]), np.array(ends["insertion"])
    return HeldPoints(o[:, :3], o[:, 3], s[:, :3], s[:, 3])


def describe_muscle(scene: Scene) -> Muscle:
    """The :class:`Muscle` of ``scene``."""
    surface = make_surface(scene)
    g = scene.geometry
    box = g.kind == GeometryKind.BOX
    templates = (scene.fibers.architecture is not None and scene.fibers.file is None) or (
        scene.tendon_springs.enabled and scene.tendon_springs.file is None) or (
        scene.membrane.enabled and scene.membrane.file is None)
    morph = make_morph(scene, surface) if templates and not box else None
    fibers = membrane = None
    if scene.fibers.architecture is not None:
        fibers = fiber_model(scene, surface, morph)
    laws = {"muscle": scene.materials.muscle.law(), "tendon": scene.materials.tendon.law()}
    planes = None
    lo, hi = surface.bounds
    if not box and g.tendon_length > 0:
        planes = (lo[0] + g.tendon_length, hi[0] - g.tendon_length)
    elif len(g.tendon_files) == 2:  # a registered muscle: its tendons' inner ends
        ends = sorted((load_surface(scene.resolve(f), g.scale).bounds for f in g.tendon_files),
                      key=lambda b: b[0][0])
        planes = (float(ends[0][1][0]), float(ends[1][0][0]))
    tendon_area = 0.0
    if planes is not None and morph is not None:
        tendon_area = tendon_cross_section(morph, lo[0], planes[0])
    springs = None
    if scene.tendon_springs.enabled:
        springs = spring_model(scene, surface, morph, fibers, laws["tendon"], tendon_area)
    if scene.membrane.enabled:
        membrane = membrane_model(scene, morph)
    tendon = None
    if planes is not None and (springs is not None or morph is not None):
        # springs per tendon: the template's n_springs, half of a file's
        k_springs = 0.0 if springs is None else (
            springs.youngs_modulus * springs.cross_section * springs.springs.n_fibers / 2)
        k_matrix = matrix_youngs_modulus(laws["tendon"].shear_modulus) * tendon_area
        tendon = Tendon((float(planes[0] - lo[0]), float(hi[0] - planes[1])), k_springs,
                        k_matrix)
    return Muscle(surface, tissue_classifier(scene, surface), laws, scene.materials.density,
                  supports(scene, surface), make_activation(scene), morph, fibers, springs,
                  membrane, box, planes, tendon, g.kind == GeometryKind.MUSCLE)


def spring_model(scene: Scene, surface: Surface, morph, fibers: FiberModel | None,
                 tendon_law, tendon_area: float) -> SpringModel:
    """The tendon springs. With ``tendon_springs.strain_at_max_force`` = ε0 > 0 the springs
    of each tendon share the cross-section that stretches it (springs and a matrix of
    cross-section ``tendon_area``) by ε0 at the fibers' F0 (:mod:`muscle_fenics.model.tendon`);
    with ε0 = 0 each has ``tendon_springs.cross_section`` or, that 0 too, a share of the
    tendon's cross-section (the paper's)."""
    ts, g = scene.tendon_springs, scene.geometry
    if ts.file is not None:
        lines = read_polylines(scene, "tendon_springs.file", ts.file, ts.segments)
        return SpringModel(lines, ts.youngs_modulus, ts.cross_section, ts.law)
    if g.kind != GeometryKind.BOX and g.tendon_length <= 0:
        raise SceneError("tendon_springs.enabled", True,
                         "geometry.tendon_length = 0 leaves no tendon for the springs "
                         "to stiffen: disable them or give tendon_springs.file")
    region = spring_region(surface, morph, g.tendon_length, ts.n_springs)
    lines = tendon_springs(region, ts.segments)
    per_spring = ts.cross_section or tendon_area / ts.n_springs
    if ts.strain_at_max_force > 0:
        try:
            total = spring_cross_section(
                fibers.F0 if fibers is not None else 0.0, ts.strain_at_max_force,
                ts.youngs_modulus, matrix_youngs_modulus(tendon_law.shear_modulus),
                tendon_area)
        except ValueError as exc:
            raise SceneError("tendon_springs.strain_at_max_force", ts.strain_at_max_force,
                             str(exc)) from None
        per_spring = total / ts.n_springs
    return SpringModel(lines, ts.youngs_modulus, per_spring, ts.law, region)


def solver_options(scene: Scene) -> SolverOptions:
    """``[solver]`` without its time grid, the PETSc table checked against PETSc."""
    solver = scene.solver
    options = SolverOptions(**{f.name: getattr(solver, f.name)
                               for f in dataclasses.fields(SolverOptions)})
    if solver.petsc:
        from muscle_fenics.core.petsc import check_petsc_options, petsc_option_problem

        for key, value in solver.petsc:
            why = petsc_option_problem(key, value)
            if why:
                raise SceneError(f"solver.petsc.{key}", value, why)
        why = check_petsc_options(tuple(solver.petsc), options.pc_type)
        if why:
            raise SceneError("solver.petsc", dict(solver.petsc), why)
    return options


def plan(scene: Scene) -> Plan:
    """The :class:`Plan` of ``scene``."""
    muscle = describe_muscle(scene)
    wire = wire_unit(scene, muscle) if scene.model.kind == ModelKind.WIRE else None
    return Plan(muscle, scene.model.kind, scene.grid, scene.reference, solver_options(scene),
                scene.solver.dt, scene.solver.t_end, scene.output.fields_every,
                str(scene.path) if scene.path else None, scene.output.checkpoint_every,
                scene_digest(scene), wire)


def rest_fiber_geometry(fibers: arch.FiberSet) -> tuple[float, float]:
    """(l_m0, α0): the fibers' mean arc length and the pennation angle whose cosine is the
    mean over the fibers of |Δx| / |chord| (the chord from a fiber's first point to its
    last), the line of action along x."""
    pts = fibers.points.reshape(fibers.n_fibers, fibers.segments_per_fiber + 1, 3)
    arc = np.sum(np.linalg.norm(np.diff(pts, axis=1), axis=2), axis=1)
    chord = pts[:, -1] - pts[:, 0]
    cos = np.abs(chord[:, 0]) / np.linalg.norm(chord, axis=1)
    return float(np.mean(arc)), float(np.arccos(min(float(np.mean(cos)), 1.0)))


def wire_unit(scene: Scene, muscle: Muscle) -> MuscleTendonUnit:
    """The scene's muscle as a 1D equilibrium muscle–tendon unit (muscle_fenics/laws/mtu.py): its
    fibers' F0, law, mean length and pennation at rest, the tip-to-tip path, and the scene's
    own tendon (springs and matrix) or a rigid one."""
    fm = muscle.fibers
    if fm is None:
        raise SceneError("model.kind", "wire", "the wire is a fiber model: set "
                         "fibers.architecture")
    l_m0, alpha0 = rest_fiber_geometry(fm.fibers)
    lo, hi = muscle.surface.bounds
    stiffness = None
    if scene.wire.tendon == WireTendon.SCENE:
        if muscle.tendon is None:
            raise SceneError("wire.tendon", "scene", "the scene has no tendon (give "
                             "geometry.tendon_length or tendon files); set wire.tendon = "
                             "'rigid'")
        stiffness = muscle.tendon.stiffness / muscle.tendon.slack_length
    try:
        return MuscleTendonUnit(fm.law, fm.F0, l_m0 / fm.rest_stretch, l_m0, alpha0,
                                float(hi[0] - lo[0]), stiffness, scene.wire.fiber_damping)
    except ValueError as exc:
        raise SceneError("model.kind", "wire", f"the fibers give no muscle–tendon unit "
                         f"({exc})") from None


def scene_digest(scene: Scene) -> str:
    """sha256 of the scene's keys and values without its [output] section (what is written
    may change between a run and its resumption; what is computed may not), independent of
    how the schema's classes are named and ordered."""
    same = dataclasses.asdict(dataclasses.replace(scene, output=type(scene.output)()))
    return hashlib.sha256(json.dumps(same, sort_keys=True, default=repr).encode()).hexdigest()


def registration_options(scene: Scene) -> RegistrationOptions:
    """``[registration]`` without its target."""
    r = scene.registration
    return RegistrationOptions(**{f.name: getattr(r, f.name)
                                  for f in dataclasses.fields(RegistrationOptions)})


def registration_target(scene: Scene, target: str | None = None) -> Surface:
    """The target surface (``registration.target`` or the given file), scaled to m."""
    name = target or scene.registration.target
    if name is None:
        raise SceneError("registration.target", None, "give a target surface (--target FILE)")
    path = scene.resolve(name) if target is None else Path(target)
    if not path.is_file():
        raise SceneError("registration.target", str(name), f"no such file ({path})")
    try:
        return load_surface(path, scene.registration.scale)
    except SurfaceError as exc:
        raise SceneError("registration.target", str(name), str(exc)) from None
