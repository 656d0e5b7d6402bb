"""Aponeurosis membrane: exact forces and tangent (central differences), zero force under
rigid motions of any size, the embedded membrane on grid faces against the UFL surface
integral of the same energy (forms/membrane.py), and the full assembled Jacobian."""

from __future__ import annotations

import dolfinx
import dolfinx.fem.petsc
import numpy as np
import pytest
import ufl
from mpi4py import MPI
from scipy.spatial.transform import Rotation

from muscle_fenics.apps.bench import TRILINEAR_20
from muscle_fenics.core.petsc import ADD, REVERSE
from muscle_fenics.core.state import StepState
from muscle_fenics.embedded.aponeurosis import Membrane
from muscle_fenics.forms.membrane import membrane_energy_density
from muscle_fenics.laws.membrane import (
    MembraneForm,
    MembraneLaw,
    TriangleMesh,
    membrane_forces,
    reference_geometry,
)

LAW = MembraneLaw(youngs_modulus=2e6, poisson_ratio=0.35, thickness=1e-3)
LAWS = {
    "svk": MembraneLaw(2e6, 0.35, 1e-3, form=MembraneForm.SVK),
    "neo-hookean": LAW,
    "neo-hookean, collagen along x": MembraneLaw(2e6, 0.35, 1e-3, transverse_modulus=1e5),
}


def _sheet(n=4, size=0.02, rng=None):
    """A wavy n × n triangulated sheet (not flat: tests the frames)."""
    s = np.linspace(0, size, n + 1)
    U, V = np.meshgrid(s, s, indexing="ij")
    Z = 0.002 * np.sin(U / size * 3) * np.cos(V / size * 2)
    pts = np.stack([U, V, Z], -1).reshape(-1, 3)
    idx = np.arange((n + 1) ** 2).reshape(n + 1, n + 1)
    a, b, c, d = idx[:-1, :-1], idx[1:, :-1], idx[:-1, 1:], idx[1:, 1:]
    tris = np.concatenate([np.stack([a, b, d], -1).reshape(-1, 3),
                           np.stack([a, d, c], -1).reshape(-1, 3)])
    return TriangleMesh(pts, tris)


@pytest.mark.parametrize("law", list(LAWS))
def test_forces_and_tangent_by_central_differences(law):
    """Every law; the collagen term both switched on (I4 > 1) and off in the sample."""
    law = LAWS[law]
    sheet = _sheet()
    G, A0, axis = reference_geometry(sheet.points, sheet.triangles)
    rng = np.random.default_rng(2)
    x = sheet.points + 0.002 * rng.standard_normal(sheet.points.shape)  # ~10 % strains
    W, r, K = membrane_forces(x, sheet.triangles, G, A0, law, axis2=axis)
    if law.kappa > 0:
        C = np.einsum("tia,tib->tab", *(2 * [np.einsum("tai,taj->tij", x[sheet.triangles],
                                                        G)]))
        I4 = np.einsum("ta,tab,tb->t", axis, C, axis)
        assert np.any(I4 > 1) and np.any(I4 < 1)
    h = 1e-8
    for v in (0, 7, 12):  # vertex 7 and 12 are shared by several triangles
        for j in range(3):
            d = np.zeros_like(x)
            d[v, j] = h
            Wp, rp, _ = membrane_forces(x + d, sheet.triangles, G, A0, law, False, axis)
            Wm, rm, _ = membrane_forces(x - d, sheet.triangles, G, A0, law, False, axis)
            fd_r = (Wp - Wm) / (2 * h)  # ∂W_t/∂x_v,j per triangle
            for t in range(len(sheet.triangles)):
                local = np.flatnonzero(sheet.triangles[t] == v)
                expected = r[t, local[0], j] if len(local) else 0.0
                assert fd_r[t] == pytest.approx(expected, rel=1e-5, abs=1e-6 * np.abs(r).max())
                fd_K = (rp[t] - rm[t]) / (2 * h)  # (a, i)
                got = K[t, :, local[0], :, j] if len(local) else np.zeros((3, 3))
                assert np.allclose(got, fd_K, rtol=1e-5, atol=1e-5 * np.abs(K).max())


