"""The coarse grid's error budget: one ingredient swapped per case, over random lattice offsets.

    python benchmarks/ablation.py --out docs [--arch pennate bipennate] [--cases shipped ...]
                                  [--cells 18 30 80 150] [--offsets 8] [--jobs 2] [--report]

Every run follows the verification protocol (muscle_fenics/apps/bench.py: the shipped scene, both
tendon ends fixed, activation ramped 0 → 0.5 in 0.1 s and held to 0.2 s, ``newton``,
Δt = 5 ms) in its own process. A case is a set of scene overrides that swaps ONE ingredient
of the shipped coarse model (``CASES``); a case that changes the physics (softer sheets, no
sheets, the matrix alone) also changes its reference, a 4.5 mm O-grid run with the same
overrides (``reference`` overrides), so that each case is compared with its own truth.

Each case runs on ``--cells`` (grid.cells 18 / 30 / 80 / 150: 20 / 46 / 88 / 172 hexes on the
unshifted lattice) and ``--offsets`` random lattice shifts (y and z, cell fractions, uniform
in [0, 1), seeded: the x node planes stay on the tendon–belly junctions). Reported per case
and grid: the mean peak-force error over the shifts and its spread ((max − min) / reference),
the mean time-course error, and, at the held state (muscle_fenics.apps.bench.held_state), the
coarse/fine ratios of the fibers' mean stretch shortening (1 − λ̄_f), of the shortening of
their outer fifths relative to their middle (``ends``), of the matrix's deviatoric energy and
of the sheets' energy. Writes DIR/ablation.json (every run; stored
runs are kept unless ``--rerun``) and DIR/ablation.md.
"""

from __future__ import annotations

import argparse
import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from muscle_fenics.apps.bench import TRILINEAR_20, cases_in_pool, compare

REFERENCE = ["model.kind=reference", "reference.cell_size=0.0045"]
"""The truth of every case: the O-grid at 4.5 mm (Q2, conforming to sheets and junctions; its
tendon springs a continuum)."""


@dataclass(frozen=True)
class Case:
    """One swapped ingredient: its meaning, the coarse model's overrides and the overrides
    its reference shares (those that change the physics, not the discretisation)."""

    meaning: str
    overrides: tuple[str, ...] = ("grid.align_sheets=false",)
    """(default: the baseline, ``BASE``)"""
    reference: tuple[str, ...] = ()
    archs: tuple[str, ...] | None = None
    """The architectures it is run on (None: all asked for; the matrix alone does not depend
    on the fibers' architecture)."""
    pinned_z: bool = False
    """The lattice's z shift is fixed by the case (the shifts move y only)."""
    component: int = 0
    """The insertion force's component compared: 0, the tendon force (x, over time); 1, the
    y reaction at the end (a sheared muscle)."""
    retired: str | None = None
    """The commit whose option the case measured, for a case whose option was removed after
    the measurement: its stored rows are reported, it is not run again."""


BASE = ("grid.align_sheets=false",)
"""The baseline's lattice: the sheets wherever it cuts them (the shifts move y and z)."""
SOFT = ("membrane.youngs_modulus=5e6", "membrane.transverse_modulus=2.5e5")
BULK = ("materials.muscle.K=5e6", "materials.tendon.K=5e7")
MATRIX = ("activation.ramp={t0=0.0, t1=0.1, a0=0.0, a1=0.0}", "membrane.enabled=false",
          "tendon_springs.enabled=false", "boundary.ramp_time=0.1")
