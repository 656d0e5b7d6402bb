"""Closed triangle surfaces: validation, exact enclosed volume, robust inside test.

A :class:`Surface` is a watertight, consistently oriented triangle mesh (every undirected edge
shared by exactly two triangles, every directed edge used once), oriented with outward normals.
Its enclosed volume is exact for the polyhedron (divergence theorem)

    V = 1/6 Σ_t  a_t · (b_t × c_t).

Inside test: a point p is inside iff a ray from p in +z crosses the surface an odd number of
times (Jordan). Crossings are found from the triangles' xy projections with 2D barycentric
coordinates; candidate triangles come from a uniform xy bucket grid, so the cost is linear in
points and triangles. The ray's xy is moved by a fixed tiny offset (1e-9 of the surface's size
times irrational factors) so that it never passes exactly through a projected edge or vertex,
which makes the parity count robust for grid-aligned geometry such as boxes.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np


class SurfaceError(ValueError):
    """A surface that is not a closed, consistently oriented triangle mesh."""


@dataclass(frozen=True, slots=True)
class Surface:
    """Closed triangle surface (m). Validated and oriented outward on construction."""

    vertices: np.ndarray
    triangles: np.ndarray
    _index: _BucketIndex | None = field(default=None, init=False, repr=False, compare=False)
    _boxes: tuple | None = field(default=None, init=False, repr=False, compare=False)

    def __post_init__(self):
        v = np.ascontiguousarray(self.vertices, dtype=np.float64)
        t = np.ascontiguousarray(self.triangles, dtype=np.int64)
        if v.ndim != 2 or v.shape[1] != 3 or len(v) < 4:
            raise SurfaceError(f"vertices must be an (n >= 4, 3) array, got shape {v.shape}")
        if t.ndim != 2 or t.shape[1] != 3 or len(t) < 4:
            raise SurfaceError(f"triangles must be an (m >= 4, 3) array, got shape {t.shape}")
        if not np.all(np.isfinite(v)):
            raise SurfaceError("vertices contain NaN or infinite coordinates")
        if t.min() < 0 or t.max() >= len(v):
            raise SurfaceError("triangle indices out of range of the vertices")
        edges = np.sort(np.concatenate([t[:, [0, 1]], t[:, [1, 2]], t[:, [2, 0]]]), axis=1)
        _, counts = np.unique(edges, axis=0, return_counts=True)
        open_edges = int(np.count_nonzero(counts == 1))
        if open_edges:
            raise SurfaceError(f"surface is not closed: {open_edges} edges belong to one triangle")
        if np.any(counts != 2):
            raise SurfaceError(
                f"surface is not manifold: {int(np.count_nonzero(counts > 2))} edges are shared "
                "by more than two triangles"
            )
        directed = np.concatenate([t[:, [0, 1]], t[:, [1, 2]], t[:, [2, 0]]])
        if len(np.unique(directed, axis=0)) != len(directed):
            raise SurfaceError("surface triangles are not consistently oriented")
        signed = _signed_volume(v, t)
        if abs(signed) <= 1e-14 * np.ptp(v, axis=0).prod():
            raise SurfaceError("surface encloses no volume")
        if signed < 0:
            t = t[:, [0, 2, 1]].copy()
        object.__setattr__(self, "vertices", v)
        object.__setattr__(self, "triangles", t)

    @property
    def volume(self) -> float:
        """Exact enclosed volume, m³."""
        return _signed_volume(self.vertices, self.triangles)

    @property
    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        return self.vertices.min(axis=0), self.vertices.max(axis=0)

    def triangle_boxes(self) -> tuple[np.ndarray, np.ndarray]:
        """Every triangle's bounding box, (lower corners, upper corners), each (m, 3)."""
        if self._boxes is None:
            tri = self.vertices[self.triangles]
            object.__setattr__(self, "_boxes", (tri.min(axis=1), tri.max(axis=1)))
        return self._boxes

    def inside(self, points: np.ndarray, chunk: int = 200_000) -> np.ndarray:
        """Boolean mask: which of ``points`` (n, 3) lie inside the surface."""
        points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        out = np.empty(len(points), dtype=bool)
        if self._index is None:  # built once: a raster's spacing scan asks ~30 times
            object.__setattr__(self, "_index", _BucketIndex(self))
        index = self._index
        for start in range(0, len(points), chunk):
            out[start:start + chunk] = index.inside(points[start:start + chunk])
        return out


