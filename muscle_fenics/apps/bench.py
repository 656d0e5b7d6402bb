"""The speed/accuracy trade: ``muscle-fenics bench --out DIR [--quick] [--arch A]``.

One protocol for every model (also the verification suite's, benchmarks/verification.py): the
shipped scene of the architecture, both tendon ends fixed, isometric, activation ramped
0 → 0.5 in 0.1 s and held to 0.2 s. The sweep runs the embedded model over grid resolutions,
schemes (``linearized`` / ``newton``), time steps, segments per fiber and trilinear,
triquadratic or serendipity hexes, and the fine
reference once; each case runs in its own process (so that its peak memory is its own), is
repeated, and reports

- ``steps_per_s``: the median over the repeats of steps / stepping wall time (set-up, form
  compilation and the loading of the compiled kernels excluded), one core (cases slower than
  200 ms per step run once);
- ``cost_ms_per_step``: what each assembled model costs per step, from the stepper's clocks
  (:attr:`muscle_fenics.solve.problem.Problem.cost`; ``solver``: SNES and the linear solves);
- ``peak_rss_mb``: the process's peak resident memory;
- ``force_error``: |F(t_end) − F_ref(t_end)| / F_ref(t_end), the reference the finest
  O-grid stored by benchmarks/verification.py (docs/verification_ARCH.json), or one computed
  in the run (6 mm; 14.5 mm with ``--quick``);
- ``displacement_error``: RMS |u − u_ref| over 27 belly probes / RMS |u_ref|.

Writes DIR/bench.json (a list of rows), DIR/bench.md and DIR/pareto.png (error against time per
step, one curve per scheme). ``--quick`` (2 grids × 2 schemes, one repeat, a coarse reference)
finishes in under a minute on this machine.
"""

from __future__ import annotations

import json
import resource
import subprocess
import sys
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np

from muscle_fenics.run.driver import Observer

SCENES = Path(__file__).resolve().parents[2] / "demos" / "scenes"
PROTOCOL = ["solver.scheme=newton", "solver.dt=0.005", "solver.t_end=0.2",
            "activation.ramp={t0=0.0, t1=0.1, a0=0.0, a1=0.5}", "output.fields_every=0"]
TRILINEAR_20 = ("grid.cells=18", "grid.degree=1", "grid.element=lagrange")
"""The paper's coarse grid (18 target cells: 20 trilinear hexes on the unshifted lattice) on any
shipped scene; the pennate and bipennate scenes ship quadratic hexes."""
VARIANTS = {"parallel": [], "pennate": [], "bipennate": []}
"""Overrides of the shipped scenes under the protocol (none: the scenes as shipped)."""
# the reference's cost in a bench row is the stored run's (measured alone or beside one other
# run on the second core; README "The trade")


def probe_points(morph) -> np.ndarray:
    """27 points inside the belly: template u ∈ {0.2, 0.5, 0.8}, v, w ∈ {0.25, 0.5, 0.75}."""
    g = np.array([0.2, 0.5, 0.8])
    c = np.array([0.25, 0.5, 0.75])
    U, V, W = np.meshgrid(g, c, c, indexing="ij")
    return morph(np.stack([U, V, W], -1).reshape(-1, 3))


def run_protocol(arch: str, overrides: list[str]) -> dict:
    """One run of the protocol on the shipped scene of ``arch``."""
    return run_scene(SCENES / f"{arch}.toml", PROTOCOL + VARIANTS[arch] + overrides)


