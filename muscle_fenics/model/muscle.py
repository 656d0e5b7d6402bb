"""One description of the muscle, independent of any discretisation.

A :class:`Muscle` is what a scene describes once translated (muscle_fenics/config/describe.py):
its closed surface, where the tendon tissue is, the matrix laws and density, the fibers (the
architecture's polylines, their Hill law and force, and the same architecture as a continuum
field of directions and densities), the tendon springs, the aponeurosis sheets, the supports
(which material is held, and how) and the loads. The discretisation factory
(muscle_fenics/discretise/discretisation.py) builds either model from it: the coarse embedded grid
(the
polylines and sheets embedded in hexes) or the conforming reference (the continuum field in
tetrahedra, the sheets embedded). Nothing here knows a mesh.

Supports (:class:`BoundaryKind`): ``fixed_ends`` holds the material within ``end_depth`` of
the surface's two extreme x planes (the tendon extremities); ``roller`` and ``clamped`` (box
scenes) hold the box's x faces as their docstrings say. How a discretisation realises them is
its own business: nodal Dirichlet conditions where the mesh conforms to the held faces,
embedded anchors where it does not (a rasterised lattice, muscle_fenics/embedded/anchors.py).
"""

from __future__ import annotations

import enum
import typing
from dataclasses import dataclass

import numpy as np

from muscle_fenics.laws.hill import HillLaw
from muscle_fenics.laws.materials import MatrixLaw
from muscle_fenics.laws.membrane import MembraneLaw, TriangleMesh
from muscle_fenics.laws.springs import SpringLaw
from muscle_fenics.model import architecture as arch
from muscle_fenics.model.surface import Surface, vertex_areas
from muscle_fenics.model.tendon import Tendon
from muscle_fenics.signals.activation import Activation


class BoundaryKind(str, enum.Enum):
    """Supports.

    ``roller`` (box): x = 0 face held in x, the line x = y = 0 in y and the line x = z = 0 in z
    (no rigid motion, free lateral contraction), x max face displaced in x to the stretch.
    ``clamped`` (box): x = 0 face fixed, x max face displaced in x to the stretch and held in
    y and z. ``fixed_ends`` (muscle, surface): the material at each end of the long (x) axis,
    within ``boundary.end_depth`` of the surface's extreme x plane, fixed (the tendon
    extremities).
    """

    ROLLER = "roller"
    CLAMPED = "clamped"
    FIXED_ENDS = "fixed_ends"


class LoadKind(str, enum.Enum):
    """``point``: a force (N) at a point, embedded in the grid (mapped up with Jᵀf);
    ``area``: a traction (Pa) on the grid's boundary faces whose centres lie in a box region;
    ``patch``: a force (N) spread over the muscle surface's vertices within ``radius`` of a
    position, in proportion to their areas, each an embedded point load."""

    POINT = "point"
    AREA = "area"
    PATCH = "patch"


@dataclass(frozen=True, slots=True)
class PointLoad:
    position: tuple[float, float, float]
    force: tuple[float, float, float]


@dataclass(frozen=True, eq=False)
class PatchLoad:
    """A force spread over surface points (m) with weights summing to one."""

    position: tuple[float, float, float]
    radius: float
    force: tuple[float, float, float]
    points: np.ndarray
    weights: np.ndarray

    def displacement(self, u_at_points: np.ndarray) -> np.ndarray:
        """The patch's displacement: the weighted mean of its points' (m)."""
        return self.weights @ u_at_points


def patch_points(surface: Surface, position, radius: float) -> tuple[np.ndarray, np.ndarray]:
    """Surface vertices within ``radius`` of ``position`` and their area weights (sum 1);
    ValueError when the patch holds no vertex."""
    v = surface.vertices
    near = np.linalg.norm(v - np.asarray(position, dtype=float), axis=1) <= radius
    if not np.any(near):
        d = float(np.min(np.linalg.norm(v - np.asarray(position, dtype=float), axis=1)))
        raise ValueError(f"no surface point within the patch radius {radius:g} m (the nearest "
                         f"is {d:.3g} m away)")
    a = vertex_areas(v, surface.triangles)[near]
    return v[near], a / a.sum()


