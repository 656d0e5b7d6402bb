"""Loads and reactions: global equilibrium of point and area loads with the end reactions."""

from __future__ import annotations

import numpy as np
import pytest

from muscle_fenics.apps.simulation import build
from muscle_fenics.config.scene import SceneError, scene_from_dict
from muscle_fenics.physics.boundary import ramp


def _muscle(loads, scheme="quasistatic"):
    return scene_from_dict({
        "grid": {"cells": 18, "samples": 4},
        "boundary": {"kind": "fixed_ends", "loads": loads},
        "solver": {"scheme": scheme, "dt": 0.25, "t_end": 1.0},
    })


def _solve(scene):
    sim = build(scene)
    dt = scene.solver.dt
    for k in range(round(scene.solver.t_end / dt)):
        sim.stepper.advance(k * dt, (k + 1) * dt)
    return sim


def test_ramp():
    assert ramp(0.5, 2.0) == 0.25
    assert ramp(3.0, 2.0) == 1.0
    assert ramp(0.1, 0.0) == 1.0


def test_point_load_is_balanced_by_the_end_reactions():
    """At equilibrium the two end reactions balance the applied load."""
    force = np.array([0.0, 3.0, -20.0])
    sim = _solve(_muscle([{"kind": "point", "position": [0.05, 0.003, -0.002],
                           "force": force.tolist()}]))
    f = sim.boundary.end_force_vectors(sim.stepper.internal_force(), sim.u.x.array)
    total = f["origin"] + f["insertion"]
    assert np.allclose(total, -force, rtol=1e-7, atol=1e-7 * 20)
    # symmetric set-up: the two ends share the transverse load about equally
    assert f["origin"][2] == pytest.approx(f["insertion"][2], rel=0.05)
    t = sim.tendon_forces()
    assert t["insertion"] > 0 and t["origin"] > 0  # both tendons in tension


def test_area_load_is_balanced_by_the_end_reactions():
    """A dead traction t on faces of reference area A: the reactions sum to −t·A."""
    traction = np.array([0.0, 0.0, -2000.0])
    scene = _muscle([{"kind": "area", "region_min": [0.035, -1.0, -1.0],
                      "region_max": [0.065, 1.0, 1.0], "traction": traction.tolist()}])
    sim = _solve(scene)
    import dolfinx
    import ufl

    ds = ufl.Measure("ds", domain=sim.disc.mesh,
                     subdomain_data=sim.boundary._area_tags)
    area = sim.comm.allreduce(dolfinx.fem.assemble_scalar(dolfinx.fem.form(1.0 * ds(1))))
    f = sim.boundary.end_force_vectors(sim.stepper.internal_force(), sim.u.x.array)
    assert np.allclose(f["origin"] + f["insertion"], -traction * area, rtol=1e-7,
                       atol=1e-9 * np.abs(traction * area).max())


def test_empty_load_region_is_a_scene_error():
    scene = _muscle([{"kind": "area", "region_min": [0.5, 0.5, 0.5],
                      "region_max": [0.6, 0.6, 0.6], "traction": [0.0, 0.0, 1.0]}])
    with pytest.raises(SceneError, match=r"boundary\.loads\[0\]"):
        build(scene)


@pytest.mark.parametrize("offset", [(0.0, 0.0, 0.0), (0.5, 0.25, 0.0)])
def test_anchors_hold_the_end_caps_wherever_the_lattice_cuts_them(offset):
    """fixed_ends on a rasterised lattice holds the material of the end caps (embedded
    anchors), not the lattice's end node planes: on a lattice shifted by half a cell, whose
    end planes lie outside the muscle, the caps still do not move (their displacement is
    below 1e-3 of the largest displacement) and the reactions balance the load."""
    force = np.array([0.0, 3.0, -20.0])
    scene = scene_from_dict({
        "grid": {"cells": 18, "samples": 4, "align_tendons": False, "offset": list(offset)},
        "boundary": {"kind": "fixed_ends", "loads": [
            {"kind": "point", "position": [0.05, 0.003, -0.002], "force": force.tolist()}]},
        "solver": {"scheme": "quasistatic", "dt": 0.25, "t_end": 1.0},
    })
    sim = _solve(scene)
    anchors = sim.boundary.anchors
    assert anchors is not None and not sim.boundary.bcs
    e = anchors.elements
    cap = np.abs(e.positions(sim.u.x.array) - e.points).max()
    largest = sim.comm.allreduce(float(np.abs(sim.u.x.array).max()), op=_max())
    assert cap < 1e-3 * largest
    f = sim.boundary.end_force_vectors(sim.stepper.internal_force(), sim.u.x.array)
    assert np.allclose(f["origin"] + f["insertion"], -force, rtol=1e-6, atol=1e-6 * 20)


