"""Fiber architectures from cuboid templates, rational Bézier curves and a morph.

Template space is the unit cuboid (u, v, w) ∈ [0, 1]³: u along the muscle's long axis, (v, w)
across it. A fiber is a rational Bézier curve

    C(t) = Σ_i B_i^n(t) ω_i P_i / Σ_i B_i^n(t) ω_i,   B_i^n the Bernstein polynomials,

through template control points P_i. The morph onto the muscle is one-to-one:

    x = x_a + u (x_b − x_a),   (y, z) = m · r(x) · D(v, w),

with [x_a, x_b] the belly (between the tendons), r(x) the muscle's radius profile, m < 1 a
margin that keeps fibers inside the surface, and D Nowell's elliptical grid map of the unit
square onto the unit disk (smooth, with a closed-form inverse: fibers have no kinks).
Fibers are then resampled at equally spaced points along their physical length.

Architectures (each also names its insertion aponeurosis in template space, whose morphed
area sets the fiber count, as in the paper):

- ``parallel``: straight fibers u: 0 → 1 at seeds (v, w) spread evenly over the cross-section;
  insertion surface: the cross-section at the insertion end of the belly;
- ``pennate`` (unipennate): fibers from the w = 0 face (u ∈ [0, 1 − δ]) to the w = 1 face
  (u ∈ [δ, 1]), a quadratic rational Bézier with a slight bow; insertion: the w = 1 face
  strip u ∈ [δ, 1];
- ``bipennate``: two mirrored halves, from the outer faces w = 0 and w = 1 (u ∈ [0, 1 − δ]) to
  the central aponeurosis w = ½ (u ∈ [δ, 1]); insertion: that central sheet.

The aponeuroses (:func:`aponeurosis_sheets`) are those template faces where fibers start and
end, triangulated on an n_u × n_v grid in (u, v) and morphed like the fibers: pennate has the
origin sheet w = 0 (u ∈ [0, 1 − δ]) and the insertion sheet w = 1 (u ∈ [δ, 1]); bipennate the
two outer origin sheets and the central insertion sheet; parallel fibers insert into the
tendons directly and have none. Each sheet reaches the belly end (u = 0 or 1) on its side, where
it meets its tendon.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass

import numpy as np
from scipy.special import comb


class Architecture(str, enum.Enum):
    """Fiber architecture of a cuboid template: ``parallel`` | ``pennate`` | ``bipennate``."""

    PARALLEL = "parallel"
    PENNATE = "pennate"
    BIPENNATE = "bipennate"


PENNATION_SHIFT = 0.4
"""δ: how far along u a pennate fiber travels while crossing from one face to the other."""

BOW = 0.08
"""Sideways offset (template units) of the middle control point of pennate fibers."""

MIDDLE_WEIGHT = 2.0
"""ω of the middle control point of the quadratic rational Bézier fibers."""


# ------------------------------------------------------------------ curves
def rational_bezier(control: np.ndarray, weights: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Points C(t) of rational Bézier curves: ``control`` (..., n+1, 3), ``weights``
    (..., n+1), ``t`` (m,) → (..., m, 3)."""
    n = control.shape[-2] - 1
    i = np.arange(n + 1)
    basis = comb(n, i)[None, :] * t[:, None] ** i * (1 - t[:, None]) ** (n - i)  # (m, n+1)
    wb = basis[None] * weights[..., None, :]  # (..., m, n+1)
    num = np.einsum("...mi,...id->...md", wb, control)
    return num / wb.sum(axis=-1)[..., None]


# ------------------------------------------------------------------ square ↔ disk
def square_to_disk(v: np.ndarray, w: np.ndarray) -> np.ndarray:
    """Elliptical grid map [0,1]² → unit disk (Nowell), smooth and one-to-one:
    with a = 2v − 1, b = 2w − 1: (a √(1 − b²/2), b √(1 − a²/2)). Returns (..., 2)."""
    a, b = 2 * np.asarray(v) - 1, 2 * np.asarray(w) - 1
    return np.stack([a * np.sqrt(1 - b * b / 2), b * np.sqrt(1 - a * a / 2)], axis=-1)


def disk_to_square(d: np.ndarray) -> np.ndarray:
    """Inverse of :func:`square_to_disk`, (..., 2) → (..., 2) in [0,1]²."""
    x, y = d[..., 0], d[..., 1]
    r2 = 2 * np.sqrt(2)
    p, q = 2 + x * x - y * y, 2 - x * x + y * y
    a = 0.5 * np.sqrt(np.maximum(p + r2 * x, 0)) - 0.5 * np.sqrt(np.maximum(p - r2 * x, 0))
    b = 0.5 * np.sqrt(np.maximum(q + r2 * y, 0)) - 0.5 * np.sqrt(np.maximum(q - r2 * y, 0))
    return np.stack([(a + 1) / 2, (b + 1) / 2], axis=-1)


