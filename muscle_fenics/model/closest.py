"""Closest points on triangle surfaces: exact point–triangle projection with a k-d tree.

For a point p and a triangle (a, b, c) the closest point q = a + s (b − a) + t (c − a) is found
by Ericson's region test (Real-Time Collision Detection, 2005, §5.1.5): the Voronoi regions of
the three vertices, the three edges and the face, decided from the signs of dot products, all
vectorised over (point, triangle) pairs. The returned barycentric weights (1 − s − t, s, t) are
non-negative and sum to one.

A query over a whole surface takes the k triangles whose centroids are nearest to p from
scipy's cKDTree, projects p on each and keeps the closest. That is exact when the best distance
d found satisfies d + R ≤ the k-th centroid distance, with R the largest centroid-to-vertex
distance of the surface (no unvisited triangle can then come closer); the points for which it
does not hold are queried again with every triangle j whose centroid lies within d + R_j of p.
That second query runs per class of triangle sizes (radii within a factor 2 of each other, one
tree each, ball radius d + the class's largest R): a few large triangles of a scanned surface
(rectus femoris: median R 1.1 mm, largest 4.9 mm) would otherwise widen every ball. scipy is
already a dependency (Debian's), its tree is compiled, and the projection is twenty lines of
numpy: no new package (trimesh would bring its own numpy requirements).
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree


def project_on_triangles(p: np.ndarray, a: np.ndarray, b: np.ndarray, c: np.ndarray):
    """Closest points of p (n, 3) on the triangles (a, b, c) (each (n, 3)); returns
    (q (n, 3), barycentric weights (n, 3))."""
    p, a, b, c = (np.asarray(v, dtype=np.float64) for v in (p, a, b, c))
    ab, ac, ap = b - a, c - a, p - a
    d1, d2 = _dot(ab, ap), _dot(ac, ap)
    bp = p - b
    d3, d4 = _dot(ab, bp), _dot(ac, bp)
    cp = p - c
    d5, d6 = _dot(ab, cp), _dot(ac, cp)
    va = d3 * d6 - d5 * d4
    vb = d5 * d2 - d1 * d6
    vc = d1 * d4 - d3 * d2
    n = len(p)
    s = np.zeros(n)
    t = np.zeros(n)
    done = np.zeros(n, dtype=bool)

    def assign(mask, s_val, t_val):
        m = mask & ~done
        s[m] = s_val[m] if np.ndim(s_val) else s_val
        t[m] = t_val[m] if np.ndim(t_val) else t_val
        done[m] = True

    with np.errstate(divide="ignore", invalid="ignore"):
        assign((d1 <= 0) & (d2 <= 0), 0.0, 0.0)                                  # vertex a
        assign((d3 >= 0) & (d4 <= d3), 1.0, 0.0)                                 # vertex b
        assign((d6 >= 0) & (d5 <= d6), 0.0, 1.0)                                 # vertex c
        assign((vc <= 0) & (d1 >= 0) & (d3 <= 0), d1 / (d1 - d3), 0.0)           # edge ab
        assign((vb <= 0) & (d2 >= 0) & (d6 <= 0), 0.0, d2 / (d2 - d6))           # edge ac
        w = (d4 - d3) / ((d4 - d3) + (d5 - d6))
        assign((va <= 0) & ((d4 - d3) >= 0) & ((d5 - d6) >= 0), 1.0 - w, w)     # edge bc
        denom = 1.0 / (va + vb + vc)
        assign(np.ones(n, dtype=bool), vb * denom, vc * denom)                   # face
    bary = np.column_stack([1.0 - s - t, s, t])
    q = a + s[:, None] * ab + t[:, None] * ac
    return q, bary


def _dot(u, v):
    return np.einsum("ij,ij->i", u, v)


@dataclass(frozen=True)
class Closest:
    """Result of a query: closest points, their triangles, barycentric weights, distances."""

    points: np.ndarray
    triangles: np.ndarray
    barycentric: np.ndarray
    distance: np.ndarray


class TriangleSearch:
    """Closest points on a fixed triangle surface (vertices (n, 3), triangles (m, 3))."""

    def __init__(self, vertices: np.ndarray, triangles: np.ndarray, k: int = 8):
        self.vertices = np.asarray(vertices, dtype=np.float64)
        self.triangles = np.asarray(triangles, dtype=np.int64)
        corners = self.vertices[self.triangles]
        self.centroids = corners.mean(axis=1)
        self.radii = np.max(np.linalg.norm(corners - self.centroids[:, None], axis=2), axis=1)
        self.radius = float(self.radii.max())
        self.tree = cKDTree(self.centroids)
        self.k = min(k, len(self.triangles))
        # size classes for the exact second query: radii in (R_max / 2^(l+1), R_max / 2^l]
        level = np.floor(np.log2(self.radius / np.maximum(self.radii, 1e-300 * self.radius)))
        level = np.minimum(level, 30).astype(np.int64)
        self.classes = []
        for lv in np.unique(level):
            members = np.flatnonzero(level == lv)
            self.classes.append((members, float(self.radii[members].max()),
                                 cKDTree(self.centroids[members])))

    def query(self, points: np.ndarray) -> Closest:
        """The closest point of the surface to each point (exact, see the module docstring)."""
        p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        dist_c, cand = self.tree.query(p, k=self.k)
        dist_c, cand = dist_c.reshape(len(p), -1), cand.reshape(len(p), -1)
        best = self._best(p, cand)
        unsure = np.flatnonzero(best.distance + self.radius > dist_c[:, -1])
        if self.k == len(self.triangles) or not len(unsure):
            return best
        # every triangle j that may hold a closer point: centroid within d + R_j of p
        # (R_j its own centroid-to-vertex radius), found class by class
        owners, tris = [], []
        for members, r_class, tree in self.classes:
            balls = tree.query_ball_point(p[unsure], best.distance[unsure] + r_class,
                                          return_sorted=False)
            counts = np.fromiter(map(len, balls), dtype=np.int64, count=len(balls))
            total = int(counts.sum())
            if not total:
                continue
            owners.append(np.repeat(unsure, counts))
            tris.append(members[np.fromiter(itertools.chain.from_iterable(balls),
                                            dtype=np.int64, count=total)])
        if not owners:
            return best
        owner, tri = np.concatenate(owners), np.concatenate(tris)
        gap = np.linalg.norm(p[owner] - self.centroids[tri], axis=1) - self.radii[tri]
        keep = gap < best.distance[owner]
        owner, tri = owner[keep], tri[keep]
        if not len(owner):
            return best
        v, t = self.vertices, self.triangles[tri]
        q, bary = project_on_triangles(p[owner], v[t[:, 0]], v[t[:, 1]], v[t[:, 2]])
        d = np.linalg.norm(q - p[owner], axis=1)
        order = np.lexsort((d, owner))
        first = order[np.concatenate([[True], owner[order][1:] != owner[order][:-1]])]
        i = owner[first]
        better = d[first] < best.distance[i]
        i, first = i[better], first[better]
        best.points[i], best.triangles[i] = q[first], tri[first]
        best.barycentric[i], best.distance[i] = bary[first], d[first]
        return best

    def _best(self, p: np.ndarray, cand: np.ndarray) -> Closest:
        n, k = cand.shape
        tri = self.triangles[cand.ravel()]
        v = self.vertices
        q, bary = project_on_triangles(np.repeat(p, k, axis=0), v[tri[:, 0]], v[tri[:, 1]],
                                       v[tri[:, 2]])
        d = np.linalg.norm(q - np.repeat(p, k, axis=0), axis=1).reshape(n, k)
        j = np.argmin(d, axis=1)
        flat = np.arange(n) * k + j
        return Closest(q[flat].copy(), cand[np.arange(n), j].copy(), bary[flat].copy(),
                       d[np.arange(n), j].copy())
