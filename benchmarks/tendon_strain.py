"""Tendon strain at full activation of the shipped scenes: what a biomechanist checks first.

    python benchmarks/tendon_strain.py --out docs [--arch parallel pennate bipennate]
                                       [--model embedded reference] [--set KEY=VALUE ...]

Protocol: the shipped scene, both tendon tips held, activation ramped 0 → 1 in 0.1 s and held
to 0.3 s (``newton``, Δt = 5 ms: the fibers are isometric at the end, fv = 1). Measured at the
end:

- the tendon strain of each tendon, ε = ΣL / ΣL0 − 1 over its springs (the tendon's
  collagen: its elongation, tip to junction, averaged over the cross-section; on the
  reference, whose springs are a continuum, the spring lines sampled from its field);
- the junction strain Δx / L_t: the x displacement of the tendon–belly junction (the mean
  over 7 points of its cross-section inside 0.6 × the tendon radius) against the held tip, over
  the tendon's rest length L_t (what ultrasound measures; it differs from the springs' where
  the tendon bends: the pennate sheets pull it off its axis);
- the insertion force F, F / F0 (F0: the muscle's maximal isometric force, the fibers' sum)
  and the nominal tendon stress F / A_springs where the springs' cross-section is known;
- the force-transmission efficiency F / Σ_i T_i cos α_i: the tendon force over what the fibers
  pull along the line of action (T_i: fiber i's mean segment tension, a fl fv F0,i; α_i: the
  angle of its current chord to x);

Human tendons stretch 2–6 % at maximal force (Maganaris & Paul 1999, J Physiol 521:307);
OpenSim's default tendon strain at F0 is 0.049. Writes DIR/tendon_strain.json (merged with
the cases already there) and prints one line per case.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

SCENES = Path(__file__).resolve().parents[1] / "demos" / "scenes"
PROTOCOL = ["solver.scheme=newton", "solver.dt=0.005", "solver.t_end=0.3",
            "activation.ramp={t0=0.0, t1=0.1, a0=0.0, a1=1.0}", "output.fields_every=0"]


def junction_points(x: float, radius: float) -> np.ndarray:
    """7 points of the junction plane at ``x``: the axis and a hexagon at 0.6 r."""
    ang = np.linspace(0, 2 * np.pi, 7)[:-1]
    ring = np.column_stack([np.full(6, x), 0.6 * radius * np.cos(ang),
                            0.6 * radius * np.sin(ang)])
    return np.vstack([[x, 0.0, 0.0], ring])


def measure(scene_path: Path, overrides: list[str]) -> dict:
    from muscle_fenics.apps.simulation import build
    from muscle_fenics.config.scene import load_scene
    from muscle_fenics.run.probes import probe

    scene = load_scene(scene_path, PROTOCOL + overrides)
    sim = build(scene)
    n = round(scene.solver.t_end / scene.solver.dt)
    force = 0.0
    for k in range(n):
        for rep in sim.stepper.advance(k * scene.solver.dt, (k + 1) * scene.solver.dt):
            force = sim.boundary.end_forces(rep.internal_force, rep.u)["insertion"]
    g = scene.geometry
    lo, hi = sim.muscle.surface.bounds
    x_o, x_i = sim.muscle.tendon_planes
    r_t = g.tendon_radius
    u_o = probe(sim.u, junction_points(x_o, r_t))[:, 0]
    u_i = probe(sim.u, junction_points(x_i, r_t))[:, 0]
    L_o, L_i = x_o - lo[0], hi[0] - x_i
    spring_strain = {"origin": None, "insertion": None}
    along = None
    for term in sim.stepper.physics.vector_terms:
        if term.name == "fibers":
            # Σ_i T_i cos α_i: each fiber's mean segment tension times the cosine of its
            # current chord to the line of action (what the fibers put on it)
            f = term.fibers
            x = term.lines.positions(sim.u.x.array).reshape(f.n_fibers, -1, 3)
            chord = x[:, -1] - x[:, 0]
            cos = np.abs(chord[:, 0]) / np.linalg.norm(chord, axis=1)
            T = sim.stepper.accepted_evaluations["fiber_tension_N"]
            T = T.reshape(f.n_fibers, -1).mean(axis=1)
            along = float(np.sum(T * cos))
    springs = sim.muscle.springs
    if springs is not None:  # the spring lines in the field (the reference's: sampled from it)
        fs = springs.springs
        lines = next((t.lines for t in sim.stepper.physics.vector_terms
                      if t.name == "tendon_springs"), None)
        x = (lines.positions(sim.u.x.array) if lines is not None
             else fs.points + probe(sim.u, fs.points, sim.disc.embed_tolerance))
        seg = fs.segments
        L = np.linalg.norm(x[seg[:, 1]] - x[seg[:, 0]], axis=1)
        L0 = np.linalg.norm(fs.points[seg[:, 1]] - fs.points[seg[:, 0]], axis=1)
        mid = 0.5 * (fs.points[seg[:, 0], 0] + fs.points[seg[:, 1], 0])
        for end, side in (("origin", mid < 0.5 * (lo[0] + hi[0])),
                          ("insertion", mid >= 0.5 * (lo[0] + hi[0]))):
            spring_strain[end] = float(np.sum(L[side]) / np.sum(L0[side]) - 1.0)
    tendon = sim.muscle.tendon
    area = None  # the springs' cross-section per tendon
    if springs is not None and tendon is not None:
        area = tendon.spring_stiffness / springs.youngs_modulus
    F0 = sim.muscle.fibers.F0
    return {"n_cells": sim.disc.summary.n_cells, "n_dofs": sim.n_dofs,
            "origin_strain": float(np.mean(u_o) / L_o),
            "insertion_strain": float(-np.mean(u_i) / L_i),
            "origin_spring_strain": spring_strain["origin"],
            "insertion_spring_strain": spring_strain["insertion"],
            "tendon_force_N": float(force), "F0_N": float(F0),
            "force_over_F0": float(force / F0),
            "fiber_force_along_line_N": along,
            "transmission_efficiency": None if not along else float(force / along),
            "spring_area_m2": area,
            "spring_stress_MPa": None if area is None else float(force / area / 1e6)}


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("--out", type=Path, default=Path("docs"))
    parser.add_argument("--arch", nargs="+", default=["parallel", "pennate", "bipennate"])
    parser.add_argument("--model", nargs="+", default=["embedded"],
                        choices=["embedded", "reference"])
    parser.add_argument("--set", action="append", default=[], dest="overrides")
    parser.add_argument("--label", default="shipped")
    args = parser.parse_args()
    path = args.out / "tendon_strain.json"
    stored = json.loads(path.read_text()) if path.exists() else {}
    for arch in args.arch:
        for model in args.model:
            extra = ["model.kind=reference"] if model == "reference" else []
            r = measure(SCENES / f"{arch}.toml", extra + args.overrides)
            r.update(arch=arch, model=model, overrides=args.overrides)
            stored[f"{args.label} {arch} {model}"] = r
            args.out.mkdir(parents=True, exist_ok=True)
            path.write_text(json.dumps(stored, indent=1))
            print(f"{args.label} {arch:9s} {model:9s} {r['n_cells']:5d} cells  tendon strain "
                  f"{100 * r['origin_spring_strain']:.2f} / "
                  f"{100 * r['insertion_spring_strain']:.2f} % (junctions "
                  f"{100 * r['origin_strain']:.2f} / {100 * r['insertion_strain']:.2f} %)  "
                  f"efficiency {r['transmission_efficiency'] or 0:.3f}  "
                  f"F {r['tendon_force_N']:.1f} N "
                  f"= {100 * r['force_over_F0']:.1f} % of F0", flush=True)


if __name__ == "__main__":
    main()
