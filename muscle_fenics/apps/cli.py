"""Command line: ``muscle-fenics run SCENE.toml --out DIR [--set key=value]... [--quiet]``,
``muscle-fenics check SCENE.toml`` (validate, rasterise, report), ``muscle-fenics schema``
(every scene key with its default) and ``muscle-fenics bench --out DIR [--quick]`` (the
speed/accuracy sweep).

Bad input (scene keys, surface files, points outside the grid) is reported as one line on
stderr naming the key and value, with exit status 2; a run that fails numerically writes its
summary with ``"status": "failed"`` and exits with status 1.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import sys
import time
from pathlib import Path


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="muscle-fenics", description=__doc__.split("\n")[0])
    sub = p.add_subparsers(dest="command", required=True)
    run = sub.add_parser("run", help="run a scene")
    run.add_argument("scene", type=Path)
    run.add_argument("--out", type=str, required=True, help="output folder")
    run.add_argument("--set", dest="overrides", action="append", default=[],
                     metavar="KEY=VALUE", help="override a scene key (TOML value)")
    run.add_argument("--quiet", action="store_true", help="no progress bar")
    run.add_argument("--overwrite", action="store_true",
                     help="replace the outputs of an earlier run in --out (refused otherwise)")
    run.add_argument("--resume", action="store_true",
                     help="continue the run in --out from its last checkpoint (written every "
                          "output.checkpoint_every steps and when interrupted); same scene, "
                          "same number of ranks")
    run.add_argument("--realtime", action="store_true",
                     help="pace the steps to the wall clock (simulated time = wall time); an "
                          "[activation.emg] record is consumed sample by sample through the "
                          "causal chain; the real-time factor and worst lag go to summary.json")
    run.add_argument("--stream", action="store_true",
                     help="EMG samples as lines time_s,value on standard input, through the "
                          "causal chain of the scene's [activation.emg] (a live amplifier or a "
                          "replay tool)")
    run.add_argument("--tolerance", type=float, default=None,
                     help="pick the cheapest grid (trilinear, triquadratic or serendipity) "
                          "whose tendon force time course is within this fraction of the "
                          "reference's peak (calibrated once, cached)")
    run.add_argument("--calibrate-until", type=float, default=0.2, metavar="SECONDS",
                     help="the calibration window for --tolerance: t <= min(t_end, SECONDS); "
                          "0: the whole t_end (default 0.2)")
    check = sub.add_parser("check", help="validate a scene and print its grid")
    check.add_argument("scene", type=Path)
    for cmd in (run, check):
        cmd.add_argument("--max-memory", default=None, metavar="SIZE",
                         help="memory the run may use, all ranks together (e.g. 16G; "
                              "default: what the machine has available)")
    check.add_argument("--set", dest="overrides", action="append", default=[],
                       metavar="KEY=VALUE")
    reg = sub.add_parser("register", help="register the scene's muscle onto a target surface "
                         "and write a personalised scene (muscle_fenics/apps/personalise.py)")
    reg.add_argument("scene", type=Path)
    reg.add_argument("--target", default=None, help="target surface (default: "
                     "registration.target of the scene)")
    reg.add_argument("--out", type=str, required=True, help="output folder")
    reg.add_argument("--set", dest="overrides", action="append", default=[],
                     metavar="KEY=VALUE")
    reg.add_argument("--quiet", action="store_true")
    reg.add_argument("--overwrite", action="store_true",
                     help="replace the outputs of an earlier run in --out (refused otherwise)")
    sub.add_parser("schema", help="print every scene key with its default (markdown)")
    plot = sub.add_parser("plot", help="draw a run's forces and deformed muscle into "
                          "RUN_DIR/plots/ (muscle_fenics/apps/plot.py)")
    plot.add_argument("run_dir", type=Path)
    plot.add_argument("--compare", type=Path, action="append", default=[], metavar="DIR",
                      help="another run folder (a wire run's too) overlaid on the forces")
    plot.add_argument("--times", type=float, nargs="+", default=None, metavar="T",
                      help="times of the deformed muscle, s (default: rest, peak force, end)")
    plot.add_argument("--format", default="png", choices=["png", "pdf", "svg"])
    bench = sub.add_parser("bench", help="the speed/accuracy sweep (muscle_fenics/apps/bench.py)")
    bench.add_argument("--out", type=Path, required=True, help="output folder")
    bench.add_argument("--arch", default="parallel", choices=["parallel", "pennate", "bipennate"])
    bench.add_argument("--quick", action="store_true", help="3 grids × 2 schemes, 1 repeat")
    bench.add_argument("--repeats", type=int, default=None)
    bench.add_argument("--t-end", type=float, default=0.2, help="protocol end time, s")
    return p


def _fail(message: str) -> int:
    """One line on standard error (rank 0 only under MPI) and exit status 2."""
    try:
        from mpi4py import MPI

        rank = MPI.COMM_WORLD.rank
    except ImportError:  # pragma: no cover - mpi4py is part of the stack
        rank = 0
    if rank == 0:
        print(f"muscle-fenics: error: {message}", file=sys.stderr)
    return 2


def _output_folder_problem(text: str, overwrite: bool = True, resume: bool = False
                           ) -> str | None:
    """Why ``--out`` cannot be the output folder (None: it can; the run creates it), decided on
    rank 0 and shared, so that no rank fails alone before a collective. A folder holding an
    earlier run's outputs is refused unless ``overwrite`` or ``resume``."""
    from mpi4py import MPI

    comm = MPI.COMM_WORLD
    why = None
    out = Path(text)
    if comm.rank == 0 and out.is_dir() and not (overwrite or resume):
        from muscle_fenics.apps.simulation import run_outputs

        found = run_outputs(out)
        if found:
            why = (f"--out {out} holds the outputs of an earlier run ({', '.join(found[:3])}"
                   f"{', ...' if len(found) > 3 else ''}): give --overwrite to replace them, "
                   "--resume to continue it, or another folder")
    if comm.rank == 0 and why is None:
        if not text.strip():
            why = "--out is empty: name an output folder"
        elif out.exists() and not out.is_dir():
            why = f"--out {out} is a file, not a folder"
        else:
            for parent in out.parents:
                if parent.exists() and not parent.is_dir():
                    why = f"--out {out} lies under the file {parent}"
                    break
        if why is None:
            why = _unwritable(out)
    return comm.bcast(why, root=0)