MATRIX_STRETCH = (*MATRIX, "boundary.insertion_displacement=[0.005, 0.0, 0.0]")
MATRIX_SHEAR = (*MATRIX, "boundary.insertion_displacement=[0.0, 0.005, 0.0]")
CASES = {
    "shipped": Case("the coarse model as shipped before the budget (trilinear, 2×2×2 "
                    "fraction-weighted Gauss points, one volume point per hex, ghost penalty "
                    "γ = 0.3, x node planes on the junctions, the sheets wherever the lattice "
                    "cuts them); every other case swaps one ingredient of it"),
    "align-sheets": Case("node planes on the flat aponeurosis (grid.align_sheets: the "
                         "bipennate central sheet at z = 0; the shifts then move y only)",
                         ("grid.align_sheets=true",), (), ("bipennate",), True),
    "rule-3": Case("Ψ_dev at 3×3×3 Gauss points in every hex",
                   (*BASE, "grid.quadrature_points=3")),
    "sampling-0.3": Case("Ψ_dev at each hex's mean strain, stabilised by 0.3 × (Gauss − one "
                         "point) (grid.energy_sampling = 0.3, Krysl's mean-strain hexahedron)",
                         (*BASE, "grid.energy_sampling=0.3")),
    "sampling-0.05": Case("as sampling-0.3 with s = 0.05: nearly the one-point energy at "
                          "the hex centre (in a full hex the softest any element with its "
                          "nodes' mean strain can be, for a convex Ψ; not in a cut hex)",
                          (*BASE, "grid.energy_sampling=0.05")),
    "ghost-0.1": Case("ghost penalty γ × 0.1", (*BASE, "grid.ghost_penalty=0.03")),
    "ghost-10": Case("ghost penalty γ × 10", (*BASE, "grid.ghost_penalty=3.0")),
    "sheet-fine": Case("the sheets sampled 4× finer in each direction (48 × 24 cells per "
                       "sheet: ≈ 20 triangles per cut cell, one per cell before)",
                       (*BASE, "membrane.resolution=[48, 24]")),
    "sheets-0.1": Case("sheets 10× softer (5 / 0.25 MPa), against its own reference",
                       (*BASE, *SOFT), SOFT),
    "no-sheets": Case("no sheets, against its own reference", (*BASE, "membrane.enabled=false"),
                      ("membrane.enabled=false",)),
    "matrix-stretch": Case("the matrix alone (fibers inactive, no sheets, no tendon springs), "
                           "the insertion pulled 5 mm along the muscle (5 % of its length) in "
                           "0.1 s and held; against its own reference",
                           (*BASE, *MATRIX_STRETCH), MATRIX_STRETCH, ("pennate",)),
    "matrix-shear": Case("as matrix-stretch, the insertion moved 5 mm across the muscle (y); "
                         "the y reaction at the end compared", (*BASE, *MATRIX_SHEAR),
                         MATRIX_SHEAR, ("pennate",), component=1),
    "aspect-0.5": Case("hexes half as long along the muscle as across it (grid.aspect = 0.5: "
                       "twice the cells along the series path for the same count)",
                       (*BASE, "grid.aspect=0.5")),
    "bulk-100": Case("K/μ0 ≈ 100 instead of 10⁴ (materials.*.K = 5 / 50 MPa), against its own "
                     "reference: what the volume constraint costs", (*BASE, *BULK), BULK),
    "matrix-stretch-aspect": Case("matrix-stretch on hexes a third as long along the muscle "
                                  "(grid.aspect = 0.33)",
                                  (*BASE, *MATRIX_STRETCH, "grid.aspect=0.33"), MATRIX_STRETCH,
                                  ("pennate",)),
    "matrix-shear-ghost-0": Case("matrix-shear without the ghost penalty",
                                 (*BASE, *MATRIX_SHEAR, "grid.ghost_penalty=0"), MATRIX_SHEAR,
                                 ("pennate",), component=1),
    "fit-sheets": Case("the lattice's z node layers bent onto the aponeuroses (grid.fit_sheets: "
                       "each sheet a node surface, so that no hex holds tissue on both sides "
                       "of it)", (*BASE, "grid.fit_sheets=true")),
    "align-fit-sheets": Case("align-sheets with the other sheets fitted too (grid.fit_sheets)",
                             ("grid.align_sheets=true", "grid.fit_sheets=true"), (),
                             ("bipennate",), True),
    "triquadratic": Case("triquadratic hexes on the same lattice (grid.degree = 2: Ψ_dev at "
                         "3×3×3 points, Ψ_vol at 2×2×2; 3.5× the dofs)",
                         (*BASE, "grid.degree=2")),
    "triquadratic-ghost-first": Case("triquadratic with the ghost penalty on the first "
                                     "derivatives' jump only (grid.ghost_second_derivatives "
                                     "= false)", (*BASE, "grid.degree=2",
                                                  "grid.ghost_second_derivatives=false")),
    "enhanced-strain": Case("trilinear hexes with 9 incompatible modes each, condensed per "
                            "hex (grid.enhanced_strain of commit 760450d, Simo–Armero; removed: "
                            "it barely helps and is unstable in compression)",
                            (*BASE, "grid.enhanced_strain=true"), retired="760450d"),
    "align-enhanced-strain": Case("align-sheets with enhanced strain (removed, as above)", (
        "grid.align_sheets=true", "grid.enhanced_strain=true"), (), ("bipennate",), True,
        retired="760450d"),
    "align-triquadratic": Case("align-sheets with triquadratic hexes", (
        "grid.align_sheets=true", "grid.degree=2"), (), ("bipennate",), True),
    "serendipity": Case("20-node serendipity hexes on the same lattice (grid.element = "
                        "'serendipity', degree 2: the triquadratic rules, half its dofs)",
                        (*BASE, "grid.degree=2", 'grid.element="serendipity"')),
    "fit-serendipity": Case("fit-sheets with serendipity hexes (each sheet a node surface "
                            "of the quadratic field)", (*BASE, "grid.fit_sheets=true",
                                                        "grid.degree=2",
                                                        'grid.element="serendipity"')),
    "align-serendipity": Case("align-sheets with serendipity hexes", (
        "grid.align_sheets=true", "grid.degree=2", 'grid.element="serendipity"'), (),
        ("bipennate",), True),
}
CELLS = (18, 30, 80, 150)
ARCHS = ("pennate", "bipennate")
SEED = 20261218


