"""Real-time benchmark: ``muscle-fenics run --realtime`` for 1.995 s of simulated time.

    python benchmarks/realtime.py --out benchmarks/results [--t-end 1.995]

Cases (each its own process, fields off): the coarse parallel scene (5 ms steps, the EMG
burst file), and the same scene driven by the raw EMG record through the causal chain
(``[activation.emg]`` of demos/scenes/emg_bipennate.toml, replayed sample by sample), and the
coarse bipennate EMG scene. Recorded: the real-time factor (simulated / wall time), the median
and worst lag of a step's result behind the wall clock, whether it kept real time (worst lag
under one step). The raw EMG record covers [0, 1.9995] s, and a record that does not cover
the run is refused: the default t_end is the last 5 ms step inside it. Writes
``realtime.json`` and ``realtime.md``.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SCENES = ROOT / "demos" / "scenes"
EMG = ["--set", 'activation.emg={file = "emg_raw.csv", column = "rectus_femoris_mV", '
       'mvc_file = "emg_mvc.csv"}']
CASES = [
    ("parallel, EMG-burst activation file, linearized", "parallel.toml", []),
    ("parallel, raw EMG through the causal chain, linearized", "parallel.toml", EMG),
    ("bipennate + aponeuroses, raw EMG, linearized", "emg_bipennate.toml", []),
]


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results")
    parser.add_argument("--t-end", type=float, default=1.995)
    args = parser.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    results = []
    for name, scene, extra in CASES:
        with tempfile.TemporaryDirectory() as tmp:
            cmd = [sys.executable, "-m", "muscle_fenics.apps.cli", "run", str(SCENES / scene),
                   "--out", tmp, "--quiet", "--realtime", "--set",
                   f"solver.t_end={args.t_end}", "--set", "output.fields_every=0", *extra]
            proc = subprocess.run(cmd, capture_output=True, text=True)
            try:
                s = json.loads((Path(tmp) / "summary.json").read_text())
            except (OSError, ValueError):
                s = {"status": "failed", "message": proc.stderr.strip()[-300:]}
        row = {"case": name, **{k: s.get(k) for k in (
            "status", "n_cells", "n_steps", "dt_s", "realtime_factor", "median_lag_s",
            "worst_lag_s", "kept_real_time", "steps_per_s")}}
        results.append(row)
        print(row, flush=True)
    (args.out / "realtime.json").write_text(json.dumps(results, indent=1))
    lines = [f"{args.t_end:g} s of simulated time, 5 ms steps, one core; lag: how late a "
             "step's result is behind the wall clock", "",
             "| case | hexes | real-time factor | median lag (ms) | worst lag (ms) | kept real "
             "time |", "|---|---|---|---|---|---|"]
    for r in results:
        if r["status"] != "ok" or r["realtime_factor"] is None:
            lines.append(f"| {r['case']} | — | failed | | | |")
            continue
        lines.append(f"| {r['case']} | {r['n_cells']} | {r['realtime_factor']:.3f} | "
                     f"{1e3 * r['median_lag_s']:.2f} | {1e3 * r['worst_lag_s']:.2f} | "
                     f"{'yes' if r['kept_real_time'] else 'no'} |")
    (args.out / "realtime.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