@dataclass(frozen=True, slots=True)
class AreaLoad:
    region_min: tuple[float, float, float]
    region_max: tuple[float, float, float]
    traction: tuple[float, float, float]


@dataclass(frozen=True, slots=True)
class Supports:
    """Which material is held and how; loads, stretch and the insertion's displacement grow
    linearly over ``ramp_time``."""

    kind: BoundaryKind
    stretch: float = 1.0
    ramp_time: float = 0.0
    end_depth: float = 0.0
    point_loads: tuple[PointLoad, ...] = ()
    area_loads: tuple[AreaLoad, ...] = ()
    held_points: HeldPoints | None = None
    """Explicit held points of ``fixed_ends`` (a registered muscle), instead of the end caps."""
    ramp_start: float = 0.0
    """Time at which stretch and loads start to grow (s)."""
    patches: tuple[PatchLoad, ...] = ()
    """Patch loads (also among ``point_loads``, point by point), for their displacements."""
    insertion_displacement: tuple[float, float, float] = (0.0, 0.0, 0.0)
    """Displacement of the held insertion end (``fixed_ends``) at full ramp (m)."""


@dataclass(frozen=True, eq=False)
class HeldPoints:
    """Points held by ``fixed_ends`` at each end (m) and the area each stands for (m²)."""

    origin: np.ndarray
    origin_area: np.ndarray
    insertion: np.ndarray
    insertion_area: np.ndarray


