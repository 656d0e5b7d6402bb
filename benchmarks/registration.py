"""Registration benchmark: the shipped bipennate model onto the shipped rectus-femoris target
(``meshes/rectus_femoris.stl``) on grids of 18, 40, 150 and 600 cells, default settings.

    python benchmarks/registration.py --out benchmarks/results [--cells 18 40 150 600]

For each grid, in its own process: the final two-sided surface distances (mean, 95th
percentile, max; muscle → target and target → muscle), the registered volume against the
target's, the smallest det F over the Gauss points, Newton iterations, stages and the wall
time (set-up included). Writes ``registration.json`` and ``registration.md``.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
CELLS = (18, 40, 150, 600)

_CASE = """
import json, sys, time, logging
logging.getLogger().addFilter(lambda r: r.levelno >= logging.WARNING)
t0 = time.perf_counter()
from muscle_fenics.apps.personalise import personalise
from muscle_fenics.config.scene import load_scene
scene = load_scene(sys.argv[1], ["grid.degree=1", "grid.element=lagrange",
                                 f"grid.cells={sys.argv[2]}"])
s = personalise(scene, sys.argv[3], sys.argv[4], log=lambda m: None)
s["total_s"] = time.perf_counter() - t0
import csv
rows = list(csv.DictReader(open(sys.argv[3] + "/registration.csv")))
s["stages"] = len(rows) - 1
s["newton_total"] = sum(int(r["newton_iterations"]) for r in rows)
print("RESULT" + json.dumps(s))
"""


def run_case(cells: int) -> dict:
    with tempfile.TemporaryDirectory() as tmp:
        proc = subprocess.run(
            [sys.executable, "-c", _CASE, str(ROOT / "demos" / "scenes" / "bipennate.toml"),
             str(cells), tmp, str(ROOT / "meshes" / "rectus_femoris.stl")],
            capture_output=True, text=True)
    for line in proc.stdout.splitlines():
        if line.startswith("RESULT"):
            return json.loads(line[6:])
    return {"failed": (proc.stderr.strip().splitlines() or ["no output"])[-1]}


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results")
    parser.add_argument("--cells", nargs="+", type=int, default=list(CELLS))
    args = parser.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    results = {}
    for c in args.cells:
        results[c] = run_case(c)
        print(c, results[c], flush=True)
    (args.out / "registration.json").write_text(json.dumps(results, indent=1))
    lines = ["| grid.cells | hexes | mean / 95 % / max, muscle → target (mm) | mean / 95 % / "
             "max, target → muscle (mm) | volume vs target | min det F | stages | Newton "
             "its | wall (s) |", "|---|---|---|---|---|---|---|---|---|"]
    for c, r in results.items():
        if "failed" in r:
            lines.append(f"| {c} | — | failed: {r['failed'][:80]} | | | | | | |")
            continue
        dv = r["volume_m3"] / r["target_volume_m3"] - 1
        lines.append(
            f"| {c} | {r['n_cells']} | {r['mean_forward_mm']:.3f} / {r['p95_forward_mm']:.3f} /"
            f" {r['max_forward_mm']:.3f} | {r['mean_backward_mm']:.3f} / "
            f"{r['p95_backward_mm']:.3f} / {r['max_backward_mm']:.3f} | {100 * dv:+.2f} % | "
            f"{r['min_det_F']:.3f} | {r['stages']} | {r['newton_total']} | "
            f"{r['total_s']:.1f} |")
    (args.out / "registration.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