def _unwritable(out: Path) -> str | None:
    """Why ``out`` (existing or not) cannot be written, tried without leaving a trace: a
    probe file in it, or a probe folder in its nearest existing ancestor."""
    import tempfile

    try:
        if out.is_dir():
            probe = out / ".muscle_fenics_write_test"
            probe.write_text("")
            probe.unlink()
        else:
            ancestor = next(p for p in (out.absolute(), *out.absolute().parents) if p.exists())
            Path(tempfile.mkdtemp(dir=ancestor, prefix=".muscle_fenics_")).rmdir()
    except OSError as exc:
        return f"--out {out} cannot be written ({exc.strerror})"
    return None


def _quiet_compilers() -> None:
    """Form compilation (FFCx → cffi → setuptools) logs every build step at INFO on the root
    logger, and setuptools resets the root level on every build; a filter on the root logger
    (which setuptools leaves alone) keeps only warnings and errors."""
    import logging

    logging.getLogger().addFilter(lambda record: record.levelno >= logging.WARNING)


class _Terminated(Exception):
    """SIGTERM before the run's own handlers are installed."""


def main(argv: list[str] | None = None) -> int:
    """The command line. SIGINT or SIGTERM while the scene is read and the models are built
    end the command with one line and exit 130 / 143 (nothing has been written yet); during
    the run they end it at the next step boundary (muscle_fenics/apps/simulation.py)."""
    import signal
    import threading

    def terminated(signum, frame):
        raise _Terminated

    previous = None
    main_thread = threading.current_thread() is threading.main_thread()
    if main_thread:
        previous = signal.signal(signal.SIGTERM, terminated)
    started = time.time()
    try:
        return _main(argv)
    except KeyboardInterrupt:
        return _stopped("SIGINT", 130, started)
    except _Terminated:
        return _stopped("SIGTERM", 143, started)
    except ImportError as exc:  # a signal inside an extension module's initialisation
        cause = _signal_behind(exc)
        if cause is None:
            raise
        return _stopped(*cause, started)
    finally:
        if main_thread and argv is None:
            # the command is done and its outputs are complete: a signal during the
            # interpreter's shutdown must not turn its exit status into a kill
            signal.signal(signal.SIGTERM, signal.SIG_IGN)
            signal.signal(signal.SIGINT, signal.SIG_IGN)
        elif previous is not None:
            signal.signal(signal.SIGTERM, previous)


