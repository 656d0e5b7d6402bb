"""Verification: the embedded model on coarse and fine grids against the fine pure-FEM
references, for the three shipped architectures.

    python benchmarks/verification.py --out docs [--arch parallel pennate bipennate]
                                      [--report] [--quick] [--ogrid-sizes H ...]
                                      [--tet-sizes H ...] [--jobs N]

Protocol (every model, muscle_fenics/apps/bench.py): the shipped scene, both tendon ends fixed,
isometric, activation ramped 0 → 0.5 in 0.1 s and held to 0.2 s, ``newton``, Δt = 5 ms (40
steps). Recorded: the insertion tendon force over time and the displacement at 27 probe
points inside the belly (template points u ∈ {0.2, 0.5, 0.8}, v, w ∈ {0.25, 0.5, 0.75},
morphed) at the end.

- the O-grid reference (conforming to the sheets, the junctions and the fiber region's outer
  boundary; Q2 on curved hexes) at ``OGRID_SIZES`` (n = 2, 4, 6 cells across the template
  square), its convergence order from successive differences;
- the gmsh-tetrahedra reference (P2, sheets embedded) at ``TET_SIZES``: the second truth;
- the embedded model on ``GRIDS`` (trilinear hexes, ``TRILINEAR_20`` of
  muscle_fenics/apps/bench.py with ``grid.cells`` from GRIDS) and on the scene's own grid
  ("embedded as shipped": quadratic hexes for the pennate muscles): peak-force error,
  time-course error max_t |F(t) − F_ref(t)| / F_ref,peak and displacement error
  RMS|u − u_ref| at the probes, against the finest O-grid reference, with the wall time per
  step.

Every case runs in its own process and is stored in DIR/verification_ARCH.json as soon as it
is done (reruns skip stored cases; ``--rerun`` recomputes); DIR/verification.md is written
from all of them (``--report``: only the markdown).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from muscle_fenics.apps.bench import TRILINEAR_20, cases_in_pool, compare

OGRID_SIZES = (0.0145, 0.006, 0.0045)
TET_SIZES = (0.006, 0.0045)
GRIDS = (18, 30, 80, 608)
QUICK = {"ogrid": (0.0145,), "tetrahedra": (0.014,), "grids": (18,), "end": 0.02}


def _cases(quick: bool, ogrid=OGRID_SIZES, tets=TET_SIZES):
    if quick:
        refs = [("ogrid", h) for h in QUICK["ogrid"]] + [("tetrahedra", h)
                                                         for h in QUICK["tetrahedra"]]
        return refs, QUICK["grids"], [f"solver.t_end={QUICK['end']}"]
    return ([("ogrid", h) for h in ogrid] + [("tetrahedra", h) for h in tets], GRIDS, [])


def run(out: Path, archs, quick: bool, rerun: bool, only: str | None = None,
        ogrid=OGRID_SIZES, tets=TET_SIZES, jobs: int = 1) -> dict:
    """Run the cases of ``archs`` not stored yet, ``jobs`` processes at a time (the longest
    first), each stored as soon as it is done; returns {arch: runs}."""
    refs, grids, end = _cases(quick, ogrid, tets)
    paths = {a: out / f"verification_{a}.json" for a in archs}
    results = {a: json.loads(paths[a].read_text()).get("runs", {})
               if paths[a].exists() and not rerun else {} for a in archs}
    todo = []
    for arch, runs in results.items():
        mine = refs
        if only == "embedded":
            mine = [(m, h) for m, h in refs if f"reference {m} {1e3 * h:g} mm" in runs]
        for mesh, h in mine:
            todo.append((arch, f"reference {mesh} {1e3 * h:g} mm",
                         ["model.kind=reference", f"reference.mesh={mesh}",
                          f"reference.cell_size={h}", *end],
                         {"kind": "reference", "mesh": mesh, "cell_size_m": h,
                          "probes_pullback": True}))
        for cells in () if only == "references" else grids:
            todo.append((arch, f"embedded {cells}", [*TRILINEAR_20, f"grid.cells={cells}", *end],
                         {"kind": "embedded", "grid_cells": cells}))
        if only != "references" and not quick:  # the scene's own grid, as shipped
            todo.append((arch, "embedded as shipped", list(end),
                         {"kind": "embedded", "grid_cells": "shipped"}))
    todo = [t for t in todo if t[1] not in results[t[0]]]
    # the finest references first: they take the longest
    todo.sort(key=lambda t: (t[3]["kind"] != "reference", t[3].get("cell_size_m", 0.0)))
    def store(item, r):
        arch, key, _, tags = item
        if isinstance(r, RuntimeError):
            raise r
        r.update(tags)
        results[arch][key] = r
        _save(paths[arch], results[arch])

    cases_in_pool(todo, lambda item: (item[0], item[2]), store, jobs)
    for arch, runs in results.items():
        for key, r in sorted(runs.items(), key=lambda kv: _sort_key(kv[1])):
            size = (f"{r['n_cells']} cells, {r['n_dofs']} dofs" if r["kind"] == "reference"
                    else f"{r['n_cells']} hexes")
            print(f"{arch} {key}: {size}, peak {r['peak_N']:.3f} N, "
                  f"{r['ms_per_step']:.1f} ms/step", flush=True)
    return results


def _save(path: Path, runs: dict) -> None:
    path.write_text(json.dumps({"runs": runs}, indent=1))


def finest(runs: dict) -> dict:
    """The finest O-grid reference (the truth every error here is measured against)."""
    og = [r for r in runs.values() if r["kind"] == "reference" and r["mesh"] == "ogrid"]
    return min(og, key=lambda r: r["cell_size_m"])


def successive_order(values, sizes) -> float | None:
    """Order p from |F_k − F_{k+1}| ∝ h_k^p over successive refinements."""
    if len(values) < 3:
        return None
    d = np.abs(np.diff(values))
    if np.any(d == 0):
        return None
    return float(np.polyfit(np.log(np.asarray(sizes[:-1])), np.log(d), 1)[0])


def write_markdown(results: dict, path: Path) -> None:
    lines = ["Regenerate: `python benchmarks/verification.py --out docs` (protocol in the "
             "script's docstring). Errors are against the finest O-grid reference; a·F0 = 0.5 F0 "
             "is the rigid, unpennate wire's force. "
             "Displacement errors: RMS over the 27 belly "
             "probes; — where an O-grid run's probes predate their evaluation by pull-back "
             "(they were extrapolated from wrong points by DOLFINx's Function.eval).", ""]
    for arch, runs in results.items():
        if not any(r["kind"] == "reference" and r["mesh"] == "ogrid" for r in runs.values()):
            lines += [f"### {arch}", "", "no O-grid reference stored yet", ""]
            continue
        ref = finest(runs)
        u = np.asarray(ref["probes"])
        rms = 1e3 * float(np.sqrt(np.mean(np.sum(u ** 2, 1))))
        rms_text = f"{rms:.3f} mm" if _probes_valid(ref) else "—"
        og = sorted((r for r in runs.values() if r["kind"] == "reference"
                     and r["mesh"] == "ogrid"), key=lambda r: -r["cell_size_m"])
        order = successive_order([r["peak_N"] for r in og], [r["cell_size_m"] for r in og])
        lines += [f"### {arch}", "",
                  f"a·F0 {0.5 * ref['F0_N']:.1f} N; O-grid reference peak-force order "
                  + (f"{order:.2f}" if order is not None else "—")
                  + f"; probe displacements at the end: RMS {rms_text} (finest reference)",
                  "", "| model | cells | dofs | peak force (N) | peak error | time-course error "
                  "| displacement error (RMS, mm) | ms/step | Newton its/step |",
                  "|---|---|---|---|---|---|---|---|---|"]
        for key, r in sorted(runs.items(), key=lambda kv: _sort_key(kv[1])):
            e = compare(r, ref)
            steps = max(len(r["times"]), 1)
            shown = (f"{e['displacement_error_mm']:.3f}" if _probes_valid(r)
                     and _probes_valid(ref) else "—")
            lines.append(f"| {key} | {r['n_cells']} | {r['n_dofs']} | {r['peak_N']:.2f} | "
                         f"{100 * e['peak_error']:+.2f} % | {100 * e['time_course_error']:.2f} % "
                         f"| {shown} | {r['ms_per_step']:.1f} | {r['newton'] / steps:.1f} |")
        lines.append("")
    path.write_text("\n".join(lines))


def _probes_valid(r: dict) -> bool:
    """O-grid probes stored before the probes were pulled back by the embedding (DOLFINx's
    Function.eval can extrapolate from a wrong root in curved cells) are not shown."""
    return r["kind"] != "reference" or r["mesh"] != "ogrid" or r.get("probes_pullback", False)


def _sort_key(r: dict):
    if r["kind"] == "reference":
        return (0, r["mesh"], -r["cell_size_m"])
    return (1, "", r["n_cells"])


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("--out", type=Path, default=Path("docs"))
    parser.add_argument("--arch", nargs="+", default=["parallel", "pennate", "bipennate"])
    parser.add_argument("--report", action="store_true", help="only rewrite the markdown")
    parser.add_argument("--rerun", action="store_true")
    parser.add_argument("--jobs", type=int, default=1,
                        help="cases run at a time, each in its own process (2: the suite in "
                        "27 min on the 2-core machine, O-grids and embedded grids)")
    parser.add_argument("--only", choices=["references", "embedded"], default=None)
    parser.add_argument("--quick", action="store_true",
                        help="smoke run: coarse references, one grid, 4 steps")
    parser.add_argument("--ogrid-sizes", type=float, nargs="+", default=list(OGRID_SIZES),
                        help="O-grid reference cell sizes, m")
    parser.add_argument("--tet-sizes", type=float, nargs="*", default=list(TET_SIZES),
                        help="gmsh-tetrahedra reference cell sizes, m (none: skip them)")
    args = parser.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    if not args.report:
        run(args.out, args.arch, args.quick, args.rerun, args.only, tuple(args.ogrid_sizes),
            tuple(args.tet_sizes), args.jobs)
    results = {a: json.loads((args.out / f"verification_{a}.json").read_text())["runs"]
               for a in ("parallel", "pennate", "bipennate")
               if (args.out / f"verification_{a}.json").exists()}
    write_markdown(results, args.out / "verification.md")


if __name__ == "__main__":
    main()
