"""The embedded model's cost over grid sizes: the three shipped scenes from ≈20 to ≈650 hexes.

    python benchmarks/size_sweep.py --out benchmarks/results [--arch parallel pennate bipennate]
                                    [--cells 18 80 150 608] [--repeats 3]

Every case follows the verification protocol (muscle_fenics/apps/bench.py: the shipped scene,
both tendon ends fixed, activation ramped 0 → 0.5 in 0.1 s and held to 0.2 s, Δt = 5 ms, 40
steps) in its own process, with ``newton`` and with ``linearized``, and the bare matrix on
the same grid (fibers inactive, no sheets, no tendon springs, the insertion pulled 5 mm in
0.1 s; ``newton``) for the cost of one Newton iteration of the matrix alone. Reported per
scene and grid: steps/s (median over the repeats, set-up and compilation excluded), Newton
iterations per step (median over the steps, and the first step's), the cost of one Newton
iteration and its ratio to the bare matrix's, the per-model clocks (ms per step, ``newton``),
and how far ``linearized``'s peak tendon force is from ``newton``'s. All cases of one call run
one after the other on one core, so that the ratios come from one run. Writes
DIR/size_sweep.json (cases not asked for are kept from it) and DIR/size_sweep.md.
"""

from __future__ import annotations

import argparse
import json
import platform
import statistics
import time
from pathlib import Path

from muscle_fenics.apps.bench import TRILINEAR_20, _case_in_subprocess

ARCHS = ("parallel", "pennate", "bipennate")
CELLS = (18, 80, 150, 608)
BARE = ("activation.ramp={t0=0.0, t1=0.1, a0=0.0, a1=0.0}", "membrane.enabled=false",
        "tendon_springs.enabled=false", "boundary.ramp_time=0.1",
        "boundary.insertion_displacement=[0.005, 0.0, 0.0]")
"""The bare matrix: the same scene and grid without active fibers, sheets or springs."""


def _run(arch: str, overrides: list[str]) -> dict:
    try:
        return _case_in_subprocess(arch, overrides)
    except RuntimeError as exc:  # a crash is recorded, not fatal
        return {"status": "crashed", "message": str(exc)[-300:]}


def measure(arch: str, cells: int, repeats: int) -> dict:
    """The three cases of one scene and grid, ``repeats`` times each."""
    grid = [*TRILINEAR_20, f"grid.cells={cells}"]
    runs = {"newton": [], "linearized": [], "bare": []}
    for _ in range(repeats):
        runs["newton"].append(_run(arch, [*grid, "solver.scheme=newton"]))
        runs["linearized"].append(_run(arch, [*grid, "solver.scheme=linearized"]))
        runs["bare"].append(_run(arch, [*grid, "solver.scheme=newton", *BARE]))
    return {k: [_slim(r) for r in v] for k, v in runs.items()}


def _slim(r: dict) -> dict:
    keep = ("status", "message", "n_cells", "n_dofs", "ms_per_step", "steps_per_s", "peak_N",
            "newton", "newton_per_step", "rebuilds", "cost_ms_per_step")
    return {k: r[k] for k in keep if k in r}


def summarise(case: dict) -> dict | None:
    """Medians over the repeats of one scene and grid (None if ``newton`` never ran)."""
    ok = {k: [r for r in v if r.get("status") == "ok"] for k, v in case.items()}
    if not ok["newton"]:
        return None
    new, lin, bare = ok["newton"], ok["linearized"], ok["bare"]
    per_step = new[0]["newton_per_step"]
    ms_it = statistics.median(r["ms_per_step"] / statistics.mean(r["newton_per_step"])
                              for r in new)
    bare_it = (statistics.median(r["ms_per_step"] / statistics.mean(r["newton_per_step"])
                                 for r in bare) if bare else float("nan"))
    out = {"hexes": new[0]["n_cells"], "dofs": new[0]["n_dofs"],
           "newton_steps_per_s": statistics.median(r["steps_per_s"] for r in new),
           "newton_its_median": statistics.median(per_step), "first_step_its": per_step[0],
           "ms_per_newton_it": ms_it, "bare_ms_per_newton_it": bare_it,
           "ratio_to_bare": ms_it / bare_it,
           "cost_ms_per_step": new[-1].get("cost_ms_per_step", {}),
           "linearized": "ok" if lin else (case["linearized"][0].get("message", "")[:120]
                                           or "failed")}
    if lin:
        out["linearized_steps_per_s"] = statistics.median(r["steps_per_s"] for r in lin)
        out["linearized_force_vs_newton"] = lin[0]["peak_N"] / new[0]["peak_N"] - 1.0
    return out


def write_markdown(table: dict, out: Path) -> None:
    lines = ["Regenerate: `python benchmarks/size_sweep.py --out benchmarks/results` (protocol "
             "in the script's docstring); " + table["machine"] + ".", "",
             "| scene | hexes | dofs | steps/s `newton` / `linearized` | Newton its/step "
             "(median; first step) | ms per Newton iteration | × bare matrix | `linearized` "
             "peak vs `newton` |", "|---" * 8 + "|"]
    costs = []
    for key, case in table["cases"].items():
        s = summarise(case)
        arch = key.split("|")[0]
        if s is None:
            lines.append(f"| {arch} | — | — | failed | | | | |")
            continue
        lin = (f"{s['linearized_steps_per_s']:.1f}" if "linearized_steps_per_s" in s
               else "failed")
        diff = (f"{100 * s['linearized_force_vs_newton']:+.2f} %"
                if "linearized_force_vs_newton" in s else s["linearized"])
        lines.append(f"| {arch} | {s['hexes']} | {s['dofs']} | {s['newton_steps_per_s']:.1f} "
                     f"/ {lin} | {s['newton_its_median']:g}; {s['first_step_its']} | "
                     f"{s['ms_per_newton_it']:.2f} | {s['ratio_to_bare']:.1f} | {diff} |")
        costs.append((arch, s))
    models = sorted({m for _, s in costs for m in s["cost_ms_per_step"]})
    lines += ["", "What each model costs per step (ms, `newton`, the stepper's clocks):", "",
              "| scene | hexes | " + " | ".join(models) + " |", "|---" * (len(models) + 2) + "|"]
    for arch, s in costs:
        c = s["cost_ms_per_step"]
        lines.append(f"| {arch} | {s['hexes']} | "
                     + " | ".join(f"{c[m]:.1f}" if m in c else "—" for m in models) + " |")
    (out / "size_sweep.md").write_text("\n".join(lines) + "\n")


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("--out", type=Path, default=Path("benchmarks/results"))
    parser.add_argument("--arch", nargs="+", default=list(ARCHS), choices=list(ARCHS))
    parser.add_argument("--cells", nargs="+", type=int, default=list(CELLS))
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    path = args.out / "size_sweep.json"
    stored = json.loads(path.read_text())["cases"] if path.exists() else {}
    table = {"machine": f"{platform.processor() or platform.machine()}, "
                        f"{time.strftime('%Y-%m-%d')}, one core, {args.repeats} repeats",
             "cases": stored}  # the cases asked for are measured again, the others kept
    for arch in args.arch:
        for cells in args.cells:
            table["cases"][f"{arch}|{cells}"] = measure(arch, cells, args.repeats)
            path.write_text(json.dumps(table, indent=1))
            write_markdown(table, args.out)
            print(f"{arch} {cells}: done", flush=True)


if __name__ == "__main__":
    main()
