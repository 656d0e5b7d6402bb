"""A scene assembles only the models it names: what is not named is neither built nor on the
hot path, and the per-model clocks account for the step time."""

from __future__ import annotations

import pytest
from conftest import SCENES

from muscle_fenics.apps.bench import TRILINEAR_20
from muscle_fenics.apps.simulation import build
from muscle_fenics.config.scene import load_scene

SHORT = ["output.fields_every=0", "solver.t_end=0.02"]
CASES = {
    # name: (scene, overrides, the models that must be assembled)
    # (the rasterised grid holds the tendon extremities by embedded anchors, "supports", and
    # ties its cut hexes by the ghost penalty)
    "bipennate, all": ("bipennate", list(TRILINEAR_20),
                       ["matrix", "fibers", "tendon_springs", "membrane", "supports",
                        "ghost_penalty", "inertia"]),
    "no membrane": ("bipennate", [*TRILINEAR_20, "membrane.enabled=false"],
                    ["matrix", "fibers", "tendon_springs", "supports", "ghost_penalty",
                     "inertia"]),
    "no membrane, no springs, no ghost penalty": (
        "bipennate", [*TRILINEAR_20, "membrane.enabled=false", "tendon_springs.enabled=false",
                      "grid.ghost_penalty=0"], ["matrix", "fibers", "supports", "inertia"]),
    "quasi-static: no mass": ("parallel", ["solver.scheme=quasistatic", "solver.dt=0.01"],
                              ["matrix", "fibers", "tendon_springs", "supports",
                               "ghost_penalty"]),
    "bare matrix with a point load": ("muscle", [], ["matrix", "point_loads", "supports",
                                                      "ghost_penalty", "inertia"]),
    "box: nodal supports": ("uniaxial", ["solver.dt=0.01"], ["matrix"]),
}


@pytest.mark.parametrize("name", list(CASES))
def test_only_the_named_models_are_assembled_and_clocked(name, tmp_out):
    scene_name, overrides, expected = CASES[name]
    sim = build(load_scene(SCENES / f"{scene_name}.toml", SHORT + overrides))
    assert sorted(sim.models) == sorted(expected)
    terms = {t.name for t in sim.stepper.physics.vector_terms + sim.stepper.physics.loads}
    assert terms == set(expected) - {"matrix", "inertia"}
    assert (sim.stepper.problem.mass is None) == ("inertia" not in expected)
    assert (sim.membrane is None) == ("membrane" not in expected)
    summary = sim.run(tmp_out, progress=False)
    assert summary["status"] == "ok"
    cost = summary["cost_ms_per_step"]  # the slowest rank's, the same on every rank
    # every clock belongs to an assembled model or to the solver, and each assembled one ran
    assert set(cost) == set(expected) | {"solver"}
    assert all(v > 0 for v in cost.values())
    # the clocks run inside the steps: together they cannot exceed the stepping time
    wall_ms = 1e3 * summary["wall_s"] / summary["n_steps"]
    assert sum(cost.values()) <= wall_ms * (1 + 1e-6)
