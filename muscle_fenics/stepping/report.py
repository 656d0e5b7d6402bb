"""What a step attempt and an accepted step report, and the failure of a step."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


class StepFailure(RuntimeError):
    """A step that did not converge even after the allowed dt cut-backs."""


@dataclass(frozen=True, slots=True)
class Attempt:
    """The outcome of one solve of a step: accepted or not (and why), Newton and linear
    iterations."""

    ok: bool
    why: str
    newton: int
    linear: int


@dataclass(frozen=True, slots=True, eq=False)
class StepReport:
    t: float
    dt: float
    newton_iterations: int
    ksp_iterations: int
    cutbacks: int
    internal_force: np.ndarray
    """f_int of the accepted state (local array), for reactions."""
    u: np.ndarray
    """The accepted displacement (local array, ghosts current), for reactions."""
    substeps: int = 1
    """Continuation sub-steps of a quasi-static step (1 for the dynamic schemes)."""
    evaluations: dict[str, np.ndarray] = field(default_factory=dict)
    """What the vector terms report of the accepted state, per element (e.g.
    ``fiber_tension_N``, ``membrane_energy_J``; :meth:`EmbeddedTerm.evaluations`)."""
