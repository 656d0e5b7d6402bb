"""Numerical stability at the extremes (issue 5 §4, first slice): every case either converges,
or cuts dt and recovers, or stops with a clear message; no NaN ever reaches an output file.
The outcome of each case is printed (``pytest -s``) and summarised in docs/benchmarks.md
("Stability at the extremes").
"""

from __future__ import annotations

import json

import numpy as np
import pytest
from conftest import SCENES

from muscle_fenics.apps.bench import TRILINEAR_20
from muscle_fenics.apps.simulation import build
from muscle_fenics.config.scene import load_scene
from muscle_fenics.core.state import StepState
from muscle_fenics.laws.springs import segments_energy

RAMP_1 = "activation.ramp={t0=0.0, t1=0.05, a0=0.0, a1=1.0}"
# a = 1, then 1000 N along x on the belly's centre within 5 ms: the origin half lengthens fast
PULL = ["activation.constant=1.0", "boundary.ramp_time=0.005", "solver.t_end=0.05",
        "boundary.loads=[{kind='point', position=[0.05, 0.0, 0.0], force=[1000.0, 0.0, 0.0]}]"]
CASES = {
    # name: (scene, overrides, the outcome measured and pinned: "ok", or "failed" with a
    # message; a case that changes outcome is a change to look at)
    "activation 0": ("parallel", ["activation.constant=0.0"], "ok"),
    "activation 1": ("parallel", ["activation.constant=1.0"], "ok"),
    "0 → 1 within one step (linearized)": (
        "parallel", ["activation.ramp={t0=0.0, t1=0.001, a0=0.0, a1=1.0}"], "ok"),
    "0 → 1 within one step (newton)": (
        "parallel", ["activation.ramp={t0=0.0, t1=0.001, a0=0.0, a1=1.0}",
                     "solver.scheme=newton"], "ok"),
    "dt = 1e-5 s": ("parallel", [RAMP_1, "solver.dt=1e-5", "solver.t_end=2e-4"], "ok"),
    "dt = 0.1 s (linearized)": ("parallel", [RAMP_1, "solver.dt=0.1", "solver.t_end=0.3"], "ok"),
    "dt = 0.1 s (newton)": ("parallel", [RAMP_1, "solver.dt=0.1", "solver.t_end=0.3",
                                         "solver.scheme=newton"], "ok"),
    "quasi-static a = 1": ("parallel", [RAMP_1, "solver.scheme=quasistatic", "solver.dt=0.01",
                                        "solver.t_end=0.1"], "ok"),
    "1-hex grid": ("parallel", [RAMP_1, "grid.cells=1"], "ok"),
    # the tendon matrix alone is then stiffer than F0/ε0: the springs take the tendon's area
    "10× stiff tendon": ("parallel", [RAMP_1, "materials.tendon={C10=3e6, C01=8e6, C20=8e7, "
                                      "C02=0.0, C11=0.0, K=2e10}",
                                      "tendon_springs.strain_at_max_force=0"], "ok"),
    "descending limb, λ_rest = 1.6": ("parallel", [RAMP_1, "fibers.rest_stretch=1.6"], "ok"),
    "descending limb, λ_rest = 1.3 (newton)": (
        "parallel", [RAMP_1, "fibers.rest_stretch=1.3", "solver.scheme=newton"], "ok"),
    "paper fv (eccentric pole), a = 1 (linearized)": (
        "bipennate", [*TRILINEAR_20, RAMP_1, "fibers.force_velocity=paper",
                      "solver.scheme=linearized"], "ok"),
    "bipennate a = 1 (linearized)": (
        "bipennate", [*TRILINEAR_20, RAMP_1, "solver.scheme=linearized"], "ok"),
    "bipennate a = 1 (newton)": (
        "bipennate", [*TRILINEAR_20, RAMP_1, "solver.scheme=newton"], "ok"),
    "fast lengthening at the fv pole, 1000 N axial pull (newton)": (
        "parallel", [*PULL, "fibers.force_velocity=paper", "solver.scheme=newton"], "ok"),
    # an edge case, measured each way: with linear tendon springs it stopped at t = 0.014 s
    # (an indefinite Jacobian: the compressed springs' negative geometric stiffness), with
    # collagen springs it completed (12 steps, 4 cut back), and with the seeds centred in the
    # disk (a 0.3 mm shift of the fibers' resultant) it stops at t = 0.0226 s (the one
    # iteration's residual NaN, the Newton fallback's Jacobian indefinite); `newton` completes
    # (above), and so does `linearized` at Δt = 1 ms (measured): a clean stop is what is pinned
    "fast lengthening at the fv pole, 1000 N axial pull (linearized)": (
        "parallel", [*PULL, "fibers.force_velocity=paper"], "failed"),
    # at Δt = 5 ms this case sits at an edge (it completed with 109 of 114 steps cut back on
    # one machine and stopped on another: round-off of the BLAS decided); at 1 ms it completes
    # (27 steps by the Newton fallback, measured)
    "fast lengthening, bounded fv, 1000 N axial pull (linearized, Δt = 1 ms)": (
        "parallel", [*PULL, "solver.dt=0.001"], "ok"),
    "large transverse pull (200 N)": (
        "muscle", ["boundary.loads=[{kind='point', position=[0.05, 0.0, 0.0], "
                   "force=[0.0, 200.0, 0.0]}]"], "ok"),
}