def offsets(n: int, pinned_z: bool = False) -> list[tuple[float, float, float]]:
    """n lattice shifts (0, y, z), y and z uniform in [0, 1), from a fixed seed (z = 0 where
    the case fixes it)."""
    rng = np.random.default_rng(SEED)
    return [(0.0, round(float(y), 3), 0.0 if pinned_z else round(float(z), 3))
            for y, z in rng.random((n, 2))]


def _key(arch, case, cells, offset) -> str:
    return f"{arch}|{case}|{cells}|{','.join(f'{o:g}' for o in offset)}"


def _ref_key(arch, reference) -> str:
    return f"{arch}|reference|{';'.join(reference)}"


def _row(r: dict) -> dict:
    keep = ("status", "message", "n_cells", "n_dofs", "ms_per_step", "peak_N", "times",
            "forces", "probes", "held")
    row = {k: r[k] for k in keep if k in r}
    row["newton_per_step"] = r["newton"] / max(len(r["times"]), 1)
    return row


def run(out: Path, archs, cases, cells, n_offsets: int, jobs: int, rerun: bool) -> dict:
    path = out / "ablation.json"
    table = json.loads(path.read_text()) if path.exists() and not rerun else {}
    todo = []
    for arch in archs:
        for name in cases:
            case = CASES[name]
            if case.archs is not None and arch not in case.archs or case.retired:
                continue
            rk = _ref_key(arch, case.reference)
            if rk not in table and rk not in [t[0] for t in todo]:
                todo.append((rk, arch, [*REFERENCE, *case.reference]))
            for c in cells:
                for off in offsets(n_offsets, case.pinned_z):
                    key = _key(arch, name, c, off)
                    if table.get(key, {}).get("status", "crashed") == "crashed":  # rerun
                        todo.append((key, arch, [*TRILINEAR_20, *case.overrides, f"grid.cells={c}",
                                                 f"grid.offset={list(off)}"]))

    def store(item, result):
        key = item[0]
        if isinstance(result, RuntimeError):  # a crash (not a step failure) is recorded
            row = {"status": "crashed", "message": str(result)[-300:]}
        else:
            row = _row(result)
        table[key] = row
        path.write_text(json.dumps(table))
        print(f"{key}: {row['status']} " + (f"{row['peak_N']:.2f} N, {row['n_cells']} hexes"
              if row["status"] == "ok" else row["message"][:120]), flush=True)

    todo.sort(key=lambda t: "reference" not in t[0])  # the references first: the longest
    cases_in_pool(todo, lambda item: item[1:], store, jobs)
    # the report covers every case and grid the table holds, not only those of this call
    write_markdown(table, out, ARCHS, list(CASES), stored_cells(table), n_offsets)
    return table


def stored_cells(table: dict) -> list[int]:
    """The grid.cells values of the table's rows (with the default grids)."""
    return sorted(set(CELLS) | {int(k.split("|")[2]) for k in table
                                if k.count("|") == 3 and k.split("|")[2].isdigit()})


def _ratio(row, ref, key, shortening=False):
    a, b = row.get("held", {}).get(key), ref.get("held", {}).get(key)
    if a is None or b is None:
        return np.nan
    return (1 - a) / (1 - b) if shortening else (a / b if b else np.nan)


