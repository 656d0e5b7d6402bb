"""Matrix law: the UFL energy against an independent formula, homogeneous uniaxial stretch
against its closed form, volumetric locking (reduced vs full integration), and the
mean-strain hexahedron's energy sampling (exact for homogeneous strain, softer in
bending)."""

from __future__ import annotations

import dolfinx
import numpy as np
import pytest
import ufl
from analytic import energy as analytic_energy
from analytic import uniaxial
from boxes import box_scene, solve

from muscle_fenics.forms.mooney_rivlin import deviatoric_energy, volumetric_energy
from muscle_fenics.laws.materials import MUSCLE, TENDON

LAWS = {"muscle": MUSCLE, "tendon": TENDON}


def test_ufl_energy_matches_an_independent_formula(comm):
    """Ψ(F) from forms/ at a general (non-diagonal) F against numpy."""
    mesh = dolfinx.mesh.create_unit_cube(comm, 1, 1, 1, dolfinx.mesh.CellType.hexahedron)
    rng = np.random.default_rng(3)
    Fn = np.eye(3) + 0.2 * rng.standard_normal((3, 3))
    F = ufl.as_matrix(Fn.tolist())
    law = MUSCLE
    psi = deviatoric_energy(F, law.C10, law.C01, law.C20, law.C02, law.C11) + \
        volumetric_energy(F, law.K)
    got = comm.allreduce(dolfinx.fem.assemble_scalar(dolfinx.fem.form(psi * ufl.dx(mesh))))
    C = Fn.T @ Fn
    J = np.linalg.det(Fn)
    I1, I2 = np.trace(C), 0.5 * (np.trace(C) ** 2 - np.trace(C @ C))
    a, b = J ** (-2 / 3) * I1 - 3, J ** (-4 / 3) * I2 - 3
    expected = (law.C10 * a + law.C01 * b + law.C20 * a * a + law.C02 * b * b
                + law.C11 * a * b + 0.5 * law.K * (J - 1) ** 2)
    assert got == pytest.approx(expected, rel=1e-12)
    # and the diagonal case agrees with the analytic module used below
    assert analytic_energy(1.1, 0.95, law.C10, law.C01, law.C20, law.C02, law.C11, law.K) == \
        pytest.approx(_numpy_energy(np.diag([1.1, 0.95, 0.95]), law), rel=1e-12)


def _numpy_energy(Fn, law):
    C = Fn.T @ Fn
    J = np.linalg.det(Fn)
    I1, I2 = np.trace(C), 0.5 * (np.trace(C) ** 2 - np.trace(C @ C))
    a, b = J ** (-2 / 3) * I1 - 3, J ** (-4 / 3) * I2 - 3
    return (law.C10 * a + law.C01 * b + law.C20 * a * a + law.C02 * b * b
            + law.C11 * a * b + 0.5 * law.K * (J - 1) ** 2)


@pytest.mark.parametrize("degree, element", [(1, "lagrange"), (2, "lagrange"),
                                             (2, "serendipity")])
@pytest.mark.parametrize("volumetric", ["reduced", "full"])
@pytest.mark.parametrize("tissue, stretch", [
    ("muscle", 1.3), ("muscle", 0.8), ("tendon", 1.1), ("tendon", 0.9),
])
def test_uniaxial_stretch_matches_the_closed_form(tissue, stretch, volumetric, degree, element):
    scene = box_scene(tissue, stretch, volumetric=volumetric, degree=degree, element=element)
    sim = solve(scene)
    P11, mu = uniaxial(stretch, LAWS[tissue])
    area = 0.01 * 0.01
    force = sim.tendon_forces()
    assert force["insertion"] == pytest.approx(P11 * area, rel=1e-3)
    assert force["origin"] == pytest.approx(P11 * area, rel=1e-3)
    # lateral contraction: u_y = (μ - 1) y everywhere (homogeneous deformation), read at the
    # vertices (the serendipity hex's edge dofs are moments, not point values)
    u1 = dolfinx.fem.Function(dolfinx.fem.VectorFunctionSpace(sim.u.function_space.mesh,
                                                             ("Lagrange", 1)))
    u1.interpolate(sim.u)
    x = u1.function_space.tabulate_dof_coordinates()
    uy = u1.x.array.reshape(-1, 3)[:, 1]
    assert np.allclose(uy, (mu - 1) * x[:, 1], atol=1e-6 * 0.01)


