"""Step-rate benchmark of the embedded model: bipennate, 150 fibers × 20 segments, the shipped
coarse grid (≈18 hexes, tendon-aligned, anchored ends, ghost penalty), tendon springs, with
and without the aponeurosis membrane (3 sheets of 12 × 6 × 2 triangles), both tendon ends
fixed, constant activation 0.2, fields off; also with the 3×3×3 deviatoric rule.

    python benchmarks/run.py --out benchmarks/results [--repeats 3] [--steps 200]

For each case the scene is built once (compilation and set-up excluded), then stepped
``--steps`` times per repeat from the rest state; the median steps/s over the repeats is
reported, with the bare matrix (the same grid without fibers and springs, pulled instead by the
demo's transverse point load so that it deforms) measured in the same run for the ratio.
Writes DIR/bench.json and DIR/bench.md (with what each model costs per step, from the
stepper's clocks). One MPI rank.
"""

from __future__ import annotations

import argparse
import json
import platform
import statistics
import time
import tomllib
from pathlib import Path

from muscle_fenics.apps.bench import TRILINEAR_20
from muscle_fenics.apps.simulation import build
from muscle_fenics.config.scene import apply_overrides, scene_from_dict
from muscle_fenics.stepping.report import StepFailure

SCENES = Path(__file__).resolve().parents[1] / "demos" / "scenes"

CASES = [  # (name, overrides, keep the fibers, springs and membrane)
    ("bipennate 150×20 + membrane, linearized", ["solver.scheme=linearized"], True),
    ("bipennate 150×20 + membrane, newton", ["solver.scheme=newton"], True),
    ("bipennate 150×20 + membrane, 3×3×3 points, linearized",
     ["solver.scheme=linearized", "grid.quadrature_points=3"], True),
    ("bipennate 150×20 + membrane, 3×3×3 points, newton",
     ["solver.scheme=newton", "grid.quadrature_points=3"], True),
    ("bipennate 150×20, linearized", ["solver.scheme=linearized", "membrane.enabled=false"],
     True),
    ("bipennate 150×20, linearized, no safeguard",
     ["solver.scheme=linearized", "solver.max_residual_growth=0", "membrane.enabled=false"],
     True),
    ("bipennate 150×20, newton", ["solver.scheme=newton", "membrane.enabled=false"], True),
    ("bipennate 150×20, no springs, linearized",
     ["solver.scheme=linearized", "membrane.enabled=false", "tendon_springs.enabled=false"], True),
    ("bipennate 150×20, no springs, fv none, linearized",
     ["solver.scheme=linearized", "membrane.enabled=false", "tendon_springs.enabled=false",
      "fibers.force_velocity=none"], True),
    ("bare matrix, linearized", ["solver.scheme=linearized"], False),
    ("bare matrix, newton", ["solver.scheme=newton"], False),
]


def measure(overrides, with_fibers, steps, repeats):
    base = [*TRILINEAR_20, "activation.constant=0.2", "output.fields_every=0", "solver.dt=0.005",
            f"solver.t_end={steps * 0.005}", "boundary.ramp_time=0.1"]
    path = SCENES / ("bipennate.toml" if with_fibers else "muscle.toml")
    data = apply_overrides(tomllib.loads(path.read_text()), base + overrides)
    scene = scene_from_dict(data, path)
    rates, info = [], {}
    for _ in range(repeats):
        sim = build(scene)
        t0 = time.perf_counter()
        try:
            for k in range(steps):
                sim.stepper.advance(k * 0.005, (k + 1) * 0.005)
                sim.tendon_forces()
        except StepFailure as exc:
            return None, [], {"failed": str(exc)}
        rates.append(steps / (time.perf_counter() - t0))
        info = {"n_cells": sim.disc.summary.n_cells, "n_dofs": sim.n_dofs,
                "n_segments": len(sim.fibers.fibers.segments) if sim.fibers else 0,
                "newton_per_step": sim.stepper.total_newton / steps,
                "cost_ms_per_step": sim.stepper.cost_per_step(steps)}
    return statistics.median(rates), rates, info


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("--out", type=Path, default=Path("benchmarks/results"))
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--steps", type=int, default=200)
    args = parser.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    rows = []
    for name, overrides, with_fibers in CASES:
        median, rates, info = measure(overrides, with_fibers, args.steps, args.repeats)
        scheme = next(o.split("=")[1] for o in overrides if o.startswith("solver.scheme"))
        rows.append({"case": name, "scheme": scheme, "steps_per_s": median, "repeats": rates,
                     **info})
        print(f"{name:32s} {median or 0.0:7.1f} steps/s  {info}", flush=True)
    bare = {"linearized": rows[-2]["steps_per_s"], "newton": rows[-1]["steps_per_s"]}
    for r in rows:
        r["cost_vs_bare_matrix"] = bare[r["scheme"]] / r["steps_per_s"] \
            if r["steps_per_s"] else None
    meta = {"machine": platform.processor() or platform.machine(), "python":
            platform.python_version(), "date": time.strftime("%Y-%m-%d"), "ranks": 1}
    (args.out / "bench.json").write_text(json.dumps({"meta": meta, "rows": rows}, indent=2))
    lines = ["| case | hexes | segments | steps/s (median) | Newton its/step | × bare matrix |",
             "|---|---|---|---|---|---|"]
    for r in rows:
        if r["steps_per_s"] is None:
            lines.append(f"| {r['case']} | — | — | failed: {r['failed'][:70]}… | — | — |")
            continue
        lines.append(f"| {r['case']} | {r['n_cells']} | {r['n_segments']} | "
                     f"{r['steps_per_s']:.0f} | {r['newton_per_step']:.2f} | "
                     f"{r['cost_vs_bare_matrix']:.1f} |")
    models = ["fibers", "tendon_springs", "membrane", "supports", "ghost_penalty", "matrix",
              "inertia", "point_loads", "solver"]
    lines += ["", "What each model costs per step (ms, the stepper's clocks, last repeat; — : not "
              "assembled):", "", "| case | " + " | ".join(models) + " |",
              "|---|" + "---|" * len(models)]
    for r in rows:
        if r["steps_per_s"] is None:
            continue
        c = r["cost_ms_per_step"]
        lines.append(f"| {r['case']} | " + " | ".join(
            f"{c[m]:.2f}" if m in c else "—" for m in models) + " |")
    (args.out / "bench.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
