"""Embedded fibers: architectures, fiber counts, force transmission, bad inputs, MPI."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import SCENES, run_rejected, serial_and_on_all_ranks

from muscle_fenics.apps.bench import TRILINEAR_20
from muscle_fenics.apps.simulation import build
from muscle_fenics.config.describe import fiber_model, make_morph, make_surface
from muscle_fenics.config.scene import SceneError, load_scene, scene_from_dict
from muscle_fenics.embedded.segments import segment_forces
from muscle_fenics.laws.springs import SpringLaw
from muscle_fenics.model.architecture import (
    PENNATION_SHIFT,
    Architecture,
    disk_to_square,
    make_fibers,
    rational_bezier,
    square_to_disk,
    sunflower,
    template_fibers,
)


def test_sunflower_seeds_are_centred_in_the_disk():
    """The seeds' centroid is the disk's centre (lines seeded off it pull off the axis and
    bend a muscle held at both ends), every seed lies in the disk, and the spread stays even:
    the second moment is the uniform disk's, r² / 2 per axis pair (to O(1/n))."""
    for n in (1, 2, 7, 25, 123, 400):
        d = sunflower(n)
        assert np.allclose(d.mean(axis=0), 0.0, atol=1e-15)
        assert np.all(np.hypot(d[:, 0], d[:, 1]) <= 1.0 + 1e-15)
        if n >= 25:
            assert np.mean(np.sum(d * d, axis=1)) == pytest.approx(0.5, abs=2.0 / n)


def test_square_disk_map_round_trip():
    d = sunflower(400)
    sq = disk_to_square(d)
    assert np.all((sq >= 0) & (sq <= 1))
    assert np.allclose(square_to_disk(sq[:, 0], sq[:, 1]), d, atol=1e-12)


def test_rational_bezier_endpoints_and_conic():
    """Endpoints interpolate; weights (1, cos θ, 1) with a corner control point trace a circle."""
    theta = np.pi / 3
    c = np.array([[[1.0, 0, 0], [1.0, np.tan(theta / 2), 0],
                   [np.cos(theta), np.sin(theta), 0]]])
    w = np.array([[1.0, np.cos(theta / 2), 1.0]])
    pts = rational_bezier(c, w, np.linspace(0, 1, 50))[0]
    assert np.allclose(pts[0], c[0, 0]) and np.allclose(pts[-1], c[0, 2])
    assert np.allclose(np.linalg.norm(pts[:, :2], axis=1), 1.0, atol=1e-12)


@pytest.mark.parametrize("arch", list(Architecture))
def test_fibers_lie_in_the_muscle_with_equal_segments(arch):
    scene = scene_from_dict({"fibers": {"architecture": arch.value}})
    surface = make_surface(scene)
    morph = make_morph(scene, surface)
    fs = make_fibers(arch, 40, 20, morph)
    assert fs.n_fibers == 40 and len(fs.segments) == 40 * 20
    assert np.all(surface.inside(fs.points))
    L = np.linalg.norm(fs.points[fs.segments[:, 1]] - fs.points[fs.segments[:, 0]], axis=1)
    L = L.reshape(40, 20)
    assert np.allclose(L, L[:, :1], rtol=2e-3)  # equally spaced along each fiber


@pytest.mark.parametrize("n", [1, 7, 40, 75, 123, 128])
def test_pennate_seeds_are_centres_of_equal_cells(n):
    """The pennate template's fiber seeds (u0, v) of any count n are the centres of n cells of
    area (1 − d) / n that tile the seed square: the uniform density of the continuum
    (fiber_field), which every fiber's F0 / Nbf assumes. Rows of equally spaced seeds, each
    row a strip as wide as its share of the seeds."""
    control, _ = template_fibers(Architecture.PENNATE, n)
    u0, v = control[:, 0, 0] / (1 - PENNATION_SHIFT), control[:, 0, 1]
    assert len(u0) == n
    edge = 0.0
    for centre in np.unique(v):
        row = np.sort(u0[v == centre])
        width = 2 * (centre - edge)
        assert width == pytest.approx(len(row) / n, rel=1e-12)
        assert np.allclose(row, (np.arange(len(row)) + 0.5) / len(row), atol=1e-12)
        edge += width
    assert edge == pytest.approx(1.0, rel=1e-12)


