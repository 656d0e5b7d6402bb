"""Forces and exact tangents of two-node line elements (fiber segments, tendon springs).

For a segment from point p to point q with Δx = x_q − x_p, L = |Δx|, ê = Δx / L, a tension
T(λ, λ̇) with λ = L / L0 and, under backward Euler, λ̇ = ê · Δv / L0, Δv = (Δx − Δx_n) / Δt,
the internal forces are

    r_q = T ê,   r_p = −T ê,

and, with P = I − ê ⊗ ê, their exact tangent

    K = ∂r_q/∂x_q = ê ⊗ g + T P / L,
    g = ∂T/∂x_q = T_λ ê / L0 + T_λ̇ (P Δv / L + ê / Δt) / L0,

K_pp = K_qq = K, K_pq = K_qp = −K. The velocity term makes K unsymmetric; with Δt = None
(quasi-static) λ̇ = 0 and K is symmetric.

The kinematics and the tangent are compiled loops over segments (numba, ``cache=True``: the
first use in a checkout compiles them once, ≈ 3 s with the other kernels); the tension law in
between is any vectorised function of (λ, λ̇).
"""

from __future__ import annotations

import typing

import numba
import numpy as np

TensionLaw = typing.Callable[[np.ndarray, np.ndarray], tuple[np.ndarray, np.ndarray, np.ndarray]]
"""(λ, λ̇) -> (T, ∂T/∂λ, ∂T/∂λ̇), arrays over segments."""


@numba.njit(cache=True)
def _kinematics(x, xn, seg, L0, inv_dt):
    """(L, ê, λ, λ̇, Δv) per segment seg = (p, q) of points x (current) and xn (previous
    step); inv_dt = 0 means quasi-static (λ̇ = Δv = 0)."""
    n = seg.shape[0]
    L = np.empty(n)
    e = np.empty((n, 3))
    lam = np.empty(n)
    rate = np.empty(n)
    dv = np.empty((n, 3))
    for s in range(n):
        p, q = seg[s, 0], seg[s, 1]
        d0 = x[q, 0] - x[p, 0]
        d1 = x[q, 1] - x[p, 1]
        d2 = x[q, 2] - x[p, 2]
        length = np.sqrt(d0 * d0 + d1 * d1 + d2 * d2)
        L[s] = length
        e[s, 0], e[s, 1], e[s, 2] = d0 / length, d1 / length, d2 / length
        lam[s] = length / L0[s]
        v0 = (d0 - (xn[q, 0] - xn[p, 0])) * inv_dt
        v1 = (d1 - (xn[q, 1] - xn[p, 1])) * inv_dt
        v2 = (d2 - (xn[q, 2] - xn[p, 2])) * inv_dt
        dv[s, 0], dv[s, 1], dv[s, 2] = v0, v1, v2
        rate[s] = (e[s, 0] * v0 + e[s, 1] * v1 + e[s, 2] * v2) / L0[s]
    return L, e, lam, rate, dv


@numba.njit(cache=True, fastmath=False)
def _tangents(L, e, dv, T, T_lam, T_rate, L0, inv_dt):
    """K = ê ⊗ g + T P / L per segment, (n, 3, 3)."""
    n = L.shape[0]
    K = np.empty((n, 3, 3))
    g = np.empty(3)
    for s in range(n):
        edv = e[s, 0] * dv[s, 0] + e[s, 1] * dv[s, 1] + e[s, 2] * dv[s, 2]
        a = T_lam[s] / L0[s]
        b = T_rate[s] / L0[s]
        for i in range(3):
            pdv = dv[s, i] - e[s, i] * edv  # (P Δv)_i
            g[i] = a * e[s, i] + b * (pdv / L[s] + e[s, i] * inv_dt)
        c = T[s] / L[s]
        for i in range(3):
            for j in range(3):
                p_ij = (1.0 if i == j else 0.0) - e[s, i] * e[s, j]
                K[s, i, j] = e[s, i] * g[j] + c * p_ij
    return K


def stretches_and_rates(x, v, seg, L0) -> tuple[np.ndarray, np.ndarray]:
    """(λ, λ̇) of the segments ``seg`` at point positions ``x`` moving with velocities ``v``
    (the kinematics above with Δx_n = Δx − Δv and Δt = 1)."""
    _, _, lam, rate, _ = _kinematics(np.ascontiguousarray(x, dtype=np.float64),
                                     np.ascontiguousarray(x - v, dtype=np.float64),
                                     np.ascontiguousarray(seg, dtype=np.int64),
                                     np.ascontiguousarray(L0, dtype=np.float64), 1.0)
    return lam, rate


def line_forces(x, xn, seg, L0, dt, tension: TensionLaw, with_tangent=True):
    """Tensions T (s,), directions ê (s, 3) and tangents K = ∂r_q/∂x_q (s, 3, 3) (or None) of
    the segments ``seg`` (s, 2) = (p, q) joining points at ``x`` (previous step: ``xn``)."""
    L0 = np.ascontiguousarray(L0, dtype=np.float64)
    inv_dt = 0.0 if dt is None else 1.0 / dt
    L, e, lam, rate, dv = _kinematics(np.ascontiguousarray(x, dtype=np.float64),
                                      np.ascontiguousarray(xn, dtype=np.float64),
                                      np.ascontiguousarray(seg, dtype=np.int64), L0, inv_dt)
    T, T_lam, T_rate = (np.ascontiguousarray(np.broadcast_to(v, L.shape), dtype=np.float64)
                        for v in tension(lam, rate))
    if not with_tangent:
        return T, e, None
    return T, e, _tangents(L, e, dv, T, T_lam, T_rate, L0, inv_dt)


def segment_forces(x_p, x_q, xn_p, xn_q, L0, dt, tension: TensionLaw, with_tangent=True):
    """:func:`line_forces` for separate end-point arrays (segment s joins x_p[s] and x_q[s])."""
    n = len(x_p)
    seg = np.stack([np.arange(n), np.arange(n, 2 * n)], axis=1)
    return line_forces(np.concatenate([x_p, x_q]), np.concatenate([xn_p, xn_q]), seg, L0, dt,
                       tension, with_tangent)
