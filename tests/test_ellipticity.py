"""Strong ellipticity of the matrix laws (muscle_fenics/laws/ellipticity.py): the stress and the
acoustic tensor against an independent energy, the paper's law losing ellipticity where its
energy's rank-one curvature turns negative, its Yeoh form elliptic everywhere, and the scene
warning."""

from __future__ import annotations

import numpy as np
import pytest
from analytic import energy_of_F, rank_one_curvature
from conftest import SCENES, cli_in_process

from muscle_fenics.laws.ellipticity import (
    PATHS,
    ellipticity_loss,
    first_piola,
    smallest_acoustic_eigenvalue,
)
from muscle_fenics.laws.materials import MUSCLE, PAPER_MUSCLE, TENDON, MatrixLaw

pytestmark = pytest.mark.skip_in_parallel  # laws of one material point: nothing distributed

LAWS = {"paper muscle": PAPER_MUSCLE, "muscle": MUSCLE, "tendon": TENDON}
E_Y, E_Z = np.array([0.0, 1.0, 0.0]), np.array([0.0, 0.0, 1.0])


def uniaxial_F(s):
    return np.diag([s, s ** -0.5, s ** -0.5])


@pytest.mark.parametrize("name", LAWS)
def test_first_piola_is_the_energy_gradient(name):
    law = LAWS[name]
    F = np.eye(3) + 0.3 * np.random.default_rng(2).standard_normal((3, 3))
    h = 1e-6
    grad = np.zeros((3, 3))
    for i in range(3):
        for j in range(3):
            d = np.zeros((3, 3))
            d[i, j] = h
            grad[i, j] = (energy_of_F(F + d, law) - energy_of_F(F - d, law)) / (2 * h)
    assert np.allclose(first_piola(F, law), grad, rtol=0, atol=1e-7 * np.abs(grad).max())


@pytest.mark.parametrize("name", LAWS)
def test_acoustic_eigenvalue_at_rest_is_the_shear_modulus(name):
    """Linear isotropic elasticity: Q(N) = μ I + (λ + μ) N ⊗ N, smallest eigenvalue μ0."""
    law = LAWS[name]
    w, _ = smallest_acoustic_eigenvalue(np.eye(3)[None], law)
    assert w[0] == pytest.approx(law.shear_modulus, rel=1e-6)


@pytest.mark.parametrize("stretch", [0.8, 1.3, 1.6])
def test_acoustic_tensor_is_the_rank_one_curvature(stretch):
    """m · Q(N) m against d²W/dε² of W(F + ε m ⊗ N) from the independent energy: the sampled
    minimum lies at or below the curvature along the transverse shear (m, N) = (e_y, e_z)."""
    from muscle_fenics.laws.ellipticity import tangent_moduli

    F = uniaxial_F(stretch)
    A = tangent_moduli(F[None], PAPER_MUSCLE)[0]
    Q = np.einsum("iJkL,J,L->ik", A, E_Z, E_Z)
    expected = rank_one_curvature(F, E_Y, E_Z, PAPER_MUSCLE)
    assert E_Y @ Q @ E_Y == pytest.approx(expected, rel=1e-4)
    w, _ = smallest_acoustic_eigenvalue(F[None], PAPER_MUSCLE)
    assert w[0] <= expected + 1e-3 * PAPER_MUSCLE.shear_modulus  # the sphere's resolution


def test_the_papers_muscle_law_loses_ellipticity_in_uniaxial_stretch():
    """Its energy's curvature along the transverse shear turns negative between the uniaxial
    stretches 1.35 and 1.4 (independent energy), and the check finds the loss there."""
    mu0 = PAPER_MUSCLE.shear_modulus
    assert rank_one_curvature(uniaxial_F(1.35), E_Y, E_Z, PAPER_MUSCLE) > 0.01 * mu0
    assert rank_one_curvature(uniaxial_F(1.40), E_Y, E_Z, PAPER_MUSCLE) < -0.1 * mu0
    loss = ellipticity_loss(PAPER_MUSCLE)
    assert loss is not None and loss.path == "uniaxial" and 1.3 < loss.amount <= 1.4


def test_the_yeoh_form_keeps_the_small_strain_and_simple_shear_response():
    law = PAPER_MUSCLE.yeoh_form()
    assert law == MUSCLE
    assert law.shear_modulus == pytest.approx(PAPER_MUSCLE.shear_modulus)
    for gamma in (0.2, 0.7, 1.5):
        F = np.eye(3) + gamma * np.outer([1.0, 0.0, 0.0], [0.0, 1.0, 0.0])
        assert energy_of_F(F, law) == pytest.approx(energy_of_F(F, PAPER_MUSCLE), rel=1e-12)


@pytest.mark.parametrize("name", ["muscle", "tendon"])
def test_shipped_laws_are_strongly_elliptic_far_beyond_muscle_strains(name):
    """Random isochoric deformations with principal stretches up to e^±1 (0.37–2.7)."""
    law = LAWS[name]
    rng = np.random.default_rng(7)
    F = []
    for _ in range(300):
        q1, _ = np.linalg.qr(rng.standard_normal((3, 3)))
        q2, _ = np.linalg.qr(rng.standard_normal((3, 3)))
        s = np.exp(rng.uniform(-1.0, 1.0, 3))
        F.append(q1 @ np.diag(s / np.prod(s) ** (1 / 3)) @ q2)
    w, _ = smallest_acoustic_eigenvalue(np.array(F), law, n_directions=100)
    assert w.min() > 0.9 * law.shear_modulus
    assert ellipticity_loss(law) is None


def test_a_negative_c01_law_is_flagged_and_its_yeoh_form_is_not():
    """A two-constant Mooney–Rivlin law with C01 = −C10/2: flagged where the independent
    energy's rank-one curvature along the transverse shear is negative; its Yeoh form not."""
    law = MatrixLaw(C10=2000.0, C01=-1000.0, C20=0.0, C02=0.0, C11=0.0, K=1e7)
    loss = ellipticity_loss(law)
    assert loss is not None
    beyond = loss.amount * 1.05 if loss.amount > 1 or loss.path == "shear" else loss.amount / 1.05
    w, _ = smallest_acoustic_eigenvalue(PATHS[loss.path](beyond)[None], law)
    assert w[0] < 0
    assert ellipticity_loss(law.yeoh_form()) is None


@pytest.mark.skip_in_parallel  # the command's messages are rank 0's
def test_a_scene_with_the_papers_matrix_warns_naming_the_key(capsys, monkeypatch):
    from muscle_fenics.apps.simulation import law_warnings

    status, _, err = cli_in_process(capsys, monkeypatch, "check",
                                    str(SCENES / "paper" / "parallel.toml"))
    assert status == 0, err
    assert "warning: materials.muscle" in err and "elliptic" in err
    assert law_warnings({"muscle": MUSCLE, "tendon": TENDON}) == []
