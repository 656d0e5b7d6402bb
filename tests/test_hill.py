"""Hill law against its formulas and its derivatives against central differences."""

from __future__ import annotations

import numpy as np
import pytest

from muscle_fenics.laws.hill import POLE_FRACTION, ForceLength, ForceVelocity, HillLaw

pytestmark = pytest.mark.skip_in_parallel  # the laws are numpy: alike on every rank


def test_paper_formulas():
    law = HillLaw(force_velocity=ForceVelocity.PAPER)
    lam = np.array([0.5, 1.0, 1.25])
    fl, _ = law.fl(lam)
    assert np.allclose(fl, np.exp(-((lam - 1) ** 2) / 0.25))
    # Vmax = Vvm (1 − Ver (1 − a fl)) is the paper's 5 (1 + a fl)
    for a, f in ((0.0, 1.0), (1.0, 1.0), (0.3, 0.6)):
        assert law.vmax(a, f)[0] == pytest.approx(5 * (1 + a * f))
    v = 8.0
    rate = np.array([-v, -2.0, 0.0, 1.0])
    fv, _, _ = law.fv(rate, v)
    assert np.allclose(fv, 0.3 * (v + rate) / (0.3 * v - rate))
    assert fv[0] == 0 and fv[2] == 1


def test_bounded_eccentric_branch_is_c1_and_bounded():
    law = HillLaw()
    v = 7.0
    eps = 1e-7
    f, d, _ = law.fv(np.array([-eps, 0.0, eps]), v)
    assert f[1] == 1.0
    assert (f[2] - f[0]) / (2 * eps) == pytest.approx(d[0], rel=1e-5)
    assert d[0] == pytest.approx(d[2], rel=1e-5)  # C¹ at λ̇ = 0
    fast = law.fv(np.array([1e6]), v)[0]
    assert fast[0] == pytest.approx(1.3, rel=1e-4)
    rates = np.linspace(0, 50, 200)
    assert np.all(np.diff(law.fv(rates, v)[0]) > 0) and np.all(law.fv(rates, v)[0] < 1.3)


def test_paper_branch_continues_past_the_pole_as_its_tangent():
    """fv of the paper's hyperbola up to 0.95 of its pole λ̇ = Vsh Vmax, then its tangent line:
    continuous and C¹ at the handover, increasing and finite up to 3× the pole."""
    law = HillLaw(force_velocity=ForceVelocity.PAPER)
    v = 8.0
    pole = 0.3 * v
    rc = POLE_FRACTION * pole
    eps = 1e-7
    f, d, _ = law.fv(np.array([rc - eps, rc + eps]), v)
    assert f[1] - f[0] == pytest.approx(2 * eps * d[0], rel=1e-4)
    assert d[1] == pytest.approx(d[0], rel=1e-5)
    below = law.fv(np.array([0.5 * rc]), v)[0]
    assert below[0] == pytest.approx(0.3 * (v + 0.5 * rc) / (0.3 * v - 0.5 * rc))
    rates = np.linspace(0.0, 3 * pole, 301)
    fv = law.fv(rates, v)[0]
    assert np.all(np.isfinite(fv)) and np.all(np.diff(fv) > 0)
    fc, dc, _ = law.fv(np.array([rc]), v)
    line = fc[0] + dc[0] * (rates[rates > rc] - rc)
    assert np.allclose(fv[rates > rc], line, rtol=1e-6)


LAWS = [HillLaw(), HillLaw(force_velocity=ForceVelocity.PAPER), HillLaw(passive=True),
        HillLaw(force_length=ForceLength.NONE, force_velocity=ForceVelocity.NONE)]


@pytest.mark.parametrize("law", LAWS, ids=["bounded", "paper", "passive", "none"])
def test_force_derivatives_by_central_differences(law):
    rng = np.random.default_rng(4)
    a = 0.7
    lam = rng.uniform(0.5, 1.6, 400)
    rate = rng.uniform(-3.0, 6.0, 400)  # past the paper's pole (1.5 … 2.5 here) too
    rate = rate[np.abs(rate) > 1e-3]
    lam = lam[: len(rate)]
    T, T_lam, T_rate = law.force(a, lam, rate, 6.5)
    h = 1e-6
    fd_lam = (law.force(a, lam + h, rate, 6.5)[0] - law.force(a, lam - h, rate, 6.5)[0]) / (2 * h)
    fd_rate = (law.force(a, lam, rate + h, 6.5)[0] - law.force(a, lam, rate - h, 6.5)[0]) / (2 * h)
    assert np.allclose(T_lam, fd_lam, rtol=1e-6, atol=1e-6)
    assert np.allclose(T_rate, fd_rate, rtol=1e-6, atol=1e-6)
    assert np.all(np.isfinite(T))


def test_isometric_optimum_gives_full_force():
    T, _, _ = HillLaw().force(1.0, np.array([1.0]), np.array([0.0]), 1000.0 / 150)
    assert T[0] == pytest.approx(1000.0 / 150)


@pytest.mark.parametrize("bad", [dict(fl_width=0.0), dict(eccentric_max=1.0),
                                 dict(velocity_activation_ratio=1.0)])
def test_bad_parameters(bad):
    with pytest.raises(ValueError, match=next(iter(bad))):
        HillLaw(**bad)
