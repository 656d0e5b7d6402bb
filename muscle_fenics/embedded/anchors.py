"""Supports on material points that are not mesh nodes: embedded anchors (penalty springs).

A rasterised lattice does not conform to the surface: the tendon extremities lie wherever the
lattice cuts them, and holding the lattice's end node planes would hold empty space (or, with
a shifted lattice, nodes a fraction of a cell away from the tendon tip, leaving the tip free).
The held material is instead sampled by points p with reference positions X_p, embedded in
the grid (x_p = X_p + (J u)_p), and each is tied to its rest position by a stiff linear spring
(SOFA's RestShapeSpringsForceField on mapped points):

    Π_anchor = ½ Σ_p k_p |(J u)_p − d_p|²,   r = Jᵀ (k (J u − d)),   K = Jᵀ k J  (constant,
    symmetric),

with d_p the prescribed displacement of the point's group (zero: held in place; the
insertion moved through its tendon, :meth:`Anchors.move`), k_p = β E_t a_p / h: the area a_p
the point stands for, the held tissue's small-strain
Young's modulus E_t = 3 μ0 (quasi-incompressible), the grid spacing h and β = ``PENALTY``: the
anchors are β times stiffer than a layer of the held tissue one cell thick. Measured on the
parallel muscle (20 hexes): the tendon force changes by 0.02 % from β = 10³ to 10⁵; at
β = 10⁶ round-off in k (J u) (≈ 1e-7 N) exceeds Newton's absolute tolerance and the line search
fails. The reaction of a group, the force the support exerts on the tissue,
−Σ_p k_p (J u)_p over its points, is what the tendon-force output reads. Anchors are one more
vector term of the stepper, through :class:`muscle_fenics.embedded.elements.EmbeddedElements` (one-
vertex elements).
"""

from __future__ import annotations

import numpy as np

from muscle_fenics.core.state import StepState
from muscle_fenics.embedded.elements import EmbeddedElements, EmbeddedTerm

PENALTY = 1000.0
"""β: anchor stiffness in units of the held tissue's E·area / h."""


class Anchors(EmbeddedTerm):
    """Groups of embedded points held at their rest positions."""

    name = "supports"

    def __init__(self, V, groups: dict[str, tuple[np.ndarray, np.ndarray]],
                 tolerance: float = 0.0):
        """``groups``: name -> (points (n, 3), stiffness per point (n,), N/m); points up to
        ``tolerance`` outside the mesh are embedded in the nearest cell."""
        self.names = list(groups)
        points = np.concatenate([np.asarray(groups[g][0], dtype=np.float64) for g in groups])
        self.k = np.concatenate([np.asarray(groups[g][1], dtype=np.float64) for g in groups])
        counts = [len(groups[g][0]) for g in groups]
        self.group = np.repeat(np.arange(len(groups)), counts)
        self.elements = EmbeddedElements(V, points, np.arange(len(points))[:, None],
                                         what="support points", collapse_signs=(1.0,),
                                         symmetric=True, tolerance=tolerance)
        self._K = self.k[:, None, None] * np.eye(3)[None]
        self._rest = self.elements.points.copy()
        self.targets = self._rest.copy()

    def move(self, name: str, displacement) -> None:
        """Prescribe the displacement of group ``name`` (3,), m."""
        i = self.names.index(name)
        self.targets[self.group == i] = self._rest[self.group == i] + np.asarray(displacement)
        self.elements.invalidate()

    def vertex_tangents(self, state: StepState) -> np.ndarray:
        return self._K

    def vertex_forces(self, state: StepState) -> np.ndarray:
        """k (J u − d) per point, (n, 3) (cached by ``state.version``)."""
        e = self.elements
        return e.cached(state, lambda: self.k[:, None] * (e.positions(state.u) - self.targets))

    def reactions(self, u_local: np.ndarray) -> dict[str, np.ndarray]:
        """Per group: −Σ_p k (J u − d)_p, the force the support exerts on the tissue (N),
        identical on every rank (collective)."""
        e = self.elements
        f = -self.k[:, None] * (e.positions(u_local) - self.targets)
        return {name: f[self.group == i].sum(axis=0) for i, name in enumerate(self.names)}


def cap_points(surface, x: float, spacing: float, inward: float) -> tuple[np.ndarray, float]:
    """Points of the cross-section x + inward·ε inside the surface on a square grid of the
    given spacing (ε = 1e-6 of the surface's size: just inside a flat end cap), and the area
    each stands for."""
    lo, hi = surface.bounds
    eps = 1e-6 * float(np.max(hi - lo))
    ys = np.arange(lo[1] + 0.5 * spacing, hi[1], spacing)
    zs = np.arange(lo[2] + 0.5 * spacing, hi[2], spacing)
    Y, Z = np.meshgrid(ys, zs, indexing="ij")
    p = np.column_stack([np.full(Y.size, x + inward * eps), Y.ravel(), Z.ravel()])
    return p[surface.inside(p)], spacing * spacing