def _fiber_model(fibers: dict, geometry: dict | None = None):
    scene = scene_from_dict({"fibers": fibers, **({"geometry": geometry} if geometry else {})})
    surface = make_surface(scene)
    return fiber_model(scene, surface, make_morph(scene, surface))


def test_specific_tension_times_the_pcsa_of_a_cylinder():
    """Parallel fibers through a cylindrical belly (belly radius = tendon radius): they are
    straight from junction to junction, so the PCSA, the belly's volume over the fibers' mean
    length, is the cylinder's cross-section π r² (closed form), and F0 = σ0 π r²; with
    λ_rest = 1.25 the optimal length is L / 1.25, the PCSA 1.25 π r². The shipped scenes'
    F0 over their PCSA is reported (the paper's fiber density: ≈ 25 N/cm² parallel, ≈ 66–68
    pennate and bipennate, whose fibers are shorter at the same density)."""
    r, sigma = 0.012, 25e4  # 25 N/cm² (human knee extensors, Narici et al. 1992)
    cylinder = {"belly_radius": r, "tendon_radius": r}
    for stretch in (1.0, 1.25):
        m = _fiber_model({"architecture": "parallel", "specific_tension": sigma,
                          "rest_stretch": stretch}, cylinder)
        assert m.pcsa == pytest.approx(stretch * np.pi * r**2, rel=1e-9)
        assert m.F0 == pytest.approx(sigma * stretch * np.pi * r**2, rel=1e-9)
    for arch in Architecture:  # σ0 sets F0 whatever the fiber count
        m = _fiber_model({"architecture": arch.value, "specific_tension": sigma})
        assert m.F0 == pytest.approx(sigma * m.pcsa, rel=1e-12) and m.pcsa > 0
    with pytest.raises(SceneError, match="fibers.specific_tension.*max_isometric_force"):
        _fiber_model({"architecture": "pennate", "specific_tension": sigma,
                      "max_isometric_force": 100.0})


def test_fiber_counts_follow_the_paper_density():
    """Bipennate fixed at 150 fibers / 1000 N; the others from their insertion areas at the
    same density (paper: 24 / 150 / 188 fibers, 160 / 1000 / 1254 N)."""
    plans = {arch: _fiber_model({"architecture": arch.value}) for arch in Architecture}
    bip = plans[Architecture.BIPENNATE]
    assert bip.n_fibers == 150 and bip.F0 == pytest.approx(1000.0)
    for p in plans.values():
        density = p.n_fibers / p.insertion_area
        assert density == pytest.approx(150 / bip.insertion_area, rel=0.03)
        assert p.F0 == pytest.approx(1000.0 * p.n_fibers / 150)


@pytest.mark.skip_in_parallel  # the physics; 2 ranks = serial: test_fibers_on_two_ranks_*
def test_parallel_fibers_and_the_wire():
    """The paper: parallel multi-fiber force equals the wire's (a·F0). It is bounded by it
    (fl ≤ 1, and fv → 1 once the ramp is over) and approaches it as the tendons stiffen, but
    does not reach it: even with tendons 10× stiffer than the paper's the fibers shorten
    along the bulging belly and the force is lower (measured, a = 0.5, t = 0.3 s: 0.96 a·F0
    on these 20 hexes, 0.95 on 88 and 172, 0.93 on the 6 mm reference); with the paper's
    tendon the tendons stretch as well and it is lower still (0.90 a·F0 on the reference)."""
    ratios = []
    for tendon_scale in (1.0, 10.0):
        t = {"C10": 3e5 * tendon_scale, "C01": 8e5 * tendon_scale, "C20": 8e6,
             "K": 2e9 * tendon_scale}
        scene = load_scene(SCENES / "parallel.toml", [
            "solver.scheme=newton", "solver.dt=0.005", "solver.t_end=0.3",
            "activation.ramp={t0=0.0, t1=0.1, a0=0.0, a1=0.5}", "tendon_springs.enabled=false",
            "fibers.segments_per_fiber=10", "grid.align_tendons=true",
            "materials.tendon={" + ", ".join(f"{k}={v}" for k, v in t.items()) + "}",
        ])
        sim = build(scene)
        for k in range(60):
            sim.stepper.advance(k * 0.005, (k + 1) * 0.005)
        ratios.append(sim.tendon_forces()["insertion"] / (0.5 * sim.muscle.fibers.F0))
    assert 0.85 < ratios[0] < ratios[1] < 1.0, ratios


