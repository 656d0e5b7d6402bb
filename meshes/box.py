"""Axis-aligned box surfaces (verification geometry): 8 vertices, 12 outward triangles."""

from __future__ import annotations

import numpy as np


def box_surface(size, origin=(0.0, 0.0, 0.0)) -> tuple[np.ndarray, np.ndarray]:
    """Vertices and outward triangles of the box [origin, origin + size]."""
    lx, ly, lz = size
    o = np.asarray(origin, dtype=np.float64)
    vertices = o + np.array(
        [[i * lx, j * ly, k * lz] for k in (0, 1) for j in (0, 1) for i in (0, 1)]
    )
    quads = [  # each face seen from outside, counter-clockwise
        (0, 2, 3, 1),  # z = 0
        (4, 5, 7, 6),  # z = lz
        (0, 1, 5, 4),  # y = 0
        (2, 6, 7, 3),  # y = ly
        (0, 4, 6, 2),  # x = 0
        (1, 3, 7, 5),  # x = lx
    ]
    triangles = []
    for a, b, c, d in quads:
        triangles += [(a, b, c), (a, c, d)]
    return vertices, np.array(triangles, dtype=np.int64)