def sunflower(n: int) -> np.ndarray:
    """n points spread evenly over the unit disk (Vogel's spiral), (n, 2), centred: their
    centroid is the disk's centre (shifted by it and scaled back into the disk where the shift
    moved one out). The raw spiral's centroid is off by up to 2 % of the radius for a few
    dozen points (25: 1.4 %); lines seeded there (fibers, tendon springs) pull off the axis
    and bend a muscle held at both ends (the parallel muscle's probes moved 0.14 mm sideways
    against the continuum reference's symmetric field)."""
    k = np.arange(n) + 0.5
    r = np.sqrt(k / n)
    theta = k * np.pi * (3 - np.sqrt(5))
    p = np.stack([r * np.cos(theta), r * np.sin(theta)], axis=1)
    p -= p.mean(axis=0)
    return p / max(1.0, float(np.max(np.hypot(p[:, 0], p[:, 1]))))


# ------------------------------------------------------------------ morph
@dataclass(frozen=True, slots=True)
class Morph:
    """Template cuboid → muscle belly: x from x_a to x_b, cross-sections scaled by r(x)."""

    x_a: float
    x_b: float
    radius: object  # callable r(x)
    margin: float = 0.92

    def __call__(self, uvw: np.ndarray) -> np.ndarray:
        uvw = np.asarray(uvw, dtype=np.float64)
        x = self.x_a + uvw[..., 0] * (self.x_b - self.x_a)
        d = square_to_disk(uvw[..., 1], uvw[..., 2])
        s = self.margin * self.radius(x)
        return np.stack([x, s * d[..., 0], s * d[..., 1]], axis=-1)


def belly_volume(morph: Morph, n: int = 64) -> float:
    """V = ∫ π r(x)² dx from x_a to x_b (Gauss–Legendre, n points): the muscle tissue between
    the junctions, whole cross-sections (not only the fibers' ``margin``), m³."""
    t, w = np.polynomial.legendre.leggauss(n)
    half = 0.5 * (morph.x_b - morph.x_a)
    x = morph.x_a + half * (t + 1.0)
    r = np.asarray(morph.radius(x), dtype=np.float64)
    return float(half * np.sum(w * np.pi * r**2))


def surface_area(morph: Morph, u_range, v_range, w_value=None, u_value=None, n=64) -> float:
    """Area of the morphed template face w = w_value (u, v ranges) or u = u_value
    (v, w ∈ [0, 1]), by triangulating an n × n grid of it."""
    s = np.linspace(0, 1, n + 1)
    if u_value is None:
        uu = u_range[0] + s * (u_range[1] - u_range[0])
        vv = v_range[0] + s * (v_range[1] - v_range[0])
        U, V = np.meshgrid(uu, vv, indexing="ij")
        uvw = np.stack([U, V, np.full_like(U, w_value)], -1)
    else:
        V, W = np.meshgrid(s, s, indexing="ij")
        uvw = np.stack([np.full_like(V, u_value), V, W], -1)
    X = morph(uvw)
    a, b, c, d = X[:-1, :-1], X[1:, :-1], X[:-1, 1:], X[1:, 1:]
    t1 = 0.5 * np.linalg.norm(np.cross(b - a, c - a), axis=-1)
    t2 = 0.5 * np.linalg.norm(np.cross(b - d, c - d), axis=-1)
    return float(t1.sum() + t2.sum())


def insertion_area(arch: Architecture, morph: Morph) -> float:
    """Morphed area of the architecture's insertion surface, m²."""
    d = PENNATION_SHIFT
    if arch == Architecture.PARALLEL:
        return surface_area(morph, None, None, u_value=1.0)
    if arch == Architecture.PENNATE:
        return surface_area(morph, (d, 1.0), (0.0, 1.0), w_value=1.0)
    return surface_area(morph, (d, 1.0), (0.0, 1.0), w_value=0.5)


