"""The fine pure-FEM reference: its pieces against independent statements (the UFL Hill law
against hill.py, the continuum fiber field against the discrete fibers, P2 tetrahedra against
the uniaxial closed form) and 2 ranks against serial."""

from __future__ import annotations

import shutil

import dolfinx
import numpy as np
import pytest
import ufl
from analytic import uniaxial
from boxes import solve
from conftest import SCENES, forces_serial_and_on_two_ranks
from mpi4py import MPI

from muscle_fenics.config.describe import plan
from muscle_fenics.config.scene import load_scene
from muscle_fenics.forms.active_fiber import hill_tension
from muscle_fenics.laws.hill import ForceLength, ForceVelocity, HillLaw
from muscle_fenics.laws.materials import MUSCLE, TENDON
from muscle_fenics.model import architecture as arch

LAWS = [HillLaw(), HillLaw(force_velocity=ForceVelocity.PAPER), HillLaw(passive=True),
        HillLaw(force_length=ForceLength.NONE, force_velocity=ForceVelocity.NONE)]


@pytest.mark.parametrize("law", LAWS, ids=["bounded", "paper", "passive", "none"])
def test_ufl_hill_law_equals_the_discrete_one(law, comm):
    """T(λ, λ̇) of forms/active_fiber.py (UFL, evaluated by DOLFINx) against hill.py."""
    mesh = dolfinx.mesh.create_unit_cube(MPI.COMM_SELF, 1, 1, 1)
    rng = np.random.default_rng(5)
    lam = rng.uniform(0.6, 1.5, 40)
    rate = rng.uniform(-4.0, 6.0, 40)  # the paper's pole lies at λ̇ = 1.5 … 3 here
    expected = law.force(0.6, lam, rate, 3.0)[0]
    for k in range(len(lam)):
        expr = hill_tension(law, 0.6, ufl.as_ufl(lam[k]), ufl.as_ufl(rate[k]), 3.0)
        got = dolfinx.fem.assemble_scalar(dolfinx.fem.form(expr * ufl.dx(mesh)))
        assert got == pytest.approx(expected[k], rel=1e-12, abs=1e-14)


@pytest.mark.parametrize("name", ["parallel", "pennate", "bipennate"])
def test_continuum_fiber_field_matches_the_discrete_fibers(name):
    """Direction = the discrete fibers' tangents; the fiber flux through a template surface
    that every fiber crosses once is Nbf (the force scale of the continuum)."""
    fm = plan(load_scene(SCENES / f"{name}.toml")).muscle.fibers
    morph = fm.morph
    A, N = arch.Architecture(name), fm.n_fibers
    fs = arch.make_fibers(A, N, 40, morph)
    P = fs.points.reshape(N, 41, 3)
    mid = 0.5 * (P[:, 1:] + P[:, :-1])
    tangent = P[:, 1:] - P[:, :-1]
    tangent /= np.linalg.norm(tangent, axis=2)[..., None]
    a0, dens = arch.fiber_field(A, morph, N, mid.reshape(-1, 3))
    assert np.all(dens > 0)
    assert np.abs(np.einsum("ij,ij->i", a0, tangent.reshape(-1, 3))).min() > 0.9999
    n = 300
    s = (np.arange(n) + 0.5) / n
    S1, S2 = np.meshgrid(s, s, indexing="ij")
    planes = {"parallel": [("u", 0.5)], "pennate": [("w", 0.5)],
              "bipennate": [("w", 0.25), ("w", 0.75)]}[name]
    total = 0.0
    for kind, val in planes:
        def surf(a, b, kind=kind, val=val):
            c = np.full_like(a, val)
            return morph(np.stack([c, a, b] if kind == "u" else [a, b, c], -1))

        h = 1e-6
        area = np.cross((surf(S1 + h, S2) - surf(S1 - h, S2)) / (2 * h),
                        (surf(S1, S2 + h) - surf(S1, S2 - h)) / (2 * h)) / n ** 2
        a0, dens = arch.fiber_field(A, morph, N, surf(S1, S2).reshape(-1, 3))
        total += abs(np.sum(dens * np.einsum("ij,ij->i", a0, area.reshape(-1, 3))))
    assert total == pytest.approx(N, rel=2e-3)