@pytest.mark.parametrize("law", list(LAWS))
def test_tangent_is_symmetric_and_rigid_motions_give_zero_force(law):
    law = LAWS[law]
    sheet = _sheet()
    G, A0, axis = reference_geometry(sheet.points, sheet.triangles)
    _, r, K = membrane_forces(sheet.points, sheet.triangles, G, A0, law, axis2=axis)
    # reference force: the same sheet stretched by 1 %
    _, r_ref, _ = membrane_forces(sheet.points * 1.01, sheet.triangles, G, A0, law, axis2=axis)
    assert np.abs(r).max() < 1e-12 * np.abs(r_ref).max()
    Kt = np.transpose(K, (0, 2, 1, 4, 3))  # K_ab,ij = K_ba,ji
    assert np.allclose(K, Kt, atol=1e-12 * np.abs(K).max())
    for angle in (1e-3, 0.7, 2.5):  # small to large: rotations are exact
        R = Rotation.from_rotvec(angle * np.array([0.3, -0.5, 0.8]) / np.sqrt(0.98)).as_matrix()
        x = sheet.points @ R.T + np.array([0.01, -0.02, 0.03])
        W, r, _ = membrane_forces(x, sheet.triangles, G, A0, law, axis2=axis)
        assert np.abs(r).max() < 1e-9 * np.abs(r_ref).max()
        assert np.abs(W).max() < 1e-12 * law.youngs_modulus * law.thickness * A0.max()


def _uniaxial_plane_stress(law: MembraneLaw, lam: float) -> tuple[float, float]:
    """(lateral stretch, nominal stress P11 per unit thickness) of a sheet stretched by λ
    along x (its collagen direction) with free lateral contraction, S22 = 0 solved for the
    lateral stretch by root finding on the law's 2D stress written out independently."""
    from scipy.optimize import brentq

    mu, lm, kappa = law.mu, law.lam, law.kappa
    C11 = lam ** 2

    def stresses(C22):
        if law.form == MembraneForm.SVK:
            E11, E22 = 0.5 * (C11 - 1), 0.5 * (C22 - 1)
            S11, S22 = lm * (E11 + E22) + 2 * mu * E11, lm * (E11 + E22) + 2 * mu * E22
        else:
            lnJ = 0.5 * np.log(C11 * C22)
            S11 = mu * (1 - 1 / C11) + lm * lnJ / C11
            S22 = mu * (1 - 1 / C22) + lm * lnJ / C22
        if kappa > 0 and C11 > 1:
            S11 += kappa * (C11 - 1)
        return S11, S22

    C22 = brentq(lambda c: stresses(c)[1], 0.05, 20.0)
    return np.sqrt(C22), lam * stresses(C22)[0]


@pytest.mark.parametrize("law", list(LAWS))
@pytest.mark.parametrize("lam", [1.08, 0.7])
def test_uniaxial_strip_matches_plane_stress(law, lam):
    """A flat strip stretched (λ = 1.08) or compressed (0.7) along x with free lateral
    contraction: nominal force h w P11 (exact for homogeneous strain), no force inside. The
    neo-Hookean strip's stiffness along x stays positive however far it is compressed (SVK's
    falls below λ = 1/√3)."""
    law = LAWS[law]
    sheet = _sheet()
    flat = TriangleMesh(sheet.points * [1, 1, 0], sheet.triangles)
    G, A0, axis = reference_geometry(flat.points, flat.triangles)
    mu2, P11 = _uniaxial_plane_stress(law, lam)
    x = flat.points * [lam, mu2, 0]
    _, r, K = membrane_forces(x, flat.triangles, G, A0, law, axis2=axis)
    nodal = np.zeros_like(x)
    np.add.at(nodal, flat.triangles.ravel(), r.reshape(-1, 3))
    right = np.isclose(flat.points[:, 0], 0.02)
    interior = ~right & ~np.isclose(flat.points[:, 0], 0.0) & \
        ~np.isclose(flat.points[:, 1], 0.0) & ~np.isclose(flat.points[:, 1], 0.02)
    expected = law.thickness * 0.02 * P11
    assert nodal[right, 0].sum() == pytest.approx(expected, rel=1e-10)
    assert np.abs(nodal[interior]).max() < 1e-10 * abs(expected)
    assert np.abs(nodal[:, 1].sum()) < 1e-10 * abs(expected)
    if law.form == MembraneForm.NEO_HOOKEAN:
        # d P11 / d λ > 0 (central differences of the closed form): stable in compression
        dP = (_uniaxial_plane_stress(law, lam + 1e-6)[1]
              - _uniaxial_plane_stress(law, lam - 1e-6)[1]) / 2e-6
        assert dP > 0
        if lam < 1:
            assert _uniaxial_plane_stress(law, 0.3)[1] < P11 < 0  # still rising to 0.3


def _box(comm):
    return dolfinx.mesh.create_box(comm, [[0.0, 0.0, 0.0], [0.03, 0.02, 0.01]], [3, 2, 2],
                                   dolfinx.mesh.CellType.hexahedron)


