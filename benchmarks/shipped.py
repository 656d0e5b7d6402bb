"""The shipped scenes as a user runs them: each scene to its t_end, as shipped, in its own process.

    python benchmarks/shipped.py --out benchmarks/results [--scenes parallel pennate ...]
                                 [--repeats 3]

One core per run, one run at a time (the ratios come from one call). Reported per scene: its
grid (hexes, dofs, element), steps/s (stepping wall time over the steps; set-up and the
loading of the compiled kernels excluded; median over the repeats), the real-time factor at
its Δt, Newton iterations per step, Δt cut-backs, the peak tendon force and the process's peak
resident memory. Writes DIR/shipped.json and DIR/shipped.md.
"""

from __future__ import annotations

import argparse
import json
import platform
import resource
import statistics
import subprocess
import sys
import time
from pathlib import Path

SCENES = Path(__file__).resolve().parents[1] / "demos" / "scenes"
DEFAULT = ("parallel", "pennate", "bipennate", "emg_bipennate")


def one(name: str) -> dict:
    """Run ``name`` as shipped (no outputs written) in this process."""
    from muscle_fenics.apps.bench import run_scene
    from muscle_fenics.config.scene import load_scene
    from muscle_fenics.core.options import HexElement

    grid = load_scene(SCENES / f"{name}.toml").grid
    element = ("trilinear" if grid.degree == 1 else grid.element.value
               if grid.element == HexElement.SERENDIPITY else "triquadratic")
    r = run_scene(SCENES / f"{name}.toml", ["output.fields_every=0"])
    steps = round(float(r["times"][-1]) / r["dt_s"]) if r["times"] else 0
    return {"scene": name, "element": element, "status": r["status"], "message": r["message"],
            "scheme": r["scheme"], "dt_s": r["dt_s"], "n_cells": r["n_cells"],
            "n_dofs": r["n_dofs"], "steps": steps, "substeps": len(r["times"]),
            "steps_per_s": r["steps_per_s"], "newton": r["newton"], "peak_N": r["peak_N"],
            "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0}


def _in_subprocess(name: str) -> dict:
    proc = subprocess.run([sys.executable, __file__, "--one", name], capture_output=True,
                          text=True)
    if proc.returncode != 0:
        return {"scene": name, "status": "crashed", "message": proc.stderr[-500:]}
    return json.loads(proc.stdout.strip().splitlines()[-1])


def table(rows: list[dict]) -> str:
    lines = ["| scene | grid | dofs | scheme | steps/s (median) | × real time | Newton its/step "
             "| Δt cut-backs | peak tendon force | peak memory |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        if r["status"] != "ok":
            lines.append(f"| {r['scene']} | {r['status']}: {r['message'][:80]} |")
            continue
        lines.append(
            f"| {r['scene']} | {r['n_cells']} {r['element']} hexes | {r['n_dofs']} "
            f"| {r['scheme']} | {r['steps_per_s']:.3g} | {r['steps_per_s'] * r['dt_s']:.2g} "
            f"| {r['newton'] / max(r['substeps'], 1):.2f} | {r['substeps'] - r['steps']} "
            f"| {r['peak_N']:.2f} N | {r['peak_rss_mb']:.0f} MB |")
    return "\n".join(lines)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", type=Path, default=Path("benchmarks/results"))
    ap.add_argument("--scenes", nargs="+", default=list(DEFAULT))
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--one", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.one:
        print(json.dumps(one(args.one)))
        return
    rows = []
    for name in args.scenes:
        runs = [_in_subprocess(name) for _ in range(args.repeats)]
        ok = [r for r in runs if r["status"] == "ok"]
        row = dict(ok[0] if ok else runs[0])
        if ok:
            row["steps_per_s_runs"] = [r["steps_per_s"] for r in ok]
            row["steps_per_s"] = statistics.median(row["steps_per_s_runs"])
        rows.append(row)
        print(table([row]).splitlines()[-1], flush=True)
    args.out.mkdir(parents=True, exist_ok=True)
    meta = {"date": time.strftime("%Y-%m-%d"),
            "machine": platform.processor() or platform.machine(), "repeats": args.repeats}
    (args.out / "shipped.json").write_text(json.dumps({"meta": meta, "rows": rows}, indent=1))
    (args.out / "shipped.md").write_text(
        f"Shipped scenes as shipped ({meta['date']}, one core, medians of {args.repeats}):\n\n"
        + table(rows) + "\n")


if __name__ == "__main__":
    main()