@pytest.mark.parametrize("mesh", ["tetrahedra", "ogrid"])
def test_reference_fiber_content_equals_the_discrete_fibers(comm, mesh):
    """∫ n_A dV = total fiber length (fibers per area × length), on both reference meshes
    with the sub-sampled density, against the discrete polylines; the same for the tendon
    springs' stiffness."""
    from muscle_fenics.apps.simulation import build

    for name in ("parallel", "bipennate"):
        scene = load_scene(SCENES / f"{name}.toml", ["model.kind=reference",
                                                      "reference.cell_size=0.006",
                                                      f"reference.mesh={mesh}",
                                                      "solver.scheme=quasistatic"])
        sim = build(scene, comm)
        dx2, _ = sim.disc.quadrature.measures()
        content = comm.allreduce(dolfinx.fem.assemble_scalar(dolfinx.fem.form(
            sim.disc.cells.fields["fiber_density"] * dx2)))
        fm = sim.muscle.fibers
        fs = arch.make_fibers(fm.architecture, fm.n_fibers, 200, fm.morph)
        length = np.linalg.norm(np.diff(fs.points.reshape(fm.n_fibers, 201, 3), axis=1),
                                axis=2).sum()
        assert content == pytest.approx(length, rel=0.01), name
        # the tendon springs as a continuum: ∫ n_A E A dV = Σ E A L of the discrete springs,
        # so that a uniform stretch ε stores ½ ε² Σ E A L in both
        stiffness = comm.allreduce(dolfinx.fem.assemble_scalar(dolfinx.fem.form(
            sim.disc.cells.fields["spring_stiffness"] * dx2)))
        sm = sim.muscle.springs
        P, seg = sm.springs.points, sm.springs.segments
        EAL = sm.youngs_modulus * sm.cross_section * np.linalg.norm(
            P[seg[:, 1]] - P[seg[:, 0]], axis=1).sum()
        assert stiffness == pytest.approx(EAL, rel=0.01), name


def test_reference_springs_switch_to_the_embedded_lines(comm):
    """``reference.springs = "discrete"`` embeds the tendon springs' lines in the reference;
    the default carries them as a continuum (no line term)."""
    from muscle_fenics.apps.simulation import build

    overrides = ["model.kind=reference", "reference.cell_size=0.02", "reference.mesh=ogrid",
                 "solver.scheme=quasistatic"]
    for springs, lines in (("continuum", False), ("discrete", True)):
        sim = build(load_scene(SCENES / "pennate.toml",
                               [*overrides, f"reference.springs={springs}"]), comm)
        assert "tendon_springs" in sim.models
        assert any(t.name == "tendon_springs" for t in sim.stepper.physics.vector_terms) == lines
        assert ("spring_stiffness" in sim.disc.cells.fields) != lines


@pytest.mark.parametrize("tissue, stretch", [("muscle", 1.3), ("tendon", 0.9)])
def test_p2_tetrahedra_match_the_uniaxial_closed_form(tissue, stretch, comm):
    """The reference discretisation (gmsh tetrahedra, P2, one volume point per cell) of the
    roller box: homogeneous uniaxial stretch, nominal force against the closed form."""
    from muscle_fenics.config.scene import apply_overrides, scene_from_dict

    data = {"geometry": {"kind": "box", "size": [0.03, 0.01, 0.01]},
            "materials": {"matrix": tissue},
            "boundary": {"kind": "roller", "stretch": stretch},
            "solver": {"scheme": "quasistatic", "dt": 0.25, "t_end": 1.0}}
    scene = scene_from_dict(apply_overrides(data, ["model.kind=reference",
                                                   "reference.cell_size=0.005"]))
    sim = solve(scene)
    P11, _ = uniaxial(stretch, {"muscle": MUSCLE, "tendon": TENDON}[tissue])
    assert sim.tendon_forces()["insertion"] == pytest.approx(P11 * 0.01 * 0.01, rel=1e-8)
    assert sim.disc.summary.n_cells > 50


@pytest.mark.slow
@pytest.mark.skip_in_parallel
@pytest.mark.skipif(shutil.which("mpirun") is None, reason="no mpirun")
def test_reference_on_two_ranks_gives_the_serial_forces(tmp_path):
    args = ["run", str(SCENES / "bipennate.toml"), "--quiet", "--set", "model.kind=reference",
            "--set", "reference.mesh=tetrahedra",
            "--set", "reference.cell_size=0.014", "--set", "solver.t_end=0.02",
            "--set", "activation.ramp={t0=0.0, t1=0.02, a0=0.0, a1=0.3}",
            "--set", "solver.scheme=newton"]
    # a ramp, not a sudden activation: the latter's first steps need Δt cut-backs, and on two
    # ranks how many depends on MUMPS' round-off (docs/findings.md "Two ranks at a cut-back
    # edge"); without cut-backs the two runs step alike
    s, p, summary = forces_serial_and_on_two_ranks(args, tmp_path)
    assert len(s) == 4  # no cut-back
    assert np.allclose(s[:, 2:4], p[:, 2:4], rtol=1e-7, atol=1e-8 * np.abs(s[:, 2]).max())
    assert summary["n_ranks"] == 2 and "membrane" in summary["models"]


# ------------------------------------------------------------------ the O-grid reference
def _typical_muscle():
    from muscle_fenics.config.describe import plan

    return plan(load_scene(SCENES / "bipennate.toml")).muscle


def _revolution_volume(length=0.1, belly=0.02, tendon=0.0085, tendon_length=0.015):
    from muscle_fenics.meshes.cylinder import radius_profile

    x = np.linspace(0.0, length, 400001)
    r = radius_profile(x, length, belly, tendon, tendon_length)
    return float(np.trapz(np.pi * r * r, x))