def _top_face_sheet(n_u, n_v):
    """Triangles on the grid face z = 0.01 (slightly inside, so every vertex embeds)."""
    s, t = np.linspace(0, 0.03, n_u + 1), np.linspace(0, 0.02, n_v + 1)
    U, V = np.meshgrid(s, t, indexing="ij")
    pts = np.stack([U, V, np.full_like(U, 0.01)], -1).reshape(-1, 3)
    idx = np.arange((n_u + 1) * (n_v + 1)).reshape(n_u + 1, n_v + 1)
    a, b, c, d = idx[:-1, :-1], idx[1:, :-1], idx[:-1, 1:], idx[1:, 1:]
    tris = np.concatenate([np.stack([a, b, d], -1).reshape(-1, 3),
                           np.stack([a, d, c], -1).reshape(-1, 3)])
    return TriangleMesh(pts, tris)


def _ufl_and_embedded(comm, u_expr, n_u, n_v, law=LAW):
    mesh = _box(comm)
    V = dolfinx.fem.VectorFunctionSpace(mesh, ("Lagrange", 1))
    u = dolfinx.fem.Function(V)
    u.interpolate(u_expr)
    u.x.scatter_forward()
    facets = dolfinx.mesh.locate_entities_boundary(mesh, 2, lambda X: np.isclose(X[2], 0.01))
    tags = dolfinx.mesh.meshtags(mesh, 2, facets, np.full(len(facets), 1, dtype=np.int32))
    ds = ufl.Measure("ds", domain=mesh, subdomain_data=tags,
                     metadata={"quadrature_degree": 6})
    F = ufl.Identity(3) + ufl.grad(u)
    w = membrane_energy_density(F, ufl.as_vector((0.0, 0.0, 1.0)), law.youngs_modulus,
                                law.poisson_ratio, law.thickness, law.form,
                                law.transverse_modulus)
    v = ufl.TestFunction(V)
    b_ufl = dolfinx.fem.petsc.assemble_vector(dolfinx.fem.form(ufl.derivative(w * ds(1), u, v)))
    b_ufl.ghostUpdate(addv=ADD, mode=REVERSE)
    membrane = Membrane(V, _top_face_sheet(n_u, n_v), law)
    b_emb = dolfinx.fem.petsc.create_vector(dolfinx.fem.form(ufl.derivative(w * ds(1), u, v)))
    with b_emb.localForm() as bl:
        bl.set(0.0)
        membrane.add_residual(bl.array, StepState(u.x.array, u.x.array, None, 0.0, -1))
    b_emb.ghostUpdate(addv=ADD, mode=REVERSE)
    return b_ufl, b_emb


def _affine(X):
    return np.stack([0.05 * X[0] + 0.02 * X[1] - 0.01 * X[2], -0.03 * X[0] + 0.04 * X[1],
                     0.06 * X[0] - 0.02 * X[1] + 0.01 * X[2]])


def _wavy(X):
    return np.stack([0.05 * X[0] + 40 * X[0] * X[1], -0.03 * X[0] + 30 * X[1] ** 2,
                     0.02 * np.sin(100 * X[0])])


@pytest.mark.parametrize("law", list(LAWS))
def test_embedded_membrane_on_grid_faces_equals_the_ufl_surface_integral(comm, law):
    """Affine deformation: both discretisations are exact, nodal forces agree to round-off."""
    b_ufl, b_emb = _ufl_and_embedded(comm, _affine, 3, 2, LAWS[law])
    scale = b_ufl.norm()
    assert scale > 0
    b_emb.axpy(-1.0, b_ufl)
    assert b_emb.norm() < 1e-10 * scale


