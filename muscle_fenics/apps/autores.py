"""Auto-resolution: the coarsest grid whose tendon force is within a tolerance of the reference.

``muscle-fenics run SCENE --tolerance 0.02 [--calibrate-until T]`` calibrates once per scene:
the scene is run with its own physics — its activation, Δt and materials, with ``newton`` and
to min(t_end, T) (T = 0.2 s by default; ``--calibrate-until 0``: the whole t_end) — on the fine
reference (``reference.cell_size``) and on the embedded grids ``grid.cells`` ∈ CANDIDATES
(trilinear), ∈ TRIQUADRATIC (``grid.degree = 2``) and ∈ SERENDIPITY (``grid.degree = 2``,
``grid.element = 'serendipity'``). The
error of a grid is its force time course's: max_t |F(t) − F_ref(t)| / max_t |F_ref| over the
window (F_ref interpolated at the grid's step times), which bounds the peak-force error too.
Per element (trilinear, triquadratic, serendipity) the coarsest candidate whose error is below
the tolerance qualifies; of the (at most three) qualifying grids the one whose calibration run
cost less per step is chosen (a triquadratic hex costs ≈ 5× a trilinear one of the same lattice
per dof, a serendipity hex about half a triquadratic one: hexes and dofs do not rank them); if
none qualifies, the most accurate candidate. The run uses it. The coarse error is not monotone
in the hex count (README "The trade"), hence a measured table rather than a rate; a window
shorter than the run can pick a grid that is lucky only early on.

The candidates are run cheapest first (:func:`climb`): each element's ladder upwards, next
the element whose last grid cost least per step; an element stops at its first grid within the
tolerance, and once a grid qualifies, the elements whose last grid already cost as much per step
are not climbed further. Since a finer grid of the same element costs more per step, the
candidates left out could not have been chosen: the choice is the full table's, at a fraction
of its runs. The rows go to ``calibration-HASH.json`` in the cache folder
(``$MUSCLE_FENICS_CACHE``, default ``~/.cache/muscle_fenics``), HASH covering the scene's physics
(everything but the grid, solver scheme and output keys), the window and the candidates; a
later calibration with another tolerance runs only the candidates it misses.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
from pathlib import Path

from muscle_fenics.core.options import HexElement

CANDIDATES = (1, 18, 40, 80, 150, 300, 608)
"""``grid.cells`` tried with trilinear hexes (1 to 640 hexes on the typical muscle)."""
TRIQUADRATIC = (18, 30, 36, 55, 85, 80)
"""``grid.cells`` tried with ``grid.degree = 2`` (on the shipped muscle 20, 46, 65, 72, 88 and
104 hexes: the tendon-aligned lattice's count is not monotone in ``grid.cells``, hence 85
before 80; no step above 1.5 between neighbours, as the triquadratic error falls steeply there;
from ≈ 170 hexes a step costs more than the 6 mm reference's; docs/findings.md)."""
SERENDIPITY = TRIQUADRATIC
"""``grid.cells`` tried with serendipity hexes (the triquadratic ladder's lattices; over 8
lattice shifts of the pennate scene 0.3–0.7 points less accurate than triquadratic hexes at
about half their cost per step, docs/findings.md)."""
CALIBRATION_END = 0.2


def ladders() -> dict[tuple[int, str], tuple[int, ...]]:
    """(degree, element) → the ``grid.cells`` of its candidates, coarsest first."""
    lagrange, serendipity = HexElement.LAGRANGE.value, HexElement.SERENDIPITY.value
    return {(1, lagrange): CANDIDATES, (2, lagrange): TRIQUADRATIC,
            (2, serendipity): SERENDIPITY}


def ladder() -> list[tuple[int, str, int]]:
    """(degree, element, grid.cells) of every candidate."""
    return [(*family, c) for family, cells in ladders().items() for c in cells]


class CalibrationError(RuntimeError):
    """A calibration that cannot give an answer (no force to compare, every grid failed)."""


def cache_dir() -> Path:
    return Path(os.environ.get("MUSCLE_FENICS_CACHE", Path.home() / ".cache" / "muscle_fenics"))


def physics_key(scene) -> str:
    """A hash of what the calibration depends on (not the grid, scheme, output; the
    candidate grids)."""
    d = dataclasses.asdict(scene)
    d["candidates"] = [list(CANDIDATES), list(TRIQUADRATIC), list(SERENDIPITY)]
    for k in ("grid", "output", "path"):
        d.pop(k, None)
    d["solver"] = {k: v for k, v in d["solver"].items()
                   if k not in ("scheme", "pc_lag", "pc_rebuild_its", "petsc")}
    d["geometry_file"] = str(scene.surface_file) if scene.geometry.file else None
    return hashlib.sha256(json.dumps(d, sort_keys=True, default=str).encode()).hexdigest()[:16]


def _run(scene_path: Path, overrides: list[str], comm) -> dict:
    """bench.run_scene of the scene with ``overrides``; a failed run raises."""
    from muscle_fenics.apps.bench import run_scene

    r = run_scene(scene_path, overrides, comm)
    if r["status"] != "ok":
        raise RuntimeError(r["message"])
    return r


def calibrate(scene_path: Path, overrides: list[str], comm, until: float = CALIBRATION_END,
              tolerance: float = 0.0) -> dict:
    """The calibration table of the scene file with ``overrides`` over t ≤ min(t_end, until)
    (``until`` = 0: the whole t_end) that :func:`choose` needs for ``tolerance`` (0: every
    candidate), from the cache and the runs it misses."""
    import numpy as np

    from muscle_fenics.config.scene import load_scene

    scene = load_scene(scene_path, overrides)
    end = scene.solver.t_end if until <= 0 else min(scene.solver.t_end, until)
    path = cache_dir() / f"calibration-{physics_key(scene)}-{end:g}s.json"
    common = [*overrides, "solver.scheme=newton", f"solver.t_end={end}",
              "output.fields_every=0"]
    ran_before = path.exists()
    if ran_before:
        table = json.loads(path.read_text())
    else:
        ref = _run(scene_path, common + ["model.kind=reference"], comm)
        if not ref["peak_N"] > 0:
            raise CalibrationError(
                f"the reference's peak tendon force up to t = {end} s is {ref['peak_N']:.3g} "
                "N: nothing to calibrate against (no activation?)")
        table = {"reference_peak_N": ref["peak_N"], "reference_cells": ref["n_cells"],
                 "reference_cell_size_m": scene.reference.cell_size, "t_end_s": end,
                 "reference_times": ref["times"], "reference_forces": ref["forces"],
                 "rows": []}
    table.pop("cached", None)
    peak_ref = table["reference_peak_N"]
    ran = []
    def measure(degree, element, cells):
        grid = {"grid_cells": cells, "degree": degree, "element": element}
        try:
            r = _run(scene_path, common + [f"grid.cells={cells}", f"grid.degree={degree}",
                                           f"grid.element={element}"], comm)
        except Exception as exc:  # a failed candidate is a row, not a crash
            return {**grid, "n_cells": None, "peak_N": None, "error": None,
                    "message": f"{type(exc).__name__}: {exc}"}
        F_ref = np.interp(r["times"], table["reference_times"], table["reference_forces"])
        error = float(np.max(np.abs(np.asarray(r["forces"]) - F_ref))) / peak_ref
        return {**grid, "n_cells": r["n_cells"], "n_dofs": r["n_dofs"], "peak_N": r["peak_N"],
                "ms_per_step": r["ms_per_step"],
                "peak_error": abs(r["peak_N"] - peak_ref) / peak_ref, "error": error}

    def save():
        if comm.rank == 0:
            path.parent.mkdir(parents=True, exist_ok=True)
            path.write_text(json.dumps(table, indent=1))

    def measured(degree, element, cells):
        row = measure(degree, element, cells)
        ran.append(row)
        table["rows"].append(row)
        save()  # a calibration cut short keeps the grids it ran
        return row

    climb(table["rows"], measured, tolerance)
    table["cached"] = str(path) if ran_before and not ran else None
    return table


def _key(row: dict) -> tuple[int, str, int]:
    return row["degree"], row["element"], row["grid_cells"]


def climb(rows: list[dict], measure, tolerance: float) -> None:
    """Extend ``rows`` (calibration rows, :func:`calibrate`) by ``measure(degree, element,
    cells)`` → row until :func:`choose` has its answer (module docstring): cheapest first, each
    element's ladder upwards, an element closed by its first grid within ``tolerance``, every
    element closed whose last grid cost as much per step as the best grid within it. Rows
    already in ``rows`` are not measured again; with no grid within the tolerance every
    candidate is run."""
    known = {_key(r): r for r in rows}
    steps = ladders()
    at = dict.fromkeys(steps, 0)
    cost = dict.fromkeys(steps, 0.0)
    closed: set[tuple[int, str]] = set()
    best = None
    while True:
        open_ = [f for f in steps if f not in closed and at[f] < len(steps[f])
                 and (best is None or cost[f] < best["ms_per_step"])]
        if not open_:
            return
        family = min(open_, key=lambda f: cost[f])  # ties: the ladders' order
        key = (*family, steps[family][at[family]])
        at[family] += 1
        row = known.get(key) or measure(*key)
        if row["error"] is None:
            continue
        cost[family] = row["ms_per_step"]
        if row["error"] <= tolerance:
            closed.add(family)
            if best is None or row["ms_per_step"] < best["ms_per_step"]:
                best = row


def _family(r: dict) -> tuple[int, str]:
    return r["degree"], r["element"]


def _hexes(r: dict) -> str:
    tag = {(1, "lagrange"): "", (2, "lagrange"): " Q2", (2, "serendipity"): " S2"}
    return f"{r['n_cells']}{tag[_family(r)]}"


def choose(table: dict, tolerance: float) -> tuple[dict, str]:
    """(row, explanation) of the chosen candidate: per element the coarsest within
    ``tolerance``, of those the one cheapest per step (module docstring)."""
    done = [r for r in table["rows"] if r["error"] is not None]
    if not done:
        raise CalibrationError("every candidate grid failed: " + "; ".join(
            f"{r['grid_cells']}: {r.get('message', '')}" for r in table["rows"]))
    coarsest = {}
    for r in done:
        d = _family(r)
        if r["error"] <= tolerance and (d not in coarsest
                                        or r["n_cells"] < coarsest[d]["n_cells"]):
            coarsest[d] = r
    if coarsest:
        row = min(coarsest.values(), key=lambda r: r["ms_per_step"])
        why = (f"the cheapest grid within {100 * tolerance:g} %: force time course within "
               f"{100 * row['error']:.2f} % of the reference's peak "
               f"({table['reference_peak_N']:.4g} N; its own peak {row['peak_N']:.4g} N)")
    else:
        row = min(done, key=lambda r: r["error"])
        why = (f"no candidate is within {100 * tolerance:g} %; the most accurate has "
               f"{100 * row['error']:.2f} %")
    errors = ", ".join(f"{_hexes(r)}: {100 * r['error']:.1f} %" for r in done)
    skipped = len(set(ladder()) - {_key(r) for r in table["rows"]})
    if skipped:
        errors += f"; {skipped} finer candidates not run (they cost more per step)"
    src = f"cached {table['cached']}" if table.get("cached") else "calibrated now"
    return row, (f"grid.cells = {row['grid_cells']}, grid.degree = {row['degree']}, "
                 f"grid.element = {_family(row)[1]} ({row['n_cells']} hexes), {why}; "
                 f"errors by hexes {errors} ({src}, "
                 f"reference {table['reference_cells']} cells of "
                 f"{1e3 * table['reference_cell_size_m']:g} mm, t_end {table['t_end_s']} s)")