# ------------------------------------------------------------------ fibers
def _grid_seeds(n: int, aspect: float) -> np.ndarray:
    """n points on [0,1]², each the centre of a cell of area 1/n, in rows (n_u / n_v ≈ aspect):
    n_v rows of ⌊n/n_v⌋ or ⌈n/n_v⌉ points equally spaced in u, each row a strip as wide in v
    as its share of the points. The seeds' density is then uniform, as the continuum's
    (:func:`fiber_field`) is, for any n, not only for n = n_u n_v."""
    nv = max(1, min(n, int(round(np.sqrt(n / aspect)))))
    counts = np.full(nv, n // nv)
    counts[: n % nv] += 1
    edges = np.concatenate([[0], np.cumsum(counts)]) / n
    rows = [np.column_stack([(np.arange(c) + 0.5) / c, np.full(c, 0.5 * (lo + hi))])
            for c, lo, hi in zip(counts, edges[:-1], edges[1:], strict=True)]
    return np.concatenate(rows)


def template_fibers(arch: Architecture, n_fibers: int) -> tuple[np.ndarray, np.ndarray]:
    """Control points (f, 3, 3) and weights (f, 3) of quadratic rational Bézier fibers."""
    d = PENNATION_SHIFT
    if arch == Architecture.PARALLEL:
        vw = disk_to_square(sunflower(n_fibers))
        p0 = np.column_stack([np.zeros(n_fibers), vw])
        p2 = np.column_stack([np.ones(n_fibers), vw])
        p1 = 0.5 * (p0 + p2)
        weights = np.ones((n_fibers, 3))
        return np.stack([p0, p1, p2], axis=1), weights
    if arch == Architecture.PENNATE:
        seeds = _grid_seeds(n_fibers, aspect=2.0)
        u0 = seeds[:, 0] * (1 - d)
        v = seeds[:, 1]
        p0 = np.column_stack([u0, v, np.zeros(n_fibers)])
        p2 = np.column_stack([u0 + d, v, np.ones(n_fibers)])
        p1 = 0.5 * (p0 + p2) + np.array([-BOW, 0.0, 0.0])
        weights = np.tile([1.0, MIDDLE_WEIGHT, 1.0], (n_fibers, 1))
        return np.stack([p0, p1, p2], axis=1), weights
    half = n_fibers // 2
    halves = []
    for n_side, w_outer in ((n_fibers - half, 0.0), (half, 1.0)):
        seeds = _grid_seeds(n_side, aspect=2.0)
        u0 = seeds[:, 0] * (1 - d)
        v = seeds[:, 1]
        p0 = np.column_stack([u0, v, np.full(n_side, w_outer)])
        p2 = np.column_stack([u0 + d, v, np.full(n_side, 0.5)])
        p1 = 0.5 * (p0 + p2) + np.array([-BOW, 0.0, 0.0])
        halves.append(np.stack([p0, p1, p2], axis=1))
    control = np.concatenate(halves)
    return control, np.tile([1.0, MIDDLE_WEIGHT, 1.0], (n_fibers, 1))


def resample(curves: np.ndarray, n_segments: int) -> np.ndarray:
    """Equally spaced points (by arc length) along densely sampled curves (f, m, 3) →
    (f, n_segments + 1, 3)."""
    seg = np.linalg.norm(np.diff(curves, axis=1), axis=2)
    s = np.concatenate([np.zeros((len(curves), 1)), np.cumsum(seg, axis=1)], axis=1)
    out = np.empty((len(curves), n_segments + 1, 3))
    for f in range(len(curves)):
        target = np.linspace(0, s[f, -1], n_segments + 1)
        for k in range(3):
            out[f, :, k] = np.interp(target, s[f], curves[f, :, k])
    return out


def chain_segments(points: np.ndarray, segments: np.ndarray) -> list[np.ndarray]:
    """Polylines (each (m, 3)) from unordered two-point segments: chains through shared
    points, from one end (a point of one segment) to the other. Branches and loops are
    refused (ValueError)."""
    n = len(points)
    degree = np.bincount(segments.ravel(), minlength=n)
    if np.any(degree > 2):
        raise ValueError(f"point {int(np.argmax(degree > 2))} joins more than two segments "
                         "(polylines may not branch)")
    neighbours = [[] for _ in range(n)]
    for a, b in segments:
        neighbours[a].append(b)
        neighbours[b].append(a)
    seen = np.zeros(n, dtype=bool)
    chains = []
    for start in np.flatnonzero(degree == 1):
        if seen[start]:
            continue
        chain, prev, cur = [start], -1, start
        seen[start] = True
        while True:
            nxt = [q for q in neighbours[cur] if q != prev]
            if not nxt:
                break
            prev, cur = cur, nxt[0]
            chain.append(cur)
            seen[cur] = True
        chains.append(points[chain])
    if not np.all(seen[degree > 0]):
        raise ValueError("closed loops of segments are not polylines")
    return chains


@dataclass(frozen=True, slots=True)
class FiberSet:
    """Polylines: ``points`` (f·(n+1), 3) and ``segments`` (f·n, 2) indices into them."""

    points: np.ndarray
    segments: np.ndarray
    n_fibers: int
    segments_per_fiber: int


def polylines(lines: np.ndarray) -> FiberSet:
    """(f, n+1, 3) point rows → a FiberSet with consecutive segments per fiber."""
    f, m, _ = lines.shape
    idx = np.arange(f * m).reshape(f, m)
    segments = np.stack([idx[:, :-1].ravel(), idx[:, 1:].ravel()], axis=1)
    return FiberSet(lines.reshape(-1, 3), segments, f, m - 1)


def make_fibers(arch: Architecture, n_fibers: int, n_segments: int, morph: Morph) -> FiberSet:
    """The architecture's fibers morphed onto the muscle, n_segments equal segments each."""
    control, weights = template_fibers(arch, n_fibers)
    dense = morph(rational_bezier(control, weights, np.linspace(0, 1, 8 * n_segments + 1)))
    return polylines(resample(dense, n_segments))


# ------------------------------------------------------------------ aponeuroses
def aponeurosis_faces(arch: Architecture) -> list[tuple[str, tuple[float, float], float]]:
    """(name, (u0, u1), w) of the architecture's aponeurosis faces in template space."""
    d = PENNATION_SHIFT
    if arch == Architecture.PENNATE:
        return [("origin", (0.0, 1.0 - d), 0.0), ("insertion", (d, 1.0), 1.0)]
    if arch == Architecture.BIPENNATE:
        return [("origin_a", (0.0, 1.0 - d), 0.0), ("origin_b", (0.0, 1.0 - d), 1.0),
                ("insertion", (d, 1.0), 0.5)]
    return []


def aponeurosis_sheets(arch: Architecture, morph: Morph, n_u: int, n_v: int):
    """The morphed aponeuroses as triangle meshes: list of (name, points (n, 3), triangles)."""
    out = []
    for name, (u0, u1), w in aponeurosis_faces(arch):
        U, V = np.meshgrid(np.linspace(u0, u1, n_u + 1), np.linspace(0.0, 1.0, n_v + 1),
                           indexing="ij")
        pts = morph(np.stack([U, V, np.full_like(U, w)], -1)).reshape(-1, 3)
        idx = np.arange((n_u + 1) * (n_v + 1)).reshape(n_u + 1, n_v + 1)
        a, b, c, e = idx[:-1, :-1], idx[1:, :-1], idx[:-1, 1:], idx[1:, 1:]
        tris = np.concatenate([np.stack([a, b, e], -1).reshape(-1, 3),
                               np.stack([a, e, c], -1).reshape(-1, 3)])
        out.append((name, pts, tris))
    return out


# ------------------------------------------------------------------ continuum fiber field
# The reference model sees the fibers as a continuum: at any point X a unit direction a0 and a
# fiber density n_A (fibers per unit reference area normal to a0). Every architecture is a
# family of curves X(s1, s2, t) (seed s, parameter t) whose N seeds are spread with uniform
# density ρ_s over a seed domain; with the Jacobian J = ∂X/∂(s1, s2, t), the fibers crossing a
# small area dA⊥ normal to them come from the seed area dA⊥ |det J| / |X_t|, so
#
#     a0 = X_t / |X_t|,      n_A = ρ_s |X_t| / |det J|,
#
# and ∫ n_A (a0 · n) dA over any surface every fiber crosses once is N. The template curves are
# affine in the seed (p_i = base(s) + o_i, one rational Bézier offset curve O(t)), which makes
# the inverse X → (s, t) explicit: the morph is inverted in closed form, t from the monotone
# w-offset, s from the rest.

def morph_inverse(morph: Morph, X: np.ndarray) -> np.ndarray:
    """Template coordinates (u, v, w) of physical points (n, 3); NaN where outside the morphed
    cuboid (beyond the belly ends or the margin radius)."""
    X = np.asarray(X, dtype=np.float64)
    u = (X[:, 0] - morph.x_a) / (morph.x_b - morph.x_a)
    s = morph.margin * morph.radius(X[:, 0])
    d = np.stack([X[:, 1] / s, X[:, 2] / s], axis=1)
    inside = (u >= 0) & (u <= 1) & (np.einsum("ij,ij->i", d, d) <= 1.0)
    vw = disk_to_square(np.where(inside[:, None], d, 0.0))
    out = np.column_stack([u, vw])
    out[~inside] = np.nan
    return out


def _families(arch: Architecture, n_fibers: int):
    """(base w, offset curve control points (3, 3), weights, share of the fibers) per family of
    the pennate architectures: template point = (u0, v, w_base) + O(t)."""
    d = PENNATION_SHIFT
    weights = np.array([1.0, MIDDLE_WEIGHT, 1.0])
    if arch == Architecture.PENNATE:
        o = np.array([[0.0, 0.0, 0.0], [d / 2 - BOW, 0.0, 0.5], [d, 0.0, 1.0]])
        return [(0.0, o, weights, n_fibers)]
    half = n_fibers // 2
    fams = []
    for n_side, w_outer in ((n_fibers - half, 0.0), (half, 1.0)):
        dw = 0.5 - w_outer
        o = np.array([[0.0, 0.0, 0.0], [d / 2 - BOW, 0.0, dw / 2], [d, 0.0, dw]])
        fams.append((w_outer, o, weights, n_side))
    return fams


def _offset(o, weights, t):
    return rational_bezier(o[None], weights[None], np.atleast_1d(t))[0]  # (m, 3)


def fiber_field(arch: Architecture, morph: Morph, n_fibers: int, X: np.ndarray,
                eps: float = 1e-6) -> tuple[np.ndarray, np.ndarray]:
    """(a0 (n, 3), n_A (n,)) at physical points X (n, 3); n_A = 0 where no fiber passes."""
    X = np.asarray(X, dtype=np.float64)
    n = len(X)
    uvw = morph_inverse(morph, X)
    a0 = np.zeros((n, 3))
    a0[:, 0] = 1.0
    density = np.zeros(n)
    ok = ~np.isnan(uvw[:, 0])
    if arch == Architecture.PARALLEL:
        # seeds uniform on the unit disk (sunflower), ρ_s = N / π; X(d1, d2, t)
        idx = np.flatnonzero(ok)
        dsk = square_to_disk(uvw[idx, 1], uvw[idx, 2])
        params = np.column_stack([dsk, uvw[idx, 0]])

        def forward(p):
            return morph(np.column_stack([p[:, 2], disk_to_square(p[:, :2])]))

        _fill(a0, density, idx, params, forward, n_fibers / np.pi, eps)
        return a0, density
    for w_base, o, weights, n_side in _families(arch, n_fibers):
        ts = np.linspace(0.0, 1.0, 2001)
        O = _offset(o, weights, ts)  # O_w monotone in t
        dw = O[-1, 2]
        rel = (uvw[:, 2] - w_base) / dw if dw != 0 else np.zeros(n)
        t = np.interp(np.where(ok, rel, -1.0), O[:, 2] / dw, ts)
        for _ in range(3):  # polish t by Newton on O_w(t) = w − w_base
            f = _offset(o, weights, t)[:, 2] - (uvw[:, 2] - w_base)
            df = (_offset(o, weights, t + 1e-7)[:, 2] - _offset(o, weights, t - 1e-7)[:, 2]) / 2e-7
            t = np.where(ok, t - np.nan_to_num(f / df), t)
        Ot = _offset(o, weights, t)
        u0 = uvw[:, 0] - Ot[:, 0]
        v = uvw[:, 1] - Ot[:, 1]
        mine = ok & (rel >= 0) & (rel <= 1) & (u0 >= 0) & (u0 <= 1 - PENNATION_SHIFT) & \
            (v >= 0) & (v <= 1)
        idx = np.flatnonzero(mine)
        params = np.column_stack([u0[idx], v[idx], t[idx]])

        def forward(p, o=o, weights=weights, w_base=w_base):
            base = np.column_stack([p[:, 0], p[:, 1], np.full(len(p), w_base)])
            return morph(base + _offset(o, weights, p[:, 2]))

        _fill(a0, density, idx, params, forward, n_side / (1 - PENNATION_SHIFT), eps)
    return a0, density


def _fill(a0, density, idx, params, forward, rho_s, eps):
    """a0 and n_A = ρ_s |X_t| / |det J| at idx from central differences of X(s1, s2, t)."""
    if len(idx) == 0:
        return
    J = np.empty((len(idx), 3, 3))
    for k in range(3):
        d = np.zeros(3)
        d[k] = eps
        J[:, :, k] = (forward(params + d) - forward(params - d)) / (2 * eps)
    Xt = J[:, :, 2]
    norm = np.linalg.norm(Xt, axis=1)
    a0[idx] = Xt / norm[:, None]
    density[idx] += rho_s * norm / np.abs(np.linalg.det(J))
