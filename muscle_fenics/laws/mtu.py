"""The 1D equilibrium Hill muscle–tendon unit (Zajac 1989; Millard et al. 2013, J Biomech Eng
135:021005, their "equilibrium" model), the wire beside the volumetric models.

A contractile fiber of length l_m at pennation angle α in series with an elastic tendon of
length l_t spans the path length L_mt (both ends fixed: constant):

    L_mt = l_m cos α + l_t,        l_m sin α = h = l_m0 sin α0     (constant thickness),

with l_m0, α0 the fiber length and pennation at rest. The fiber force is the volumetric
model's Hill law (:mod:`muscle_fenics.laws.hill`) with λ = l_m / l_opt, λ̇ = l̇_m / l_opt:

    F_m = F0 (a fl(λ) fv(λ̇) + fp(λ)) + β F0 λ̇ / Vvm          (β: fiber damping, 0 = none),

the tendon a series-elastic element, F_t = K_T ⟨l_t − l_ts⟩ (K_T = k / L_s: the scene's tendon,
springs and matrix, :mod:`muscle_fenics.model.tendon`; ⟨·⟩ = max(·, 0): a slack tendon carries
nothing) or rigid (l_t = l_ts). The tendon slack length is the path not spanned by the fibers
at rest, l_ts = L_mt − l_m0 cos α0 (tendon and aponeurosis; the aponeurosis is taken as rigid).
The fiber length is the state; the equilibrium

    R(l_m) = F_m(l_m, λ̇) cos α(l_m) − F_t(L_mt − l_m cos α(l_m)) = 0

is solved at each step with λ̇ = (l_m − l_m,n) / (Δt l_opt) (backward Euler; a safeguarded
Newton on a bracket, so a vanishing activation, where R loses its l_m dependence, is
harmless). A rigid tendon fixes l_m: F_t = F_m cos α, with λ̇ = 0 for fixed ends,
F = a fl(λ0) F0 cos α0.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass

import numpy as np

from muscle_fenics.laws.hill import HillLaw


class WireTendon(str, enum.Enum):
    """The wire's tendon: ``scene`` (linear, the scene's tendon stiffness) or ``rigid``."""

    SCENE = "scene"
    RIGID = "rigid"


@dataclass(frozen=True, slots=True)
class MuscleTendonUnit:
    """Parameters of the unit (SI): F0 (N), optimal fiber length l_opt, fiber length and
    pennation at rest l_m0, α0 (rad), path length L_mt, tendon stiffness K_T (N/m; None:
    rigid), fiber damping β (of F0 per unit λ̇/Vvm)."""

    law: HillLaw
    F0: float
    optimal_length: float
    rest_fiber_length: float
    rest_pennation: float
    path_length: float
    tendon_stiffness: float | None
    fiber_damping: float = 0.0

    def __post_init__(self):
        checks = {
            "F0": self.F0 > 0,
            "optimal_length": self.optimal_length > 0,
            "rest_fiber_length": self.rest_fiber_length > 0,
            "rest_pennation": 0 <= self.rest_pennation < 0.5 * np.pi - 1e-6,
            "path_length": self.path_length > self.rest_fiber_length
            * np.cos(self.rest_pennation),
            "tendon_stiffness": self.tendon_stiffness is None or self.tendon_stiffness > 0,
            "fiber_damping": self.fiber_damping >= 0,
        }
        for name, ok in checks.items():
            if not ok:
                raise ValueError(f"{name} = {getattr(self, name)}: out of range")

    @property
    def thickness(self) -> float:
        """h = l_m0 sin α0 (m)."""
        return self.rest_fiber_length * np.sin(self.rest_pennation)

    @property
    def tendon_slack_length(self) -> float:
        """l_ts = L_mt − l_m0 cos α0 (m)."""
        return self.path_length - self.rest_fiber_length * np.cos(self.rest_pennation)

    def cos_pennation(self, l_m: float) -> tuple[float, float]:
        """(cos α, d cos α / d l_m) at fiber length ``l_m``."""
        h = self.thickness
        c = np.sqrt(max(l_m * l_m - h * h, 0.0)) / l_m
        return c, h * h / (l_m ** 3 * max(c, 1e-300))

    def tendon_force(self, l_t: float) -> tuple[float, float]:
        """(F_t, dF_t/dl_t) of the elastic tendon."""
        stretch = l_t - self.tendon_slack_length
        if stretch <= 0:
            return 0.0, 0.0
        return self.tendon_stiffness * stretch, self.tendon_stiffness

    def fiber_force(self, a: float, l_m: float, rate: float) -> tuple[float, float, float]:
        """(F_m, ∂F_m/∂l_m, ∂F_m/∂λ̇) along the fiber at length ``l_m`` and stretch rate
        ``rate`` = l̇_m / l_opt."""
        lam = np.array([l_m / self.optimal_length])
        T, T_lam, T_rate = self.law.force(a, lam, np.array([rate]), self.F0)
        beta = self.fiber_damping * self.F0 / self.law.max_contraction_velocity
        return (float(T[0]) + beta * rate, float(T_lam[0]) / self.optimal_length,
                float(T_rate[0]) + beta)

    def residual(self, a: float, l_m: float, l_prev: float, dt: float) -> tuple[float, float]:
        """(R, dR/dl_m) of the backward-Euler equilibrium at fiber length ``l_m``."""
        rate = (l_m - l_prev) / (dt * self.optimal_length)
        F, F_l, F_rate = self.fiber_force(a, l_m, rate)
        c, dc = self.cos_pennation(l_m)
        Ft, Ft_l = self.tendon_force(self.path_length - l_m * c)
        dFm_dl = F_l + F_rate / (dt * self.optimal_length)
        return F * c - Ft, dFm_dl * c + F * dc + Ft_l / c

    def solve(self, a: float, l_prev: float, dt: float, tol: float = 1e-12) -> float:
        """The fiber length at the end of a step of ``dt`` from ``l_prev``."""
        if self.tendon_stiffness is None:
            return l_prev
        scale = self.F0
        lo = self.thickness * (1 + 1e-9) + 1e-12
        hi = self.path_length / max(self.cos_pennation(l_prev)[0], 1e-3)
        r_lo = self.residual(a, lo, l_prev, dt)[0]
        l = l_prev
        for _ in range(200):
            r, dr = self.residual(a, l, l_prev, dt)
            if abs(r) <= tol * scale:
                return l
            if (r < 0) == (r_lo < 0):
                lo, r_lo = l, r
            else:
                hi = l
            step = l - r / dr if dr > 0 else None
            l = step if step is not None and lo < step < hi else 0.5 * (lo + hi)
            if hi - lo <= 1e-15 * self.path_length:
                return l
        raise RuntimeError(f"the wire's equilibrium did not converge (a = {a}, "
                           f"l_m = {l_prev} m, R = {r:.3g} N)")


@dataclass(frozen=True, slots=True)
class WireState:
    """One accepted step: time, activation, fiber length, pennation, tendon force, fiber force
    along the fiber, fiber stretch rate and the equilibrium residual (N)."""

    t: float
    activation: float
    fiber_length: float
    pennation: float
    tendon_force: float
    fiber_force: float
    fiber_rate: float
    residual: float


def integrate(unit: MuscleTendonUnit, activation, times: np.ndarray,
              l0: float | None = None) -> list[WireState]:
    """Step the unit through ``times`` (s, increasing, from times[0] at fiber length ``l0``,
    default the rest length) and return the states after each step."""
    l_m = unit.rest_fiber_length if l0 is None else l0
    out = []
    for t0, t1 in zip(times[:-1], times[1:], strict=False):
        dt = t1 - t0
        a = float(activation(t1))
        l_new = unit.solve(a, l_m, dt)
        rate = (l_new - l_m) / (dt * unit.optimal_length)
        F_m = unit.fiber_force(a, l_new, rate)[0]
        c = unit.cos_pennation(l_new)[0]
        if unit.tendon_stiffness is None:
            F_t, R = F_m * c, 0.0
        else:
            F_t = unit.tendon_force(unit.path_length - l_new * c)[0]
            R = F_m * c - F_t
        out.append(WireState(float(t1), a, float(l_new), float(np.arccos(min(c, 1.0))),
                             float(F_t), float(F_m), float(rate), float(R)))
        l_m = l_new
    return out