def _signed_volume(v: np.ndarray, t: np.ndarray) -> float:
    a, b, c = v[t[:, 0]], v[t[:, 1]], v[t[:, 2]]
    return float(np.einsum("ij,ij->i", a, np.cross(b, c)).sum() / 6.0)


class _BucketIndex:
    """Triangles (with non-degenerate xy projection) bucketed on a uniform xy grid."""

    def __init__(self, surface: Surface):
        v, t = surface.vertices, surface.triangles
        lo, hi = surface.bounds
        size = float(np.max(hi - lo))
        self.offset = size * 1e-9 * np.array([np.sqrt(2.0) - 1.0, np.sqrt(3.0) - 1.0])
        a, b, c = (v[t[:, k]] for k in range(3))
        area2 = ((b[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1])
                 - (b[:, 1] - a[:, 1]) * (c[:, 0] - a[:, 0]))
        keep = np.abs(area2) > 1e-300
        self.a, self.b, self.c, self.area2 = a[keep], b[keep], c[keep], area2[keep]
        n_tri = len(self.a)
        nb = max(1, int(np.sqrt(n_tri)))
        self.lo = lo[:2] - 1e-6 * size
        self.h = (hi[:2] - lo[:2] + 2e-6 * size) / nb
        self.nb = nb
        box_lo, box_hi = surface.triangle_boxes()
        i0 = self._bucket(box_lo[keep, :2])
        i1 = self._bucket(box_hi[keep, :2])
        # enumerate every (bucket, triangle) pair the triangle's xy box covers
        span = i1 - i0 + 1
        counts = span[:, 0] * span[:, 1]
        tri = np.repeat(np.arange(n_tri), counts)
        local = np.arange(counts.sum()) - np.repeat(np.cumsum(counts) - counts, counts)
        bx = i0[tri, 0] + local % span[tri, 0]
        by = i0[tri, 1] + local // span[tri, 0]
        bucket = bx * nb + by
        order = np.argsort(bucket, kind="stable")
        self.tri_sorted = tri[order]
        self.start = np.searchsorted(bucket[order], np.arange(nb * nb + 1))

    def _bucket(self, xy: np.ndarray) -> np.ndarray:
        return np.clip(((xy - self.lo) / self.h).astype(np.int64), 0, self.nb - 1)

    def inside(self, p: np.ndarray) -> np.ndarray:
        """Parity of +z ray crossings, computed once per distinct xy column of ``p``."""
        # the distinct (x, y) pairs as complex numbers: numpy sorts those lexicographically,
        # several times faster than np.unique(axis=0)'s byte-wise sort of row views
        xy = np.ascontiguousarray(p[:, :2]).view(np.complex128).reshape(-1)
        keys, column_of = np.unique(xy, return_inverse=True)
        columns = np.stack([keys.real, keys.imag], axis=1)
        column_of = column_of.reshape(-1)
        hit_column, hit_z = self._crossings(columns + self.offset)
        if len(hit_z) == 0:
            return np.zeros(len(p), dtype=bool)
        z_lo = min(hit_z.min(), p[:, 2].min())
        z_span = 1.0001 * (max(hit_z.max(), p[:, 2].max()) - z_lo) + 1e-300
        hit_key = np.sort(hit_column + (hit_z - z_lo) / z_span)
        point_key = column_of + (p[:, 2] - z_lo) / z_span
        column_end = np.searchsorted(hit_key, np.arange(1, len(columns) + 1), side="left")
        above = column_end[column_of] - np.searchsorted(hit_key, point_key, side="right")
        return (above % 2) == 1

    def _crossings(self, xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(column index, z) of every crossing of the vertical lines through ``xy``."""
        ij = self._bucket(xy)
        bucket = ij[:, 0] * self.nb + ij[:, 1]
        first, last = self.start[bucket], self.start[bucket + 1]
        n_cand = last - first
        column = np.repeat(np.arange(len(xy)), n_cand)
        local = np.arange(n_cand.sum()) - np.repeat(np.cumsum(n_cand) - n_cand, n_cand)
        tri = self.tri_sorted[first[column] + local]
        a, b, c, d = self.a[tri], self.b[tri], self.c[tri], self.area2[tri]
        q = xy[column]
        w1 = ((q[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1])
              - (q[:, 1] - a[:, 1]) * (c[:, 0] - a[:, 0])) / d
        w2 = ((b[:, 0] - a[:, 0]) * (q[:, 1] - a[:, 1])
              - (b[:, 1] - a[:, 1]) * (q[:, 0] - a[:, 0])) / d
        w0 = 1.0 - w1 - w2
        hit = (w0 > 0) & (w1 > 0) & (w2 > 0)
        z = w0 * a[:, 2] + w1 * b[:, 2] + w2 * c[:, 2]
        return column[hit], z[hit]


def read_mesh_file(path: str | Path):
    """``meshio.read`` with its failures as one :class:`SurfaceError` (meshio raises many
    types, prints to stderr and, for some formats, calls ``sys.exit``)."""
    import contextlib
    import io

    import meshio

    path = Path(path)
    sink = io.StringIO()
    try:
        with contextlib.redirect_stderr(sink), contextlib.redirect_stdout(sink):
            return meshio.read(path)
    except (Exception, SystemExit) as exc:
        why = str(exc) if not isinstance(exc, SystemExit) else sink.getvalue().strip()
        raise SurfaceError(f"cannot read {path.name}: {' '.join(why.split()) or 'unreadable'}"
                           ) from None


def mesh_cells(mesh, cell_type: str, name: str) -> tuple[np.ndarray, np.ndarray]:
    """The points (m, 3) and the ``cell_type`` cells of a meshio mesh read from file
    ``name``, checked: finite coordinates, every index naming a point of the file."""
    points = np.asarray(mesh.points, dtype=np.float64)
    if points.ndim != 2 or len(points) == 0:
        raise SurfaceError(f"{name} holds no points")
    points = np.column_stack([points, np.zeros((len(points), 3))])[:, :3]
    blocks = [np.asarray(c.data) for c in mesh.cells if c.type == cell_type]
    if not blocks:
        raise SurfaceError(f"{name} holds no {cell_type} cells")
    cells = np.concatenate(blocks).astype(np.int64)
    if not np.all(np.isfinite(points)):
        bad = int(np.flatnonzero(~np.all(np.isfinite(points), axis=1))[0])
        raise SurfaceError(f"{name}: point {bad} has non-finite coordinates")
    wrong = (cells < 0) | (cells >= len(points))
    if np.any(wrong):
        row = int(np.flatnonzero(wrong.any(axis=1))[0])
        raise SurfaceError(f"{name}: {cell_type} {row} names point {int(cells[row][wrong[row]][0])}"
                           f", but the file has {len(points)} points (0 to {len(points) - 1})")
    return points, cells


def crossing_triangles(v: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Pairs (k, 2) of triangles that cross each other: an edge of one passes through the
    interior of the other (for triangles sharing a corner: the edge opposite it;
    Möller–Trumbore on the segment, strict inequalities with a relative tolerance of 1e-9, so
    touching is not crossing). Candidate pairs: centroids closer than the sum of the two
    triangles' circumradii (a k-d tree), then overlapping bounding boxes. Coplanar overlaps
    are not detected."""
    from scipy.spatial import cKDTree

    tri = v[t]
    centre = tri.mean(axis=1)
    radius = np.linalg.norm(tri - centre[:, None], axis=2).max(axis=1)
    tree = cKDTree(centre)
    r_typ = float(np.quantile(radius, 0.95))
    pairs = tree.query_pairs(2.0 * r_typ, output_type="ndarray")
    big = np.flatnonzero(radius > r_typ)
    extra = [np.column_stack([np.full(len(n), i), n]) for i in big
             for n in [np.asarray(tree.query_ball_point(centre[i], radius[i] + radius.max()))]
             if len(n)]
    pairs = np.sort(np.concatenate([pairs.reshape(-1, 2), *extra]), axis=1).astype(np.int64)
    key = np.unique(pairs[:, 0] * len(t) + pairs[:, 1])  # the distinct pairs, (i, j) sorted
    pairs = np.column_stack([key // len(t), key % len(t)])
    pairs = pairs[pairs[:, 0] != pairs[:, 1]]
    lo, hi = tri.min(axis=1), tri.max(axis=1)
    a, b = pairs[:, 0], pairs[:, 1]
    pairs = pairs[np.all((lo[a] <= hi[b]) & (lo[b] <= hi[a]), axis=1)]
    same = t[pairs[:, 0]][:, :, None] == t[pairs[:, 1]][:, None, :]  # (pairs, 3, 3)
    shared = same.any(axis=2).sum(axis=1)
    scale = float(np.ptp(v, axis=0).max())
    apart = pairs[shared == 0]
    hit = np.zeros(len(apart), dtype=bool)
    for first, second in ((0, 1), (1, 0)):
        T = tri[apart[:, second]]
        for i, j in ((0, 1), (1, 2), (2, 0)):
            hit |= _segment_crosses(tri[apart[:, first], i], tri[apart[:, first], j], T, scale)
    # sharing one vertex, two triangles (not coplanar) cross only if the edge of one opposite
    # the shared vertex passes through the other (a corner pushed through a face)
    corner = shared == 1
    touching, at = pairs[corner], same[corner]
    hit_corner = np.zeros(len(touching), dtype=bool)
    for first, second, axis in ((0, 1, 2), (1, 0, 1)):
        k = np.argmax(at.any(axis=axis), axis=1)  # the shared corner's place in ``first``
        p = tri[touching[:, first], (k + 1) % 3]
        q = tri[touching[:, first], (k + 2) % 3]
        hit_corner |= _segment_crosses(p, q, tri[touching[:, second]], scale)
    return np.concatenate([apart[hit], touching[hit_corner]]).reshape(-1, 2)


def _segment_crosses(p, q, T, scale, tol=1e-9):
    a, b, c = T[:, 0], T[:, 1], T[:, 2]
    e1, e2, d = b - a, c - a, q - p
    h = np.cross(d, e2)
    det = np.einsum("ij,ij->i", e1, h)
    ok = np.abs(det) > 1e-12 * scale ** 3
    f = np.where(ok, 1.0 / np.where(ok, det, 1.0), 0.0)
    s = p - a
    u = f * np.einsum("ij,ij->i", s, h)
    qv = np.cross(s, e1)
    w = f * np.einsum("ij,ij->i", d, qv)
    t = f * np.einsum("ij,ij->i", e2, qv)
    return ok & (u > tol) & (w > tol) & (u + w < 1 - tol) & (t > tol) & (t < 1 - tol)


class SurfaceSpanError(SurfaceError):
    """A surface whose size (after scaling) is not that of a muscle: the unit is wrong."""

    def __init__(self, span: float):
        super().__init__(f"the surface spans {span:.3g} m after scaling")
        self.span = span


def load_surface(path: str | Path, scale: float = 1.0,
                 span: tuple[float, float] | None = None) -> Surface:
    """Read a closed triangle surface with meshio (STL, OBJ, VTK, PLY, ...), scaled to m;
    ``span``: the plausible range of its largest extent (m), else :class:`SurfaceSpanError`."""
    path = Path(path)
    raw, triangles = mesh_cells(read_mesh_file(path), "triangle", f"surface file {path}")
    if span is not None:
        with np.errstate(all="ignore"):
            extent = float(np.max(np.ptp(raw, axis=0)) * scale)
        if not span[0] <= extent <= span[1]:
            raise SurfaceSpanError(extent)
    vertices, triangles = _merge_duplicate_vertices(raw * scale, triangles)
    surface = Surface(vertices, triangles)
    crossing = crossing_triangles(surface.vertices, surface.triangles)
    if len(crossing):
        i, j = (int(k) for k in crossing[0])
        x = surface.vertices[surface.triangles[i]].mean(axis=0)
        raise SurfaceError(f"surface file {path} intersects itself: {len(crossing)} pairs of "
                           f"triangles cross (e.g. {i} and {j} near ({x[0]:.4g}, {x[1]:.4g}, "
                           f"{x[2]:.4g}) m); its inside is not defined: repair the mesh")
    return surface


def _merge_duplicate_vertices(v: np.ndarray, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """STL stores each triangle's corners separately: merge coincident vertices."""
    tol = 1e-9 * max(float(np.ptp(v, axis=0).max()), 1e-300)
    keys = np.round(v / tol).astype(np.int64)
    _, first, inverse = np.unique(keys, axis=0, return_index=True, return_inverse=True)
    return v[first], inverse.reshape(-1)[t]


def save_surface(surface: Surface, path: str | Path) -> None:
    """Write the surface with meshio; the format follows the file suffix."""
    import meshio

    meshio.write(
        str(path), meshio.Mesh(surface.vertices, [("triangle", surface.triangles)])
    )


def vertex_areas(vertices: np.ndarray, triangles: np.ndarray) -> np.ndarray:
    """A third of the area of the triangles around each vertex (m²)."""
    v = vertices[triangles]
    area = 0.5 * np.linalg.norm(np.cross(v[:, 1] - v[:, 0], v[:, 2] - v[:, 0]), axis=1)
    out = np.zeros(len(vertices))
    np.add.at(out, triangles.ravel(), np.repeat(area / 3.0, 3))
    return out
