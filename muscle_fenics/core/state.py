"""The state of a time step as the vector terms (embedded models, point loads) see it."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True, slots=True)
class StepState:
    """Local displacement arrays (owned + ghost, ghosts current) now and at the last accepted
    step, the step Δt (None when quasi-static: no rates), the time t of the new state, and the
    velocity v_n of the last accepted step (None: at rest / not known)."""

    u: np.ndarray
    u_n: np.ndarray
    dt: float | None
    t: float
    version: int = -1
    """Changes whenever u, u_n, dt or t change (-1: unknown): lets models reuse work."""
    v_n: np.ndarray | None = None
    iterated: bool = False
    """The step is being solved to convergence (Newton), not in one linearised iteration:
    models then use their exact laws, not a linearisation about the last step."""