def run_scene(path: Path, overrides: list[str], comm=None) -> dict:
    """Step a scene to its t_end in memory (no output files): force over time, probe
    displacements at the end, timings; a step failure ends it with ``status = "failed"``."""
    from muscle_fenics.apps.simulation import build
    from muscle_fenics.config.scene import load_scene
    from muscle_fenics.run.driver import drive
    from muscle_fenics.run.probes import probe
    from muscle_fenics.run.timegrid import time_grid

    scene = load_scene(path, overrides)
    t0 = time.perf_counter()
    sim = build(scene, comm)
    sim.stepper.warm_up()  # numba's kernels load (or compile) here, not in the first step
    setup = time.perf_counter() - t0
    plan = sim.plan
    grid = time_grid(plan.t_end, plan.dt)
    record = _InMemory(sim.boundary.end_force_vectors)
    t0 = time.perf_counter()
    outcome = drive(sim.stepper, grid, 0, [record], None, sim.comm)
    wall = time.perf_counter() - t0
    if outcome.error is not None:
        raise outcome.error
    status, message = outcome.status, outcome.message
    times, forces, iterations, insertion = (record.times, record.forces, record.iterations,
                                            record.insertion)
    n = len(grid) - 1 if status == "ok" else max(len(times), 1)
    held = held_state(sim)
    held["insertion_force_N"] = None if insertion is None else [float(f) for f in insertion]
    u = probe(sim.u, probe_points(sim.muscle.morph))
    grid_setup = sim.grid_setup()
    return {"status": status, "message": message, "scheme": plan.solver.scheme.value,
            "dt_s": plan.dt, "n_cells": sim.disc.summary.n_cells,
            "n_dofs": sim.n_dofs, "setup_s": setup,
            "ms_per_step": 1e3 * wall / n, "steps_per_s": n / wall, "times": times,
            "forces": forces, "peak_N": float(np.max(np.abs(forces), initial=0.0)),
            "probes": u.tolist(),
            "displacement_degree": grid_setup.displacement_degree,
            "displacement_element": grid_setup.displacement_element,
            "n_fibers": sim.muscle.fibers.n_fibers if sim.muscle.fibers else 0,
            "newton": sim.stepper.total_newton, "newton_per_step": iterations,
            "substeps_per_step": record.substeps,
            "rebuilds": sim.stepper.solver.total_rebuilds,
            "F0_N": sim.muscle.fibers.F0 if sim.muscle.fibers else 0.0,
            "models": sim.models, "cost_ms_per_step": sim.stepper.cost_per_step(len(times)),
            "held": held}


class _InMemory(Observer):
    """The tendon force over time in memory: the insertion's x force per accepted sub-step
    (positive in tension), the Newton iterations and the continuation's sub-steps per grid
    step, the last force vector."""

    def __init__(self, end_force_vectors):
        self.end_force_vectors = end_force_vectors
        self.times, self.forces, self.iterations, self.substeps = [], [], [], []
        self.insertion = None

    def after(self, k, t1, reports):
        self.iterations.append(sum(rep.newton_iterations for rep in reports))
        self.substeps.append(sum(rep.substeps for rep in reports))
        for rep in reports:
            self.times.append(rep.t)
            self.insertion = self.end_force_vectors(rep.internal_force, rep.u)["insertion"]
            self.forces.append(float(self.insertion[0]))


def held_state(sim) -> dict:
    """Where the energy sits at the last state, comparable between the coarse grid and the
    reference (both share the matrix law, the springs and the sheets; the fibers are discrete
    lines on the one and a continuum on the other): the matrix's deviatoric and volumetric
    energy and the tendons' share of it, the sheets' and the tendon springs' strain energy
    (J), and the fibers' mean stretch λ_f weighted by rest length (continuum: by the fiber
    density n, ∫ n λ_f dx / ∫ n dx) and its standard deviation; and the discrete fibers'
    polylines in the model's displacement (on the reference: sampled from its field), their
    mean segment stretch by position along the fiber (``fiber_profile``, origin side first)
    and their length-weighted mean |cos| to the muscle axis; on the lattice, where the fibers'
    ends sit (:func:`_insertions`). Collective."""
    import ufl
    from mpi4py import MPI

    from muscle_fenics.core.petsc import SplitForm
    from muscle_fenics.laws.springs import segments_energy
    from muscle_fenics.physics.matrix import Matrix

    comm = sim.comm
    u = sim.u

    def total(form):  # one compiled form per quadrature degree (muscle_fenics/core/petsc.py)
        return comm.allreduce(SplitForm(form).assemble_scalar(), op=MPI.SUM)

    matrix = Matrix(sim.disc.quadrature, sim.muscle.laws)
    out = {f"matrix_{k}_J": total(f) for k, f in matrix.energy_parts(u).items()}
    out["matrix_tendon_J"] = sum(total(f) for f in matrix.energy_parts(u, ("tendon",)).values())
    out["sheets_J"] = float(np.sum(sim.stepper.accepted_evaluations.get("membrane_energy_J", 0.0)))
    out["springs_J"] = 0.0
    for sp in (t for t in sim.stepper.physics.vector_terms if t.name == "tendon_springs"):
        x, seg, L0 = sp.lines.positions(u.x.array), sp.lines.segments, sp.lines.rest_length
        lam = np.linalg.norm(x[seg[:, 1]] - x[seg[:, 0]], axis=1) / L0
        out["springs_J"] += segments_energy(lam, L0, sp.EA, sp.law)
    fields = getattr(sim.disc.cells, "fields", {})
    if "spring_stiffness" in fields:  # the reference's continuum springs
        from muscle_fenics.forms.tendon_springs import spring_energy

        dx_d, _ = sim.disc.quadrature.measures()
        out["springs_J"] += total(spring_energy(ufl.Identity(3) + ufl.grad(u),
                                                fields["spring_direction"],
                                                fields["spring_stiffness"],
                                                sim.muscle.springs.law) * dx_d)
    fm = sim.muscle.fibers
    if fm is not None:
        from muscle_fenics.run.probes import probe

        fs = fm.fibers
        # the discrete fibers' segments in the model's own field (the reference: sampled)
        x = (sim.fibers.lines.positions(u.x.array) if sim.fibers is not None
             else fs.points + probe(u, fs.points, sim.disc.embed_tolerance))
        d = x[fs.segments[:, 1]] - x[fs.segments[:, 0]]
        L0 = np.linalg.norm(fs.points[fs.segments[:, 1]] - fs.points[fs.segments[:, 0]], axis=1)
        length = np.linalg.norm(d, axis=1)
        lam = length / L0
        out["fiber_profile"] = np.mean(lam.reshape(fs.n_fibers, fs.segments_per_fiber),
                                       axis=0).tolist()
        out["fiber_cos_mean"] = float(np.sum(np.abs(d[:, 0]) * L0 / length) / np.sum(L0))
    if sim.fibers is not None:
        out.update(_insertions(sim))
        mean = float(np.sum(L0 * lam) / np.sum(L0))
        out["fiber_stretch_mean"] = mean
        out["fiber_stretch_std"] = float(np.sqrt(np.sum(L0 * (lam - mean) ** 2) / np.sum(L0)))
    elif "fiber_density" in fields:
        n, a0 = fields["fiber_density"], fields["fiber_direction"]
        dx_d, _ = sim.disc.quadrature.measures()
        lam = ufl.sqrt(ufl.inner((ufl.Identity(3) + ufl.grad(u)) * a0,
                                 (ufl.Identity(3) + ufl.grad(u)) * a0))

        def integral(f):
            return total(f * dx_d)

        length = integral(n)
        mean = integral(n * lam) / length
        out["fiber_stretch_mean"] = mean
        out["fiber_stretch_std"] = float(np.sqrt(max(integral(n * (lam - mean) ** 2) / length,
                                                     0.0)))
    return out