@pytest.mark.parametrize("sampling", [0.3, 0.05])
def test_energy_sampling_is_exact_for_homogeneous_strain(sampling):
    """Energy sampling changes nothing where the strain is uniform: the box's uniaxial
    stretch still meets its closed form (the sampled and the full rule agree on an affine
    field)."""
    scene = box_scene("muscle", 1.3, sampling=sampling)
    sim = solve(scene)
    P11, _ = uniaxial(1.3, MUSCLE)
    assert sim.tendon_forces()["insertion"] == pytest.approx(P11 * 0.01 * 0.01, rel=1e-3)


def test_energy_sampling_softens_the_bending_of_coarse_hexes(comm):
    """Pure bending of a cube: the Gauss rule's energy carries the parasitic shear of
    trilinear hexes, the one-point (mean-strain) energy none, and energy sampling gives s
    times the difference: Π_s = Π_1 + s (Π_Gauss − Π_1), so 0 < Π_s < Π_Gauss, linearly in
    s, for the bending mode u_x = κ x z, u_z = −κ x²/2 (a hourglass mode of the one-point
    rule plus the mean rotation)."""
    import dataclasses

    from muscle_fenics.core.petsc import SplitForm
    from muscle_fenics.physics.matrix import MaterialQuadrature, Matrix

    mesh = dolfinx.mesh.create_unit_cube(comm, 1, 1, 1, dolfinx.mesh.CellType.hexahedron)
    V = dolfinx.fem.VectorFunctionSpace(mesh, ("Lagrange", 1))
    DG0 = dolfinx.fem.FunctionSpace(mesh, ("DG", 0))
    one, zero, one_v, zero_v = (dolfinx.fem.Function(DG0) for _ in range(4))
    one.x.array[:] = 1.0
    one_v.x.array[:] = 1.0
    q = MaterialQuadrature(mesh, 2, {"muscle": one, "tendon": zero}, 0,
                           {"muscle": one_v, "tendon": zero_v})
    u = dolfinx.fem.Function(V)
    u.interpolate(lambda X: np.stack([0.05 * (X[0] - 0.5) * (X[2] - 0.5), 0 * X[0],
                                      -0.025 * (X[0] - 0.5) ** 2]))

    def energy(s):
        m = Matrix(dataclasses.replace(q, energy_sampling=s), LAWS)
        return comm.allreduce(SplitForm(m.energy_parts(u)["deviatoric"]).assemble_scalar())

    full, half, small = energy(1.0), energy(0.5), energy(1e-9)
    assert full > 0 and small < 1e-6 * full  # bending is a zero-energy mode of one point
    assert half == pytest.approx(0.5 * full, rel=1e-6)


def _clamped_force(cells, volumetric, degree=1, element="lagrange", steps=4):
    scene = box_scene("muscle", 1.2, cells=cells, kind="clamped", volumetric=volumetric,
                      degree=degree, element=element, steps=steps)
    return solve(scene).tendon_forces()["insertion"]


@pytest.mark.slow
@pytest.mark.skip_in_parallel  # a rate of the discretisation; 2 ranks = serial is tested apart
def test_clamped_block_converges_at_the_order_of_its_edge_singularity():
    """The clamped block's reaction with reduced volumetric integration: the clamped edges
    carry a stress singularity (the displacement goes like r^α there, α between 0.5, the limit
    of a half-plane bonded to a rigid face, and ≈ 0.7 for the right-angled clamped–free edge),
    which caps the convergence of a global force near h^{2α} whatever the element: the order
    fitted to |F_h − F_h/2| over 6×2×2, 12×4×4, 24×8×8 lies in [1, 1.45] (measured 1.33 with
    the default matrix law; 1.13 with the paper's, which is not elliptic at these strains)."""
    # 24 × 8 × 8 in 8 load steps: 43 Newton iterations instead of 4 steps' 56 (cut back
    # to 8 sub-steps), the same reaction to 7e-13
    forces = [_clamped_force((3 * n, n, n), "reduced", steps=8 if n == 8 else 4)
              for n in (2, 4, 8)]
    diffs = np.abs(np.diff(forces))
    order = np.log(diffs[0] / diffs[1]) / np.log(2.0)
    assert 0.95 < order < 1.45, forces