@pytest.mark.skip_in_parallel
@pytest.mark.parametrize("name", list(CASES))
def test_extreme_case_converges_or_stops_cleanly(name, tmp_path):
    scene_name, overrides, expected = CASES[name]
    base = ["output.fields_every=0"]
    if not any(o.startswith("solver.t_end") for o in overrides):
        base.append("solver.t_end=0.1")
    sim = build(load_scene(SCENES / f"{scene_name}.toml", base + overrides))
    summary = sim.run(tmp_path, progress=False)
    forces = np.genfromtxt(tmp_path / "forces.csv", delimiter=",", names=True)
    forces = np.atleast_1d(forces)
    assert all(np.all(np.isfinite(forces[k])) for k in forces.dtype.names)
    on_disk = json.loads((tmp_path / "summary.json").read_text())
    assert on_disk["status"] == summary["status"]
    cut = int(np.sum(forces["dt_s"] < sim.plan.dt * (1 - 1e-9)))
    print(f"\n[envelope] {name}: {summary['status']}, {summary['n_steps']} steps "
          f"({cut} cut back), peak {summary['peak_tendon_force_N']:.4g} N; "
          f"{summary['message'][:120]}")
    assert summary["status"] == expected, summary["message"]
    if summary["status"] == "failed":  # a clean stop: where and why
        assert "failed after" in summary["message"] and "t = " in summary["message"]
    assert np.isfinite(summary["peak_tendon_force_N"])
    if name == "activation 0":  # no activation, no load: the muscle stays at rest
        assert summary["peak_tendon_force_N"] < 1e-9
    if name == "quasi-static a = 1":  # static: fv = 1 and fl <= 1, so at most F0
        F0 = sim.muscle.fibers.F0
        assert 0.5 * F0 < summary["peak_tendon_force_N"] <= F0 * (1 + 1e-9)


def _thinned_raster(monkeypatch, fraction: float, cells_of) -> None:
    """Make :func:`build` use the scene's raster with the hexes ``cells_of(raster)`` scaled to
    the mean volume fraction ``fraction`` (the way a rasterised sliver of surface looks)."""
    import dataclasses

    import muscle_fenics.discretise.discretisation as discretisation

    raster_of = discretisation.raster_of

    def thinned(muscle, options):
        r = raster_of(muscle, options)
        frac = {m: f.copy() for m, f in r.fractions.items()}
        for c in cells_of(r):
            for f in frac.values():
                f[c] *= fraction / (f[c].sum() / f.shape[1])
        return dataclasses.replace(r, fractions=frac)

    monkeypatch.setattr(discretisation, "raster_of", thinned)


def _lattice_rows(raster, points) -> np.ndarray:
    ijk = np.floor((points - raster.origin) / raster.spacing).astype(np.int64)
    return raster.lookup()[np.ravel_multi_index(ijk.T, raster.shape)]


THIN = ["output.fields_every=0", "solver.t_end=0.1", RAMP_1]


