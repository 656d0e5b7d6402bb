"""Verification suite (issue 4): the embedded model on coarse and fine grids against the fine
pure-FEM reference, for the three shipped architectures.

    python benchmarks/verification.py --out docs [--arch parallel pennate bipennate]

Protocol (every model): the shipped scene, both tendon ends fixed, isometric, activation ramped
0 → 0.5 in 0.1 s and held to 0.2 s, ``newton``, Δt = 5 ms (40 steps), Rayleigh mass damping of
the scene. Recorded: the insertion tendon force over time and the displacement at 27 probe
points inside the belly (template points u, v, w ∈ {0.2/0.25, 0.5, 0.8/0.75}, morphed) at the end.

- reference convergence: cell sizes 10, 8, 6, 4.5 mm; the change of the peak force against the
  finest and the rate fitted to |F_h − F_finest| over the three coarser levels;
- embedded grids of ≈18, ≈80 and ≈608 hexes: peak force error, time-course error
  max_t |F(t) − F_ref(t)| / F_ref,peak and displacement error RMS|u − u_ref| / RMS|u_ref| at the
  probes, all against the finest reference, with the wall time per step.

Writes DIR/verification_ARCH.json per architecture and DIR/verification.md from all of them
(``--report``: only the markdown). Serial; architectures may run in separate processes.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from muscle_fenics.bench import VARIANTS, compare
from muscle_fenics.bench import run_protocol as run

REFERENCE_SIZES = (0.010, 0.008, 0.006, 0.0045)
GRIDS = (18, 80, 608)


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("--out", type=Path, default=Path("docs"))
    parser.add_argument("--arch", nargs="+", default=["parallel", "pennate", "bipennate"])
    parser.add_argument("--report", action="store_true", help="only rewrite the markdown")
    parser.add_argument("--quick", action="store_true",
                        help="smoke run: two coarse references, one grid, 4 steps")
    args = parser.parse_args()
    sizes, grids_cells, end = REFERENCE_SIZES, GRIDS, []
    if args.quick:
        sizes, grids_cells, end = (0.014, 0.012), (18,), ["solver.t_end=0.02"]
    args.out.mkdir(parents=True, exist_ok=True)
    for arch in [] if args.report else args.arch:
        refs = []
        for h in sizes:
            r = run(arch, ["model.kind=reference", f"reference.cell_size={h}", *end])
            r["cell_size_m"] = h
            refs.append(r)
            print(f"{arch} reference h={h * 1e3:.1f} mm: {r['n_cells']} cells, peak "
                  f"{r['peak_N']:.3f} N, {r['ms_per_step']:.0f} ms/step", flush=True)
        finest = refs[-1]
        diffs = [abs(r["peak_N"] - finest["peak_N"]) for r in refs[:-1]]
        sizes = [r["cell_size_m"] for r in refs[:-1]]
        rate = None
        if len(diffs) >= 2 and min(diffs) > 0:
            rate = float(np.polyfit(np.log(sizes), np.log(diffs), 1)[0])
        grids = []
        for cells in grids_cells:
            r = run(arch, [f"grid.cells={cells}", *end])
            r.update(compare(r, finest))
            grids.append(r)
            print(f"{arch} embedded {r['n_cells']} hexes: peak {r['peak_N']:.3f} N "
                  f"({100 * r['peak_error']:+.1f} %), time course "
                  f"{100 * r['time_course_error']:.1f} %, displacement "
                  f"{100 * r['displacement_error']:.1f} %, "
                  f"{r['ms_per_step']:.1f} ms/step", flush=True)
        result = {"reference": refs, "embedded": grids, "reference_rate": rate,
                  "wire_peak_N": 0.5 * finest["F0_N"], "overrides": VARIANTS[arch]}
        (args.out / f"verification_{arch}.json").write_text(json.dumps(result, indent=1))
    results = {a: json.loads((args.out / f"verification_{a}.json").read_text())
               for a in VARIANTS if (args.out / f"verification_{a}.json").exists()}
    for res in results.values():  # errors from the stored curves and probes
        for r in res["reference"][:-1] + res["embedded"]:
            r.update(compare(r, res["reference"][-1]))
    write_markdown(results, args.out / "verification.md")


def write_markdown(results: dict, path: Path) -> None:
    lines = ["Regenerate: `python benchmarks/verification.py --out docs` (serial; protocol in the "
             "script's docstring). Errors are against the finest reference; the wire model's "
             "force is a·F0 = 0.5 F0.", ""]
    for arch, res in results.items():
        u = np.asarray(res["reference"][-1]["probes"])
        res["reference"][-1]["probes_rms_mm"] = 1e3 * float(np.sqrt(np.mean(np.sum(u ** 2, 1))))
        lines += [f"### {arch}" + (f" ({', '.join(res['overrides'])})" if res["overrides"]
                                    else ""), "",
                  f"wire {res['wire_peak_N']:.1f} N; reference peak-force rate "
                  f"{res['reference_rate']:.2f}" if res["reference_rate"] is not None else
                  f"wire {res['wire_peak_N']:.1f} N", "",
                  f"probe displacements at the end: RMS "
                  f"{res['reference'][-1]['probes_rms_mm']:.3f} mm (finest reference)", "",
                  "| model | cells | dofs | peak force (N) | peak error | time-course error "
                  "| displacement error (RMS, mm) | ms/step |", "|---|---|---|---|---|---|---|---|"]
        for r in res["reference"]:
            err = ("—", "—", "—") if "peak_error" not in r else (
                f"{100 * r['peak_error']:+.2f} %", f"{100 * r['time_course_error']:.2f} %",
                f"{r['displacement_error_mm']:.3f}")
            lines.append(f"| reference h = {1e3 * r['cell_size_m']:.1f} mm | {r['n_cells']} | "
                         f"{r['n_dofs']} | {r['peak_N']:.2f} | {err[0]} | {err[1]} | {err[2]} | "
                         f"{r['ms_per_step']:.0f} |")
        for r in res["embedded"]:
            lines.append(f"| embedded | {r['n_cells']} | {r['n_dofs']} | {r['peak_N']:.2f} | "
                         f"{100 * r['peak_error']:+.1f} % | {100 * r['time_course_error']:.1f} % |"
                         f" {r['displacement_error_mm']:.3f} | {r['ms_per_step']:.1f} |")
        lines.append("")
    path.write_text("\n".join(lines))


if __name__ == "__main__":
    main()
