"""Data attraction: springs pulling an embedded surface onto a target surface (registration).

The generic muscle's surface triangles have their vertices embedded in the grid
(x_a = X_a + (J u)_a, as the aponeurosis). Two families of springs (paper §3.3) pull it onto
the target surface:

- forward: each generic vertex a to its closest point y_a on the target's triangles,
  weight w_a = κ A_a (A_a: a third of the area of the triangles around a);
- backward (``symmetric``): each target vertex t_j to its closest point on the deformed
  generic surface, the point Σ_b β_jb x_b of triangle T_j with barycentric weights β_j,
  weight w_j = κ A_j (the target vertex's area); it fills concave regions and thin ends the
  forward springs never reach.

With the closest points frozen (they are recomputed between solves: an ICP iteration),
the attraction energy is quadratic,

    Π = ½ Σ_a w_a |x_a − y_a|² + ½ Σ_j w_j |Σ_b β_jb x_b − t_j|²,

and is gathered per generic triangle T as ½ xᵀ (W_T ⊗ I) x − g_Tᵀ x with the 3×3 weights
W_T[a, b] = Σ_{j→T} w_j β_ja β_jb (+ w_a on the diagonal slot of a vertex owned by T) and
g_T,a = Σ_{j→T} w_j β_ja t_j (+ w_a y_a): residual r_T,a = Σ_b W_T[a, b] x_b − g_T,a, tangent
∂r_a/∂x_b = W_T[a, b] I (symmetric, constant between updates). The node pairs are those of the
generic triangles, fixed, so the sparsity pattern does not change when the closest points do.
"""

from __future__ import annotations

import numpy as np

from muscle_fenics.core.state import StepState
from muscle_fenics.embedded.elements import EmbeddedElements, EmbeddedTerm
from muscle_fenics.model.surface import vertex_areas


class Attraction(EmbeddedTerm):
    """The attraction springs of one generic surface, as a vector term of the stepper."""

    name = "attraction"

    def __init__(self, V, vertices: np.ndarray, triangles: np.ndarray, tolerance: float = 0.0):
        self.vertices = np.asarray(vertices, dtype=np.float64)
        self.triangles = np.asarray(triangles, dtype=np.int64)
        self.areas = vertex_areas(self.vertices, self.triangles)
        self.elements = EmbeddedElements(V, self.vertices, self.triangles, what="surface points",
                                         tolerance=tolerance, symmetric=True)
        # the triangle and slot that carries each vertex's forward spring
        first = np.full(len(self.vertices), -1, dtype=np.int64)
        flat = self.triangles.ravel()
        order = np.arange(len(flat))[::-1]
        first[flat[order]] = order
        self.owner_triangle, self.owner_slot = first // 3, first % 3
        n = len(self.triangles)
        self.W = np.zeros((n, 3, 3))
        self.g = np.zeros((n, 3, 3))
        self._K = np.zeros((n, 3, 3, 3, 3))

    def positions(self, u_local: np.ndarray) -> np.ndarray:
        """Deformed generic vertices x = X + J u, (n, 3), on every rank (collective)."""
        return self.elements.positions(u_local)

    def set_targets(self, kappa: float, forward: np.ndarray | None,
                    backward: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray] | None):
        """Freeze the closest points: ``forward`` (n_vertices, 3) the target points of the
        generic vertices; ``backward`` (target points t (m, 3), their areas (m,), generic
        triangles (m,), barycentric weights (m, 3)); κ the spring stiffness per unit area
        (N/m³)."""
        W = np.zeros_like(self.W)
        g = np.zeros_like(self.g)
        if forward is not None:
            w = kappa * self.areas
            T, s = self.owner_triangle, self.owner_slot
            np.add.at(W, (T, s, s), w)
            np.add.at(g, (T, s), w[:, None] * forward)
        if backward is not None:
            t, area, tri, beta = backward
            w = kappa * np.asarray(area)
            np.add.at(W, tri, w[:, None, None] * beta[:, :, None] * beta[:, None, :])
            np.add.at(g, tri, w[:, None, None] * beta[:, :, None] * t[:, None, :])
        self.W, self.g = W, g
        self._K = np.einsum("eab,ij->eabij", W, np.eye(3))
        self.elements._cache = None

    def vertex_tangents(self, state: StepState) -> np.ndarray:
        return self._K

    def vertex_forces(self, state: StepState) -> np.ndarray:
        e = self.elements

        def compute():
            x = e.positions(state.u)[self.triangles]
            return np.einsum("eab,ebi->eai", self.W, x) - self.g

        return e.cached(state, compute)

