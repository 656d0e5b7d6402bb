"""The verification box (3 × 1 × 1 cm) shared by the matrix tests and demos/foundation_checks."""

from __future__ import annotations

from muscle_fenics.apps.simulation import build
from muscle_fenics.config.scene import scene_from_dict


def box_scene(tissue="muscle", stretch=1.2, cells=(3, 1, 1), kind="roller",
              volumetric="reduced", steps=4, sampling=1.0, degree=1, element="lagrange"):
    """Quasi-static stretch of the box in ``steps`` load steps (``sampling``: the grid's
    energy sampling; ``degree``, ``element``: trilinear, triquadratic or serendipity
    hexes)."""
    return scene_from_dict({
        "geometry": {"kind": "box", "size": [0.03, 0.01, 0.01]},
        "grid": {"cells": list(cells), "volumetric": volumetric,
                 "energy_sampling": sampling, "degree": degree, "element": element},
        "materials": {"matrix": tissue},
        "boundary": {"kind": kind, "stretch": stretch},
        # a fresh factorisation per Newton iteration: above 500 dofs the kept one's GMRES
        # fails on the clamped block's large load steps (24 × 8 × 8: 132 Newton iterations
        # and 3 cut-backs against 33, the same force to 1e-13)
        "solver": {"scheme": "quasistatic", "dt": 1.0 / steps, "t_end": 1.0, "pc_lag": 1},
    })


def solve(scene):
    """Build the scene and step it to t_end; returns the Simulation."""
    sim = build(scene)
    n = round(scene.solver.t_end / scene.solver.dt)
    for k in range(n):
        sim.stepper.advance(k * scene.solver.dt, (k + 1) * scene.solver.dt)
    return sim