def summarise(table: dict, arch: str, name: str, cells: int, n_offsets: int) -> dict | None:
    """Mean / spread of the errors of one case on one grid over the shifts (None where the
    case is not run on ``arch``)."""
    if CASES[name].archs is not None and arch not in CASES[name].archs:
        return None
    ref = table.get(_ref_key(arch, CASES[name].reference))
    if ref is None or ref["status"] != "ok":
        return None
    rows = [table.get(_key(arch, name, cells, o))
            for o in offsets(n_offsets, CASES[name].pinned_z)]
    ok = [r for r in rows if r is not None and r["status"] == "ok"]
    if not ok:
        return {"runs": 0, "failed": sum(r is not None for r in rows)}
    if CASES[name].component:
        k = CASES[name].component
        end = ref["held"].get("insertion_force_N")
        if end is None:
            return None
        ok = [r for r in ok if r["held"].get("insertion_force_N")]
        cmp = [{"peak_error": r["held"]["insertion_force_N"][k] / end[k] - 1.0,
                "time_course_error": np.nan} for r in ok]
        peaks = np.array([r["held"]["insertion_force_N"][k] for r in ok])
        ref = {**ref, "peak_N": end[k]}
    else:
        cmp = [compare(r, ref) for r in ok]
        peaks = np.array([r["peak_N"] for r in ok])
    return {"runs": len(ok), "failed": sum(r is not None and r["status"] != "ok" for r in rows),
            "hexes": (min(r["n_cells"] for r in ok), max(r["n_cells"] for r in ok)),
            "ref_N": ref["peak_N"],
            "mean_error": float(np.mean([c["peak_error"] for c in cmp])),
            "max_abs_error": float(np.max([abs(c["peak_error"]) for c in cmp])),
            "spread": float(np.ptp(peaks) / ref["peak_N"]),
            "time_course": float(np.mean([c["time_course_error"] for c in cmp])),
            "ms_per_step": float(np.median([r["ms_per_step"] for r in ok])),
            "newton": float(np.mean([r["newton_per_step"] for r in ok])),
            "shortening": float(np.nanmean([_ratio(r, ref, "fiber_stretch_mean", True)
                                            for r in ok])),
            "deviatoric": float(np.nanmean([_ratio(r, ref, "matrix_deviatoric_J")
                                            for r in ok])),
            "sheets": float(np.nanmean([_ratio(r, ref, "sheets_J") for r in ok])),
            "ends": float(np.nanmean([_ends_ratio(r, ref) for r in ok]))}


def _ends_ratio(row, ref) -> float:
    """Coarse/fine ratio of the fibers' shortening (1 − λ_f) over their outer fifths (the
    segments beside the sheets) divided by the same ratio over their middle three fifths: 1
    where the ends shorten as the rest does, < 1 where they lag."""
    a, b = row.get("held", {}).get("fiber_profile"), ref.get("held", {}).get("fiber_profile")
    if not a or not b:
        return np.nan
    fa, fb = 1.0 - np.asarray(_fifths(a)), 1.0 - np.asarray(_fifths(b))
    ends = (fa[0] + fa[4]) / (fb[0] + fb[4])
    middle = fa[1:4].sum() / fb[1:4].sum()
    return float(ends / middle) if middle else np.nan


def write_markdown(table: dict, out: Path, archs, cases, cells, n_offsets: int) -> None:
    lines = ["Regenerate: `python benchmarks/ablation.py --out docs` (protocol and columns in "
             "the script's docstring). Errors of the peak tendon force against each case's "
             f"4.5 mm O-grid reference, over {n_offsets} random lattice shifts per grid; "
             "'fiber shortening', 'Ψ_dev' and 'sheets' are coarse/fine ratios at t = 0.2 s "
             "(1 − λ̄_f, the matrix's deviatoric energy, the sheets' energy; for the "
             "matrix cases the fibers are passive and the first ratio is that of their "
             "elongation); 'ends' is the coarse/fine ratio of the shortening of the fibers' "
             "outer fifths (beside the sheets) over that of their middle three fifths (1: the "
             "ends shorten as the rest does). matrix-shear compares the y reaction at the "
             "end, not the peak tendon force.", "",
             "| case | meaning |", "|---|---|"]
    lines += [f"| `{k}` | {CASES[k].meaning} |" for k in cases]
    for arch in archs:
        lines += ["", f"### {arch}", "",
                  "| case | grid.cells | hexes | reference (N) | mean error | max abs error "
                  "| spread | time-course error | fiber shortening | ends | Ψ_dev | sheets "
                  "| ms/step | Newton its/step |", "|---" * 14 + "|"]
        for name in cases:
            for c in cells:
                s = summarise(table, arch, name, c, n_offsets)
                if s is None or not (s["runs"] or s["failed"]):  # not run
                    continue
                if not s["runs"]:
                    lines.append(f"| {name} | {c} | | | all {s['failed']} failed | | | | | | "
                                 "| | | |")
                    continue
                failed = f" ({s['failed']} failed)" if s["failed"] else ""
                lines.append(
                    f"| {name} | {c} | {s['hexes'][0]}–{s['hexes'][1]} | {s['ref_N']:.1f} | "
                    f"{100 * s['mean_error']:+.1f} %{failed} | {100 * s['max_abs_error']:.1f} % "
                    f"| {100 * s['spread']:.1f} % | {100 * s['time_course']:.1f} % | "
                    f"{s['shortening']:.2f} | {s['ends']:.2f} | {s['deviatoric']:.2f} | "
                    f"{s['sheets']:.2f} | "
                    f"{s['ms_per_step']:.0f} | {s['newton']:.1f} |")
        lines += _held_table(table, arch, cells, n_offsets)
    (out / "ablation.md").write_text("\n".join(lines) + "\n")