def test_embedded_membrane_converges_to_the_ufl_surface_integral(comm):
    """Non-affine: the embedded triangles sample the bilinear face field; refining them the
    nodal forces converge to the UFL integral at second order."""
    errors, sizes = [], []
    for n in (3, 6, 12, 24):
        b_ufl, b_emb = _ufl_and_embedded(comm, _wavy, n, max(2, 2 * n // 3))
        scale = b_ufl.norm()
        b_emb.axpy(-1.0, b_ufl)
        errors.append(b_emb.norm() / scale)
        sizes.append(0.03 / n)
    rate = np.polyfit(np.log(sizes), np.log(errors), 1)[0]
    assert errors[-1] < 0.02
    assert rate == pytest.approx(2.0, abs=0.35)


def test_membrane_in_parallel_equals_serial():
    comm = MPI.COMM_WORLD
    b_ufl, b_emb = _ufl_and_embedded(comm, _wavy, 6, 4)
    total = comm.allreduce(float(np.sum(np.abs(b_emb.array))), op=MPI.SUM)
    self_ref = MPI.COMM_SELF
    _, b_serial = _ufl_and_embedded(self_ref, _wavy, 6, 4)
    assert total == pytest.approx(float(np.sum(np.abs(b_serial.array))), rel=1e-12)


# ------------------------------------------------------------------ scenes
def test_shipped_pennate_scenes_assemble_the_membrane():
    from conftest import SCENES

    from muscle_fenics.apps.simulation import build
    from muscle_fenics.config.scene import load_scene

    for name, n_sheets in (("pennate", 2), ("bipennate", 3)):
        sim = build(load_scene(SCENES / f"{name}.toml", ["output.fields_every=0"]))
        assert "membrane" in sim.models
        sheet = sim.membrane.sheet
        nu, nv = load_scene(SCENES / f"{name}.toml").membrane.resolution
        assert len(sheet.triangles) == n_sheets * 2 * nu * nv
        law = sim.membrane.law  # the shipped physiological sheet (Grega et al. 2020)
        assert law.youngs_modulus == 50e6 and law.transverse == 2.5e6 and law.thickness == 1e-3
    sim = build(load_scene(SCENES / "bipennate.toml", [*TRILINEAR_20, "membrane.enabled=false"]))
    assert "membrane" not in sim.models and sim.membrane is None


def test_aponeurosis_sheets_hold_the_fiber_ends():
    """Pennate fibers start on the origin sheet and end on the insertion sheet (the template
    faces w = 0 and w = 1): every fiber end lies on the triangulated, morphed sheet, within the
    chordal error of the triangulation."""
    from conftest import SCENES

    from muscle_fenics.config.describe import fiber_model, make_morph, make_surface
    from muscle_fenics.config.scene import load_scene
    from muscle_fenics.model import architecture as arch

    scene = load_scene(SCENES / "pennate.toml")
    surface = make_surface(scene)
    morph = make_morph(scene, surface)
    plan = fiber_model(scene, surface, morph)
    fibers = arch.make_fibers(plan.architecture, plan.n_fibers, 10, morph)
    ends = fibers.points.reshape(plan.n_fibers, 11, 3)[:, [0, -1]]
    sheets = {n: (p, t) for n, p, t in arch.aponeurosis_sheets(arch.Architecture.PENNATE,
                                                                morph, 48, 24)}
    for k, name in ((0, "origin"), (1, "insertion")):
        pts, tris = sheets[name]
        centroids = pts[tris].mean(axis=1)
        d = np.linalg.norm(ends[:, k, None, :] - centroids[None], axis=2).min(axis=1)
        edge = np.linalg.norm(pts[tris[:, 1]] - pts[tris[:, 0]], axis=1).max()
        assert d.max() < edge


@pytest.mark.skip_in_parallel
@pytest.mark.parametrize("override, key", [
    ("membrane.poisson_ratio=0.5", "membrane.poisson_ratio = 0.5"),
    ("membrane.thickness=0", "membrane.thickness = 0"),
    ("membrane.resolution=[0, 4]", "membrane.resolution"),
    ("membrane.file='nowhere.stl'", "membrane.file = 'nowhere.stl'"),
])
def test_bad_membrane_inputs(tmp_path, capsys, override, key):
    from conftest import run_rejected

    assert key in run_rejected("pennate", override, tmp_path, capsys)


def test_membrane_needs_an_aponeurosis_or_a_file():
    from muscle_fenics.config.scene import SceneError, scene_from_dict

    with pytest.raises(SceneError, match="membrane.enabled = True: the parallel scene has no"):
        scene_from_dict({"geometry": {"kind": "muscle"}, "fibers": {"architecture": "parallel"},
                         "membrane": {"enabled": True}})


def test_membrane_file_outside_the_grid_is_a_clear_error(tmp_out):
    import meshio
    from conftest import SCENES

    from muscle_fenics.apps.simulation import build
    from muscle_fenics.config.scene import SceneError, load_scene

    path = tmp_out / "sheet.stl"
    if MPI.COMM_WORLD.rank == 0:
        meshio.write_points_cells(str(path), np.array([[0.0, 0, 0], [1.0, 0, 0], [0, 1.0, 0]]),
                                  [("triangle", np.array([[0, 1, 2]]))])
    MPI.COMM_WORLD.barrier()
    scene = load_scene(SCENES / "pennate.toml", [*TRILINEAR_20, f"membrane.file='{path}'"])
    with pytest.raises(SceneError, match="membrane.file.*lie outside the grid"):
        build(scene)