def test_serendipity_hexes_do_not_lock():
    """The clamped block stretched by 20 % (K/μ0 ≈ 1e4) on 6×2×2 hexes: the 20-node
    serendipity hex with Ψ_vol at 2×2×2 points (8 volume constraints per hex on 4 nodes' dofs
    per hex of the lattice, a tighter ratio than the triquadratic hex's) gives the
    triquadratic reaction within 1 % (measured +0.4 %; the locking plain penalty on trilinear
    hexes is 54× too stiff here, docs/benchmarks.md), and, quadratic, below the trilinear
    one (which converges to it from above: measured 3.156 / 3.093 / 3.081 N trilinear /
    serendipity / triquadratic; 12×4×4: 3.092 / 3.074 / 3.061 N)."""
    forces = {element: _clamped_force((6, 2, 2), "reduced", 2, element)
              for element in ("lagrange", "serendipity")}
    assert forces["serendipity"] == pytest.approx(forces["lagrange"], rel=0.01)
    assert forces["serendipity"] < _clamped_force((6, 2, 2), "reduced")


@pytest.mark.parametrize("sampling", [1.0, 0.3])
def test_closed_form_stress_equals_the_energy_derivative(comm, sampling):
    """The residual the stepper assembles (closed-form deviatoric stress) is ∂Π/∂u of the
    energy, and so is its Jacobian, on the two-tissue muscle grid with partial fractions, at
    a random finite deformation (|∇u| ≈ 0.1); with the Gauss rule and with energy sampling."""
    import dataclasses
    import tomllib

    import dolfinx.fem.petsc
    from conftest import SCENES

    from muscle_fenics.apps.simulation import build
    from muscle_fenics.config.scene import scene_from_dict
    from muscle_fenics.core.petsc import ADD, REVERSE
    from muscle_fenics.physics.matrix import Matrix

    path = SCENES / "muscle.toml"
    sim = build(scene_from_dict(tomllib.loads(path.read_text()), path), comm)
    V = sim.u.function_space
    matrix = Matrix(dataclasses.replace(sim.disc.quadrature, energy_sampling=sampling), LAWS)
    u = dolfinx.fem.Function(V)
    u.interpolate(lambda X: np.stack([0.1 * X[1] + 2 * X[0] ** 2, -0.08 * X[2] + X[0] * X[1],
                                      0.05 * X[0] - 3 * X[2] ** 2]))  # X ~ 0.1 m
    v, du = ufl.TestFunction(V), ufl.TrialFunction(V)
    closed = matrix.internal_force(u, v)
    derived = ufl.derivative(matrix.energy(u), u, v)
    vectors = []
    for form in (closed, derived):
        b = dolfinx.fem.petsc.create_vector(dolfinx.fem.form(form))
        for part in _split(form):
            dolfinx.fem.petsc.assemble_vector(b, part)
        b.ghostUpdate(addv=ADD, mode=REVERSE)
        vectors.append(b)
    scale = vectors[1].norm()
    assert scale > 0
    vectors[0].axpy(-1.0, vectors[1])
    assert vectors[0].norm() < 1e-12 * scale
    matrices = []
    for form in (closed, derived):
        J = ufl.derivative(form, u, du)
        A = dolfinx.fem.petsc.create_matrix(_split(J)[0])
        for part in _split(J):
            dolfinx.fem.petsc.assemble_matrix(A, part)
            A.assemble(A.AssemblyType.FLUSH)
        A.assemble()
        matrices.append(A)
    scale = matrices[1].norm()
    matrices[0].axpy(-1.0, matrices[1])
    assert matrices[0].norm() < 1e-11 * scale


def _split(form):
    from muscle_fenics.core.petsc import SplitForm

    return SplitForm(form).parts