def _signal_behind(exc: BaseException):
    """("SIGINT", 130) / ("SIGTERM", 143) if the exception chain holds the signal's exception
    (dolfinx's C++ module reports one raised during its initialisation as ImportError)."""
    seen = 0
    while exc is not None and seen < 20:
        if isinstance(exc, KeyboardInterrupt):
            return "SIGINT", 130
        if isinstance(exc, _Terminated):
            return "SIGTERM", 143
        exc = exc.__cause__ or exc.__context__
        seen += 1
    return None


def _stopped(name: str, code: int, started: float) -> int:
    """The command ended by a signal outside the time steps; a form compile it cut short
    leaves no orphan in the JIT cache (muscle_fenics/core/petsc.py)."""
    if "dolfinx" in sys.modules:
        from muscle_fenics.core import petsc as mp

        mp.remove_orphaned_jit_files(created_after=started)
    print(f"muscle-fenics: interrupted by {name} outside the time steps (while building, or "
          "after the last step was written)", file=sys.stderr)
    return code


class _Refused(Exception):
    """A command refused before it ran: its one-line message (exit status 2)."""


def _main(argv: list[str] | None) -> int:
    args = _parser().parse_args(argv)
    _quiet_compilers()
    if args.command == "schema":
        from muscle_fenics.config.scene import schema_markdown

        print(schema_markdown())
        return 0
    if args.command == "plot":
        from muscle_fenics.apps.plot import PlotError, plot_run

        try:
            figures = plot_run(args.run_dir, tuple(args.compare),
                               None if args.times is None else tuple(args.times), args.format)
        except PlotError as exc:
            return _fail(str(exc))
        for fig in figures:
            print(f"wrote {fig.path}")
        return 0
    if args.command == "bench":
        return _bench(args)
    if args.command in ("run", "register"):  # a folder in use: refused before any import
        why = _in_use(args.out)
        if why:
            return _fail(why)
    from muscle_fenics.config.scene import SceneError
    from muscle_fenics.discretise.discretisation import DiscretisationError
    from muscle_fenics.embedded.embedding import EmbeddingError
    from muscle_fenics.model.surface import SurfaceError

    try:
        prepared = _prepare(args)
    except _Refused as exc:
        return _fail(str(exc))
    except SceneError as exc:
        return _fail(f"{args.scene}: {exc}")
    except (SurfaceError, EmbeddingError, DiscretisationError) as exc:
        return _fail(f"{args.scene}: {exc}")
    except ValueError as exc:  # a check that names no key yet: one line, not a traceback
        if os.environ.get("MUSCLE_FENICS_DEBUG"):
            raise
        return _fail(f"{args.scene}: the models cannot be built ({type(exc).__name__}: {exc})")
    if prepared is None:  # check, register and the wire are done
        return 0
    try:
        with _folder_locked(args.out, "run", args.overwrite, args.resume):
            return _run(args, *prepared)
    except _Refused as exc:
        return _fail(str(exc))


def _in_use(out) -> str | None:
    """Why ``--out`` is in use by another command (None: it is not), read from its lock."""
    from mpi4py import MPI

    from muscle_fenics.run.lock import FolderLock

    return FolderLock(Path(out), MPI.COMM_WORLD).held_by() if str(out).strip() else None


@contextlib.contextmanager
def _folder_locked(out, command: str, overwrite: bool, resume: bool = False):
    """The output folder locked for ``command`` (muscle_fenics/run/lock.py), its policy checked
    again under the lock (another command may have written it since the first check)."""
    from mpi4py import MPI

    from muscle_fenics.run.lock import FolderLock

    lock = FolderLock(Path(out), MPI.COMM_WORLD)
    why = lock.acquire(command)
    if why:
        raise _Refused(why)
    try:
        why = _output_folder_problem(str(out), overwrite, resume)
        if why:
            raise _Refused(why)
        yield
    finally:
        lock.release()


def _bench(args) -> int:
    """``bench``: the sweep into --out (a folder it may write, locked while it does)."""
    from muscle_fenics.apps.bench import run_bench

    if not 0 < args.t_end <= BENCH_MAX_T_END:
        return _fail(f"--t-end = {args.t_end}: must be in (0, {BENCH_MAX_T_END}] s")
    if args.repeats is not None and args.repeats < 1:
        return _fail(f"--repeats = {args.repeats}: must be >= 1")
    why = _output_folder_problem(str(args.out))  # the sweep resumes and replaces its files
    if why:
        return _fail(why)
    try:
        with _folder_locked(args.out, "bench", overwrite=True):
            run_bench(args.out, args.arch, args.quick, args.repeats, args.t_end)
    except _Refused as exc:
        return _fail(str(exc))
    print(f"wrote {args.out}/bench.json, bench.md, pareto.png")
    return 0