@pytest.mark.skip_in_parallel
@pytest.mark.parametrize("scheme", ["linearized", "newton", "quasistatic"])
def test_hexes_with_vanishing_volume_fraction(scheme, monkeypatch, tmp_path):
    """Four belly-periphery hexes of the 104-hex grid (no fiber point in them) thinned to
    φ = 1e-2, 1e-4, 1e-6: their nodes' stiffness and mass scale with φ (near-singular).
    Every run converges without a warning, and the force tends to a limit as φ → 0 (the
    hexes' material removed), the linearized scheme's too (its Newton fallback takes the
    steps whose one iteration fails). Without fv: with it, the linearized scheme once failed
    on this grid whatever the fractions (docs/findings.md)."""
    overrides = THIN + [f"solver.scheme={scheme}", "grid.cells=80", "fibers.force_velocity=none"]
    if scheme == "quasistatic":
        overrides.append("solver.dt=0.01")
    plain = build(load_scene(SCENES / "parallel.toml", overrides))
    r = plain.disc.cells.raster
    with_fibers = set(_lattice_rows(r, plain.fibers.fibers.points))
    x = r.origin[0] + (r.cells[:, 0] + 0.5) * r.spacing[0]
    belly = np.abs(x - 0.5 * (x.min() + x.max())) < 0.3 * np.ptp(x)
    free = [c for c in np.argsort(r.cell_fractions().sum(axis=1))
            if belly[c] and c not in with_fibers][:4]
    assert len(free) == 4
    forces = []
    for phi in (1e-2, 1e-4, 1e-6):
        with monkeypatch.context() as m:
            _thinned_raster(m, phi, lambda raster: free)
            sim = build(load_scene(SCENES / "parallel.toml", overrides))
        assert sim.warnings == []
        summary = sim.run(tmp_path / f"{phi:g}", progress=False)
        assert summary["status"] == "ok", summary["message"]
        forces.append(summary["final_tendon_force_N"])
    print(f"\n[envelope] thin hexes, {scheme}: F(φ = 1e-2, 1e-4, 1e-6) = "
          + ", ".join(f"{f:.4f}" for f in forces) + " N")
    assert np.all(np.isfinite(forces))
    assert abs(forces[2] - forces[1]) <= max(abs(forces[1] - forces[0]), 1e-3 * forces[2])


@pytest.mark.skip_in_parallel
def test_fibers_in_nearly_empty_hexes_are_reported(monkeypatch, tmp_path):
    """Hexes that hold fiber points thinned to φ = 1e-6: the fibers pull on nodes almost no
    matrix holds. The build says so (summary ``warnings``), the quasi-static run converges,
    nothing non-finite reaches forces.csv, and the held force at a = 1 is that of fibers
    that may shorten only: above half F0 and at most F0 (fv = 1, fl <= 1)."""
    plain = build(load_scene(SCENES / "parallel.toml", THIN))
    r = plain.disc.cells.raster
    rows = np.unique(_lattice_rows(r, plain.fibers.fibers.points))
    x = r.origin[0] + (r.cells[rows, 0] + 0.5) * r.spacing[0]
    rows = rows[np.argsort(np.abs(x - np.median(x)))][:2]
    _thinned_raster(monkeypatch, 1e-6, lambda raster: rows)
    sim = build(load_scene(SCENES / "parallel.toml", THIN + ["solver.scheme=quasistatic",
                                                            "solver.dt=0.01"]))
    assert len(sim.warnings) == 1 and "fiber points lie in hexes" in sim.warnings[0]
    summary = sim.run(tmp_path, progress=False)
    assert "fiber points lie in hexes" in json.loads(
        (tmp_path / "summary.json").read_text())["warnings"][0]
    forces = np.atleast_1d(np.genfromtxt(tmp_path / "forces.csv", delimiter=",", names=True))
    assert all(np.all(np.isfinite(forces[k])) for k in forces.dtype.names)
    print(f"\n[envelope] fibers in φ = 1e-6 hexes (quasi-static): {summary['status']}; "
          f"{summary['message'][:120]}")
    assert summary["status"] == "ok", summary["message"]
    F0 = sim.muscle.fibers.F0
    assert 0.5 * F0 < summary["final_tendon_force_N"] <= F0 * (1 + 1e-9)


