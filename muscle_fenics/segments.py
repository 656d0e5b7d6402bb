"""Forces and exact tangents of two-node line elements (fiber segments, tendon springs).

For a segment from point p to point q with Δx = x_q − x_p, L = |Δx|, ê = Δx / L, a tension
T(λ, λ̇) with λ = L / L0 and, under backward Euler, λ̇ = ê · Δv / L0, Δv = (Δx − Δx_n) / Δt,
the internal forces are

    r_q = T ê,   r_p = −T ê,

and, with P = I − ê ⊗ ê, their exact tangent

    K = ∂r_q/∂x_q = ê ⊗ g + T P / L,
    g = ∂T/∂x_q = T_λ ê / L0 + T_λ̇ (P Δv / L + ê / Δt) / L0,

K_pp = K_qq = K, K_pq = K_qp = −K. The velocity term makes K unsymmetric; with Δt = None
(quasi-static) λ̇ = 0 and K is symmetric. Everything is vectorised over segments.
"""

from __future__ import annotations

import typing

import numpy as np

TensionLaw = typing.Callable[[np.ndarray, np.ndarray], tuple[np.ndarray, np.ndarray, np.ndarray]]
"""(λ, λ̇) -> (T, ∂T/∂λ, ∂T/∂λ̇), arrays over segments."""


def segment_state(x_p, x_q, xn_p, xn_q, L0, dt):
    """(L, ê, λ, λ̇, Δv) for segments; λ̇ = Δv = 0 when dt is None."""
    dx = x_q - x_p
    L = np.linalg.norm(dx, axis=1)
    e = dx / L[:, None]
    lam = L / L0
    if dt is None:
        dv = np.zeros_like(dx)
        rate = np.zeros_like(L)
    else:
        dv = (dx - (xn_q - xn_p)) / dt
        rate = np.einsum("sd,sd->s", e, dv) / L0
    return L, e, lam, rate, dv


def segment_forces(x_p, x_q, xn_p, xn_q, L0, dt, tension: TensionLaw, with_tangent=True):
    """Tensions T (s,), directions ê (s, 3) and tangents K = ∂r_q/∂x_q (s, 3, 3) (or None)."""
    L, e, lam, rate, dv = segment_state(x_p, x_q, xn_p, xn_q, L0, dt)
    T, T_lam, T_rate = tension(lam, rate)
    if not with_tangent:
        return T, e, None
    P = np.eye(3)[None] - e[:, :, None] * e[:, None, :]
    g = (T_lam / L0)[:, None] * e
    if dt is not None:
        Pdv = np.einsum("sij,sj->si", P, dv)
        g = g + (T_rate / L0)[:, None] * (Pdv / L[:, None] + e / dt)
    K = e[:, :, None] * g[:, None, :] + (T / L)[:, None, None] * P
    return T, e, K