def _max():
    from mpi4py import MPI

    return MPI.MAX


@pytest.mark.parametrize("model", ["embedded", "reference"])
def test_prescribed_insertion_displacement_does_the_work_the_matrix_stores(model):
    """fixed_ends with boundary.insertion_displacement d (stretch and shear through the
    tendon), quasi-static: the insertion's material moves by d s(t), the two reactions
    balance, and the work of the insertion's reaction along its path, Σ f·Δd (trapezoid over
    8 load steps), equals the stored energy (the matrix's, plus on the lattice the anchor
    springs', below 1 % of it; the ghost penalty, which stores energy of its own, is off), on
    the lattice (anchors) and on the reference (Dirichlet nodes)."""
    from muscle_fenics.core.petsc import SplitForm
    from muscle_fenics.physics.matrix import Matrix

    d = np.array([0.004, 0.002, 0.0])
    scene = scene_from_dict({
        "model": {"kind": model},
        "reference": {"cell_size": 0.0145},
        "fibers": {"architecture": "parallel"},  # passive (a = 0): the O-grid's template
        "grid": {"cells": 18, "samples": 4, "ghost_penalty": 0.0},
        "boundary": {"kind": "fixed_ends", "insertion_displacement": d.tolist(),
                     "ramp_time": 1.0},
        "solver": {"scheme": "quasistatic", "dt": 0.125, "t_end": 1.0},
    })
    sim = build(scene)
    work, previous = 0.0, np.zeros(3)
    for k in range(8):
        sim.stepper.advance(k * 0.125, (k + 1) * 0.125)
        f = sim.boundary.end_force_vectors(sim.stepper.internal_force(), sim.u.x.array)
        assert np.allclose(f["origin"] + f["insertion"], 0.0, atol=1e-6 * np.abs(f["origin"]).max())
        # the support pushes the tissue with f: the tissue receives the work f · Δd
        work += 0.5 * (previous + f["insertion"]) @ (d / 8)
        previous = f["insertion"]
    energy = sim.comm.allreduce(SplitForm(
        Matrix(sim.disc.quadrature, sim.muscle.laws).energy(sim.u)).assemble_scalar())
    assert energy > 0
    anchors = sim.boundary.anchors
    if anchors is not None:
        e = anchors.elements
        x = e.positions(sim.u.x.array)
        held = anchors.group == anchors.names.index("insertion")
        assert np.abs(x[held] - e.points[held] - d).max() < 1e-3 * np.linalg.norm(d)
        assert np.abs(x[~held] - e.points[~held]).max() < 1e-3 * np.linalg.norm(d)
        stored = 0.5 * np.sum(anchors.k * np.sum((x - anchors.targets) ** 2, axis=1))
        assert stored < 0.01 * energy
        energy += stored
    assert work == pytest.approx(energy, rel=1e-3)


def test_support_points_in_a_sliver_the_lattice_dropped_are_still_held():
    """On the shipped pennate scene's 40-hex lattice shifted by (0, 0.807, 0.097) cells, the
    stratified samples miss a sliver of the tendon cap in a corner hex, which the rasteriser
    drops; the cap's points there are embedded in the nearest kept hex (within one sample
    spacing) instead of refusing the scene: every support point is embedded once."""
    from conftest import SCENES

    from muscle_fenics.apps.bench import TRILINEAR_20
    from muscle_fenics.config.scene import load_scene

    scene = load_scene(SCENES / "pennate.toml", [*TRILINEAR_20, "grid.cells=30",
                                                 "grid.offset=[0.0, 0.807, 0.097]",
                                                 "membrane.enabled=false"])
    sim = build(scene)
    e = sim.boundary.anchors.elements
    assert sim.comm.allreduce(len(e.emb.owned)) == len(e.points)
