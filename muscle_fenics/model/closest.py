"""Closest points on triangle surfaces: exact point–triangle projection with a k-d tree.

For a point p and a triangle (a, b, c) the closest point q = a + s (b − a) + t (c − a) is found
by Ericson's region test (Real-Time Collision Detection, 2005, §5.1.5): the Voronoi regions of
the three vertices, the three edges and the face, decided from the signs of dot products; one
compiled kernel serves :func:`project_on_triangles` (given (point, triangle) pairs) and the
search below (the tests check the search against the pairs over every triangle). The
barycentric weights (1 − s − t, s, t) are non-negative and sum to one.

A query over a whole surface descends a bounding-volume hierarchy of the triangles (axis-aligned
boxes; each node split at the median centroid along its longest extent, leaves of
``LEAF_SIZE`` triangles), nearer child first, and skips every node whose box lies farther from
p than the closest point found so far: exact, since no triangle lies closer to p than its
box. The build and the descent are compiled loops (numba, already a dependency for the Hill
laws); no new package (trimesh would bring its own numpy requirements). A scanned surface's
few large triangles (rectus femoris: median centroid-to-vertex radius 1.1 mm, largest 4.9 mm)
cost no more than their own boxes. A triangle of no area (a scan's repeated or collinear
vertices) never divides by zero: on an edge of no length the closest point is its vertex, and
where no region of Ericson's test holds (a point beside a triangle flattened onto a line) the
first vertex stands for it; its own edges belong to its neighbours on a closed surface, which
give the closest point there.
"""

from __future__ import annotations

from dataclasses import dataclass

import numba
import numpy as np


@numba.njit(cache=True, inline="always")
def _fraction(num, den):
    """num / den on an edge, 0 on an edge of no length (its two vertices coincide)."""
    return num / den if den > 0.0 else 0.0


@numba.njit(cache=True, inline="always")
def _closest_on_triangle(p, a, b, c):
    """(s, t) of the closest point a + s (b − a) + t (c − a) of the triangle (a, b, c) to p
    (each a tuple of 3 coordinates): Ericson's region test (module docstring)."""
    abx, aby, abz = b[0] - a[0], b[1] - a[1], b[2] - a[2]
    acx, acy, acz = c[0] - a[0], c[1] - a[1], c[2] - a[2]
    apx, apy, apz = p[0] - a[0], p[1] - a[1], p[2] - a[2]
    d1 = abx * apx + aby * apy + abz * apz
    d2 = acx * apx + acy * apy + acz * apz
    bpx, bpy, bpz = apx - abx, apy - aby, apz - abz
    d3 = abx * bpx + aby * bpy + abz * bpz
    d4 = acx * bpx + acy * bpy + acz * bpz
    cpx, cpy, cpz = apx - acx, apy - acy, apz - acz
    d5 = abx * cpx + aby * cpy + abz * cpz
    d6 = acx * cpx + acy * cpy + acz * cpz
    va = d3 * d6 - d5 * d4
    vb = d5 * d2 - d1 * d6
    vc = d1 * d4 - d3 * d2
    if d1 <= 0.0 and d2 <= 0.0:                                                  # vertex a
        return 0.0, 0.0
    if d3 >= 0.0 and d4 <= d3:                                                   # vertex b
        return 1.0, 0.0
    if d6 >= 0.0 and d5 <= d6:                                                   # vertex c
        return 0.0, 1.0
    if vc <= 0.0 and d1 >= 0.0 and d3 <= 0.0:                                    # edge ab
        return _fraction(d1, d1 - d3), 0.0
    if vb <= 0.0 and d2 >= 0.0 and d6 <= 0.0:                                    # edge ac
        return 0.0, _fraction(d2, d2 - d6)
    if va <= 0.0 and d4 - d3 >= 0.0 and d5 - d6 >= 0.0:                         # edge bc
        w = _fraction(d4 - d3, (d4 - d3) + (d5 - d6))
        return 1.0 - w, w
    if va + vb + vc > 0.0:                                                       # face
        denom = 1.0 / (va + vb + vc)
        return vb * denom, vc * denom
    return 0.0, 0.0  # no area: its edges are its neighbours' (module docstring)


@numba.njit(cache=True)
def _project_pairs(p, a, b, c, q, bary):
    for i in range(p.shape[0]):
        s, t = _closest_on_triangle((p[i, 0], p[i, 1], p[i, 2]), (a[i, 0], a[i, 1], a[i, 2]),
                                    (b[i, 0], b[i, 1], b[i, 2]), (c[i, 0], c[i, 1], c[i, 2]))
        for d in range(3):
            q[i, d] = a[i, d] + s * (b[i, d] - a[i, d]) + t * (c[i, d] - a[i, d])
        bary[i, 0], bary[i, 1], bary[i, 2] = 1.0 - s - t, s, t


def project_on_triangles(p: np.ndarray, a: np.ndarray, b: np.ndarray, c: np.ndarray):
    """Closest points of p (n, 3) on the triangles (a, b, c) (each (n, 3)), pair by pair;
    returns (q (n, 3), barycentric weights (n, 3))."""
    p, a, b, c = (np.ascontiguousarray(v, dtype=np.float64).reshape(-1, 3)
                  for v in (p, a, b, c))
    q, bary = np.empty_like(p), np.empty_like(p)
    _project_pairs(p, a, b, c, q, bary)
    return q, bary


LEAF_SIZE = 4
"""Triangles per leaf of the hierarchy."""


