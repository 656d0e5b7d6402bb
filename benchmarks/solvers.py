"""The embedded model's solver settings, each against the one before, on the three shipped
scenes from 20 to 656 hexes.

    python benchmarks/solvers.py --out benchmarks/results/solvers [--grids 18 80 150 608]
                                 [--arch parallel pennate bipennate] [--repeats 3]

Protocol: the verification protocol (muscle_fenics/apps/bench.py: a ramped 0 → 0.5 in 0.1 s, held
to 0.2 s, Δt = 5 ms, both tendon ends fixed), ``newton`` and ``linearized``. Settings, each
adding one change to the one before:

- ``previous``: PETSc's own LU with its default nested-dissection ordering below 3 000 dofs,
  Newton's linear solves to 1e-8 with a kept factorisation (the settings before this
  benchmark);
- ``mumps``: MUMPS above 700 dofs, PETSc's LU with reverse Cuthill–McKee below;
- ``default``: as ``mumps``, Newton's linear solves with a kept factorisation to 1e-4
  (``solver.newton_forcing``; the shipped settings);
- ``rtol 1e-6``: as ``default``, Newton's relative tolerance 1e-6 instead of 1e-9 (a choice
  a scene may make; not the default: quasi-static scenes that reach a load in one step then
  miss the closed forms by 1e-6).

Each case runs in its own process, the settings of one grid one after the other (machine
drift hits them alike), ``--repeats`` runs each (the median is reported). Reported: steps/s,
the median and mean Newton iterations per step, factorisations, the tendon force at 0.2 s and
its change against ``previous``, the per-model cost per step. Writes DIR/solvers.json and
DIR/solvers.md.
"""

from __future__ import annotations

import argparse
import json
import platform
import time
from pathlib import Path

import numpy as np

from muscle_fenics.apps.bench import TRILINEAR_20, _case_in_subprocess

PREVIOUS_LU = 'solver.petsc={pc_factor_mat_solver_type="petsc", pc_factor_mat_ordering_type="nd"}'
SETTINGS = {
    "previous": [PREVIOUS_LU, "solver.newton_forcing=1e-8"],
    "mumps": ["solver.newton_forcing=1e-8"],
    "default": [],
    "rtol 1e-6": ["solver.newton_rtol=1e-6"],
}
"""The settings, each one change on top of the one before (all grids here have < 3 000
dofs, where the previous code chose PETSc's LU with nested dissection)."""
SCHEMES = {"newton": tuple(SETTINGS), "linearized": ("previous", "default")}
"""The linearized scheme's one solve is not Newton's: only its fallback sees the forcing term."""


def run(out: Path, archs, grids, repeats: int) -> dict:
    path = out / "solvers.json"
    stored = json.loads(path.read_text()) if path.exists() else {"runs": {}}
    runs = stored["runs"]
    for arch in archs:
        for cells in grids:
            for scheme, settings in SCHEMES.items():
                for _ in range(repeats):  # the settings alternate: drift hits them alike
                    for setting in settings:
                        key = f"{arch} {cells} {scheme} {setting}"
                        if len(runs.get(key, {}).get("steps_per_s_runs", [])) >= repeats:
                            continue
                        r = _case_in_subprocess(arch, [*TRILINEAR_20, f"grid.cells={cells}",
                                                       f"solver.scheme={scheme}",
                                                       *SETTINGS[setting]])
                        rates = runs.get(key, {}).get("steps_per_s_runs", []) + [
                            r["steps_per_s"]]
                        runs[key] = {"arch": arch, "grid_cells": cells, "scheme": scheme,
                                     "setting": setting, **{k: r[k] for k in (
                                         "status", "message", "n_cells", "n_dofs", "newton",
                                         "forces", "times", "cost_ms_per_step",
                                         "newton_per_step", "rebuilds")},
                                     "steps_per_s_runs": rates,
                                     "steps_per_s": float(np.median(rates))}
                        print(f"{key}: {r['steps_per_s']:.2f} steps/s, {r['newton']} its, "
                              f"{r['status']}", flush=True)
                    stored["meta"] = {"machine": platform.processor() or platform.machine(),
                                      "python": platform.python_version(),
                                      "date": time.strftime("%Y-%m-%d")}
                    path.write_text(json.dumps(stored, indent=1))
    return stored


def markdown(stored: dict, path: Path) -> None:
    runs = stored["runs"]
    lines = ["| scene | hexes | dofs | scheme | setting | steps/s | × previous | Newton its/step "
             "(median / mean) | factorisations | force at 0.2 s (N) | change |",
             "|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in runs.values():
        base = runs[f"{r['arch']} {r['grid_cells']} {r['scheme']} previous"]
        ok = r["status"] == "ok" and base["status"] == "ok"
        speed = f"{r['steps_per_s'] / base['steps_per_s']:.2f}" if ok else "—"
        change = (f"{abs(r['forces'][-1] - base['forces'][-1]) / abs(base['forces'][-1]):.1e}"
                  if ok else "—")
        its = r["newton_per_step"]
        status = "" if r["status"] == "ok" else f" (failed at t = {r['times'][-1]:.3f} s)" \
            if r["times"] else " (failed)"
        lines.append(
            f"| {r['arch']} | {r['n_cells']} | {r['n_dofs']} | {r['scheme']} | {r['setting']} | "
            f"{r['steps_per_s']:.1f}{status} | {speed} | {np.median(its):.0f} / "
            f"{np.mean(its):.2f} | {r['rebuilds']} | {r['forces'][-1]:.4f} | {change} |")
    models = ["matrix", "fibers", "ghost_penalty", "membrane", "tendon_springs", "solver"]
    lines += ["", "Cost per step (ms, the stepper's clocks):", "",
              "| scene | hexes | scheme | setting | " + " | ".join(models) + " |",
              "|---|---|---|---|" + "---|" * len(models)]
    for r in runs.values():
        c = r["cost_ms_per_step"]
        lines.append(f"| {r['arch']} | {r['n_cells']} | {r['scheme']} | {r['setting']} | "
                     + " | ".join(f"{c.get(m, 0.0):.1f}" for m in models) + " |")
    path.write_text("\n".join(lines) + "\n")


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--out", type=Path, default=Path("benchmarks/results/solvers"))
    parser.add_argument("--arch", nargs="+", default=["parallel", "pennate", "bipennate"])
    parser.add_argument("--grids", nargs="+", type=int, default=[18, 80, 150, 608])
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    stored = run(args.out, args.arch, args.grids, args.repeats)
    markdown(stored, args.out / "solvers.md")


if __name__ == "__main__":
    main()