@pytest.mark.skip_in_parallel
@pytest.mark.parametrize("override, key", [
    ("fibers.segments_per_fiber=0", "fibers.segments_per_fiber = 0"),
    ("fibers.max_isometric_force=-5.0", "fibers.max_isometric_force = -5.0"),
    ("fibers.architecture='fusiform'", "fibers.architecture = 'fusiform'"),
    ("fibers.margin=1.5", "fibers.margin = 1.5"),
])
def test_bad_fiber_inputs(tmp_path, capsys, override, key):
    assert key in run_rejected("parallel", override, tmp_path, capsys)


def test_fibers_outside_the_surface_are_an_error():
    """A hexagonal muscle (6 vertices around) with fibers filling the full circle radius."""
    scene = load_scene(SCENES / "parallel.toml", ["geometry.n_around=6", "fibers.margin=1.0",
                                                   "fibers.n_fibers=200"])
    with pytest.raises(SceneError, match="fiber points lie outside the muscle surface"):
        build(scene)


def test_wire_needs_an_architecture():
    with pytest.raises(SceneError, match="model.kind"):
        scene_from_dict({"model": {"kind": "wire"}})


@pytest.mark.parallel_only
@pytest.mark.parametrize("arch, grid, degree, element", [
    ("bipennate", [*TRILINEAR_20, "solver.t_end=0.05"], 1, "lagrange"),
    ("pennate", ["solver.t_end=0.02", "grid.cells=18", "grid.element=lagrange"], 2, "lagrange"),
    ("pennate", ["solver.t_end=0.02", "grid.cells=18"], 2, "serendipity"),  # as shipped
], ids=["bipennate-trilinear", "pennate-triquadratic", "pennate-serendipity"])
def test_fibers_on_two_ranks_give_the_serial_forces(arch, grid, degree, element):
    """The embedded model distributed (fibers, sheets, springs, ghost penalty) steps as on
    one rank: forces over time and the displacement at 27 probes inside the belly."""
    sets = [*grid, "activation.constant=0.3", "fibers.segments_per_fiber=6",
            "solver.scheme=newton", "output.fields_every=0"]
    s, p = serial_and_on_all_ranks(SCENES / f"{arch}.toml", sets)
    assert len(s["forces"]) == len(p["forces"])
    f = np.abs(s["forces"]).max()
    assert np.allclose(s["forces"], p["forces"], rtol=1e-8, atol=1e-9 * f)
    assert np.allclose(s["probes"], p["probes"], rtol=0, atol=1e-12)
    assert s["F0_N"] == p["F0_N"] and s["n_dofs"] == p["n_dofs"] and "fibers" in p["models"]
    assert s["n_fibers"] == p["n_fibers"]
    if arch == "bipennate":  # the paper's bipennate muscle has 150 fibers by definition
        assert p["n_fibers"] == 150
    assert p["displacement_degree"] == degree
    assert p["displacement_element"] == element


# the schemes' physics, one rank (on two: test_fibers_on_two_ranks_give_the_serial_forces)
@pytest.mark.skip_in_parallel
@pytest.mark.parametrize("arch", ["parallel", "pennate", "bipennate"])
def test_linearized_follows_newton_on_the_verification_ramp(arch):
    """One Newton iteration per step (fv linearised about the last step's rates) against
    Newton to convergence, coarse grid, a → 0.5 in 0.1 s, held to 0.2 s (the verification
    protocol, 200 MPa aponeurosis): the final tendon forces agree within 1 % (measured
    0.4 / 0.2 / 0.04 %; fv linearised at rest instead: 3.5 / 12.3 / 2.6 %)."""
    from muscle_fenics.apps.bench import run_protocol

    lin = run_protocol(arch, [*TRILINEAR_20, "solver.scheme=linearized"])
    newton = run_protocol(arch, [*TRILINEAR_20, "solver.scheme=newton"])
    assert lin["status"] == newton["status"] == "ok"
    assert lin["forces"][-1] == pytest.approx(newton["forces"][-1], rel=0.01)


