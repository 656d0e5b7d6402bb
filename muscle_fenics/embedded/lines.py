"""Line elements embedded in the grid: the shared machinery of fibers and tendon springs.

Two-vertex elements of :class:`muscle_fenics.embedded.elements.EmbeddedElements` (points embedded
once,
segments joining them). Per residual evaluation every rank forms all point positions
x = X + J u (x_n from u_n), evaluates all segments
(:func:`muscle_fenics.embedded.segments.line_forces`:
tension T, direction ê, tangent K) and adds Jᵀ of the owned ends' forces r_q = T ê, r_p = −T ê.
The segment tangents go up collapsed (K_pp = K_qq = K, K_pq = K_qp = −K: signs s = (−1, +1)).
Evaluations are cached by ``state.version`` (:meth:`EmbeddedElements.cached`).
"""

from __future__ import annotations

import numpy as np

from muscle_fenics.core.state import StepState
from muscle_fenics.embedded.elements import EmbeddedElements
from muscle_fenics.embedded.segments import line_forces


class EmbeddedLines(EmbeddedElements):
    """Segments between embedded points, with a tension law per segment set by the owner."""

    def __init__(self, V, points: np.ndarray, segments: np.ndarray, what: str,
                 tolerance: float = 0.0, rate_dependent: bool = True):
        super().__init__(V, points, segments, what, collapse_signs=(-1.0, 1.0),
                         tolerance=tolerance, symmetric=not rate_dependent)
        self.segments = self.elements
        L0 = np.linalg.norm(self.points[self.segments[:, 1]] - self.points[self.segments[:, 0]],
                            axis=1)
        if np.any(L0 <= 0):
            raise ValueError(f"{what}: {int(np.sum(L0 <= 0))} segments have zero length")
        self.rest_length = L0

    def evaluate(self, state: StepState, tension):
        """(T, ê, K) of every segment at ``state`` (cached by ``state.version``)."""
        def compute():
            x = self.positions(state.u)
            xn = x if state.dt is None else self.previous_positions(state)
            return line_forces(x, xn, self.segments, self.rest_length, state.dt, tension)

        return self.cached(state, compute)