BENCH_MAX_T_END = 10.0
"""s: the longest protocol ``bench --t-end`` runs (the sweep's 20 runs at 5 ms steps)."""


def _prepare(args):
    """The scene read and checked, the output folder and the memory budget checked; check,
    register and the wire model done here (None); for a run, (simulation, live feed)."""
    from muscle_fenics.config.describe import plan
    from muscle_fenics.config.scene import load_scene
    from muscle_fenics.core.options import ModelKind

    scene = load_scene(args.scene, args.overrides)
    from muscle_fenics.core import petsc as mp

    mp.remove_orphaned_jit_files()  # left by a compile killed long ago: it would stall ours
    if args.command in ("run", "register"):  # after the scene: a bad one leaves no folder
        run = args.command == "run"
        if run and args.resume and args.overwrite:
            raise _Refused("--resume and --overwrite exclude each other")
        why = _output_folder_problem(args.out, args.overwrite, run and args.resume)
        if why:
            raise _Refused(why)
        args.out = Path(args.out)
    if args.command == "register":
        with _folder_locked(args.out, "register", args.overwrite):
            _register(args, scene)
        return None
    p = plan(scene)
    cost = _check_budget(args, p)
    if args.command == "check":
        _check(args, p, cost)
        if scene.model.kind != ModelKind.WIRE:  # what run builds before its first step
            from muscle_fenics.apps.simulation import build

            sim = build(scene, plan=p)
            print(f"built: {', '.join(sim.models)}; {sim.n_dofs} dofs "
                  f"({sim.setup_s:.2f} s)")
            for warning in sim.warnings:
                print(f"muscle-fenics: warning: {warning}", file=sys.stderr)
        return None
    if scene.model.kind == ModelKind.WIRE:
        with _folder_locked(args.out, "run", args.overwrite, args.resume):
            _wire(args, p)
        return None
    if args.tolerance is not None:
        scene = _auto_resolution(args)
        p = plan(scene)
    from muscle_fenics.apps.simulation import build

    feed = _live_feed(args, scene)
    sim = build(scene, plan=p)
    if sim.muscle.activation.stream_only and feed is None:
        raise _Refused(f"{args.scene}: activation.emg.file = '': give the EMG record, or run "
                       "with --stream")
    return sim, feed


def _check_budget(args, p):
    """The run's cost estimate, refused when it exceeds the memory it may use."""
    from mpi4py import MPI

    from muscle_fenics.discretise import budget

    try:
        limit = (budget.parse_size(args.max_memory) if args.max_memory
                 else budget.available_memory())
    except ValueError as exc:
        raise _Refused(str(exc)) from None
    cost = budget.estimate(p, MPI.COMM_WORLD.size)
    try:
        budget.check_budget(cost, limit)
    except budget.BudgetError as exc:
        raise _Refused(f"{args.scene}: {exc}") from None
    return cost


def _check(args, p, cost) -> None:
    """``check``: the grid, the fibers and the cost of the scene."""
    from muscle_fenics.discretise.discretisation import raster_of

    muscle = p.muscle
    raster = raster_of(muscle, p.grid)
    print(f"{args.scene}: ok; {raster.n_cells} hexes of {raster.spacing[0]:.4g} m, "
          f"material volume {raster.material_volume:.6g} m³ "
          f"(surface {muscle.surface.volume:.6g} m³)")
    if muscle.fibers is not None:
        fm = muscle.fibers
        pcsa = (f", PCSA {fm.pcsa * 1e4:.4g} cm² (F0 / PCSA = {1e-4 * fm.stress_at_F0:.3g} "
                f"N/cm²)" if fm.pcsa > 0 else "")
        print(f"{fm.architecture.value} fibers: {fm.n_fibers} × "
              f"{fm.fibers.segments_per_fiber} segments, F0 = {fm.F0:.4g} N, "
              f"insertion area {fm.insertion_area * 1e4:.4g} cm²{pcsa}")
    print(f"cost: {cost.describe()}")


def _register(args, scene) -> None:
    """``register``: the generic model deformed onto the target surface."""
    from mpi4py import MPI

    from muscle_fenics.apps.personalise import personalise

    rank0 = MPI.COMM_WORLD.rank == 0
    s = personalise(scene, args.out, args.target,
                    log=(lambda m: None) if args.quiet or not rank0 else print)
    if rank0 and not args.quiet:
        print(f"ok: registered in {s['wall_s']:.1f} s on {s['n_cells']} hexes; mean "
              f"distance {s['mean_forward_mm']:.3f} mm (muscle → target), "
              f"{s['mean_backward_mm']:.3f} mm (target → muscle), 95 % "
              f"{s['p95_forward_mm']:.3f} / {s['p95_backward_mm']:.3f} mm, min det F "
              f"{s['min_det_F']:.3f}; scene {args.out}/registered.toml")


