"""The run loop: a stepper advanced over a time grid, observers told what happened.

For each grid step k (times[k] → times[k+1]) from ``start``:

1. a SIGINT / SIGTERM caught on any rank (agreed by one allreduce) ends the run here:
   every observer's ``interrupted(k)``, status ``interrupted``;
2. every observer's ``before(t1)`` (pacing to the wall clock, a live feed's activation);
3. ``stepper.advance(times[k], t1)`` (its accepted sub-steps: StepReports);
4. every observer's ``after(k, t1, reports)`` (pacing, forces, series, progress, checkpoints).

A :class:`~muscle_fenics.stepping.report.StepFailure` ends the run with status ``failed``
and its message; so does any other exception (the run must end with a summary whatever went
wrong; the exception is kept in the outcome for a caller that re-raises it after writing
the summary). Observers are closed in every case, so that what they wrote stays complete.
"""

from __future__ import annotations

import signal
import threading
import typing
from dataclasses import dataclass

import numpy as np
from mpi4py import MPI

from muscle_fenics.core import blocking
from muscle_fenics.core.files import OutputError
from muscle_fenics.stepping.report import StepFailure, StepReport


class Observer:
    """What a run tells the things that watch it; every hook does nothing by default."""

    def start(self) -> None:
        """Before the first step of a run that is not resumed (the initial state)."""

    def before(self, t1: float) -> None:
        """Before the step to t1."""

    def after(self, k: int, t1: float, reports: list[StepReport]) -> None:
        """After grid step k, which ended at t1 with the accepted sub-steps ``reports``."""

    def interrupted(self, k: int) -> None:
        """The run stops by a signal before grid step k."""

    def close(self) -> None:
        """The run ended (whatever way)."""


class Stepping(typing.Protocol):
    def advance(self, t0: float, t1: float) -> list[StepReport]: ...


@dataclass(frozen=True, slots=True)
class Outcome:
    """How a drive ended: ``status`` ok / interrupted / failed, the failure's message, the
    grid steps done (``k``) and the signal's name when interrupted."""

    status: str
    message: str
    k: int
    signal: str = ""
    error: BaseException | None = None
    """The exception behind a failure other than a StepFailure."""


class InputFailure(RuntimeError):
    """An input the run reads as it goes (a live feed) failed; the message says how."""


class Interrupts:
    """SIGINT and SIGTERM noted, not raised: the run ends at the next step boundary with every
    output closed (agreed over ranks: one allreduce per step), and the previous handlers come
    back after the run."""

    SIGNALS = ("SIGINT", "SIGTERM")

    def __init__(self):
        self.caught = 0
        self._previous = {}
        if threading.current_thread() is not threading.main_thread():
            return
        for name in self.SIGNALS:
            sig = getattr(signal, name)
            self._previous[sig] = signal.signal(sig, self._note)

    def _note(self, signum, frame):
        self.caught = signum
        blocking.note(signum)  # ends a stream read or pacing sleep in progress

    def agreed(self, comm) -> str:
        """The signal's name if any rank caught one, else ''."""
        caught = comm.allreduce(int(self.caught), op=MPI.MAX)
        return signal.Signals(caught).name if caught else ""

    def restore(self) -> None:
        for sig, handler in self._previous.items():
            signal.signal(sig, handler)
        self._previous = {}
        blocking.clear()


def drive(stepper: Stepping, times: np.ndarray, start: int, observers: list[Observer],
          interrupts: Interrupts | None, comm, resumed: bool = False) -> Outcome:
    """Advance over ``times`` from grid step ``start`` (see the module docstring);
    ``interrupts`` None: signals are not looked at. Every observer is closed, whatever
    happened; a close that fails (an output that cannot be written) fails the run."""
    outcome = _advance(stepper, times, start, observers, interrupts, comm, resumed)
    for o in observers:
        try:
            o.close()
        except OutputError as exc:
            if outcome.status != "failed":
                outcome = Outcome("failed", str(exc), outcome.k, error=exc)
    return outcome


def _advance(stepper, times, start, observers, interrupts, comm, resumed) -> Outcome:
    k = start
    n = len(times) - 1
    try:
        if not resumed:
            for o in observers:
                o.start()
        for k in range(start, n):
            caught = interrupts.agreed(comm) if interrupts is not None else ""
            if caught:
                for o in observers:
                    o.interrupted(k)
                return Outcome("interrupted", "", k, caught)
            t1 = float(times[k + 1])
            for o in observers:
                o.before(t1)
            reports = stepper.advance(float(times[k]), t1)
            for o in observers:
                o.after(k, t1, reports)
        return Outcome("ok", "", n)
    except blocking.Interrupted as exc:  # a wait inside the step, ended by the signal
        for o in observers:
            o.interrupted(k)
        return Outcome("interrupted", "", k, signal.Signals(exc.signum).name)
    except (StepFailure, InputFailure, OutputError) as exc:
        return Outcome("failed", str(exc), k)
    except Exception as exc:  # the run must end with a summary whatever went wrong
        return Outcome("failed", f"{type(exc).__name__}: {exc}", k, error=exc)
