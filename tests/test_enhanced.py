"""Enhanced assumed strain (muscle_fenics/physics/enhanced.py): the patch test in full and in
cut hexes, softer than the trilinear hex where it bends and converging to the same limit; its
condensed tangent is checked against central differences in tests/test_jacobian.py."""

from __future__ import annotations

import numpy as np
import pytest
from analytic import uniaxial
from boxes import box_scene, solve
from conftest import SCENES

from muscle_fenics.apps.simulation import build
from muscle_fenics.config.scene import load_scene
from muscle_fenics.laws.materials import MUSCLE, TENDON


# in compression the hexes' modes lose stability (K_αα indefinite: tendon at 0.97, a
# non-homogeneous branch at 0.9 with 68 instead of 114 N), docs/findings.md
@pytest.mark.parametrize("tissue, stretch, law", [("muscle", 1.3, MUSCLE),
                                                  ("tendon", 1.1, TENDON)])
def test_uniaxial_stretch_keeps_its_closed_form(tissue, stretch, law):
    """A homogeneous deformation: the enhanced parameters stay 0 and the force is the closed
    form's."""
    sim = solve(box_scene(tissue, stretch, enhanced=True))
    P11, _ = uniaxial(stretch, law)
    assert sim.tendon_forces()["insertion"] == pytest.approx(P11 * 0.01 * 0.01, rel=1e-3)
    enhanced = next(t for t in sim.stepper.physics.vector_terms if t.name == "enhanced_strain")
    assert sim.comm.allreduce(float(np.abs(enhanced.alpha.x.array).max(initial=0.0)),
                              op=max_op()) < 1e-8


def test_cut_hexes_keep_a_homogeneous_deformation_unenhanced(comm):
    """In cut hexes the modes' slopes are centred on the hex's material (∫ φ G dx = 0): an
    affine displacement leaves α = 0 there too, although the uncentred slopes' means are far
    from 0 in those hexes."""
    sim = build(load_scene(SCENES / "pennate.toml", [
        "grid.enhanced_strain=true", "grid.align_sheets=false", "grid.offset=[0.0, 0.3, 0.6]",
        "solver.scheme=newton"]))
    enhanced = next(t for t in sim.stepper.physics.vector_terms if t.name == "enhanced_strain")
    mean = sim.comm.allreduce(float(np.abs(enhanced.mean_slope.x.array).max(initial=0.0)),
                              op=max_op())
    assert mean > 0.1
    A = np.array([[0.05, 0.02, -0.01], [0.0, -0.03, 0.02], [0.01, 0.0, -0.02]])
    sim.u.interpolate(lambda X: A @ X)
    enhanced.update()
    assert sim.comm.allreduce(float(np.abs(enhanced.alpha.x.array).max(initial=0.0)),
                              op=max_op()) < 1e-8


@pytest.mark.skip_in_parallel  # a property of the element; two ranks: tests/test_jacobian.py
def test_clamped_block_is_softer_and_converges_to_the_same_limit():
    """The clamped block's reaction (bending near the clamps): the enhanced hex is softer
    than the trilinear one on the same lattice (it minimises the energy over more modes),
    and the two approach each other on refinement (measured 3.786 / 3.778 N against 3.910 /
    3.811 N on 6 × 2 × 2 / 12 × 4 × 4 hexes; 24 × 8 × 8 trilinear: 3.765 N)."""
    def force(n, enhanced):
        scene = box_scene("muscle", 1.2, cells=(3 * n, n, n), kind="clamped",
                          enhanced=enhanced)
        return solve(scene).tendon_forces()["insertion"]

    q1 = [force(n, False) for n in (2, 4)]
    eas = [force(n, True) for n in (2, 4)]
    assert eas[0] < q1[0] and eas[1] < q1[1]
    assert abs(eas[1] - q1[1]) < 0.5 * abs(eas[0] - q1[0])
    assert abs(eas[0] - q1[1]) < abs(q1[0] - q1[1])  # 6 × 2 × 2 enhanced beats it


def max_op():
    from mpi4py import MPI

    return MPI.MAX
