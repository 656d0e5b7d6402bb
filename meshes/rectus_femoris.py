"""A rectus-femoris-like target surface, generated procedurally (not a segmentation).

No installable package ships a segmented muscle surface with a usable licence (the public
datasets of segmented thigh muscles are behind registration forms or non-redistributable
licences), so the shipped target ``meshes/rectus_femoris.stl`` is made here, in numpy, with
the features that make a registration non-trivial: longer than the typical muscle (14 cm
against 10), its belly's largest section off-centre (at 45 % of the length), flattened
(semi-axes 2.4 × 1.6 cm) and egg-shaped (ε = 0.15), tendons of unequal radii (7 and 5.5 mm),
the whole body curved along its length (sag 8 mm), placed along a tilted axis away from the
origin, as a segmentation in scanner coordinates would be.

Centreline c(s) = (s L, 4 δ s (1 − s), 0) for s ∈ [0, 1]; at s the cross-section is
y = c_y + a(s) cos θ (1 + ε sin θ), z = b(s) sin θ, with a(s), b(s) equal to the tendon
radius r_t(s) (linear from the proximal to the distal value) in the tendons and
r_t + (r_b − r_t) sin²(π σ^γ) in the belly (σ the belly coordinate, γ = ln ½ / ln 0.45: the
largest section at σ = 0.45). Closed by flat discs, watertight, outward oriented.
"""

from __future__ import annotations

import numpy as np

LENGTH = 0.14
TENDON_LENGTH = 0.02
BELLY_AXES = (0.024, 0.016)
TENDON_RADII = (0.007, 0.0055)
ECCENTRICITY = 0.15
SAG = 0.008
PEAK_AT = 0.45
PLACEMENT_ANGLES = (0.35, -0.2, 1.3)
"""Rotations about x, y, z (rad) of the placement."""
PLACEMENT_ORIGIN = (0.05, 0.12, 0.30)


def _profile(s: np.ndarray, belly: float) -> np.ndarray:
    lt = TENDON_LENGTH / LENGTH
    r_t = TENDON_RADII[0] + (TENDON_RADII[1] - TENDON_RADII[0]) * s
    sigma = np.clip((s - lt) / (1.0 - 2.0 * lt), 0.0, 1.0)
    gamma = np.log(0.5) / np.log(PEAK_AT)
    return r_t + (belly - r_t) * np.sin(np.pi * sigma ** gamma) ** 2


def rectus_femoris(n_axial: int = 96, n_around: int = 64, placed: bool = True):
    """Vertices (n, 3) in m and outward triangles (m, 3) of the target surface; ``placed``:
    rotated and moved to its scanner-like placement (else along x from the origin)."""
    lt = TENDON_LENGTH / LENGTH
    s = np.unique(np.concatenate([np.linspace(0.0, 1.0, n_axial), [lt, 1.0 - lt]]))
    a, b = _profile(s, BELLY_AXES[0]), _profile(s, BELLY_AXES[1])
    theta = 2.0 * np.pi * np.arange(n_around) / n_around
    cy = 4.0 * SAG * s * (1.0 - s)
    x = np.repeat(s * LENGTH, n_around)
    y = (cy[:, None] + np.outer(a, np.cos(theta)) * (1.0 + ECCENTRICITY * np.sin(theta))).ravel()
    z = np.outer(b, np.sin(theta)).ravel()
    ring = np.column_stack([x, y, z])
    from muscle_fenics.meshes.cylinder import closed_tube

    centres = np.array([[0.0, cy[0], 0.0], [LENGTH, cy[-1], 0.0]])
    vertices, triangles = closed_tube(ring, len(s), n_around, centres)
    if placed:
        from muscle_fenics.apps.registration import rotation_matrix

        vertices = vertices @ rotation_matrix(PLACEMENT_ANGLES).T + np.asarray(PLACEMENT_ORIGIN)
    return vertices, triangles


if __name__ == "__main__":  # regenerate the shipped file
    from pathlib import Path

    import meshio

    v, t = rectus_femoris()
    out = Path(__file__).resolve().parent / "rectus_femoris.stl"
    meshio.write(out, meshio.Mesh(v, [("triangle", t)]), binary=True)
    print(out, len(v), "vertices", len(t), "triangles")
