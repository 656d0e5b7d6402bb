"""Real-time runs: activation from EMG consumed sample by sample, steps paced to the clock.

A *feed* is a callable t -> a(t) that consumes the EMG samples up to time t through the causal
chain (:class:`muscle_fenics.signals.emg.StreamingChain`) and returns the activation there:

- :func:`replay_feed`: a recorded EMG (the scene's ``[activation.emg]`` record) replayed;
- :class:`StreamFeed`: samples as lines ``time_s,value`` on a text stream (standard input: a
  live amplifier's bridge or a replay tool); it blocks until a sample at or after t arrives
  (a signal ends the wait), measures the rate over the first samples and checks every later
  interval against it, and after the end of the stream holds the last activation (with a
  warning).

:class:`Pacer` keeps the simulated time equal to the wall time since the start: before the
step to t it waits until the wall clock reaches t (the input up to t exists only then), and
after the step it records the lag, wall − t, the age of the result when it is ready.
"""

from __future__ import annotations

import time

import numpy as np

from muscle_fenics.core.blocking import Interrupted, interruptible
from muscle_fenics.signals.emg import (
    UNIFORM_SAMPLING,
    EmgError,
    EmgProcessing,
    StreamingChain,
    uniform_period,
)


class StreamError(ValueError):
    """A stream line that is not ``time_s,value`` with increasing times."""


def replay_feed(times: np.ndarray, samples: np.ndarray, mvc: float, p: EmgProcessing):
    """t -> a(t) from a recorded EMG fed to the causal chain as the clock passes."""
    fs = 1.0 / float(np.median(np.diff(times)))
    chain = StreamingChain(fs, mvc, p)
    state = {"next": 0}

    def feed(t: float) -> float:
        k = state["next"]
        j = int(np.searchsorted(times, t, side="right"))
        if j > k:
            chain.push(samples[k:j])
            state["next"] = j
        return chain.a

    return feed


WINDOW = 16
"""Samples over which a stream's sampling rate is measured before its chain starts."""


class StreamFeed:
    """t -> a(t) from ``time_s,value`` lines (an iterator of str): the sampling rate measured
    over the first :data:`WINDOW` samples, which must be uniform, and every later interval
    checked against it (the filters need a fixed rate); the wait for a line ends at a signal
    (muscle_fenics/core/blocking.py). A stream that ends before its rate is known fails;
    one that ends before the run holds its last activation, said in :attr:`warnings`."""

    def __init__(self, lines, mvc: float, p: EmgProcessing):
        self.lines, self.mvc, self.p = lines, mvc, p
        self.chain = None
        self.window: list[tuple[float, float]] = []
        self.last_t = None
        self.period = None
        self.line = 0
        self.ended = False
        self.warnings: list[str] = []

    def _parse(self, text: str):
        self.line += 1
        parts = text.strip().split(",")
        try:
            t, v = float(parts[0]), float(parts[1])
        except (ValueError, IndexError):
            raise StreamError(f"stream line {self.line} ({text.strip()!r}) is not "
                              "time_s,value") from None
        if not (np.isfinite(t) and np.isfinite(v)):
            raise StreamError(f"stream line {self.line}: not finite")
        if self.last_t is not None and t <= self.last_t:
            raise StreamError(f"stream line {self.line}: time {t} does not increase")
        if self.period is not None and abs(t - self.last_t - self.period) \
                > UNIFORM_SAMPLING * self.period:
            raise StreamError(f"stream line {self.line}: time {t} is {t - self.last_t:.6g} s "
                              f"after the last sample; the stream runs at "
                              f"{1 / self.period:.6g} Hz (a gap or jitter: the filters need "
                              "a fixed rate)")
        self.last_t = t
        return t, v

    def _start(self) -> None:
        t = np.array([w[0] for w in self.window])
        h = uniform_period(t)
        if h is None:
            dt = np.diff(t)
            raise StreamError(f"the stream's first {len(t)} samples are not uniformly spaced "
                              f"(intervals {dt.min():.6g} to {dt.max():.6g} s)")
        try:
            self.chain = StreamingChain(1.0 / h, self.mvc, self.p)
        except EmgError as exc:
            raise StreamError(str(exc)) from None
        self.period = h
        self.chain.push(np.array([w[1] for w in self.window]))

    def __call__(self, t: float) -> float:
        while not self.ended and (self.last_t is None or self.last_t < t):
            with interruptible():
                text = next(self.lines, None)
            if text is None:
                self.ended = True
                if self.chain is None:
                    raise StreamError(f"the stream ended after {len(self.window)} of the "
                                      f"{WINDOW} samples its rate is measured over")
                self.warnings.append(f"the EMG stream ended at t = {self.last_t:.6g} s, "
                                     f"before t = {t:.6g} s: the activation was held at "
                                     f"{self.chain.a:.4g} from there")
                break
            if not text.strip() or text.lstrip().startswith("time"):
                continue
            ts, v = self._parse(text)
            if self.chain is None:
                self.window.append((ts, v))
                if len(self.window) == WINDOW:
                    self._start()
                continue
            self.chain.push(np.array([v]))
        return 0.0 if self.chain is None else self.chain.a


class Pacer:
    """Wall-clock pacing and lag bookkeeping (see the module docstring)."""

    def __init__(self):
        self.start = time.perf_counter()
        self.worst_lag = 0.0
        self.lags: list[float] = []

    def wait_until(self, t: float) -> None:
        ahead = t - (time.perf_counter() - self.start)
        if ahead > 0:
            try:
                with interruptible():
                    time.sleep(ahead)
            except Interrupted:  # noted: the run ends at the step boundary, on every rank
                return

    def done(self, t: float) -> None:
        lag = time.perf_counter() - self.start - t
        self.lags.append(lag)
        self.worst_lag = max(self.worst_lag, lag)

    def report(self, t_end: float, dt: float, steps_per_s: float) -> dict:
        wall = time.perf_counter() - self.start
        kept = self.worst_lag < dt
        out = {"realtime_factor": t_end / wall if wall > 0 else 0.0,
               "worst_lag_s": self.worst_lag,
               "median_lag_s": float(np.median(self.lags)) if self.lags else 0.0,
               "kept_real_time": kept}
        if not kept:
            out["realtime_advice"] = (
                f"too slow for real time: the worst lag {self.worst_lag * 1e3:.1f} ms exceeds "
                f"the step {dt * 1e3:.1f} ms (the run needs {1 / dt:.0f} steps/s, it did "
                f"{steps_per_s:.0f}); the step-rate benchmark (benchmarks/results/bench.md) "
                "has the coarse grid (grid.cells = 18) with solver.scheme = \"linearized\" at "
                "hundreds of steps/s, or take a larger solver.dt")
        return out
