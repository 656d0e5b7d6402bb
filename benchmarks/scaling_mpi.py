"""MPI scaling of the reference: the parallel muscle's O-grid at several sizes on 1 and 2 ranks.

    python benchmarks/scaling_mpi.py --out benchmarks/results/scaling_mpi [--sizes 0.005 0.0032]

Each case is one ``muscle-fenics run`` (``mpirun -n N`` for N > 1) of the reference with the
activation ramped 0 → 0.5 over the run, ``newton``, Δt = 5 ms, ``--steps`` steps, no field
output, with PETSc's event log: time per step split into assembly (residual and Jacobian
callbacks), preconditioner set-up (the factorisation) and solve (triangular solves and Krylov
work), Newton and Krylov iterations, peak resident memory per rank (``/usr/bin/time``, the
largest rank). Strong scaling: the same size on 1 and 2 ranks (efficiency = t1 / (2 t2));
weak scaling: the per-rank work grows with the size.

The exact command a cluster user runs is printed with each row (one scene file, no code
change). Writes ``scaling_mpi.json`` and ``scaling_mpi.md``.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SCENE = ROOT / "demos" / "scenes" / "parallel.toml"


def sets(h: float, steps: int) -> list[str]:
    t_end = 0.005 * steps
    return ["model.kind=\"reference\"", f"reference.cell_size={h}", "solver.dt=0.005",
            f"solver.t_end={t_end}", f"activation.ramp={{t0=0.0, t1={t_end}, a0=0.0, a1=0.5}}",
            "output.fields_every=0", "solver.scheme=\"newton\""]


def run(h: float, ranks: int, steps: int) -> dict:
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "out"
        args = [sys.executable, "-m", "muscle_fenics.apps.cli", "run", str(SCENE), "--out",
                str(out), "--quiet", "--max-memory", "22G"]
        for s in sets(h, steps):
            args += ["--set", s]
        cmd = ["/usr/bin/time", "-f", "peak_kb=%M", *args]
        if ranks > 1:
            cmd = ["mpirun", "--quiet", "--allow-run-as-root", "--oversubscribe", "-n",
                   str(ranks), "/usr/bin/time", "-f", "peak_kb=%M", *args]
        env = dict(os.environ, PYTHONPATH=str(ROOT), MUSCLE_FENICS_PETSC_LOG="1",
                   OMP_NUM_THREADS="1", OPENBLAS_NUM_THREADS="1")
        proc = subprocess.run(cmd, capture_output=True, text=True, env=env)
        peaks = [int(k) for k in re.findall(r"peak_kb=(\d+)", proc.stderr)]
        try:
            s = json.loads((out / "summary.json").read_text())
        except (OSError, ValueError):
            return {"cell_size_m": h, "ranks": ranks, "status": "failed",
                    "message": proc.stderr[-400:]}
    n = max(s["n_steps"], 1)
    events = s.get("petsc_events_s", {})
    return {
        "cell_size_m": h, "ranks": ranks, "dofs": s["n_dofs"], "status": s["status"],
        "s_per_step": s["wall_s"] / n,
        "assembly_s_per_step": events.get("SNESFunctionEval", 0.0) / n
        + events.get("SNESJacobianEval", 0.0) / n,
        "setup_s_per_step": events.get("PCSetUp", 0.0) / n,
        "solve_s_per_step": events.get("KSPSolve", 0.0) / n,
        "newton_per_step": s["newton_iterations"] / n,
        "krylov_per_newton": s["ksp_iterations"] / max(s["newton_iterations"], 1),
        "peak_MB_per_rank": max(peaks) / 1024 if peaks else None,
        "peak_tendon_force_N": s["peak_tendon_force_N"],
        "command": (f"mpirun -n {ranks} muscle-fenics run demos/scenes/parallel.toml --out DIR "
                    + " ".join(f"--set '{x}'" for x in sets(h, steps))),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results" / "scaling_mpi")
    ap.add_argument("--sizes", type=float, nargs="+", default=[0.005, 0.0032])
    ap.add_argument("--steps", type=int, default=4)
    args = ap.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    rows = []
    for h in args.sizes:
        for ranks in (1, 2):
            row = run(h, ranks, args.steps)
            rows.append(row)
            print(json.dumps(row), flush=True)
    for r in rows:
        if r["ranks"] == 2 and r["status"] == "ok":
            one = next((q for q in rows if q["ranks"] == 1 and q["cell_size_m"] == r[
                "cell_size_m"] and q["status"] == "ok"), None)
            if one:
                r["parallel_efficiency"] = one["s_per_step"] / (2 * r["s_per_step"])
                r["force_vs_serial"] = abs(r["peak_tendon_force_N"] / one[
                    "peak_tendon_force_N"] - 1.0)
    (args.out / "scaling_mpi.json").write_text(json.dumps(rows, indent=2) + "\n")
    lines = ["| cell size | dofs | ranks | s/step | assembly | PC set-up | solve | Newton/step "
             "| Krylov/Newton | peak MB/rank | efficiency | force vs 1 rank |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        if r["status"] != "ok":
            lines.append(f"| {r['cell_size_m'] * 1e3:g} mm | — | {r['ranks']} | failed | "
                         "| | | | | | | |")
            continue
        eff = r.get("parallel_efficiency")
        dev = r.get("force_vs_serial")
        lines.append(
            f"| {r['cell_size_m'] * 1e3:g} mm | {r['dofs']} | {r['ranks']} | "
            f"{r['s_per_step']:.2f} | {r['assembly_s_per_step']:.2f} | "
            f"{r['setup_s_per_step']:.2f} | {r['solve_s_per_step']:.2f} | "
            f"{r['newton_per_step']:.1f} | {r['krylov_per_newton']:.1f} | "
            f"{r['peak_MB_per_rank']:.0f} | {'' if eff is None else f'{100 * eff:.0f} %'} | "
            f"{'' if dev is None else f'{dev:.1e}'} |")
    (args.out / "scaling_mpi.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