@pytest.mark.parametrize("law", list(SpringLaw))
@pytest.mark.parametrize("stretch", [0.97, 1.03])
def test_tendon_spring_force_is_the_energy_gradient_and_its_tangent_the_force_gradient(
        law, stretch):
    """Segments of random directions stretched or compressed by 3 %: T = E A (λ − 1), 0 in
    compression for tension-only collagen; the end force T ê is ∂W/∂x_q of W = ½ E A L0
    max(λ − 1, 0)² (laws/springs.py) and the tangent K is ∂(T ê)/∂x_q, both against central
    differences."""
    from muscle_fenics.laws.springs import segments_energy, spring_tension

    rng = np.random.default_rng(3)
    n, EA = 6, 2.5e3
    d = rng.normal(size=(n, 3))
    d /= np.linalg.norm(d, axis=1)[:, None]
    L0 = rng.uniform(1e-3, 3e-3, n)
    x_p = rng.normal(size=(n, 3)) * 1e-2
    x_q = x_p + stretch * L0[:, None] * d

    def law_of(lam, rate):
        T, T_lam = spring_tension(lam, EA, law)
        return T, T_lam, np.zeros_like(lam)

    def force(xq):
        T, e, K = segment_forces(x_p, xq, x_p, xq, L0, None, law_of)
        return T[:, None] * e, K, T

    def energy(xq):  # per segment
        lam = np.linalg.norm(xq - x_p, axis=1) / L0
        return np.array([segments_energy(lam[s:s + 1], L0[s:s + 1], EA, law)
                         for s in range(n)])

    f, K, T = force(x_q)
    expected = EA * (stretch - 1.0) if (law == SpringLaw.LINEAR or stretch > 1) else 0.0
    assert np.allclose(T, expected, rtol=1e-12, atol=1e-12 * EA)
    h = 1e-9
    for i in range(3):
        step = np.zeros(3)
        step[i] = h
        grad = (energy(x_q + step) - energy(x_q - step)) / (2 * h)
        assert np.allclose(f[:, i], grad, rtol=1e-6, atol=1e-9 * EA)
        dfi = (force(x_q + step)[0] - force(x_q - step)[0]) / (2 * h)
        assert np.allclose(K[:, :, i], dfi, rtol=1e-6, atol=1e-6 * EA)
    if law == SpringLaw.TENSION_ONLY and stretch < 1:
        assert np.all(K == 0.0)  # slack: no axial and no geometric stiffness


