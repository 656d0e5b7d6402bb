"""Robustness campaign: bad inputs, interrupts at random times, and the cost of checkpoints.

    python benchmarks/robustness.py --out benchmarks/results/robustness [--quick]

1. **Bad inputs** (≥ 100): every scene key of the schema given absurd values (negative,
   zero, 1e300, NaN, inf, a string, a table), broken files (not UTF-8, a BOM, binary,
   empty, TOML errors, open / self-intersecting / out-of-range / NaN surfaces and membranes,
   bad EMG and activation CSVs), unusable ``--out`` folders, resumes that cannot be done,
   a budget above the machine; some of them on 2 ranks. Each is run by the command line in a
   subprocess with a 180 s limit. Pass: exit 2 with exactly one line on stderr and no
   traceback (and no output folder created for a bad scene), or a run that ends (exit 0 or
   1) with a valid summary.json whose status matches the exit code. Fail: a traceback, a
   hang, any other exit code, several lines, a mixed or unreadable folder.
2. **Interrupts** (≥ 20): the coarse bipennate run (with aponeuroses) killed by SIGINT,
   SIGTERM or SIGKILL at a random time; then every output must be readable (the series up
   to the last written step, forces.csv rows, summary.json saying ``interrupted`` for the
   first two), exit 130 / 143 / −9, and ``--resume`` must finish it with the forces of an
   uninterrupted run to 1e-12 relative.
   The newer inputs and paths (:func:`edge_cases`): EMG keys at their bounds, records that do
   not cover the run, cut C3D and .sto files, streams that cannot be measured, damaged
   checkpoints (also on 2 ranks, the last rank's file), a register into a finished run's
   folder, bench's folder and protocol.
3. **Checkpoint cost**: the same run (1 000 steps) with ``output.checkpoint_every`` 0 and
   100, three repeats each, medians.

Writes ``robustness.json`` and ``robustness.md`` (docs/robustness.md is the copy the README
links).
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import statistics
import subprocess
import sys
import tempfile
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
SCENES = ROOT / "demos" / "scenes"
SHORT = ["--set", "solver.t_end=0.01", "--set", "output.fields_every=0"]
LIMIT_S = 180


@dataclass
class Case:
    name: str
    args: list
    ranks: int = 1
    files: dict | None = None
    """name -> bytes written into the case's folder before the run ({dir} in args)."""
    folder: str = "fresh"
    """fresh | file (--out is a file) | old_run (--out holds a finished run) | checkpointed
    (--out holds a finished run with checkpoints, on ``ranks`` ranks)."""
    stdin: str = ""
    """What the command reads on standard input (--stream)."""
    damage: str = ""
    """What is broken in a checkpointed folder before the command (see :func:`_damage`)."""


@dataclass
class Outcome:
    name: str
    ok: bool
    code: int | None
    seconds: float
    why: str
    line: str


def _cli(*args: str) -> list[str]:
    return [sys.executable, "-m", "muscle_fenics.apps.cli", *args]


def _env() -> dict:
    env = dict(os.environ)
    env["PYTHONPATH"] = str(ROOT) + os.pathsep + env.get("PYTHONPATH", "")
    return env


def schema_cases(rng) -> list[Case]:
    """Absurd values for the keys of the schema (a seeded sample)."""
    from muscle_fenics.config.scene import schema_markdown

    keys = []
    for line in schema_markdown().splitlines()[2:]:
        cols = [c.strip() for c in line.split("|")[1:-1]]
        if len(cols) >= 2:
            keys.append(cols[0].strip("`"))
    values = ["-1", "0", "1e300", "nan", "inf", '"text"', "{a=1}", "[1e300, 1e300, 1e300]",
              "-1e-300", "true"]
    cases = []
    for key in keys:
        for v in rng.choice(values, size=2, replace=False):
            scene = "bipennate.toml" if key.startswith(("membrane", "fibers")) else "parallel.toml"
            if key.startswith("registration"):
                continue
            cases.append(Case(f"{key}={v}", ["run", str(SCENES / scene), *SHORT,
                                             "--set", f"{key}={v}"]))
    return cases


