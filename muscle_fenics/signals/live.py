"""Real-time runs: activation from EMG consumed sample by sample, steps paced to the clock.

A *feed* is a callable t -> a(t) that consumes the EMG samples up to time t through the causal
chain (:class:`muscle_fenics.signals.emg.StreamingChain`) and returns the activation there:

- :func:`replay_feed`: a recorded EMG (the scene's ``[activation.emg]`` record) replayed;
- :func:`stream_feed`: samples as lines ``time_s,value`` on a text stream (standard input: a
  live amplifier's bridge or a replay tool); it blocks until a sample at or after t arrives,
  and after the end of the stream holds the last activation.

:class:`Pacer` keeps the simulated time equal to the wall time since the start: before the
step to t it waits until the wall clock reaches t (the input up to t exists only then), and
after the step it records the lag, wall − t, the age of the result when it is ready.
"""

from __future__ import annotations

import time

import numpy as np

from muscle_fenics.signals.emg import EmgError, EmgProcessing, StreamingChain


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


def stream_feed(lines, mvc: float, p: EmgProcessing):
    """t -> a(t) from ``time_s,value`` lines (an iterator of str); the sampling rate is taken
    from the first two samples."""
    state = {"chain": None, "last_t": None, "pending": [], "first": None, "line": 0,
             "ended": False}

    def parse(text: str):
        state["line"] += 1
        parts = text.strip().split(",")
        try:
            t, v = float(parts[0]), float(parts[1])
        except (ValueError, IndexError):
            raise StreamError(f"stream line {state['line']} ({text.strip()!r}) is not "
                              "time_s,value") from None
        if not (np.isfinite(t) and np.isfinite(v)):
            raise StreamError(f"stream line {state['line']}: not finite")
        if state["last_t"] is not None and t <= state["last_t"]:
            raise StreamError(f"stream line {state['line']}: time {t} does not increase")
        state["last_t"] = t
        return t, v

    def feed(t: float) -> float:
        while not state["ended"] and (state["last_t"] is None or state["last_t"] < t):
            text = next(lines, None)
            if text is None:
                state["ended"] = True
                break
            if not text.strip() or text.lstrip().startswith("time"):
                continue
            ts, v = parse(text)
            if state["chain"] is None:
                if state["first"] is None:
                    state["first"] = (ts, v)
                    continue
                fs = 1.0 / (ts - state["first"][0])
                try:
                    state["chain"] = StreamingChain(fs, mvc, p)
                except EmgError as exc:
                    raise StreamError(str(exc)) from None
                state["chain"].push(np.array([state["first"][1], v]))
                continue
            state["chain"].push(np.array([v]))
        return 0.0 if state["chain"] is None else state["chain"].a

    return feed


class Pacer:
    """Wall-clock pacing and lag bookkeeping (see the module docstring)."""

    def __init__(self):
        self.start = time.perf_counter()
        self.worst_lag = 0.0
        self.lags: list[float] = []

    def wait_until(self, t: float) -> None:
        ahead = t - (time.perf_counter() - self.start)
        if ahead > 0:
            time.sleep(ahead)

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