def _insertions(sim) -> dict:
    """Where the fibers' end points (insertions on the sheets or tendons) hand their force to
    the lattice: the share of the ends whose hex holds tendon material, and the share of their
    interpolation weight on nodes that the supports' anchors also move. Collective."""
    from mpi4py import MPI

    comm = sim.comm
    fs = sim.muscle.fibers.fibers
    n = fs.segments_per_fiber + 1
    ends = np.concatenate([np.arange(fs.n_fibers) * n, np.arange(fs.n_fibers) * n + n - 1])
    emb = sim.fibers.lines.emb
    mine = np.isin(emb.owned, ends)
    tendon = sim.disc.cells.phi_cell["tendon"]
    dg0 = tendon.function_space.dofmap.list.array
    in_tendon = tendon.x.array[dg0[emb.cells[mine]]] > 0
    anchors = sim.boundary.anchors
    held = (np.unique(anchors.elements.emb.dofs) if anchors is not None
            else np.zeros(0, dtype=np.int64))
    on_support = np.sum(emb.N[mine] * np.isin(emb.dofs[mine], held), axis=1)
    total = comm.allreduce(int(np.sum(mine)), op=MPI.SUM)
    return {"ends_in_tendon_hexes": comm.allreduce(float(np.sum(in_tendon)), op=MPI.SUM) / total,
            "end_weight_on_support_nodes": comm.allreduce(float(np.sum(on_support)),
                                                          op=MPI.SUM) / total}


def compare(row: dict, ref: dict) -> dict:
    """Force (peak, final, time course) and probe-displacement errors of ``row`` against
    ``ref``."""
    F_ref = np.interp(row["times"], ref["times"], ref["forces"])
    peak = ref["peak_N"]
    u, u_ref = np.asarray(row["probes"]), np.asarray(ref["probes"])
    rms = np.sqrt(np.mean(np.sum(u_ref ** 2, axis=1)))
    err = float(np.sqrt(np.mean(np.sum((u - u_ref) ** 2, axis=1))))
    return {"peak_error": (row["peak_N"] - peak) / peak,
            "force_error": abs(row["forces"][-1] - ref["forces"][-1]) / abs(ref["forces"][-1]),
            "time_course_error": float(np.max(np.abs(np.asarray(row["forces"]) - F_ref)) / peak),
            "displacement_error": err / rms, "displacement_error_mm": 1e3 * err,
            "displacement_ref_rms_mm": 1e3 * rms}


