"""A structured hexahedral O-grid of a body of revolution, conforming to the fiber template.

The typical muscle is the image of its template cuboid (u, v, w) ∈ [0, 1]³ under the morph
x = x_a + u (x_b − x_a), (y, z) = m r(x) D(v, w) (muscle_fenics/model/architecture.py; D is Nowell's
square-to-disk map, m the margin), plus the tendons and the outer shell between m r(x) and
r(x). The O-grid meshes exactly that:

- cross-section: an n × n grid of the unit square mapped by m D (the template's (v, w)), and
  around it a shell of n_s layers between the radii m and 1 along the square's boundary
  (D maps the square's boundary onto the unit circle, so the shell is a proper annulus);
- along x: node planes at the given stations, each cross-section scaled by r(x);
- every geometry node (the 27 of a quadratic hex) placed on the body by that map: the hexes
  are curved and meet the surface, the sheets and the fiber region's boundary to O(h³).

Every template coordinate surface w = k/n, v = k/n and every station u = const is a mesh
surface: the aponeuroses (w = 0, ½, 1 over u ranges that are stations), the boundary of the
fiber region (the inner square's boundary, radius m r) and the tendon–belly junctions (x_a,
x_b are stations) are unions of mesh faces, so the reference conforms to them. The four cells
at the inner square's corners have a straight angle at the corner node (both square sides map
onto the circle there): their Jacobian vanishes at that vertex only, not at any quadrature
point. Hexes are Q1 (straight-edged): the surface is met to O(h²) (chordal).
"""

from __future__ import annotations

import numpy as np


def square_to_disk(v, w):
    a, b = 2 * np.asarray(v) - 1, 2 * np.asarray(w) - 1
    return np.stack([a * np.sqrt(1 - b * b / 2), b * np.sqrt(1 - a * a / 2)], axis=-1)


def ogrid(stations: np.ndarray, radius, n: int, n_shell: int, margin: float,
          reference_nodes: np.ndarray):
    """The O-grid with the given geometry nodes per hex: points (N, 3) and cells (M, k) for
    ``reference_nodes`` (k, 3) in the cell's reference coordinates (basix/DOLFINx order;
    ξ1, ξ2 across the cross-section quad, ξ3 along x), each node placed *on* the body:
    x from the stations, (y, z) = ρ r(x) D(v, w) with the node's own template (v, w) and
    radius fraction ρ (quadratic nodes make curved, surface-conforming hexes). Also per
    cell its region (0: inner, 1: shell) and station interval."""
    cells_vw, cells_rho, region = _cross_section_maps(n, n_shell, margin, reference_nodes)
    xs = np.asarray(stations, dtype=np.float64)
    xi3 = reference_nodes[:, 2]
    all_pts, interval = [], []
    for k in range(len(xs) - 1):
        x = xs[k] + xi3 * (xs[k + 1] - xs[k])  # (k nodes,)
        r = np.asarray(radius(x), dtype=np.float64)
        d = square_to_disk(cells_vw[..., 0], cells_vw[..., 1])  # (q, k, 2)
        yz = (cells_rho * r[None, :])[..., None] * d
        all_pts.append(np.concatenate([np.broadcast_to(x, yz.shape[:2])[..., None], yz], -1))
        interval.append(np.full(len(cells_vw), k))
    pts = np.concatenate(all_pts)  # (M, k, 3)
    scale = float(np.max(np.abs(pts)))
    keys = np.round(pts.reshape(-1, 3) / scale * 1e10).astype(np.int64)
    unique, first, inverse = np.unique(keys, axis=0, return_index=True, return_inverse=True)
    points = pts.reshape(-1, 3)[first]
    cells = inverse.reshape(pts.shape[:2]).astype(np.int64)
    return points, cells, np.tile(region, len(xs) - 1), np.concatenate(interval)


def _cross_section_maps(n: int, n_shell: int, margin: float, ref: np.ndarray):
    """Per cross-section quad and reference node: the template (v, w) (q, k, 2) and the
    radius fraction ρ (q, k); and the quad's region."""
    xi1, xi2 = ref[:, 0], ref[:, 1]
    vw, rho, region = [], [], []
    for i in range(n):
        for j in range(n):
            vw.append(np.stack([(i + xi1) / n, (j + xi2) / n], -1))
            rho.append(np.full(len(ref), margin))
            region.append(0)
    s = np.arange(n + 1) / n
    corners = np.concatenate([np.column_stack([s[:-1], np.zeros(n)]),
                              np.column_stack([np.ones(n), s[:-1]]),
                              np.column_stack([s[::-1][:-1], np.ones(n)]),
                              np.column_stack([np.zeros(n), s[::-1][:-1]])])
    m = len(corners)
    for k in range(n_shell):
        for l_ in range(m):
            a, b = corners[l_], corners[(l_ + 1) % m]
            vw.append((1 - xi1)[:, None] * a + xi1[:, None] * b)
            rho.append(margin + (1.0 - margin) * (k + xi2) / n_shell)
            region.append(1)
    return np.array(vw), np.array(rho), np.array(region)


def stations(x0: float, x_a: float, x_b: float, x1: float, h: float, belly_multiple: int):
    """x node planes: the tendons [x0, x_a], [x_b, x1] and the belly [x_a, x_b] in cells of
    about h, the belly's cell count a multiple of ``belly_multiple`` (so that the template's
    u = 0.4, 0.6 are stations)."""
    n_b = max(belly_multiple, belly_multiple * int(round((x_b - x_a) / h / belly_multiple)))
    parts = [np.linspace(x_a, x_b, n_b + 1)]
    if x_a > x0:
        n_t = max(1, int(round((x_a - x0) / h)))
        parts.insert(0, np.linspace(x0, x_a, n_t + 1)[:-1])
    if x1 > x_b:
        n_t = max(1, int(round((x1 - x_b) / h)))
        parts.append(np.linspace(x_b, x1, n_t + 1)[1:])
    return np.concatenate(parts), n_b
