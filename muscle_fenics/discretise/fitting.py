"""Node layers fitted to the aponeuroses: the lattice bent so that each sheet is a node surface.

A trilinear hex strains uniformly to first order, so a hex that an aponeurosis cuts averages
the strain of the fibers inserting on one side of the sheet with that of the tissue on the
other side (passive matrix beyond a unipennate sheet, the other fiber family beside a
bipennate one). The fibers' ends then shorten too little (docs/findings.md, "The error budget
of the coarse grid"). The cure for a flat sheet normal to y or z is a node plane on it
(``grid.align_sheets``); this module does the same for curved and tilted sheets by moving the
lattice's nodes along one axis:

- each connected sheet part whose normal is closest to the y or z axis (the *height* axis a)
  is a height field z_s(b, c) over the other two axes (b, c), its projection onto them not
  folded;
- the part gets the node level k_s nearest its mean height (distinct from the levels of the
  parts it overlaps, in the same order), and in every node column (b_i, c_j) of the hexes it
  passes through, that level's node moves to z_s(b_i, c_j) (beyond the footprint: the plane
  of the nearest triangle); farther out the move decays linearly to zero over one cell;
- the other nodes of the column move by the piecewise-linear interpolation, in level index,
  between the column's anchors (the fitted levels and the lattice's first and last level,
  which stay), so that the levels stay ordered: a column whose anchors would come closer than
  a quarter cell per level drops the sheet's claim there.

The x node planes (the tendon–belly junctions) are untouched: only y or z coordinates move.
The hexes become trilinear (not parallelepipeds); the rasteriser samples them through their
own map (muscle_fenics/discretise/grid.py).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from muscle_fenics.laws.membrane import TriangleMesh

MIN_GAP = 0.25
"""The least spacing of two anchors of a column, in cells per level between them."""


@dataclass(frozen=True, slots=True)
class SheetPart:
    """One connected part of a sheet: its vertices, its triangles (local indices) and the unit
    normal of its least-squares plane."""

    points: np.ndarray
    triangles: np.ndarray
    normal: np.ndarray


def sheet_parts(sheet: TriangleMesh) -> list[SheetPart]:
    """The connected parts of ``sheet`` (triangles sharing a vertex)."""
    import scipy.sparse
    import scipy.sparse.csgraph

    t = sheet.triangles
    n = len(sheet.points)
    rows = np.repeat(np.arange(len(t)), 3)
    graph = scipy.sparse.coo_matrix((np.ones(rows.size), (rows, t.ravel())),
                                    shape=(len(t), n)).tocsr()
    _, label = scipy.sparse.csgraph.connected_components(graph @ graph.T, directed=False)
    parts = []
    for part in np.unique(label):
        tri = t[label == part]
        used, local = np.unique(tri, return_inverse=True)
        pts = sheet.points[used]
        centred = pts - pts.mean(axis=0)
        normal = np.linalg.svd(centred, full_matrices=False)[2][-1]
        parts.append(SheetPart(pts, local.reshape(-1, 3), normal))
    return parts


@dataclass(frozen=True, slots=True)
class _Claim:
    """A part's level and the move of that level's nodes along the height axis."""

    level: int
    height: float
    """The part's mean height (orders overlapping parts)."""
    move: np.ndarray
    """(n_b + 1, n_c + 1) move of the level's nodes (m)."""
    weight: np.ndarray
    """(n_b + 1, n_c + 1) 1 on the footprint, decaying to 0 one cell beyond it."""

    def at_level(self, level: int, h: float) -> _Claim:
        """The same heights claimed by another level (the move relative to it)."""
        return _Claim(level, self.height, self.move - (level - self.level) * h * self.weight,
                      self.weight)


def _on_plane(t3, qb, qc, axis: int):
    """Barycentric coordinates (s, r) of the projected points (qb, qc) in the projected
    triangle(s) ``t3`` ((3, 3) or (3, 3, n) for one triangle per point), and the height of
    the triangle's plane there."""
    b, c = [k for k in range(3) if k != axis]
    d1, d2 = t3[1] - t3[0], t3[2] - t3[0]
    det = d1[b] * d2[c] - d1[c] * d2[b]
    rb, rc = qb - t3[0, b], qc - t3[0, c]
    s = (rb * d2[c] - rc * d2[b]) / det
    r = (d1[b] * rc - d1[c] * rb) / det
    return s, r, t3[0, axis] + s * d1[axis] + r * d2[axis]


