"""The run's time grid: t_end in n = round(t_end / Δt) equal steps (at least one), so that the
last step ends exactly at t_end; the step actually taken is t_end / n (summary ``dt_s``,
beside the ``requested_dt_s``)."""

from __future__ import annotations

import numpy as np


def time_grid(t_end: float, dt: float) -> np.ndarray:
    """The n + 1 times 0, t_end/n, ..., t_end."""
    n = max(1, round(t_end / dt))
    return np.linspace(0.0, t_end, n + 1)
