"""The 1D wire: the scene's muscle as an equilibrium Hill muscle–tendon unit (no FEM).

The unit (muscle_fenics/laws/mtu.py) has the volumetric model's Hill law and F0, the fibers' mean
length and pennation at rest, the tip-to-tip path of the held ends and, by default, the
scene's own tendon (``wire.tendon = "scene"``: the springs and the tendon matrix, the
stiffness of muscle_fenics/model/tendon.py); ``wire.tendon = "rigid"`` gives the classical
F = a fl(λ0) F0 cos α0 of an isometric rigid-tendon wire. Writes forces.csv (the volumetric
runs' columns), wire.csv (fiber length, pennation, fiber force, fiber stretch rate and the
equilibrium residual per step) and summary.json.
"""

from __future__ import annotations

import csv
import time
from pathlib import Path

import numpy as np

from muscle_fenics.config.describe import Plan
from muscle_fenics.laws.mtu import integrate
from muscle_fenics.run.output import ForcesWriter, write_summary
from muscle_fenics.run.summary import FiberSummary, RunSummary, WireSummary
from muscle_fenics.run.timegrid import time_grid

WIRE_COLUMNS = ("time_s", "activation", "fiber_length_m", "pennation_deg", "fiber_force_N",
                "fiber_stretch_rate_per_s", "tendon_force_N", "residual_N")


def run_wire(plan: Plan, out: Path, comm) -> dict:
    """Write forces.csv, wire.csv and summary.json of the wire model of ``plan``."""
    t0 = time.perf_counter()
    out = Path(out)
    if comm.rank == 0:
        out.mkdir(parents=True, exist_ok=True)
    comm.barrier()
    unit, fm, activation = plan.wire, plan.muscle.fibers, plan.muscle.activation
    times = time_grid(plan.t_end, plan.dt)
    n = len(times) - 1
    dt = plan.t_end / n
    states = integrate(unit, activation, times)
    writer = ForcesWriter(out / "forces.csv", comm)
    for s in states:
        writer.row({"time_s": s.t, "activation": s.activation, "tendon_force_N": s.tendon_force,
                    "origin_force_N": s.tendon_force, "newton_iterations": 0,
                    "ksp_iterations": 0, "dt_s": dt, "substeps": 1})
    writer.close()
    if comm.rank == 0:
        with open(out / "wire.csv", "w", newline="") as f:
            w = csv.writer(f)
            w.writerow(WIRE_COLUMNS)
            for s in states:
                w.writerow([f"{v:.12g}" for v in (
                    s.t, s.activation, s.fiber_length, np.degrees(s.pennation), s.fiber_force,
                    s.fiber_rate, s.tendon_force, s.residual)])
    wall = time.perf_counter() - t0
    forces = np.array([s.tendon_force for s in states])
    summary = RunSummary(
        scene=plan.source, model="wire", models=["wire"], n_cells=0, n_dofs=0, dt_s=dt,
        requested_dt_s=plan.dt, activation=activation.describe(), status="ok",
        message="completed", n_steps=n, t_reached_s=float(times[-1]), wall_s=wall,
        steps_per_s=n / wall if wall > 0 else 0.0, newton_iterations=0, ksp_iterations=0,
        final_tendon_force_N=float(forces[-1]),
        peak_tendon_force_N=float(np.max(np.abs(forces))),
        parts=(FiberSummary.of(fm, 1),
               WireSummary(
                   path_length_m=unit.path_length, optimal_fiber_length_m=unit.optimal_length,
                   rest_pennation_deg=float(np.degrees(unit.rest_pennation)),
                   tendon_slack_length_m=unit.tendon_slack_length,
                   tendon_stiffness_N_per_m=unit.tendon_stiffness,
                   tendon="rigid" if unit.tendon_stiffness is None else "scene",
                   max_abs_residual_N=float(max(abs(s.residual) for s in states))))).to_dict()
    write_summary(out / "summary.json", summary, comm)
    return summary