def _mechanical_energy(sim, energy_form) -> float:
    """KE + Ψ_matrix + Ψ_springs + Ψ_fibers (J) at the last accepted state. The fibers' part is
    the potential of their fv = 1 force, Ψ = a F0/Nbf Lc0 ∫₁^λ fl = a F0/Nbf Lc0 (b√π/2)
    erf((λ − 1)/b) per segment; fv − 1 only dissipates ((fv − 1) λ̇ ≥ 0), as does damping."""
    from math import pi, sqrt

    from scipy.special import erf

    st = sim.stepper
    n = len(st.problem.mass.array)
    ke = 0.5 * float(np.sum(st.problem.mass.array * st.v_n.x.array[:n] ** 2))
    psi = energy_form.assemble_scalar()
    total = sim.comm.allreduce(ke + psi)
    u = sim.u.x.array
    for term in st.physics.vector_terms:
        if term.name == "supports":  # the anchors' penalty springs, ½ k |J u|²
            e = term.elements
            total += 0.5 * float(np.sum(term.k * np.sum((e.positions(u) - e.points) ** 2, 1)))
            continue
        if term.name == "ghost_penalty":  # ½ uᵀ G u
            g = np.zeros_like(u)
            term.add_residual(g, StepState(u, u, None, 0.0))
            total += 0.5 * float(np.dot(u[:len(term._x.array)], g[:len(term._x.array)]))
            continue
        lines = term.lines
        x = lines.positions(u)
        seg = lines.segments
        L0 = lines.rest_length
        lam = np.linalg.norm(x[seg[:, 1]] - x[seg[:, 0]], axis=1) / L0
        if term.name == "tendon_springs":
            total += segments_energy(lam, L0, term.EA, term.law)
        else:
            b = term.law.fl_width
            a = float(term.activation(st.problem.t_new))
            total += float(np.sum(a * term.fmax * L0 * b * sqrt(pi) / 2
                                  * erf((lam - 1.0) / b)))
    return total


@pytest.mark.slow
@pytest.mark.skip_in_parallel
@pytest.mark.parametrize("scheme, steps", [("linearized", 2_000), ("newton", 1_000)])
def test_long_damped_run_keeps_its_energy_bounded(scheme, steps):
    """2·10³ steps (Δt = 2 ms, 4 s, 80 damping times; `newton` 10³: the linearized scheme's
    single iteration per step is the one that could accumulate an error) of the parallel muscle
    after a sudden a = 0.5, damped by α = 20 /s: with the activation constant, KE + stored
    energy (matrix, springs, the fibers' fl potential) is a Lyapunov function of the
    semi-discrete system;
    backward Euler may add O(Δt²) where the stiffness is negative (the fibers' fl), so it must
    stay bounded by its first-step value, settle, and the run must end at the quasi-static
    equilibrium. The energy is assembled as a SplitForm: one form mixing quadrature degrees is
    miscompiled by FFCx 0.5 (measured here: 1.85 J instead of 0.155 J; docs/findings.md)."""
    from muscle_fenics.core.petsc import SplitForm

    # the coarsest lattice (grid.cells = 1: one belly hex and the tendons'): the scheme is
    # under test, not the grid
    dt = 4.0 / steps if scheme == "linearized" else 2.0 / steps
    overrides = ["grid.cells=1", "output.fields_every=0", "activation.constant=0.5",
                 f"solver.dt={dt}",
                 f"solver.t_end={steps * dt}", "solver.rayleigh_mass=20.0",
                 f"solver.scheme={scheme}"]
    sim = build(load_scene(SCENES / "parallel.toml", overrides))
    energy = SplitForm(sim.stepper.physics.energy)
    E, forces = [], []
    for k in range(steps):
        sim.stepper.advance(k * dt, (k + 1) * dt)
        if k % 10 == 0 or k == steps - 1:
            E.append(_mechanical_energy(sim, energy))
            forces.append(sim.tendon_forces()["insertion"])
    E, forces = np.array(E), np.array(forces)
    assert np.all(np.isfinite(E)) and np.all(np.isfinite(forces))
    rise = np.max(E[1:] - E[0]) / abs(E[0] - E[-1])
    print(f"\n[envelope] {steps} damped steps ({scheme}): E {E[0]:.4g} → {E[-1]:.4g} J, "
          f"largest rise above the first sample {100 * max(rise, 0):.2g} % of the drop, "
          f"force {forces[-1]:.4f} N, {sim.stepper.total_newton} Newton iterations")
    assert rise < 0.01  # bounded by its value after the activation step
    assert np.ptp(E[-50:]) < 1e-6 * abs(E[0] - E[-1])  # settled
    static = build(load_scene(SCENES / "parallel.toml", [
        "grid.cells=1", "output.fields_every=0",
        "activation.ramp={t0=0.0, t1=0.05, a0=0.0, a1=0.5}",
        "solver.scheme=quasistatic"]))
    for k in range(6):
        static.stepper.advance(0.01 * k, 0.01 * (k + 1))
    assert forces[-1] == pytest.approx(static.tendon_forces()["insertion"], rel=1e-4)
