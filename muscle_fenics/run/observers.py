"""What watches a run (muscle_fenics/run/driver.py): the files it writes step by step, the
progress bar, the pacing to the wall clock and a live activation feed.

- :class:`ForcesLog`: a forces.csv row per accepted sub-step (tendon and origin forces from
  the step report's internal force, activation, iterations, Δt) and the peak and final
  tendon force;
- :class:`SeriesOutput`: fields.xdmf and the embedded models' series (fibers.xdmf,
  membrane.xdmf) at the initial state and every ``every`` grid steps and the last;
- :class:`Checkpoints`: a checkpoint every ``every`` grid steps (not after the last) and when
  interrupted (muscle_fenics/run/checkpoint.py);
- :class:`ProgressBar`, :class:`Pacing` (--realtime) and :class:`LiveFeed` (--stream,
  --realtime: the activation consumed before each step, rank 0's broadcast).
"""

from __future__ import annotations

import typing

from muscle_fenics.core import blocking
from muscle_fenics.run import checkpoint
from muscle_fenics.run.driver import InputFailure, Observer
from muscle_fenics.signals.live import StreamError


class ForcesLog(Observer):
    """forces.csv rows and the peak / final tendon force (resumed: from the checkpoint's)."""

    def __init__(self, writer, end_forces, activation, rows: int = 0, peak: float = 0.0,
                 final: float = 0.0):
        self.writer = writer
        self.end_forces = end_forces  # (internal force, u) -> {"insertion", "origin"}
        self.activation = activation
        self.rows, self.peak, self.final = rows, peak, final

    def after(self, k, t1, reports):
        for rep in reports:
            f = self.end_forces(rep.internal_force, rep.u)
            self.final = f["insertion"]
            self.peak = max(self.peak, abs(self.final))
            self.writer.row({
                "time_s": rep.t, "activation": self.activation(rep.t),
                "tendon_force_N": f["insertion"], "origin_force_N": f["origin"],
                "newton_iterations": rep.newton_iterations,
                "ksp_iterations": rep.ksp_iterations, "dt_s": rep.dt,
                "substeps": rep.substeps,
            })
            self.rows += 1

    def close(self):
        self.writer.close()


class LoadLog(Observer):
    """loads.csv rows (runs with point loads or a box's stretch): the load scale, the applied
    load and its work-conjugate displacement per accepted sub-step (``boundary``:
    muscle_fenics/physics/boundary.py)."""

    def __init__(self, writer, boundary):
        self.writer, self.boundary = writer, boundary

    def after(self, k, t1, reports):
        for rep in reports:
            load, displacement = self.boundary.load_point(rep.internal_force, rep.u)
            self.writer.row({"time_s": rep.t, "load_scale": self.boundary.scale_at(rep.t),
                             "load_N": load, "load_displacement_m": displacement})

    def close(self):
        self.writer.close()


class SeriesOutput(Observer):
    """The field series and the embedded models' series (writers of muscle_fenics/run/output.py)
    at the initial state and every ``every`` grid steps of ``n`` and the last (0: only the
    initial state); ``evaluations()``: the last accepted state's (StepReport.evaluations)."""

    def __init__(self, fields, embedded: list, u, every: int, n: int,
                 evaluations: typing.Callable[[], dict]):
        self.fields, self.embedded, self.u = fields, embedded, u
        self.every, self.n = every, n
        self.evaluations = evaluations

    def start(self):
        self.fields.write(0.0)
        for w in self.embedded:
            w.write(0.0, self.u.x.array, {})

    def after(self, k, t1, reports):
        if self.every and ((k + 1) % self.every == 0 or k + 1 == self.n):
            self.fields.write(t1)
            for w in self.embedded:
                w.write(t1, self.u.x.array, self.evaluations())

    def close(self):
        self.fields.close()
        for w in self.embedded:
            w.close()


class Checkpoints(Observer):
    """A checkpoint every ``every`` grid steps of ``n`` (0: none; never after the last) and
    at an interruption: the stepper's snapshot with the run's progress (``log``: the
    ForcesLog that knows the rows, peak and final force)."""

    def __init__(self, out, comm, stepper, times, every: int, log: ForcesLog, n_ranks: int,
                 digest: str, live: bool):
        self.out, self.comm, self.stepper, self.times = out, comm, stepper, times
        self.every, self.log, self.n_ranks, self.digest = every, log, n_ranks, digest
        self.live = live

    def save(self, steps: int) -> None:
        log = self.log
        checkpoint.save(self.out, self.comm, checkpoint.Progress(
            steps, float(self.times[steps]), log.rows, log.peak, log.final, self.n_ranks,
            self.digest, self.live), self.stepper.snapshot())

    def after(self, k, t1, reports):
        n = len(self.times) - 1
        if self.every and (k + 1) % self.every == 0 and k + 1 < n:
            self.save(k + 1)

    def interrupted(self, k):
        self.save(k)


class ProgressBar(Observer):
    """A tqdm bar over the grid steps still to do (rank 0, not when paced)."""

    def __init__(self, total: int):
        from tqdm import tqdm

        self.bar = tqdm(total=total, unit="step", desc="muscle-fenics", leave=False,
                        mininterval=0.5)

    def after(self, k, t1, reports):
        self.bar.update(1)

    def close(self):
        self.bar.close()


class Pacing(Observer):
    """Steps paced to the wall clock (muscle_fenics/signals/live.py's Pacer)."""

    def __init__(self, pacer):
        self.pacer = pacer

    def before(self, t1):
        self.pacer.wait_until(t1)

    def after(self, k, t1, reports):
        self.pacer.done(t1)


class LiveFeed(Observer):
    """The activation of the step to t1 from a live feed (t -> a, read on rank 0 and
    broadcast), set as the loads' live value before the step (muscle_fenics/physics/loads.py)."""

    def __init__(self, feed, loads, comm, warnings: list[str]):
        self.feed, self.loads, self.comm, self.warnings = feed, loads, comm, warnings

    def close(self):
        """The feed's warnings (a stream that ended early) join the run's, on every rank."""
        notes = list(getattr(self.feed, "warnings", ())) if self.comm.rank == 0 else None
        self.warnings.extend(self.comm.bcast(notes, root=0))

    def before(self, t1):
        message = None
        if self.comm.rank == 0:  # what happened reaches every rank: no rank waits alone
            try:
                message = ("a", float(self.feed(t1)))
            except blocking.Interrupted as exc:
                message = ("interrupted", exc.signum)
            except StreamError as exc:
                message = ("failed", str(exc))
            except Exception as exc:  # reported on every rank below
                message = ("failed", f"{type(exc).__name__}: {exc}")
        kind, value = self.comm.bcast(message, root=0)
        if kind == "interrupted":
            raise blocking.Interrupted(value)
        if kind == "failed":
            raise InputFailure(value)
        self.loads.set_live(value)
