"""Quasi-static continuation: the equilibrium of one step's loads from the last one.

From the loads L0 of the last equilibrium to those of the new step L1, the loads
L0 + λ (L1 − L0) are followed in sub-steps Δλ, doubled after an easy solve (≤
``EASY_ITERATIONS`` Newton iterations) and halved on failure, down to ``MIN_FRACTION``. The
predictor du/dλ is the last step's change scaled to this step's load change (the secant of the
load path), then each sub-step's own secant. A sub-step is not a time step: one report per
step, with its sub-steps; the next step starts from the last Δλ.
"""

from __future__ import annotations

import typing

import numpy as np

from muscle_fenics.stepping.report import Attempt, StepFailure, StepReport

EASY_ITERATIONS = 5
"""A continuation sub-step converged in at most this many Newton iterations doubles Δλ."""

MIN_FRACTION = 2.0 ** -16
"""The smallest continuation sub-step Δλ (of one quasi-static step's load change)."""


class SubStepper(typing.Protocol):
    """What the continuation drives: one solve of a sub-step and its acceptance."""

    physics: typing.Any
    u_n: typing.Any
    v_n: typing.Any
    accepted_internal_force: np.ndarray | None
    accepted_evaluations: dict[str, np.ndarray]

    def attempt(self, t: float, h: float, snes=None, loads=None) -> Attempt: ...

    def accept(self, h: float) -> None: ...


class Continuation:
    """The continuation's memory across steps: the loads of the last equilibrium, the last
    sub-step fraction and the last step's (du, dL)."""

    def __init__(self, rest_loads: np.ndarray | None):
        self.loads = None if rest_loads is None else np.asarray(rest_loads, dtype=np.float64)
        self.fraction = 1.0
        self.last_step: tuple[np.ndarray, np.ndarray] | None = None

    def arrays(self) -> dict[str, np.ndarray]:
        """The memory as checkpoint arrays."""
        empty = np.zeros(0)
        last = self.last_step
        return {
            "equilibrium_loads": empty if self.loads is None else np.asarray(self.loads),
            "fraction": np.array([self.fraction]),
            "last_du": empty if last is None else last[0],
            "last_dL": empty if last is None else np.asarray(last[1]),
        }

    def restore(self, arrays: dict[str, np.ndarray]) -> None:
        loads = arrays["equilibrium_loads"]
        self.loads = loads.copy() if loads.size else None
        self.fraction = float(arrays["fraction"][0])
        du = arrays["last_du"]
        self.last_step = (du.copy(), arrays["last_dL"].copy()) if du.size else None

    def step(self, stepper: SubStepper, t0: float, t1: float) -> StepReport:
        """The equilibrium of the loads at t1 from the last one (see the module docstring)."""
        physics = stepper.physics
        u, v_n = physics.u, stepper.v_n
        L0, L1 = self.loads, np.asarray(physics.loads_at(t1), dtype=float)
        dL = L1 - L0
        lam, h = 0.0, 1.0 if np.allclose(dL, 0.0, rtol=0, atol=1e-15) else self.fraction
        v_n.x.array[:] = 0.0
        prev = self.last_step
        if prev is not None and float(np.dot(prev[1], dL)) > 0:
            v_n.x.array[:] = prev[0] * (float(np.dot(prev[1], dL))
                                        / float(np.dot(prev[1], prev[1])))
        u_start = u.x.array.copy()
        its_total = lin_total = failures = substeps = 0
        while lam < 1.0 - 1e-12:
            h = min(h, 1.0 - lam)
            result = stepper.attempt(t1, h, loads=L0 + (lam + h) * (L1 - L0))
            its_total += result.newton
            lin_total += result.linear
            if not result.ok:
                failures += 1
                u.x.array[:] = stepper.u_n.x.array
                if h * 0.5 < MIN_FRACTION:
                    physics.apply_loads(L0 + lam * (L1 - L0))
                    raise StepFailure(
                        f"quasi-static continuation to t = {t1:.6g} s stopped at λ = "
                        f"{lam:.4g} of the load step after {failures} sub-step cut-backs "
                        f"(last Δλ = {h:.3g}): {result.why}")
                h *= 0.5
                continue
            stepper.accept(h)  # v_n: du/dλ, the next sub-step's predictor u + Δλ du/dλ
            lam += h
            substeps += 1
            if result.newton <= EASY_ITERATIONS:
                h = min(2.0 * h, 1.0)
        self.fraction = h
        self.loads = L1
        self.last_step = (u.x.array - u_start, dL)
        return StepReport(t1, t1 - t0, its_total, lin_total, failures,
                          stepper.accepted_internal_force, u.x.array.copy(), substeps,
                          stepper.accepted_evaluations)