@pytest.mark.parametrize("eps", [0.02, -0.02])
def test_continuum_springs_store_the_lines_energy_only_in_tension(eps):
    """forms/tendon_springs.py on a unit cube stretched or compressed along a0 = e_x by 2 %
    (plus a small random field): ∫ Ψ_s = ½ k ε² V for the linear law either way, and for
    collagen (tension only) in tension, 0 in compression; its ``ufl.derivative`` residual and
    Jacobian against central differences of the energy and of the residual."""
    import dolfinx
    import dolfinx.fem.petsc
    import ufl
    from mpi4py import MPI

    from muscle_fenics.core.petsc import ADD, REVERSE
    from muscle_fenics.forms.tendon_springs import spring_energy

    comm = MPI.COMM_WORLD
    mesh = dolfinx.mesh.create_unit_cube(comm, 2, 2, 2)
    V = dolfinx.fem.VectorFunctionSpace(mesh, ("Lagrange", 1))
    u, w = dolfinx.fem.Function(V), dolfinx.fem.Function(V)
    a0 = ufl.as_vector([1.0, 0.0, 0.0])
    k = 3.0e4
    rng = np.random.default_rng(comm.rank)
    for law in SpringLaw:
        Psi = spring_energy(ufl.Identity(3) + ufl.grad(u), a0, k, law) * ufl.dx
        R = ufl.derivative(Psi, u, ufl.TestFunction(V))
        J = ufl.derivative(R, u, ufl.TrialFunction(V))
        W, Rf, Jf = (dolfinx.fem.form(f) for f in (Psi, R, J))

        def energy(W=W):
            return comm.allreduce(dolfinx.fem.assemble_scalar(W), op=MPI.SUM)

        def residual(Rf=Rf):
            b = dolfinx.fem.petsc.assemble_vector(Rf)
            b.ghostUpdate(addv=ADD, mode=REVERSE)
            return b

        u.interpolate(lambda X: np.stack([eps * X[0], 0 * X[1], 0 * X[2]]))
        expected = 0.5 * k * eps ** 2 if (law == SpringLaw.LINEAR or eps > 0) else 0.0
        assert energy() == pytest.approx(expected, rel=1e-12, abs=1e-14)
        u.x.array[:] += 1e-4 * rng.standard_normal(u.x.array.shape)  # |λ − 1| stays > 1 %
        u.x.scatter_forward()
        w.x.array[:] = rng.standard_normal(w.x.array.shape)
        w.x.scatter_forward()
        b0 = residual()
        A = dolfinx.fem.petsc.assemble_matrix(Jf)
        A.assemble()
        Jw = b0.duplicate()
        A.mult(w.vector, Jw)
        h, base = 1e-7, u.x.array.copy()
        sides = []
        for s in (1.0, -1.0):
            u.x.array[:] = base + s * h * w.x.array
            sides.append((energy(), residual()))
        u.x.array[:] = base
        dW = (sides[0][0] - sides[1][0]) / (2 * h)
        assert dW == pytest.approx(b0.dot(w.vector), rel=1e-6, abs=1e-9 * k)
        fd = sides[0][1].copy()
        fd.axpy(-1.0, sides[1][1])
        fd.scale(1.0 / (2 * h))
        fd.axpy(-1.0, Jw)
        assert fd.norm() <= 1e-6 * max(Jw.norm(), 1e-12 * k)


def test_collagen_at_its_slack_length_has_the_tension_sides_tangent():
    """At λ = 1 exactly (every spring at rest, where the first step of a run starts) the
    tension-only law's tangent is the loaded side's E A, not the slack side's zero: both are
    elements of the semismooth Newton's generalised Jacobian there, and a tendon that the
    first step loads is the loaded side (on the shipped pennate scene it halves that step's
    Newton iterations, docs/findings.md). The embedded springs and the continuum springs."""
    import dolfinx
    import dolfinx.fem.petsc
    import ufl
    from mpi4py import MPI

    from muscle_fenics.forms.tendon_springs import spring_energy
    from muscle_fenics.laws.springs import spring_tension

    EA = 2.5e3
    T, T_lam = spring_tension(np.array([1.0, 1.0 - 1e-12, 1.0 + 1e-12]), EA,
                              SpringLaw.TENSION_ONLY)
    assert T[:2].tolist() == [0.0, 0.0]
    assert T_lam.tolist() == [EA, 0.0, EA]

    comm = MPI.COMM_WORLD
    mesh = dolfinx.mesh.create_unit_cube(comm, 1, 1, 1)
    V = dolfinx.fem.VectorFunctionSpace(mesh, ("Lagrange", 1))
    u = dolfinx.fem.Function(V)
    k = 3.0e4
    Psi = spring_energy(ufl.Identity(3) + ufl.grad(u), ufl.as_vector([1.0, 0.0, 0.0]), k,
                        SpringLaw.TENSION_ONLY) * ufl.dx
    J = ufl.derivative(ufl.derivative(Psi, u, ufl.TestFunction(V)), u, ufl.TrialFunction(V))
    A = dolfinx.fem.petsc.assemble_matrix(dolfinx.fem.form(J))
    A.assemble()
    w = dolfinx.fem.Function(V)  # the uniform stretch mode u = (x, 0, 0)
    w.interpolate(lambda X: np.stack([X[0], 0 * X[1], 0 * X[2]]))
    Aw = w.vector.duplicate()
    A.mult(w.vector, Aw)
    assert w.vector.dot(Aw) == pytest.approx(k, rel=1e-12)  # ∫ k (∂w_x/∂x)² dx
