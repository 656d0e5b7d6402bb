"""The aponeurosis model: a triangle sheet embedded in the grid with a membrane law.

The sheet's vertices are embedded points
(:class:`muscle_fenics.embedded.elements.EmbeddedElements`);
each evaluation forms their positions x = X + J u, the triangles' energies, vertex forces and
exact tangents (muscle_fenics/laws/membrane.py), and adds Jᵀ r and Jᵀ K J (symmetric: only the
upper node-pair blocks are summed). A stepper vector term.
"""

from __future__ import annotations

import numpy as np

from muscle_fenics.core.state import StepState
from muscle_fenics.embedded.elements import EmbeddedElements, EmbeddedTerm
from muscle_fenics.embedded.embedding import EmbeddingError
from muscle_fenics.laws.membrane import (
    MembraneLaw,
    TriangleMesh,
    membrane_forces,
    reference_geometry,
)


class SheetEmbeddingError(ValueError):
    """Aponeurosis vertices that cannot be embedded in the grid."""


class Membrane(EmbeddedTerm):
    """The membrane model: a :class:`TriangleMesh` embedded in V with a :class:`MembraneLaw`
    (a vector term of the stepper with an exact tangent)."""

    name = "membrane"

    def __init__(self, V, sheet: TriangleMesh, law: MembraneLaw, tolerance: float = 0.0):
        self.sheet = sheet
        self.law = law
        self.G, self.A0, self.axis = reference_geometry(sheet.points, sheet.triangles)
        try:
            self.elements = EmbeddedElements(V, sheet.points, sheet.triangles,
                                             what="membrane points", tolerance=tolerance,
                                             symmetric=True)
        except EmbeddingError as exc:
            raise SheetEmbeddingError(str(exc)) from None

    def evaluate(self, state: StepState):
        """(W, r, K) at ``state`` (cached by ``state.version``)."""
        return self.elements.cached(state, lambda: membrane_forces(
            self.elements.positions(state.u), self.sheet.triangles, self.G, self.A0, self.law,
            axis2=self.axis))

    def vertex_forces(self, state: StepState) -> np.ndarray:
        return self.evaluate(state)[1]

    def vertex_tangents(self, state: StepState) -> np.ndarray:
        return self.evaluate(state)[2]

    def evaluations(self, state: StepState) -> dict[str, np.ndarray]:
        """``membrane_energy_J``: the strain energy per triangle."""
        return {"membrane_energy_J": self.evaluate(state)[0]}