def _heights(part: SheetPart, axis: int, cols_b: np.ndarray, cols_c: np.ndarray):
    """z_s at the node columns the projected part covers: (heights, covered) on the
    (n_b + 1, n_c + 1) column grid, or None if the projection folds."""
    b, c = [k for k in range(3) if k != axis]
    p = part.points
    tri = p[part.triangles]  # (t, 3, 3)
    e1, e2 = tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]
    area = e1[:, b] * e2[:, c] - e1[:, c] * e2[:, b]
    scale = np.max(np.abs(area))
    if scale == 0.0 or not (np.all(area > 1e-6 * scale) or np.all(area < -1e-6 * scale)):
        return None
    heights = np.full((len(cols_b), len(cols_c)), np.nan)
    for k in range(len(tri)):
        t3 = tri[k]
        lo = t3[:, [b, c]].min(axis=0)
        hi = t3[:, [b, c]].max(axis=0)
        ib = np.flatnonzero((cols_b >= lo[0] - 1e-12) & (cols_b <= hi[0] + 1e-12))
        ic = np.flatnonzero((cols_c >= lo[1] - 1e-12) & (cols_c <= hi[1] + 1e-12))
        if not len(ib) or not len(ic):
            continue
        qb, qc = np.meshgrid(cols_b[ib], cols_c[ic], indexing="ij")
        s, r, z = _on_plane(t3, qb, qc, axis)
        inside = (s >= -1e-9) & (r >= -1e-9) & (s + r <= 1.0 + 1e-9)
        sub = heights[np.ix_(ib, ic)]
        sub[inside] = z[inside]
        heights[np.ix_(ib, ic)] = sub
    return heights, np.isfinite(heights)


def _touched_columns(part: SheetPart, axis: int, origin, spacing, shape) -> np.ndarray:
    """The node columns at the corners of every column cell the part passes through (its
    vertices, edge midpoints and triangle centroids sampled), (n_b + 1, n_c + 1)."""
    b, c = [k for k in range(3) if k != axis]
    tri = part.points[part.triangles]
    samples = np.concatenate([part.points, tri.mean(axis=1),
                              0.5 * (tri + np.roll(tri, 1, axis=1)).reshape(-1, 3)])
    cell = np.floor((samples[:, [b, c]] - origin[[b, c]]) / spacing[[b, c]]).astype(int)
    cell = np.clip(cell, 0, np.array([shape[b], shape[c]]) - 1)
    touched = np.zeros((shape[b] + 1, shape[c] + 1), dtype=bool)
    for di in (0, 1):
        for dj in (0, 1):
            touched[cell[:, 0] + di, cell[:, 1] + dj] = True
    return touched


def _extrapolated(part: SheetPart, axis: int, cols_b, cols_c, heights, wanted) -> np.ndarray:
    """``heights`` completed at the ``wanted`` columns outside the footprint by the plane of
    the nearest triangle (in projection)."""
    from scipy.spatial import cKDTree

    b, c = [k for k in range(3) if k != axis]
    missing = wanted & ~np.isfinite(heights)
    if not np.any(missing):
        return heights
    tri = part.points[part.triangles]
    centre = tri.mean(axis=1)
    i, j = np.nonzero(missing)
    q = np.stack([cols_b[i], cols_c[j]], -1)
    _, near = cKDTree(centre[:, [b, c]]).query(q)
    out = heights.copy()
    out[i, j] = _on_plane(np.moveaxis(tri[near], 0, -1), q[:, 0], q[:, 1], axis)[2]
    return out