@pytest.mark.skip_in_parallel
def test_ogrid_volume_converges_at_fourth_order():
    """The O-grid's 27-node hexes put every geometry node on the body of revolution: the
    volume error of isoparametric quadratic cells falls as h⁴ (h ∝ 1/n, n the cells across
    the template square; measured 3.5–3.8 over n = 2, 4, 6)."""
    from muscle_fenics.discretise.reference import ConformingGrid

    m = _typical_muscle()
    exact = _revolution_volume()
    n, errors = [], []
    for h in (0.016, 0.008, 0.0055):
        g = ConformingGrid.ogrid(MPI.COMM_SELF, m.morph, 0.0, 0.1, h, m.is_tendon)
        n.append(g.template.n)
        errors.append(abs(g.volume - exact) / exact)
    assert n == [2, 4, 6]
    order = -np.polyfit(np.log(n), np.log(errors), 1)[0]
    assert order == pytest.approx(4.0, abs=0.6), errors


def test_probes_on_the_curved_ogrid():
    """Probes on the O-grid's curved cells: u = A X + b (interpolated in Q2) exactly, and a
    smooth non-affine field within its interpolation error, at the verification's probe
    points and anywhere in the muscle. (DOLFINx's own pull-back in Function.eval can land on
    a second root of the quadratic map, outside the cell: affine fields cannot tell, the
    polynomial extrapolated there can — measured 16 mm for a 0.2 mm field.)"""
    import dolfinx

    from muscle_fenics.discretise.reference import ConformingGrid
    from muscle_fenics.run.probes import probe

    m = _typical_muscle()
    g = ConformingGrid.ogrid(MPI.COMM_WORLD, m.morph, 0.0, 0.1, 0.006, m.is_tendon)
    V = dolfinx.fem.VectorFunctionSpace(g.mesh, ("Lagrange", 2))
    A = np.array([[0.01, 0.002, -0.003], [0.004, -0.02, 0.001], [0.0, 0.005, 0.015]])
    b = np.array([1e-3, -2e-3, 5e-4])
    u = dolfinx.fem.Function(V)
    u.interpolate(lambda x: (A @ x).reshape(3, -1) + b[:, None])
    rng = np.random.default_rng(2)
    lo, hi = m.surface.bounds
    pts = rng.uniform(lo, hi, (3000, 3))
    from muscle_fenics.apps.bench import probe_points

    pts = np.vstack([probe_points(m.morph), pts[m.surface.inside(pts)][:400]])
    got = probe(u, pts)
    assert np.allclose(got, pts @ A.T + b, rtol=0, atol=1e-12)

    def smooth(x):
        return np.stack([1e-3 * np.sin(40 * x[0]) * np.cos(60 * x[1]),
                         1e-3 * np.cos(50 * x[2]), 1e-3 * x[0] * x[1] * 1e3])

    u.interpolate(smooth)
    assert np.allclose(probe(u, pts), smooth(pts.T).T, rtol=0, atol=2e-5)


@pytest.mark.skip_in_parallel
def test_ogrid_conforms_to_the_sheets_and_the_junctions():
    """The template sheets, triangulated on the O-grid's own faces, have every vertex on a
    geometry node of the mesh, and no hex straddles a tendon–belly junction."""
    from muscle_fenics.discretise.reference import ConformingGrid
    from muscle_fenics.model import architecture as arch

    m = _typical_muscle()
    g = ConformingGrid.ogrid(MPI.COMM_SELF, m.morph, 0.0, 0.1, 0.008, m.is_tendon)
    nodes = g.mesh.geometry.x
    for _, u_range, w in arch.aponeurosis_faces(arch.Architecture.BIPENNATE):
        pts, _ = g.template.sheet(u_range, w, 2)
        d = np.min(np.linalg.norm(pts[:, None, :] - nodes[None, :, :], axis=2), axis=1)
        assert d.max() < 1e-12
    tendon = g.phi["tendon"].x.array.reshape(-1, g.points.shape[1])
    assert np.all((tendon == 0) | (tendon == 1))  # per cell: all points one tissue
    assert np.all(tendon.min(axis=1) == tendon.max(axis=1))


@pytest.mark.slow
@pytest.mark.skip_in_parallel
@pytest.mark.skipif(shutil.which("mpirun") is None, reason="no mpirun")
def test_ogrid_reference_on_two_ranks_gives_the_serial_forces(tmp_path):
    args = ["run", str(SCENES / "bipennate.toml"), "--quiet", "--set", "model.kind=reference",
            "--set", "reference.mesh=ogrid", "--set", "reference.cell_size=0.0145",
            "--set", "solver.t_end=0.02",
            "--set", "activation.ramp={t0=0.0, t1=0.02, a0=0.0, a1=0.3}",
            "--set", "solver.scheme=newton"]
    s, p, summary = forces_serial_and_on_two_ranks(args, tmp_path)
    assert np.allclose(s[:, 2:4], p[:, 2:4], rtol=1e-7, atol=1e-8 * np.abs(s[:, 2]).max())
    assert summary["n_ranks"] == 2 and "membrane" in summary["models"]