HELD = (("matrix_deviatoric_J", "Ψ_dev (J)"), ("matrix_volumetric_J", "Ψ_vol (J)"),
        ("matrix_tendon_J", "of it in the tendons (J)"), ("sheets_J", "sheets (J)"),
        ("springs_J", "tendon springs (J)"), ("fiber_stretch_mean", "λ̄_f"),
        ("fiber_stretch_std", "std λ_f"), ("fiber_cos_mean", "cos α"),
        ("end_weight_on_support_nodes", "fiber-end weight on anchored nodes"))


def _held_table(table: dict, arch: str, cells, n_offsets: int) -> list[str]:
    """The energy split and the fibers' state at t = 0.2 s of the shipped case: the
    reference's values and the coarse grids' means over the shifts."""
    ref = table.get(_ref_key(arch, ()))
    if ref is None or "held" not in ref:
        return []
    cols = []
    for c in cells:
        rows = [table.get(_key(arch, "shipped", c, o)) for o in offsets(n_offsets)]
        rows = [r for r in rows if r is not None and r["status"] == "ok" and "held" in r]
        if rows:
            cols.append((c, rows))
    head = "| held state (shipped) | reference | " + " | ".join(
        f"grid.cells = {c}" for c, _ in cols) + " |"
    lines = ["", f"Held state of `shipped` ({arch}, t = 0.2 s; the grids: means over the "
             "shifts; the reference's fibers are the discrete polylines sampled from its "
             "field):", "", head, "|---" * (len(cols) + 2) + "|"]
    for key, label in HELD:
        vals = [np.mean([r["held"].get(key, np.nan) for r in rows]) for _, rows in cols]
        lines.append(f"| {label} | {ref['held'].get(key, float('nan')):.4g} | "
                     + " | ".join(f"{v:.4g}" for v in vals) + " |")
    prof = ref["held"].get("fiber_profile")
    if prof:
        lines.append("| λ_f by fifth of the fiber (origin → insertion side) | "
                     + " | ".join(["/".join(f"{x:.3f}" for x in _fifths(prof))]
                                  + ["/".join(f"{x:.3f}" for x in _fifths(np.mean(
                                      [r["held"]["fiber_profile"] for r in rows], axis=0)))
                                     for _, rows in cols]) + " |")
    return lines


def _fifths(profile) -> list[float]:
    return [float(np.mean(a)) for a in np.array_split(np.asarray(profile), 5)]


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("--out", type=Path, default=Path("docs"))
    parser.add_argument("--arch", nargs="+", default=list(ARCHS), choices=list(ARCHS))
    parser.add_argument("--cases", nargs="+", default=list(CASES), choices=list(CASES))
    parser.add_argument("--cells", nargs="+", type=int, default=list(CELLS))
    parser.add_argument("--offsets", type=int, default=8)
    parser.add_argument("--jobs", type=int, default=2)
    parser.add_argument("--rerun", action="store_true")
    parser.add_argument("--report", action="store_true", help="only rewrite the markdown")
    args = parser.parse_args()
    if args.report:
        table = json.loads((args.out / "ablation.json").read_text())
        write_markdown(table, args.out, args.arch, args.cases, stored_cells(table),
                       args.offsets)
        return
    run(args.out, args.arch, args.cases, args.cells, args.offsets, args.jobs, args.rerun)


if __name__ == "__main__":
    main()
