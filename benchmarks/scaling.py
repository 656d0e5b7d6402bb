"""Cost against fiber segments (issue 5 §5): is the embedded model linear in segments?

    python benchmarks/scaling.py --out benchmarks/results [--max-segments 300000]

The bipennate scene on its ≈18 hexes, fibers × segments from 150 × 20 (3 k) to 3000 × 100
(300 k) with F0 held at 1000 N, `linearized`, a = 0.2, membrane and springs off; per case the
median time per step over 3 repeats of 10 steps after 2 warm-up steps, minus the bare matrix's
(one inactive one-segment fiber on the same grid), and the exponent p of a least-squares fit
t_fibers ∝ segments^p. Writes DIR/scaling.json and DIR/scaling.md.
"""

from __future__ import annotations

import argparse
import json
import statistics
import time
from pathlib import Path

import numpy as np

from muscle_fenics.apps.bench import TRILINEAR_20
from muscle_fenics.apps.simulation import build
from muscle_fenics.config.scene import load_scene

SCENES = Path(__file__).resolve().parents[1] / "demos" / "scenes"
CASES = [(150, 20), (300, 50), (600, 100), (1500, 100), (3000, 100)]
BASE = [*TRILINEAR_20, "activation.constant=0.2", "output.fields_every=0", "solver.dt=0.005",
        "solver.scheme=linearized", "membrane.enabled=false", "tendon_springs.enabled=false",
        "fibers.max_isometric_force=1000.0"]


def ms_per_step(overrides: list[str], steps: int = 10, repeats: int = 3) -> tuple[float, int]:
    sim = build(load_scene(SCENES / "bipennate.toml", BASE + overrides))
    dt = sim.plan.dt
    for k in range(2):
        sim.stepper.advance(k * dt, (k + 1) * dt)
    times, k0 = [], 2
    for _ in range(repeats):
        t0 = time.perf_counter()
        for k in range(k0, k0 + steps):
            sim.stepper.advance(k * dt, (k + 1) * dt)
        times.append(1e3 * (time.perf_counter() - t0) / steps)
        k0 += steps
    n_seg = len(sim.fibers.fibers.segments) if sim.fibers else 0
    return statistics.median(times), n_seg


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("--out", type=Path, default=Path("benchmarks/results"))
    parser.add_argument("--max-segments", type=int, default=300_000)
    args = parser.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    # the bare matrix: one inactive single-segment fiber (the scene's grid and solver as is)
    bare, _ = ms_per_step(["fibers.architecture='parallel'", "fibers.n_fibers=1",
                           "fibers.segments_per_fiber=1", "activation.constant=0.0"])
    rows = []
    for n_f, n_s in CASES:
        if n_f * n_s > args.max_segments:
            continue
        t, n_seg = ms_per_step([f"fibers.n_fibers={n_f}", f"fibers.segments_per_fiber={n_s}"])
        rows.append({"n_fibers": n_f, "segments_per_fiber": n_s, "n_segments": n_seg,
                     "ms_per_step": t, "fiber_ms_per_step": t - bare})
        print(f"{n_seg:7d} segments: {t:8.2f} ms/step ({t - bare:8.2f} ms above the bare "
              f"matrix)", flush=True)
    seg = np.array([r["n_segments"] for r in rows], dtype=float)
    fib = np.array([r["fiber_ms_per_step"] for r in rows])
    p = float(np.polyfit(np.log(seg), np.log(fib), 1)[0])
    p_top = float(np.polyfit(np.log(seg[-3:]), np.log(fib[-3:]), 1)[0])
    (args.out / "scaling.json").write_text(json.dumps(
        {"bare_ms_per_step": bare, "rows": rows, "exponent": p, "exponent_top3": p_top},
        indent=1))
    lines = [f"bare matrix {bare:.2f} ms/step; fitted exponent of the fiber cost {p:.3f} "
             f"(largest three: {p_top:.3f})", "",
             "| fibers × segments | segments | ms/step | above bare matrix |", "|---|---|---|---|"]
    lines += [f"| {r['n_fibers']} × {r['segments_per_fiber']} | {r['n_segments']} | "
              f"{r['ms_per_step']:.2f} | {r['fiber_ms_per_step']:.2f} |" for r in rows]
    (args.out / "scaling.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
