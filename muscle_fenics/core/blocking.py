"""Waits that a signal ends: the stream's line read, the pacing sleep.

The run loop notes SIGINT and SIGTERM and ends at the next step boundary
(muscle_fenics/run/driver.py); a wait inside a step (a ``--stream`` whose source stalls, a long
sleep) would never reach one: Python resumes an interrupted read or sleep after the handler
(PEP 475). Inside :func:`interruptible` the handler raises :class:`Interrupted` instead, which
ends the wait (and a signal already noted raises on entry).
"""

from __future__ import annotations

import contextlib
import signal

_state = {"waiting": False, "pending": 0}


class Interrupted(Exception):
    """A signal ended an interruptible wait; ``signum`` is the signal."""

    def __init__(self, signum: int):
        self.signum = signum
        super().__init__(signal.Signals(signum).name)


@contextlib.contextmanager
def interruptible():
    """A block in which a noted signal raises :class:`Interrupted`."""
    if _state["pending"]:
        raise Interrupted(_state["pending"])
    previous = _state["waiting"]
    _state["waiting"] = True
    try:
        yield
    finally:
        _state["waiting"] = previous


def note(signum: int) -> None:
    """A signal handler's part: remember it, and end a wait in progress."""
    _state["pending"] = signum
    if _state["waiting"]:
        raise Interrupted(signum)


def clear() -> None:
    """Forget a noted signal (the run that handled it is over)."""
    _state["pending"] = 0
