"""Segment forces and tangents (fibers, springs) against central differences."""

from __future__ import annotations

import numpy as np
import pytest

from muscle_fenics.embedded.segments import segment_forces
from muscle_fenics.laws.hill import HillLaw

pytestmark = pytest.mark.skip_in_parallel  # the segment kernels are numpy: alike on every rank


@pytest.mark.parametrize("dt", [None, 1e-2])
def test_segment_tangent_by_central_differences(dt):
    rng = np.random.default_rng(7)
    n = 50
    x_p = rng.standard_normal((n, 3)) * 0.01
    x_q = x_p + rng.standard_normal((n, 3)) * 0.004
    xn_p = x_p - rng.standard_normal((n, 3)) * 1e-5
    xn_q = x_q - rng.standard_normal((n, 3)) * 1e-5
    L0 = np.linalg.norm(x_q - x_p, axis=1) * rng.uniform(0.8, 1.2, n)
    law = HillLaw()

    def tension(lam, rate):
        return law.force(0.8, lam, rate, 5.0)

    T, e, K = segment_forces(x_p, x_q, xn_p, xn_q, L0, dt, tension)
    h = 1e-9
    for k in range(3):
        d = np.zeros(3)
        d[k] = h
        Tp, ep, _ = segment_forces(x_p, x_q + d, xn_p, xn_q, L0, dt, tension, False)
        Tm, em, _ = segment_forces(x_p, x_q - d, xn_p, xn_q, L0, dt, tension, False)
        fd = (Tp[:, None] * ep - Tm[:, None] * em) / (2 * h)
        assert np.allclose(K[:, :, k], fd, rtol=1e-5, atol=1e-5 * np.abs(K).max())
        # r_q depends on x_q − x_p only: ∂r_q/∂x_p = −K
        Tp, ep, _ = segment_forces(x_p + d, x_q, xn_p, xn_q, L0, dt, tension, False)
        Tm, em, _ = segment_forces(x_p - d, x_q, xn_p, xn_q, L0, dt, tension, False)
        fd = (Tp[:, None] * ep - Tm[:, None] * em) / (2 * h)
        assert np.allclose(-K[:, :, k], fd, rtol=1e-5, atol=1e-5 * np.abs(K).max())
    if dt is None:
        assert np.allclose(K, np.transpose(K, (0, 2, 1)))


def test_linear_spring_is_exact():
    x_p = np.zeros((1, 3))
    x_q = np.array([[0.0, 0.03, 0.04]])
    T, e, K = segment_forces(x_p, x_q, x_p, x_q, np.array([0.04]), None,
                             lambda lam, rate: (10.0 * (lam - 1), 10.0 + 0 * lam, 0 * lam))
    assert T[0] == pytest.approx(10.0 * (0.05 / 0.04 - 1))
    assert np.allclose(e[0], [0, 0.6, 0.8])