def file_cases() -> list[Case]:
    """Broken files and folders."""
    bip = str(SCENES / "bipennate.toml")
    par = str(SCENES / "parallel.toml")
    good = (SCENES / "parallel.toml").read_text()
    stl = (ROOT / "meshes" / "typical_muscle.stl").read_bytes()
    surf = ["run", str(SCENES / "surface.toml"), *SHORT, "--set"]
    box = ("solid b\n" + "".join(
        f"facet normal 0 0 0\nouter loop\nvertex {a}\nvertex {b}\nvertex {c}\nendloop\n"
        "endfacet\n" for a, b, c in [("0 0 0", "0.05 0 0", "0 0.05 0")]) + "endsolid b\n")
    obj_bad = "v 0 0 0\nv 0.01 0 0\nv 0 0.01 0\nf 1 2 3\nf 2 3 9\n"
    obj_nan = "v 0 0 0\nv nan 0 0\nv 0 0.01 0\nv 0 0 0.01\nf 1 2 3\nf 1 3 4\nf 1 4 2\nf 2 4 3\n"
    two = _two_boxes_stl()
    cases = [
        Case("scene not UTF-8", ["run", "{dir}/s.toml"], files={"s.toml": "é = 1".encode(
            "latin-1")}),
        Case("scene with a BOM (accepted)", ["run", "{dir}/s.toml", *SHORT],
             files={"s.toml": b"\xef\xbb\xbf" + good.encode()}),
        Case("scene binary", ["run", "{dir}/s.toml"], files={"s.toml": os.urandom(512)}),
        Case("scene empty (defaults)", ["run", "{dir}/s.toml", *SHORT], files={"s.toml": b""}),
        Case("scene TOML syntax", ["run", "{dir}/s.toml"], files={"s.toml": b"[grid\ncells=3"}),
        Case("scene unknown key", ["run", "{dir}/s.toml"], files={"s.toml": b"[grid]\ncel=3"}),
        Case("scene unknown section", ["run", "{dir}/s.toml"], files={"s.toml": b"[gird]"}),
        Case("scene missing", ["run", "{dir}/none.toml"]),
        Case("scene is a folder", ["run", "{dir}"]),
        Case("surface open", [*surf, 'geometry.file="{dir}/open.stl"'],
             files={"open.stl": box.encode()}),
        Case("surface self-intersecting", [*surf, 'geometry.file="{dir}/two.stl"'],
             files={"two.stl": two}),
        Case("surface index out of range", [*surf, 'geometry.file="{dir}/bad.obj"'],
             files={"bad.obj": obj_bad.encode()}),
        Case("surface NaN vertex", [*surf, 'geometry.file="{dir}/nan.obj"'],
             files={"nan.obj": obj_nan.encode()}),
        Case("surface empty file", [*surf, 'geometry.file="{dir}/e.stl"'], files={"e.stl": b""}),
        Case("surface garbage", [*surf, 'geometry.file="{dir}/g.stl"'],
             files={"g.stl": os.urandom(300)}),
        Case("surface scale 1e200", [*surf, "geometry.scale=1e200"]),
        Case("surface scale 1e-200", [*surf, "geometry.scale=1e-200"]),
        Case("surface in mm read as m", [*surf, "geometry.scale=1000"]),
        Case("surface truncated STL", [*surf, 'geometry.file="{dir}/t.stl"'],
             files={"t.stl": stl[: len(stl) // 2]}),
        Case("membrane index out of range", ["run", bip, *SHORT, "--set",
                                             'membrane.file="{dir}/m.obj"'],
             files={"m.obj": obj_bad.encode()}),
        Case("membrane NaN", ["run", bip, *SHORT, "--set", 'membrane.file="{dir}/m.obj"'],
             files={"m.obj": obj_nan.encode()}),
        Case("fibers file without lines", ["run", bip, *SHORT, "--set",
                                           'fibers.file="{dir}/f.obj"'],
             files={"f.obj": obj_nan.encode()}),
        Case("activation CSV not UTF-8", ["run", par, *SHORT, "--set",
                                          'activation.file="{dir}/a.csv"'],
             files={"a.csv": "time_s,activation\n0,0.5\n1,0.5é\n".encode("latin-1")}),
        Case("activation CSV with BOM (accepted)", ["run", par, *SHORT, "--set",
                                                    'activation.file="{dir}/a.csv"'],
             files={"a.csv": b"\xef\xbb\xbftime_s,activation\n0,0.2\n1,0.2\n"}),
        Case("activation CSV NaN", ["run", par, *SHORT, "--set",
                                    'activation.file="{dir}/a.csv"'],
             files={"a.csv": b"time_s,activation\n0,nan\n1,0.2\n"}),
        Case("activation CSV > 1", ["run", par, *SHORT, "--set",
                                    'activation.file="{dir}/a.csv"'],
             files={"a.csv": b"time_s,activation\n0,0\n1,7\n"}),
        Case("activation CSV time backwards", ["run", par, *SHORT, "--set",
                                               'activation.file="{dir}/a.csv"'],
             files={"a.csv": b"time_s,activation\n0,0\n1,0.1\n0.5,0.2\n"}),
        Case("EMG CSV missing column", ["run", str(SCENES / "emg_bipennate.toml"), *SHORT,
                                        "--set", 'activation.emg.file="{dir}/e.csv"'],
             files={"e.csv": b"t,x\n0,1\n"}),
        Case("--out is a file", ["run", par, *SHORT, "--out", "{dir}/f"], folder="file"),
        Case("--out under a file", ["run", par, *SHORT, "--out", "{dir}/f/sub"], folder="file"),
        Case("--out empty", ["run", par, *SHORT, "--out", ""]),
        Case("--out unwritable", ["run", par, *SHORT, "--out", "/proc/muscle_fenics_x"]),
        Case("--out holds another run", ["run", par, *SHORT], folder="old_run"),
        Case("--resume without checkpoint", ["run", par, *SHORT, "--resume"], folder="old_run"),
        Case("--resume and --overwrite", ["run", par, *SHORT, "--resume", "--overwrite"]),
        Case("--max-memory bogus", ["run", par, *SHORT, "--max-memory", "lots"]),
        Case("budget above the machine", ["check", bip, "--set", "grid.cells=150000"]),
        Case("budget above --max-memory", ["run", bip, *SHORT, "--max-memory", "100M"]),
        Case("grid.cells beyond int64", ["run", par, *SHORT, "--set",
                                         "grid.cells=99999999999999999999"]),
        Case("dt 1e-12", ["run", par, "--set", "solver.dt=1e-12"]),
        Case("tendon_length 0 with springs", ["run", par, *SHORT, "--set",
                                              "geometry.tendon_length=0"]),
        Case("tendon_length 0 without springs (runs)", ["run", par, *SHORT, "--set",
                                                        "geometry.tendon_length=0", "--set",
                                                        "tendon_springs.enabled=false"]),
        Case("tendons longer than the muscle", ["run", par, *SHORT, "--set",
                                                "geometry.tendon_length=0.06"]),
        Case("--set without =", ["run", par, "--set", "grid.cells"]),
        Case("--set bad TOML", ["run", par, "--set", "grid.cells=[1,"]),
        Case("--tolerance 2", ["run", par, *SHORT, "--tolerance", "2"]),
        Case("--stream without EMG", ["run", par, *SHORT, "--stream"]),
    ]
    mpi = [c for c in cases if c.name in (
        "scene unknown key", "surface self-intersecting", "membrane index out of range",
        "--out is a file", "--out unwritable", "--out holds another run",
        "budget above --max-memory", "activation CSV NaN", "surface scale 1e200",
        "tendon_length 0 with springs")]
    cases += [Case(c.name + " (2 ranks)", c.args, 2, c.files, c.folder) for c in mpi]
    return cases + edge_cases()


def _emg_record(t0: float, duration: float, fs: float = 2000.0) -> bytes:
    t = t0 + np.arange(int(duration * fs)) / fs
    x = np.sin(2 * np.pi * 90 * t) * 0.3
    return ("time_s,ch\n" + "".join(f"{a!r},{b!r}\n" for a, b in zip(t, x, strict=True))
            ).encode()


def _c3d_cut() -> bytes:
    import ezc3d

    c = ezc3d.c3d()
    c["parameters"]["POINT"]["RATE"]["value"] = [100]
    c["parameters"]["ANALOG"]["RATE"]["value"] = [2000]
    c["parameters"]["ANALOG"]["LABELS"]["value"] = ("RF",)
    c["data"]["points"] = np.zeros((4, 0, 60))
    c["data"]["analogs"] = np.random.default_rng(0).standard_normal((1, 1, 1200))
    with tempfile.TemporaryDirectory() as d:
        c.write(str(Path(d) / "w.c3d"))
        data = (Path(d) / "w.c3d").read_bytes()
    return data[: len(data) // 2]


def edge_cases() -> list[Case]:
    """The newer inputs and paths: EMG keys at their bounds, records that do not cover the
    run, streams, damaged checkpoints, live resumes, shared folders, bench."""
    emg = str(SCENES / "emg_bipennate.toml")
    par = str(SCENES / "parallel.toml")
    stream = ["run", emg, "--stream", "--set", "solver.t_end=0.05", "--set",
              "activation.emg.mvc=0.9", "--set", "output.fields_every=0"]
    record = ["run", par, *SHORT, "--set", 'activation.emg={file="{dir}/e.csv", mvc=1.0}']
    sto = ("excitations\nversion=1\nnRows=3\nendheader\ntime\trf\n0\t0.1\n{t}\t0.2\n"
           "0.2\t{a}\n")
    cases = [Case(f"activation.emg.{k}", ["run", emg, *SHORT, "--set",
                                          f"activation.emg.{k}", *extra])
             for k, extra in (("lowpass=1e-300", []), ("band=[1e-300, 2e-300]", []),
                              ("rate=1e12", ["--set", 'activation.emg.dynamics="buchanan"']),
                              ("rate=1e-300", ["--set", 'activation.emg.dynamics="buchanan"']),
                              ("delay=1e9", ["--set", 'activation.emg.dynamics="buchanan"']),
                              ("lowpass=nan", []))]
    cases += [
        Case("EMG record starting at 1e6 s", record, files={"e.csv": _emg_record(1e6, 0.5)}),
        Case("EMG record shorter than the run", [*record, "--set", "solver.t_end=0.8"],
             files={"e.csv": _emg_record(0.0, 0.5)}),
        Case("C3D cut in half", ["run", par, *SHORT, "--set",
                                 'activation.emg={file="{dir}/c.c3d", mvc=1.0}'],
             files={"c.c3d": _c3d_cut()}),
        Case(".sto with time inf", ["run", par, *SHORT, "--set", 'activation.file="{dir}/a.sto"'],
             files={"a.sto": sto.format(t="inf", a="0.3").encode()}),
        Case(".sto with NaN", ["run", par, *SHORT, "--set", 'activation.file="{dir}/a.sto"'],
             files={"a.sto": sto.format(t="0.1", a="nan").encode()}),
        Case("activation table not covering the run (held, warned)",
             ["run", par, *SHORT, "--set", 'activation.file="{dir}/a.csv"'],
             files={"a.csv": b"time_s,activation\n0.005,0.2\n0.006,0.3\n"}),
        Case("stream empty", stream),
        Case("stream of one sample", stream, stdin="0.0,0.1\n"),
        Case("stream 1 ns apart", stream, stdin="0.0,0.1\n1e-9,0.2\n" + "".join(
            f"{0.001 + k / 2000:.6f},0.1\n" for k in range(40))),
        Case("stream with a gap", stream, stdin="".join(
            f"{k / 2000:.6f},0.1\n" for k in range(40)) + "".join(
            f"{0.03 + k / 2000:.6f},0.1\n" for k in range(40))),
        Case("register into a finished run's folder", ["register", par, "--target",
                                                       "{dir}/t.stl"], folder="old_run"),
        Case("bench --out /proc/x", ["bench", "--out", "/proc/muscle_fenics_x"]),
        Case("bench --t-end -1", ["bench", "--out", "{dir}/b", "--t-end", "-1"]),
    ]
    for damage in ("npz cut in half", "index without steps", "index with strings",
                   "index claiming more steps", "forces.csv deleted"):
        for ranks in (1, 2):
            cases.append(Case(f"--resume, {damage}" + (" (2 ranks)" if ranks > 1 else ""),
                              ["run", par, *RESUMABLE, "--resume"], ranks,
                              folder="checkpointed", damage=damage))
    return cases


RESUMABLE = ["--set", "solver.t_end=0.05", "--set", "output.checkpoint_every=3",
             "--set", "output.fields_every=0"]


def _damage(out: Path, damage: str, ranks: int) -> None:
    latest = out / "checkpoint" / "latest.json"
    meta = json.loads(latest.read_text())
    npz = out / "checkpoint" / meta["folder"] / f"rank_{ranks - 1}.npz"
    if damage == "npz cut in half":
        data = npz.read_bytes()
        npz.write_bytes(data[: len(data) // 2])
    elif damage == "index without steps":
        del meta["steps"]
    elif damage == "index with strings":
        meta["t"] = str(meta["t"])
    elif damage == "index claiming more steps":
        meta["steps"] += 1
    elif damage == "forces.csv deleted":
        (out / "forces.csv").unlink()
    if damage.startswith("index"):
        latest.write_text(json.dumps(meta))


def _two_boxes_stl() -> bytes:
    import meshio

    from muscle_fenics.meshes.box import box_surface

    v, t = box_surface((0.05, 0.02, 0.02))
    mesh = meshio.Mesh(np.vstack([v, v + [0.02, 0.01, 0.005]]), [("triangle",
                                                                 np.vstack([t, t + len(v)]))])
    with tempfile.TemporaryDirectory() as d:
        meshio.write(Path(d) / "two.stl", mesh)
        return (Path(d) / "two.stl").read_bytes()


def run_case(case: Case) -> Outcome:
    with tempfile.TemporaryDirectory() as tmp:
        d = Path(tmp)
        for name, data in (case.files or {}).items():
            (d / name).write_bytes(data)
        out = d / "out"
        if case.folder == "file":
            (d / "f").write_text("a file")
        args = [a.replace("{dir}", str(d)) for a in case.args]
        if args[0] == "run" and "--out" not in args:
            args += ["--out", str(out)]
        if args[0] == "register" and "--out" not in args:
            args += ["--out", str(out)]
        mpirun = ["mpirun", "--quiet", "--allow-run-as-root", "--oversubscribe", "-n",
                  str(case.ranks)] if case.ranks > 1 else []
        if case.folder == "old_run":
            prep = subprocess.run(_cli("run", str(SCENES / "muscle.toml"), *SHORT, "--quiet",
                                       "--out", str(out)), env=_env(), capture_output=True)
            assert prep.returncode == 0, prep.stderr
        if case.folder == "checkpointed":
            prep = subprocess.run([*mpirun, *_cli("run", str(SCENES / "parallel.toml"),
                                                  *RESUMABLE, "--quiet", "--out", str(out))],
                                  env=_env(), capture_output=True)
            assert prep.returncode == 0, prep.stderr
            _damage(out, case.damage, case.ranks)
        before = sorted(p.name for p in out.iterdir()) if out.exists() else None
        cmd = _cli(*args, "--quiet") if args[0] in ("run", "register") else _cli(*args)
        cmd = [*mpirun, *cmd]
        t0 = time.perf_counter()
        try:
            proc = subprocess.run(cmd, env=_env(), capture_output=True, text=True,
                                  timeout=LIMIT_S, input=case.stdin)
        except subprocess.TimeoutExpired:
            return Outcome(case.name, False, None, LIMIT_S, "hang (timeout)", "")
        seconds = time.perf_counter() - t0
        err = proc.stderr.strip()
        lines = [x for x in err.splitlines() if x.strip() and "WARNING" not in x
                 and "warning:" not in x]
        line = lines[-1] if lines else ""
        if "Traceback" in err:
            return Outcome(case.name, False, proc.returncode, seconds, "traceback", line)
        if proc.returncode == 2:
            if len(lines) != 1:
                return Outcome(case.name, False, 2, seconds, f"{len(lines)} error lines", line)
            after = sorted(p.name for p in out.iterdir()) if out.exists() else None
            if after != before:
                return Outcome(case.name, False, 2, seconds, "the refused run changed --out",
                               line)
            return Outcome(case.name, True, 2, seconds, "refused", line)
        if proc.returncode in (0, 1):
            try:
                s = json.loads((out / "summary.json").read_text())
            except (OSError, ValueError) as exc:
                return Outcome(case.name, False, proc.returncode, seconds,
                               f"no valid summary ({exc})", line)
            want = "ok" if proc.returncode == 0 else "failed"
            if s.get("status") != want:
                return Outcome(case.name, False, proc.returncode, seconds,
                               f"status {s.get('status')} with exit {proc.returncode}", line)
            return Outcome(case.name, True, proc.returncode, seconds, f"ran ({want})",
                           line or s.get("message", ""))
        return Outcome(case.name, False, proc.returncode, seconds, "unexpected exit code", line)


def _coarse() -> list[str]:
    """The coarse bipennate run's ``--set`` pairs: the paper's 20 trilinear hexes (the scene
    ships quadratic ones)."""
    from muscle_fenics.apps.bench import TRILINEAR_20

    return [a for s in TRILINEAR_20 for a in ("--set", s)]


INTERRUPT_ARGS = ["--set", "solver.t_end=3.0", "--set", "solver.dt=0.005",
                  "--set", "output.checkpoint_every=25", "--set", "output.fields_every=5"]


def interrupt_campaign(n: int, rng) -> list[dict]:
    from muscle_fenics.run.series import read_series

    scene = str(SCENES / "bipennate.toml")
    with tempfile.TemporaryDirectory() as tmp:  # the uninterrupted run: only its forces
        subprocess.run(_cli("run", scene, "--quiet", "--out", tmp, *_coarse(), *INTERRUPT_ARGS),
                       env=_env(), check=True, capture_output=True)
        reference = np.loadtxt(Path(tmp) / "forces.csv", delimiter=",", skiprows=1)
    scale = float(np.max(np.abs(reference[:, 2])))
    rows = []
    sigs = [signal.SIGINT, signal.SIGTERM, signal.SIGKILL]
    for i in range(n):
        sig = sigs[i % 3]
        delay = float(rng.uniform(0.3, 6.0))
        with tempfile.TemporaryDirectory() as tmp:
            d = Path(tmp) / "run"
            proc = subprocess.Popen(_cli("run", scene, "--quiet", "--out", str(d),
                                         *_coarse(), *INTERRUPT_ARGS), env=_env(),
                                    stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
            time.sleep(delay)
            proc.send_signal(sig)
            try:
                _, err = proc.communicate(timeout=LIMIT_S)
            except subprocess.TimeoutExpired:
                proc.kill()
                rows.append({"signal": sig.name, "delay_s": delay, "ok": False,
                             "why": "hang after the signal"})
                continue
            row = {"signal": sig.name, "delay_s": round(delay, 3), "exit": proc.returncode}
            problems = []
            if "Traceback" in err:
                problems.append("traceback")
            expected = {signal.SIGINT: 130, signal.SIGTERM: 143, signal.SIGKILL: -9}[sig]
            if proc.returncode == 0:
                row.update(ok=True, why="finished before the signal", finished_first=True)
                rows.append(row)
                continue
            if proc.returncode != expected:
                problems.append(f"exit {proc.returncode}")
            started = (d / "forces.csv").exists()
            row["rows_written"] = 0
            if started:
                f = np.loadtxt(d / "forces.csv", delimiter=",", skiprows=1, ndmin=2)
                row["rows_written"] = len(f)
                for name in ("fields", "fibers", "membrane"):
                    try:
                        s = read_series(d / f"{name}.xdmf")
                        if not np.all(np.diff(s.times) > 0):
                            problems.append(f"{name}: times not increasing")
                    except Exception as exc:  # the point of the campaign: report, go on
                        problems.append(f"{name} unreadable: {exc}")
                if sig != signal.SIGKILL:
                    s = json.loads((d / "summary.json").read_text())
                    if s["status"] != "interrupted":
                        problems.append(f"summary status {s['status']}")
                can_resume = (d / "checkpoint" / "latest.json").exists()
                row["resumed"] = can_resume
                if can_resume:
                    res = subprocess.run(_cli("run", scene, "--quiet", "--out", str(d),
                                              "--resume", *_coarse(), *INTERRUPT_ARGS), env=_env(),
                                         capture_output=True, text=True, timeout=LIMIT_S)
                    if res.returncode != 0:
                        problems.append(f"resume exit {res.returncode}: {res.stderr[-200:]}")
                    else:
                        g = np.loadtxt(d / "forces.csv", delimiter=",", skiprows=1)
                        dev = (float(np.max(np.abs(g[:, 2:4] - reference[:, 2:4]))) / scale
                               if g.shape == reference.shape else float("inf"))
                        row["resume_deviation"] = dev
                        if not dev <= 1e-12:
                            problems.append(f"resume deviates by {dev:.3g}")
            row["ok"] = not problems
            row["why"] = "; ".join(problems)
            rows.append(row)
            print(f"  interrupt {i + 1}/{n}: {sig.name} at {delay:.2f} s -> "
                  f"{'ok' if row['ok'] else row['why']}", flush=True)
    return rows


def checkpoint_cost(repeats: int) -> dict:
    scene = str(SCENES / "bipennate.toml")
    walls: dict[int, list[float]] = {0: [], 100: []}
    for _ in range(repeats):
        for every in (0, 100):
            with tempfile.TemporaryDirectory() as tmp:
                subprocess.run(_cli("run", scene, "--quiet", "--out", tmp, *_coarse(),
                                    "--set", "solver.t_end=5.0", "--set", "solver.dt=0.005",
                                    "--set", "output.fields_every=0", "--set",
                                    f"output.checkpoint_every={every}"),
                               env=_env(), check=True, capture_output=True)
                s = json.loads((Path(tmp) / "summary.json").read_text())
                walls[every].append(s["wall_s"] / s["n_steps"])
    m0, m1 = statistics.median(walls[0]), statistics.median(walls[100])
    return {"steps": 1000, "median_s_per_step_without": m0, "median_s_per_step_every_100": m1,
            "overhead_fraction": m1 / m0 - 1.0, "repeats": repeats}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results" / "robustness")
    ap.add_argument("--quick", action="store_true", help="a third of the cases, 6 interrupts")
    ap.add_argument("--interrupts", type=int, default=24)
    args = ap.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(2026)
    cases = schema_cases(rng) + file_cases()
    if args.quick:
        cases = cases[::3]
    print(f"{len(cases)} bad-input cases", flush=True)
    with ThreadPoolExecutor(max_workers=2) as pool:
        outcomes = list(pool.map(run_case, cases))
    bad = [o for o in outcomes if not o.ok]
    for o in bad:
        print(f"  FAIL {o.name}: {o.why}: {o.line}")
    interrupts = interrupt_campaign(6 if args.quick else args.interrupts, rng)
    cost = checkpoint_cost(1 if args.quick else 3)
    result = {
        "bad_inputs": {"cases": len(outcomes), "passed": len(outcomes) - len(bad),
                       "refused": sum(o.code == 2 for o in outcomes if o.ok),
                       "ran": sum(o.code in (0, 1) for o in outcomes if o.ok),
                       "tracebacks": sum(o.why == "traceback" for o in outcomes),
                       "hangs": sum(o.code is None for o in outcomes),
                       "outcomes": [asdict(o) for o in outcomes]},
        "interrupts": {"runs": sum(not r.get("finished_first") for r in interrupts),
                       "passed": sum(r["ok"] and not r.get("finished_first")
                                     for r in interrupts),
                       "resumed": sum(bool(r.get("resumed")) for r in interrupts),
                       "worst_resume_deviation": max(
                           [r.get("resume_deviation", 0.0) for r in interrupts] or [0.0]),
                       "rows": interrupts},
        "checkpoint_cost": cost,
    }
    (args.out / "robustness.json").write_text(json.dumps(result, indent=2) + "\n")
    (args.out / "robustness.md").write_text(report(result))
    print(report(result))


def report(r: dict) -> str:
    b, i, c = r["bad_inputs"], r["interrupts"], r["checkpoint_cost"]
    lines = [
        "# Robustness campaign (benchmarks/robustness.py)", "",
        "| campaign | cases | passed | notes |", "|---|---|---|---|",
        f"| bad inputs | {b['cases']} | {b['passed']} | {b['refused']} refused with one line "
        f"(exit 2), {b['ran']} ran to a valid summary; {b['tracebacks']} tracebacks, "
        f"{b['hangs']} hangs |",
        f"| interrupts (SIGINT / SIGTERM / SIGKILL at random times) | {i['runs']} | "
        f"{i['passed']} | {i['resumed']} resumed from their checkpoint; worst deviation of "
        f"the resumed forces {i['worst_resume_deviation']:.1e} (relative) |",
        f"| checkpoint cost, coarse bipennate, every 100 steps | {c['repeats']} × 2 runs of "
        f"{c['steps']} steps | — | {1e3 * c['median_s_per_step_without']:.3g} → "
        f"{1e3 * c['median_s_per_step_every_100']:.3g} ms/step (medians): "
        f"{100 * c['overhead_fraction']:+.1f} % |",
        "", "## Bad inputs", "", "| case | outcome | exit | message |", "|---|---|---|---|",
    ]
    for o in b["outcomes"]:
        msg = o["line"].replace("|", "\\|")[:160]
        lines.append(f"| `{o['name']}` | {'ok' if o['ok'] else 'FAIL: ' + o['why']} | "
                     f"{o['code']} | {msg} |")
    lines += ["", "## Interrupts", "", "| signal | after (s) | exit | rows written | resumed | "
              "resume deviation | outcome |", "|---|---|---|---|---|---|---|"]
    for row in i["rows"]:
        dev = row.get("resume_deviation")
        lines.append(f"| {row['signal']} | {row['delay_s']} | {row.get('exit')} | "
                     f"{row.get('rows_written', '')} | {row.get('resumed', '')} | "
                     f"{'' if dev is None else f'{dev:.1e}'} | "
                     f"{'ok' if row['ok'] else row['why']} |")
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    main()