def _wire(args, p) -> None:
    """``run`` of a ``model.kind = "wire"`` scene."""
    from mpi4py import MPI

    from muscle_fenics.apps.wire import run_wire

    summary = run_wire(p, args.out, MPI.COMM_WORLD)
    if not args.quiet and MPI.COMM_WORLD.rank == 0:
        print(f"ok: wire model, peak force {summary['peak_tendon_force_N']:.6g} N; "
              f"results in {args.out}/")


def _auto_resolution(args):
    """``--tolerance``: the scene on the cheapest calibrated grid within it."""
    from mpi4py import MPI

    from muscle_fenics.apps.autores import CalibrationError, calibrate, choose
    from muscle_fenics.config.scene import load_scene

    if not 0 < args.tolerance < 1:
        raise _Refused(f"--tolerance = {args.tolerance}: must be in (0, 1)")
    if not args.calibrate_until >= 0:
        raise _Refused(f"--calibrate-until = {args.calibrate_until}: must be >= 0 s")
    try:
        table = calibrate(args.scene, args.overrides, MPI.COMM_WORLD, args.calibrate_until,
                          args.tolerance)
        row, why = choose(table, args.tolerance)
    except CalibrationError as exc:
        raise _Refused(f"{args.scene}: --tolerance {args.tolerance}: {exc}") from None
    if MPI.COMM_WORLD.rank == 0:
        print(f"auto-resolution: {why}", flush=True)
    return load_scene(args.scene, [*args.overrides, f"grid.cells={row['grid_cells']}",
                                   f"grid.degree={row['degree']}",
                                   f"grid.element={row['element']}"])


def _live_feed(args, scene):
    """The activation feed of ``--stream`` / ``--realtime`` with an EMG chain (None: none)."""
    if args.command != "run" or not (args.stream or args.realtime):
        return None
    from muscle_fenics.config.describe import emg_feed

    if args.stream and scene.activation.emg is None:
        raise _Refused(f"{args.scene}: --stream needs an [activation.emg] section (the chain's "
                       "parameters and the MVC)")
    if scene.activation.emg is None:
        return None
    return emg_feed(scene, sys.stdin if args.stream else None)


def _run(args, sim, feed) -> int:
    """``run``: step the simulation, report, exit 0 / 1 (failed) / 130, 143 (interrupted)."""
    from muscle_fenics.core.files import OutputError
    from muscle_fenics.run.checkpoint import CheckpointError

    def warn(warnings):
        if sim.comm.rank == 0:
            for warning in warnings:
                print(f"muscle-fenics: warning: {warning}", file=sys.stderr)

    warn(sim.warnings)
    before = len(sim.warnings)
    try:
        summary = sim.run(args.out, progress=not args.quiet, feed=feed,
                          realtime=args.realtime, resume=args.resume)
    except (CheckpointError, OutputError) as exc:
        return _fail(str(exc))
    warn(sim.warnings[before:])  # those of the run itself (a stream that ended early)
    if sim.comm.rank == 0 and not args.quiet:
        print(f"{summary['status']}: {summary['n_steps']} steps in {summary['wall_s']:.2f} s "
              f"({summary['steps_per_s']:.1f} steps/s), tendon force peak "
              f"{summary['peak_tendon_force_N']:.6g} N, final "
              f"{summary['final_tendon_force_N']:.6g} N; results in {args.out}/")
        if "realtime_factor" in summary:
            print(f"real time: factor {summary['realtime_factor']:.3f}, worst lag "
                  f"{1e3 * summary['worst_lag_s']:.2f} ms (median "
                  f"{1e3 * summary['median_lag_s']:.2f} ms)"
                  + (f"; {summary['realtime_advice']}" if "realtime_advice" in summary else ""))
    if summary["status"] == "interrupted":
        if sim.comm.rank == 0:
            print(f"muscle-fenics: {summary['message']}", file=sys.stderr)
        return 143 if "SIGTERM" in summary["message"] else 130
    if summary["status"] != "ok":
        if sim.comm.rank == 0:
            print(f"muscle-fenics: run failed: {summary['message']}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
