"""Auto-resolution: the coarsest grid whose tendon force is within a tolerance of the reference.

``muscle-fenics run SCENE --tolerance 0.02 [--calibrate-until T]`` calibrates once per scene:
the scene is run with its own physics — its activation, Δt and materials, with ``newton`` and
to min(t_end, T) (T = 0.2 s by default; ``--calibrate-until 0``: the whole t_end) — on the fine
reference (``reference.cell_size``) and on the embedded grids ``grid.cells`` ∈ CANDIDATES
(trilinear), ∈ TRIQUADRATIC (``grid.degree = 2``) and ∈ SERENDIPITY (``grid.degree = 2``,
``grid.element = 'serendipity'``). The
error of a grid is its force time course's: max_t |F(t) − F_ref(t)| / max_t |F_ref| over the
window (F_ref interpolated at the grid's step times), which bounds the peak-force error too.
The table goes to ``calibration-HASH.json`` in the cache folder (``$MUSCLE_FENICS_CACHE``,
default ``~/.cache/muscle_fenics``), HASH covering the scene's physics (everything but the
grid, solver scheme and output keys), the window and the candidates. Per element (trilinear,
triquadratic, serendipity) the coarsest candidate whose error is below the tolerance
qualifies; of the (at most three) qualifying grids the one whose calibration run cost less
per step is chosen (a triquadratic hex costs ≈ 5× a trilinear one of the same lattice per
dof, a serendipity hex about half a triquadratic one: hexes and dofs do not rank them); if
none qualifies, the most accurate candidate. The run uses it. The coarse error
is not monotone in the hex count (README "The trade"), hence a measured table rather than a
rate; a window shorter than the run can pick a grid that is lucky only early on.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
from pathlib import Path

CANDIDATES = (1, 18, 40, 80, 150, 300, 608)
"""``grid.cells`` tried with trilinear hexes (1 to 640 hexes on the typical muscle)."""
TRIQUADRATIC = (18, 30, 36, 55, 80, 85)
"""``grid.cells`` tried with ``grid.degree = 2`` (on the shipped muscle 20, 46, 65, 72, 104 and
88 hexes: the tendon-aligned lattice's count is not monotone in ``grid.cells``; no step above
1.5 between neighbours, as the triquadratic error falls steeply there; from ≈ 170 hexes a step
costs more than the 6 mm reference's; docs/findings.md)."""
SERENDIPITY = (18, 30, 36, 55, 80, 85)
"""``grid.cells`` tried with serendipity hexes (the triquadratic ladder's lattices; over 8
lattice shifts of the pennate scene 0.3–0.7 points less accurate than triquadratic hexes at
about half their cost per step, docs/findings.md)."""
CALIBRATION_END = 0.2


def ladder() -> list[tuple[int, str, int]]:
    """(degree, element, grid.cells) of every candidate, in calibration order."""
    return [*((1, "lagrange", c) for c in CANDIDATES),
            *((2, "lagrange", c) for c in TRIQUADRATIC),
            *((2, "serendipity", c) for c in SERENDIPITY)]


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


def calibrate(scene_path: Path, overrides: list[str], comm,
              until: float = CALIBRATION_END) -> dict:
    """The calibration table of the scene file with ``overrides`` over t ≤ min(t_end, until)
    (``until`` = 0: the whole t_end), computed or read from the cache."""
    import numpy as np

    from muscle_fenics.config.scene import load_scene

    scene = load_scene(scene_path, overrides)
    end = scene.solver.t_end if until <= 0 else min(scene.solver.t_end, until)
    path = cache_dir() / f"calibration-{physics_key(scene)}-{end:g}s.json"
    if path.exists():
        table = json.loads(path.read_text())
        table["cached"] = str(path)
        return table
    common = [*overrides, "solver.scheme=newton", f"solver.t_end={end}",
              "output.fields_every=0"]
    ref = _run(scene_path, common + ["model.kind=reference"], comm)
    peak_ref = ref["peak_N"]
    if not peak_ref > 0:
        raise CalibrationError(f"the reference's peak tendon force up to t = {end} s is "
                               f"{peak_ref:.3g} N: nothing to calibrate against (no activation?)")
    rows = []
    for degree, element, cells in ladder():
        grid = {"grid_cells": cells, "degree": degree, "element": element}
        try:
            r = _run(scene_path, common + [f"grid.cells={cells}", f"grid.degree={degree}",
                                           f"grid.element={element}"], comm)
            F_ref = np.interp(r["times"], ref["times"], ref["forces"])
            error = float(np.max(np.abs(np.asarray(r["forces"]) - F_ref))) / peak_ref
            rows.append({**grid, "n_cells": r["n_cells"], "n_dofs": r["n_dofs"],
                         "peak_N": r["peak_N"], "ms_per_step": r["ms_per_step"],
                         "peak_error": abs(r["peak_N"] - peak_ref) / peak_ref, "error": error})
        except Exception as exc:  # a failed candidate is a row, not a crash
            rows.append({**grid, "n_cells": None, "peak_N": None, "error": None,
                         "message": f"{type(exc).__name__}: {exc}"})
    table = {"reference_peak_N": peak_ref, "reference_cells": ref["n_cells"],
             "reference_cell_size_m": scene.reference.cell_size, "t_end_s": end, "rows": rows}
    if comm.rank == 0:
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(table, indent=1))
    table["cached"] = None
    return table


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
    src = f"cached {table['cached']}" if table.get("cached") else "calibrated now"
    return row, (f"grid.cells = {row['grid_cells']}, grid.degree = {row['degree']}, "
                 f"grid.element = {_family(row)[1]} ({row['n_cells']} hexes), {why}; "
                 f"errors by hexes {errors} ({src}, "
                 f"reference {table['reference_cells']} cells of "
                 f"{1e3 * table['reference_cell_size_m']:g} mm, t_end {table['t_end_s']} s)")