@dataclass(frozen=True, slots=True)
class FiberModel:
    """The fibers: ``fibers`` (polylines, m), their Hill ``law``, the whole muscle's maximal
    isometric force ``F0`` (N) shared by ``n_fibers`` fibers, the rest stretch λ_rest = L/Lc0,
    the architecture (for the continuum field of the reference) and the physiological
    cross-sectional area ``pcsa`` = V_belly / L̄c0 (m²; 0: unknown, fibers from a file)."""

    architecture: arch.Architecture
    fibers: arch.FiberSet
    law: HillLaw
    F0: float
    n_fibers: int
    rest_stretch: float
    morph: arch.Morph
    insertion_area: float
    reference_area: float
    pcsa: float = 0.0

    @property
    def stress_at_F0(self) -> float:
        """F0 / PCSA, Pa (0: no PCSA)."""
        return self.F0 / self.pcsa if self.pcsa > 0 else 0.0

    def field(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(a0, n_A): fiber direction and density (fibers per unit area across them) at
        points, from the template curves (:func:`muscle_fenics.model.architecture.fiber_field`)."""
        return arch.fiber_field(self.architecture, self.morph, self.n_fibers, points)


@dataclass(frozen=True, slots=True)
class SpringRegion:
    """Where the template's tendon springs run, as a continuum: straight along x through each
    tendon (x between the ``x_ranges``' bounds), ``count`` springs per tendon spread evenly
    over the disk y² + z² ≤ ``radius``² (:func:`tendon_springs`' seeds)."""

    x_ranges: tuple[tuple[float, float], tuple[float, float]]
    radius: float
    count: int

    def field(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(a0, n_A) at points (n, 3): direction e_x and n_A = count / (π radius²) springs
        per unit area inside the region, 0 outside."""
        p = np.asarray(points, dtype=np.float64)
        inside = (p[:, 1] ** 2 + p[:, 2] ** 2) <= self.radius ** 2
        along = np.zeros(len(p), dtype=bool)
        for x0, x1 in self.x_ranges:
            along |= (p[:, 0] >= x0) & (p[:, 0] <= x1)
        a0 = np.zeros((len(p), 3))
        a0[:, 0] = 1.0
        return a0, np.where(inside & along, self.count / (np.pi * self.radius ** 2), 0.0)


@dataclass(frozen=True, slots=True)
class SpringModel:
    """Tendon springs T = E A (λ − 1) along ``springs`` (polylines, m), each of
    cross-section ``cross_section``, with ``law`` (in tension only, or also in compression);
    ``region``: the same springs as a continuum (the template's springs; None for springs
    from a file)."""

    springs: arch.FiberSet
    youngs_modulus: float
    cross_section: float
    law: SpringLaw
    region: SpringRegion | None = None


@dataclass(frozen=True, slots=True)
class MembraneModel:
    """The aponeurosis sheets (triangles, m) and their membrane law; ``template``: the
    architecture whose template faces the sheets are (None: a triangle file), so that a
    discretisation that conforms to them may triangulate them on its own faces."""

    sheet: TriangleMesh
    law: MembraneLaw
    template: arch.Architecture | None = None


@dataclass(frozen=True)
class Muscle:
    """The muscle a scene describes (see the module docstring)."""

    surface: Surface
    is_tendon: typing.Callable[[np.ndarray], np.ndarray]
    laws: dict[str, MatrixLaw]
    density: float
    supports: Supports
    activation: Activation
    morph: arch.Morph | None = None
    fibers: FiberModel | None = None
    springs: SpringModel | None = None
    membrane: MembraneModel | None = None
    box: bool = False
    """A box specimen (the lattice is laid on it; roller/clamped supports)."""
    tendon_planes: tuple[float, float] | None = None
    """The x positions of the tendon–belly junctions (None: no tendons)."""
    tendon: Tendon | None = None
    """Both tendons as series-elastic elements (springs and matrix; None: no tendon, or one
    whose cross-section is unknown: no morph and no springs)."""
    revolution: bool = False
    """The surface is the body of revolution of ``morph.radius`` (the generated typical
    muscle): a structured mesh of the morph conforms to it."""

    def end_regions(self) -> tuple[float, float]:
        """(x_lo, x_hi): material with x ≤ x_lo or x ≥ x_hi is held by ``fixed_ends``."""
        lo, hi = self.surface.bounds
        d = self.supports.end_depth
        return lo[0] + d, hi[0] - d


# ------------------------------------------------------------------ builders (no scene)
def tendon_classifier(surface: Surface, tendon_length: float, all_tendon: bool | None = None):
    """points -> True where tendon: the first and last ``tendon_length`` along x of the
    surface; ``all_tendon`` (boxes): everything or nothing."""
    if all_tendon is not None:
        return lambda p: np.full(len(p), all_tendon)
    lo, hi = surface.bounds
    return lambda p: (p[:, 0] < lo[0] + tendon_length) | (p[:, 0] > hi[0] - tendon_length)


def radius_from_surface(surface: Surface, bins: int = 64):
    """r(x): largest distance of the surface's vertices from the x axis, per x bin (a surface
    file's muscle is assumed to lie along x, centred on the axis y = z = 0)."""
    v = surface.vertices
    lo, hi = surface.bounds
    edges = np.linspace(lo[0], hi[0], bins + 1)
    which = np.clip(np.searchsorted(edges, v[:, 0]) - 1, 0, bins - 1)
    r = np.zeros(bins)
    np.maximum.at(r, which, np.hypot(v[:, 1], v[:, 2]))
    centres = 0.5 * (edges[1:] + edges[:-1])
    return lambda x: np.interp(x, centres, r)


def tendon_cross_section(morph: arch.Morph, x0: float, x1: float) -> float:
    """π r² of the tendon between x0 and x1 (m²), r the morph's radius half-way."""
    return np.pi * float(morph.radius(0.5 * (x0 + x1))) ** 2


def spring_region(surface: Surface, morph: arch.Morph, tendon_length: float,
                  n_springs: int) -> SpringRegion:
    """The template's tendon springs' region: each tendon's length, the disk of the fibers'
    margin times the tendon's radius half-way along it."""
    lo, hi = surface.bounds
    r_t = float(morph.radius(lo[0] + 0.5 * tendon_length))
    return SpringRegion(((float(lo[0]), float(lo[0] + tendon_length)),
                         (float(hi[0] - tendon_length), float(hi[0]))),
                        r_t * morph.margin, n_springs)


def tendon_springs(region: SpringRegion, segments: int) -> arch.FiberSet:
    """Straight springs along x through each tendon of ``region``, seeds spread evenly over
    its disk (Vogel's spiral)."""
    seeds = arch.sunflower(region.count) * region.radius
    lines = []
    for x0, x1 in region.x_ranges:
        eps = 1e-3 * (x1 - x0)
        xs = np.linspace(x0 + eps, x1 - eps, segments + 1)
        for y, z in seeds:
            lines.append(np.column_stack([xs, np.full_like(xs, y), np.full_like(xs, z)]))
    return arch.polylines(np.array(lines))