def fitted_node_shift(sheet: TriangleMesh, origin: np.ndarray, spacing: np.ndarray,
                      shape: tuple[int, int, int]) -> np.ndarray:
    """The move of every lattice node, (nx + 1, ny + 1, nz + 1, 3), that makes the sheet's
    parts node surfaces (module docstring); zero where no part is fitted."""
    from scipy.spatial import cKDTree

    nodes = tuple(s + 1 for s in shape)
    shift = np.zeros((*nodes, 3))
    claims: dict[int, list[_Claim]] = {1: [], 2: []}
    for part in sheet_parts(sheet):
        n = np.abs(part.normal)
        if n[0] >= max(n[1], n[2]):
            continue  # normal along the muscle: the x planes belong to the junctions
        axis = 1 if n[1] > n[2] else 2
        b, c = [k for k in range(3) if k != axis]
        cols_b = origin[b] + np.arange(nodes[b]) * spacing[b]
        cols_c = origin[c] + np.arange(nodes[c]) * spacing[c]
        fit = _heights(part, axis, cols_b, cols_c)
        if fit is None or not np.any(fit[1]):
            continue
        heights, covered = fit
        touched = _touched_columns(part, axis, origin, spacing, shape) | covered
        heights = _extrapolated(part, axis, cols_b, cols_c, heights, touched)
        mean = float(np.mean(heights[covered]))
        level = int(np.clip(np.round((mean - origin[axis]) / spacing[axis]), 1,
                            shape[axis] - 1))
        move = np.where(touched, heights - (origin[axis] + level * spacing[axis]), 0.0)
        weight = touched.astype(float)
        # beyond the hexes the part reaches: the nearest such column's move, decaying over a
        # cell
        B, C = np.meshgrid(cols_b, cols_c, indexing="ij")
        cells = np.array([spacing[b], spacing[c]])
        q = np.stack([B.ravel(), C.ravel()], -1) / cells
        tree = cKDTree(q[touched.ravel()])
        dist, near = tree.query(q[~touched.ravel()])
        taper = np.clip(1.0 - dist, 0.0, 1.0)
        move[~touched] = move[touched][near] * taper
        weight[~touched] = taper
        claims[axis].append(_Claim(level, mean, move, weight))
    for axis, found in claims.items():
        if found:
            kept = _separate_levels(found, shape[axis], spacing[axis])
            if kept:
                _apply(shift, kept, axis, origin, spacing, shape)
    return shift


def _separate_levels(claims: list[_Claim], n_levels: int, h: float) -> list[_Claim]:
    """Parts that overlap in projection get distinct levels in the order of their mean
    heights (a part pushed past the last inner level is dropped)."""
    ordered = sorted(claims, key=lambda c: c.height)
    for pos in range(1, len(ordered)):
        below = [c for c in ordered[:pos] if np.any((c.weight > 0) & (ordered[pos].weight > 0))]
        floor = max((c.level for c in below), default=-1)
        if ordered[pos].level <= floor:
            ordered[pos] = ordered[pos].at_level(floor + 1, h)
    return [c for c in ordered if 1 <= c.level <= n_levels - 1]


def _apply(shift, claims, axis, origin, spacing, shape) -> None:
    """Each column's nodes along ``axis``: the claims' levels at their targets, the first and
    last level fixed, the rest interpolated linearly in level index."""
    h = spacing[axis]
    n_levels = shape[axis]
    base = origin[axis] + np.arange(n_levels + 1) * h
    cols = claims[0].move.shape
    b, c = [k for k in range(3) if k != axis]
    for i in range(cols[0]):
        for j in range(cols[1]):
            anchors = {0: base[0], n_levels: base[n_levels]}
            for cl in sorted(claims, key=lambda c: -c.weight[i, j]):
                if cl.weight[i, j] <= 0.0 or cl.level in anchors:
                    continue
                target = base[cl.level] + cl.move[i, j]
                trial = dict(anchors)
                trial[cl.level] = target
                if _ordered(trial, h):
                    anchors = trial
            levels = np.array(sorted(anchors))
            z = np.interp(np.arange(n_levels + 1), levels, [anchors[k] for k in levels])
            index = [slice(None)] * 3
            index[b], index[c] = i, j
            shift[tuple(index) + (axis,)] = z - base


def _ordered(anchors: dict, h: float) -> bool:
    levels = sorted(anchors)
    z = np.array([anchors[k] for k in levels])
    return bool(np.all(np.diff(z) >= MIN_GAP * h * np.diff(levels)))