def _case_in_subprocess(arch: str, overrides: list[str]) -> dict:
    cmd = [sys.executable, "-m", "muscle_fenics.apps.bench", "--case", arch, *overrides]
    proc = subprocess.run(cmd, capture_output=True, text=True)
    if proc.returncode != 0:
        raise RuntimeError(f"bench case {arch} {overrides} failed: {proc.stderr[-1500:]}")
    return json.loads(proc.stdout.strip().splitlines()[-1])


def cases_in_pool(items, case_of, store, jobs: int) -> None:
    """Run ``_case_in_subprocess(*case_of(item))`` for every item, ``jobs`` processes at a
    time, and ``store(item, result)`` as each finishes (one at a time: the benchmarks write
    their tables there, so that a long campaign cut short keeps what it ran); a case that
    crashes is stored as its RuntimeError."""
    lock = threading.Lock()

    def one(item):
        try:
            result = _case_in_subprocess(*case_of(item))
        except RuntimeError as exc:
            result = exc
        with lock:
            store(item, result)

    with ThreadPoolExecutor(max_workers=jobs) as pool:
        list(pool.map(one, items))


def sweep(quick: bool) -> list[tuple[str, list[str]]]:
    """(label, overrides) of the embedded cases."""
    grids = (1, 18) if quick else (1, 18, 30, 80, 150, 608)
    cases = [(f"{c} cells, {s}", [f"grid.cells={c}", f"solver.scheme={s}"])
             for c in grids for s in ("linearized", "newton")]
    if not quick:
        lin = ["grid.cells=18", "solver.scheme=linearized"]
        cases += [("18 cells, linearized, no fv", [*lin, "fibers.force_velocity=none"]),
                  ("18 cells, linearized, dt 2 ms", [*lin, "solver.dt=0.002"]),
                  ("18 cells, linearized, 10 segments", [*lin, "fibers.segments_per_fiber=10"]),
                  ("18 cells, linearized, 3×3×3 points", [*lin, "grid.quadrature_points=3"]),
                  ("30 cells, linearized, 3×3×3 points", ["grid.cells=30",
                                                          "solver.scheme=linearized",
                                                          "grid.quadrature_points=3"]),
                  ("18 cells, linearized, lattice not aligned",
                   [*lin, "grid.align_tendons=false"])]
        cases += [(f"{c} cells, triquadratic, {s}", [f"grid.cells={c}", "grid.degree=2",
                                                     f"solver.scheme={s}"])
                  for c in (30, 80) for s in ("linearized", "newton")]
        cases += [(f"{c} cells, serendipity, {s}", [f"grid.cells={c}", "grid.degree=2",
                                                    "grid.element=serendipity",
                                                    f"solver.scheme={s}"])
                  for c in (18, 30, 80) for s in ("linearized", "newton")]
    # on the paper's trilinear hexes unless a case says otherwise (the scenes ship quadratic)
    return [(label, [*TRILINEAR_20, *overrides]) for label, overrides in cases]


def stored_reference(arch: str, folder: Path) -> dict | None:
    """The finest O-grid reference stored by benchmarks/verification.py, if any."""
    path = folder / f"verification_{arch}.json"
    if not path.exists():
        return None
    runs = json.loads(path.read_text()).get("runs", {})
    og = [r for r in runs.values() if r.get("kind") == "reference" and r.get("mesh") == "ogrid"
          and r["status"] == "ok"]
    return min(og, key=lambda r: r["cell_size_m"]) if og else None


DOCS = Path(__file__).resolve().parents[2] / "docs"


