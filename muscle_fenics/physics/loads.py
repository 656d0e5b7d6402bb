"""The one owner of a run's time-dependent data: the activation and the boundary's load scale.

The activation a(t) comes from the scene's source (muscle_fenics/signals/activation.py, a pure
function of time) unless a live feed has set the value of the coming step
(:meth:`Loads.set_live`, ``run --stream`` / ``--realtime``). At every step, and at every
continuation sub-step of a quasi-static run, the stepper applies the load vector

    L(t) = (a(t), s(t))     s: the boundary's scale of its stretch and loads (ramped),

and this object holds its current value for the models: :attr:`Loads.a` as a UFL constant
(the reference's continuum fiber stress reads it) and :meth:`Loads.activation` for the
embedded fibers. Nothing else holds the activation.
"""

from __future__ import annotations

import dolfinx
import numpy as np

from muscle_fenics.signals.activation import Activation


class Loads:
    """a(t) with its live override and the load scale of ``boundary`` (which has
    ``scale_at(t)`` and ``set_scale(s)``), applied as the load vector (a, s)."""

    REST = (0.0, 0.0)
    """The load vector of the rest state u = 0."""

    def __init__(self, source: Activation, boundary, mesh):
        self.source = source
        self.boundary = boundary
        self.a = dolfinx.fem.Constant(mesh, 0.0)
        """The activation of the state being solved for (UFL)."""
        self._live: float | None = None

    def set_live(self, a: float) -> None:
        """The activation of the coming steps, whatever their time (a live feed)."""
        self._live = float(a)

    def activation_at(self, t: float) -> float:
        """a(t): the live value if a feed set one, else the source's."""
        return self._live if self._live is not None else float(self.source(t))

    def activation(self, t: float | None = None) -> float:
        """The activation of the state being solved for (the last applied load vector; ``t``
        is not used: the stepper applied the loads of the step's time)."""
        return float(self.a.value)

    def at(self, t: float) -> np.ndarray:
        """The load vector (a, s) at t."""
        return np.array([self.activation_at(t), self.boundary.scale_at(t)])

    def apply(self, loads) -> None:
        """Make ``loads`` (a, s) current."""
        self.a.value = float(loads[0])
        self.boundary.set_scale(float(loads[1]))

    def update(self, t: float) -> None:
        """The loads of time t made current."""
        self.apply(self.at(t))