@numba.njit(cache=True)
def _build(lo, hi, centroids, leaf_size):
    """The hierarchy over triangle boxes [lo, hi] (each (m, 3)): node boxes, children (−1 for a
    leaf), each node's range [first, first + count) of ``order`` (the triangles' ids)."""
    m = lo.shape[0]
    order = np.arange(m)
    size = 2 * m
    box_lo, box_hi = np.empty((size, 3)), np.empty((size, 3))
    left, right = np.full(size, -1), np.full(size, -1)
    first, count = np.zeros(size, dtype=np.int64), np.zeros(size, dtype=np.int64)
    stack = np.empty(128, dtype=np.int64)
    stack[0], top, n_nodes = 0, 1, 1
    first[0], count[0] = 0, m
    while top:
        top -= 1
        node = stack[top]
        a, b = first[node], first[node] + count[node]
        ids = order[a:b]
        for d in range(3):
            box_lo[node, d] = lo[ids, d].min()
            box_hi[node, d] = hi[ids, d].max()
        if b - a <= leaf_size:
            continue
        extent = np.empty(3)
        for d in range(3):
            extent[d] = centroids[ids, d].max() - centroids[ids, d].min()
        axis = np.argmax(extent)
        order[a:b] = ids[np.argsort(centroids[ids, axis], kind="mergesort")]
        mid = (a + b) // 2
        left[node], right[node] = n_nodes, n_nodes + 1
        first[n_nodes], count[n_nodes] = a, mid - a
        first[n_nodes + 1], count[n_nodes + 1] = mid, b - mid
        stack[top], stack[top + 1] = n_nodes, n_nodes + 1
        top += 2
        n_nodes += 2
    return (box_lo[:n_nodes].copy(), box_hi[:n_nodes].copy(), left[:n_nodes].copy(),
            right[:n_nodes].copy(), first[:n_nodes].copy(), count[:n_nodes].copy(), order)


@numba.njit(cache=True, inline="always")
def _box_distance2(px, py, pz, box_lo, box_hi, node):
    d2 = 0.0
    for d, x in ((0, px), (1, py), (2, pz)):
        if x < box_lo[node, d]:
            d2 += (box_lo[node, d] - x) ** 2
        elif x > box_hi[node, d]:
            d2 += (x - box_hi[node, d]) ** 2
    return d2


@numba.njit(cache=True)
def _query(p, vertices, triangles, box_lo, box_hi, left, right, first, count, order,
           best_d, best_q, best_bary, best_tri):
    """For each point, the closest point on the triangles (see the module docstring)."""
    stack = np.empty(256, dtype=np.int64)
    for i in range(p.shape[0]):
        px, py, pz = p[i, 0], p[i, 1], p[i, 2]
        d2best = np.inf
        stack[0], top = 0, 1
        while top:
            top -= 1
            node = stack[top]
            if _box_distance2(px, py, pz, box_lo, box_hi, node) >= d2best:
                continue
            if left[node] < 0:
                for r in range(first[node], first[node] + count[node]):
                    j = order[r]
                    ia, ib, ic = triangles[j, 0], triangles[j, 1], triangles[j, 2]
                    a = (vertices[ia, 0], vertices[ia, 1], vertices[ia, 2])
                    b = (vertices[ib, 0], vertices[ib, 1], vertices[ib, 2])
                    c = (vertices[ic, 0], vertices[ic, 1], vertices[ic, 2])
                    s, t = _closest_on_triangle((px, py, pz), a, b, c)
                    qx = a[0] + s * (b[0] - a[0]) + t * (c[0] - a[0])
                    qy = a[1] + s * (b[1] - a[1]) + t * (c[1] - a[1])
                    qz = a[2] + s * (b[2] - a[2]) + t * (c[2] - a[2])
                    dist2 = (qx - px) ** 2 + (qy - py) ** 2 + (qz - pz) ** 2
                    if dist2 < d2best:
                        d2best = dist2
                        best_q[i, 0], best_q[i, 1], best_q[i, 2] = qx, qy, qz
                        best_bary[i, 0], best_bary[i, 1], best_bary[i, 2] = 1.0 - s - t, s, t
                        best_tri[i] = j
                continue
            near, far = left[node], right[node]
            if (_box_distance2(px, py, pz, box_lo, box_hi, near)
                    > _box_distance2(px, py, pz, box_lo, box_hi, far)):
                near, far = far, near
            stack[top], stack[top + 1] = far, near   # the nearer child is taken first
            top += 2
        best_d[i] = np.sqrt(d2best)


@dataclass(frozen=True)
class Closest:
    """Result of a query: closest points, their triangles, barycentric weights, distances."""

    points: np.ndarray
    triangles: np.ndarray
    barycentric: np.ndarray
    distance: np.ndarray


class TriangleSearch:
    """Closest points on a fixed triangle surface (vertices (n, 3), triangles (m, 3))."""

    def __init__(self, vertices: np.ndarray, triangles: np.ndarray):
        self.vertices = np.ascontiguousarray(vertices, dtype=np.float64)
        self.triangles = np.ascontiguousarray(triangles, dtype=np.int64)
        if not len(self.triangles):
            raise ValueError("a closest-point search needs at least one triangle")
        corners = self.vertices[self.triangles]
        self.tree = _build(corners.min(axis=1), corners.max(axis=1), corners.mean(axis=1),
                           LEAF_SIZE)

    def query(self, points: np.ndarray) -> Closest:
        """The closest point of the surface to each point (exact, see the module docstring)."""
        p = np.ascontiguousarray(np.asarray(points, dtype=np.float64).reshape(-1, 3))
        n = len(p)
        best = Closest(np.zeros((n, 3)), np.zeros(n, dtype=np.int64), np.zeros((n, 3)),
                       np.zeros(n))
        _query(p, self.vertices, self.triangles, *self.tree, best.distance, best.points,
               best.barycentric, best.triangles)
        return best