def run_bench(out: Path, arch: str, quick: bool, repeats: int | None = None,
              t_end: float = 0.2) -> list[dict]:
    """The sweep (see the module docstring); ``t_end`` shortens the protocol (smoke tests).
    The reference is the finest O-grid of docs/verification_ARCH.json (the full protocol, not
    with ``--quick`` or a shortened t_end), else one computed here (14.5 mm with ``--quick``,
    6 mm otherwise)."""
    out.mkdir(parents=True, exist_ok=True)
    repeats = repeats or (1 if quick else 3)
    end = [f"solver.t_end={t_end}"]
    ref = None if quick or t_end != 0.2 else stored_reference(arch, DOCS)
    if ref is None:
        h = 0.0145 if quick else 0.006
        ref = _case_in_subprocess(arch, ["model.kind=reference", f"reference.cell_size={h}",
                                         *end])
        ref["cell_size_m"] = h
    if ref["status"] != "ok":
        raise RuntimeError(f"the reference failed: {ref['message']}")
    h = ref["cell_size_m"]
    rows = [{"case": f"reference h = {1e3 * h:g} mm", "model": "reference", "arch": arch,
             "scheme": "newton", "dt": 0.005, "status": "ok", **_summary(ref),
             "force_error": 0.0, "displacement_error": 0.0}]
    for label, overrides in sweep(quick):
        runs = [_case_in_subprocess(arch, [*overrides, *end])]
        # a fine grid's step takes seconds: its rate is not noise-bound, one run is enough
        if runs[0]["ms_per_step"] < 200.0:
            runs += [_case_in_subprocess(arch, [*overrides, *end]) for _ in range(repeats - 1)]
        r = runs[0]
        r["steps_per_s"] = float(np.median([x["steps_per_s"] for x in runs]))
        r["ms_per_step"] = 1e3 / r["steps_per_s"]
        r["peak_rss_mb"] = max(x["peak_rss_mb"] for x in runs)
        errors = compare(r, ref) if r["status"] == "ok" else {
            "force_error": None, "displacement_error": None, "message": r["message"]}
        rows.append({"case": label, "model": "embedded", "arch": arch, "scheme": r["scheme"],
                     "dt": r["dt_s"], "status": r["status"], **_summary(r), **errors})
        print(f"{label:40s} {r['n_cells']:4d} hexes {r['steps_per_s']:8.1f} steps/s "
              + (f"force error {100 * rows[-1]['force_error']:5.1f} %" if r["status"] == "ok"
                 else f"failed: {r['message']}"), flush=True)
    (out / "bench.json").write_text(json.dumps(rows, indent=1))
    _markdown(rows, out / "bench.md")
    _pareto(rows, out / "pareto.png")
    return rows


def _summary(r: dict) -> dict:
    return {k: r[k] for k in ("n_cells", "n_dofs", "steps_per_s", "ms_per_step",
                              "peak_rss_mb", "peak_N", "models", "cost_ms_per_step")}


def _markdown(rows: list[dict], path: Path) -> None:
    lines = ["| case | cells | dofs | scheme | dt (s) | steps/s | ms/step | peak RSS (MB) | "
             "force error | displacement error |", "|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        errors = (f"{100 * r['force_error']:.1f} % | {100 * r['displacement_error']:.0f} %"
                  if r["status"] == "ok" else f"failed ({r['message'][:60]}…) | —")
        lines.append(f"| {r['case']} | {r['n_cells']} | {r['n_dofs']} | {r['scheme']} | "
                     f"{r['dt']:g} | {r['steps_per_s']:.1f} | {r['ms_per_step']:.1f} | "
                     f"{r['peak_rss_mb']:.0f} | {errors} |")
    models = sorted({m for r in rows for m in r["cost_ms_per_step"]},
                    key=lambda m: -max(r["cost_ms_per_step"].get(m, 0.0) for r in rows))
    lines += ["", "What each model costs per step (ms, from the stepper's clocks; `solver`: "
              "SNES and the linear solves; — : not assembled):", "",
              "| case | " + " | ".join(models) + " |", "|---|" + "---|" * len(models)]
    for r in rows:
        c = r["cost_ms_per_step"]
        lines.append(f"| {r['case']} | " + " | ".join(
            f"{c[m]:.2f}" if m in c else "—" for m in models) + " |")
    path.write_text("\n".join(lines) + "\n")


def _pareto(rows: list[dict], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 4))
    for scheme, style in (("linearized", "o-"), ("newton", "s--")):
        pts = sorted((r["ms_per_step"], max(r["force_error"], 1e-4), r["n_cells"])
                     for r in rows if r["model"] == "embedded" and r["scheme"] == scheme
                     and r["status"] == "ok")
        if pts:
            ax.loglog([p[0] for p in pts], [p[1] for p in pts], style, label=scheme)
            for x, y, c in pts:
                ax.annotate(str(c), (x, y), fontsize=7)
    ref = next(r for r in rows if r["model"] == "reference")
    ax.axvline(ref["ms_per_step"], color="k", lw=0.8, ls=":", label=ref["case"])
    ax.set_xlabel("wall time per step (ms, one core)")
    ax.set_ylabel("tendon force error vs reference")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def _case_main(argv: list[str]) -> None:
    arch, overrides = argv[0], argv[1:]
    r = run_protocol(arch, overrides)
    r["peak_rss_mb"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    print(json.dumps(r))


if __name__ == "__main__":
    if sys.argv[1:2] == ["--case"]:
        import logging

        logging.getLogger().addFilter(lambda record: record.levelno >= logging.WARNING)
        _case_main(sys.argv[2:])
