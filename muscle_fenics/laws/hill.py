"""Hill-type contractile element (paper eq. 4; the law of SOFA's Flexible plugin).

Compiled (numba) elementwise functions on arrays, with exact derivatives; no PETSc, no
DOLFINx. For a segment of current
length L, optimal length Lc0, stretch λ = L / Lc0 and stretch rate λ̇ = L̇ / Lc0 (1/s):

    F = a · fl(λ) · fv(λ̇, a·fl) · F0 / Nbf  (+ fp(λ) · F0 / Nbf if passive fibers are on)

- force–length (``ForceLength.GAUSSIAN``): fl = exp(−(λ − 1)² / b²), b = 0.5;
- maximum shortening velocity Vmax = Vvm (1 − Ver (1 − a fl)), Vvm = 10 Lc0/s, Ver = 0.5
  (the paper's "Vmax = 5 (1 + a fl)");
- force–velocity, concentric branch (λ̇ ≤ 0), all forms:
      fv = Vsh (Vmax + λ̇) / (Vsh Vmax − λ̇),  Vsh = 0.3,  clipped at 0 for λ̇ < −Vmax;
  eccentric branch (λ̇ > 0):
  ``ForceVelocity.PAPER``: the same hyperbola, which has a pole at λ̇ = Vsh Vmax; past
  λ̇_c = POLE_FRACTION · Vsh Vmax (0.95: fv = 25.7 for Vsh = 0.3) it continues as its tangent
  line (C¹), so that a Newton iterate or a fast stretch beyond the pole sees a steep, finite,
  still increasing force instead of a sign flip (the bare hyperbola is negative past the pole);
  ``ForceVelocity.BOUNDED`` (default): van den Bogert's bounded hyperbola
      fv = (fv_ecc λ̇ + c Vmax) / (λ̇ + c Vmax),  c = (fv_ecc − 1) Vsh / (1 + Vsh),
  which tends to fv_ecc = 1.3 for fast lengthening and is C¹ at λ̇ = 0 (c is chosen so);
  ``ForceVelocity.NONE``: fv = 1 (isometric; no velocity dependence is assembled);
- passive (``passive = True``, off by default as in the paper): the exponential of Thelen
  (2003), fp = (exp(k_pe (λ − 1) / e0) − 1) / (exp(k_pe) − 1) for λ > 1, k_pe = 4, e0 = 0.6.

Parameters are named as in Flexible/OpenSim where they exist (``max_isometric_force`` F0,
``optimal_length`` Lc0, ``max_contraction_velocity`` Vvm, ``fl_width`` b, ``fv_shape`` Vsh).
"""

from __future__ import annotations

import enum
from dataclasses import dataclass

import numba
import numpy as np


class ForceLength(str, enum.Enum):
    """Force–length relationship: ``gaussian`` exp(−(λ−1)²/b²) (the paper) or ``none``
    (fl = 1)."""

    GAUSSIAN = "gaussian"
    NONE = "none"


class ForceVelocity(str, enum.Enum):
    """Force–velocity relationship: ``bounded`` (paper's concentric hyperbola, van den Bogert's
    bounded eccentric branch; default), ``paper`` (the hyperbola on both sides, with its
    eccentric pole at λ̇ = Vsh Vmax), ``none`` (fv = 1)."""

    BOUNDED = "bounded"
    PAPER = "paper"
    NONE = "none"


_FV_CODE = {ForceVelocity.BOUNDED: 0, ForceVelocity.PAPER: 1, ForceVelocity.NONE: 2}


@numba.njit(cache=True, inline="always")
def _fl(lam, b2, gaussian):
    """(fl, dfl/dλ)."""
    if not gaussian:
        return 1.0, 0.0
    f = np.exp(-((lam - 1.0) ** 2) / b2)
    return f, f * (-2.0 * (lam - 1.0) / b2)


POLE_FRACTION = 0.95
"""Where the paper's eccentric hyperbola hands over to its tangent line (× the pole Vsh Vmax)."""


@numba.njit(cache=True, inline="always")
def _fv(rate, vmax, kind, vsh, fe):
    """(fv, ∂fv/∂λ̇, ∂fv/∂Vmax); kind 0 bounded, 1 paper, 2 none."""
    if kind == 2:
        return 1.0, 0.0, 0.0
    if kind == 1 and rate > POLE_FRACTION * vsh * vmax:
        # the tangent line of g(x) = Vsh (1 + x) / (Vsh − x), x = λ̇ / Vmax, at x_c
        xc = POLE_FRACTION * vsh
        x = rate / vmax
        g = vsh * (1.0 + xc) / (vsh - xc)
        dg = vsh * (1.0 + vsh) / (vsh - xc) ** 2
        return g + dg * (x - xc), dg / vmax, -dg * x / vmax
    if rate <= 0.0 or kind == 1:  # hyperbola Vsh (V + r) / (Vsh V − r)
        if rate < -vmax:
            return 0.0, 0.0, 0.0
        den = vsh * vmax - rate
        num = vmax + rate
        return (vsh * num / den, vsh * (den + num) / den ** 2,
                vsh * (den - num * vsh) / den ** 2)
    c = (fe - 1.0) * vsh / (1.0 + vsh)
    den = rate + c * vmax
    num = fe * rate + c * vmax
    return num / den, (fe * den - num) / den ** 2, (c * den - num * c) / den ** 2


@numba.njit(cache=True, inline="always")
def _fp(lam, passive, k, e0):
    """(fp, dfp/dλ)."""
    if not passive or lam <= 1.0:
        return 0.0, 0.0
    scale = 1.0 / (np.exp(k) - 1.0)
    e = np.exp(k * (lam - 1.0) / e0)
    return (e - 1.0) * scale, e * k / e0 * scale


@numba.njit(cache=True)
def _force(a, lam, rate, fmax, b2, gaussian, vvm, ver, kind, vsh, fe, passive, k, e0):
    n = lam.shape[0]
    T = np.empty(n)
    T_lam = np.empty(n)
    T_rate = np.empty(n)
    for s in range(n):
        fl, dfl = _fl(lam[s], b2, gaussian)
        vmax = vvm * (1.0 - ver * (1.0 - a * fl))
        fv, dfv_rate, dfv_vmax = _fv(rate[s], vmax, kind, vsh, fe)
        fp, dfp = _fp(lam[s], passive, k, e0)
        T[s] = fmax * (a * fl * fv + fp)
        T_lam[s] = fmax * (a * (dfl * fv + fl * dfv_vmax * vvm * ver * a * dfl) + dfp)
        T_rate[s] = fmax * a * fl * dfv_rate
    return T, T_lam, T_rate


@numba.njit(cache=True)
def _fl_array(lam, b2, gaussian):
    f, d = np.empty(lam.shape[0]), np.empty(lam.shape[0])
    for s in range(lam.shape[0]):
        f[s], d[s] = _fl(lam[s], b2, gaussian)
    return f, d


@numba.njit(cache=True)
def _fv_array(rate, vmax, kind, vsh, fe):
    f, dr, dv = np.empty(rate.shape[0]), np.empty(rate.shape[0]), np.empty(rate.shape[0])
    for s in range(rate.shape[0]):
        f[s], dr[s], dv[s] = _fv(rate[s], vmax[s], kind, vsh, fe)
    return f, dr, dv


@numba.njit(cache=True)
def _fp_array(lam, passive, k, e0):
    f, d = np.empty(lam.shape[0]), np.empty(lam.shape[0])
    for s in range(lam.shape[0]):
        f[s], d[s] = _fp(lam[s], passive, k, e0)
    return f, d


def _array(x):
    return np.ascontiguousarray(np.atleast_1d(x), dtype=np.float64)


@dataclass(frozen=True, slots=True)
class HillLaw:
    fl_width: float = 0.5
    max_contraction_velocity: float = 10.0
    velocity_activation_ratio: float = 0.5
    fv_shape: float = 0.3
    eccentric_max: float = 1.3
    force_length: ForceLength = ForceLength.GAUSSIAN
    force_velocity: ForceVelocity = ForceVelocity.BOUNDED
    passive: bool = False
    passive_shape: float = 4.0
    passive_strain: float = 0.6

    def __post_init__(self):
        checks = {
            "fl_width": self.fl_width > 0,
            "max_contraction_velocity": self.max_contraction_velocity > 0,
            "velocity_activation_ratio": 0 <= self.velocity_activation_ratio < 1,
            "fv_shape": self.fv_shape > 0,
            "eccentric_max": self.eccentric_max > 1,
            "passive_shape": self.passive_shape > 0,
            "passive_strain": self.passive_strain > 0,
        }
        for name, ok in checks.items():
            if not ok:
                raise ValueError(f"{name} = {getattr(self, name)}: out of range")
        object.__setattr__(self, "force_length", ForceLength(self.force_length))
        object.__setattr__(self, "force_velocity", ForceVelocity(self.force_velocity))

    # ---------------------------------------------------------------- pieces
    def fl(self, lam):
        """(fl, dfl/dλ) for an array of stretches."""
        return _fl_array(_array(lam), self.fl_width ** 2,
                         self.force_length == ForceLength.GAUSSIAN)

    def vmax(self, a, fl):
        """(Vmax, dVmax/d(fl)) = Vvm (1 − Ver (1 − a fl))."""
        vvm, ver = self.max_contraction_velocity, self.velocity_activation_ratio
        return vvm * (1.0 - ver * (1.0 - a * fl)), vvm * ver * a

    def fv(self, rate, vmax):
        """(fv, ∂fv/∂λ̇, ∂fv/∂Vmax) for stretch rates ``rate`` (1/s)."""
        rate = _array(rate)
        vmax = np.ascontiguousarray(np.broadcast_to(_array(vmax), rate.shape))
        return _fv_array(rate, vmax, _FV_CODE[self.force_velocity], self.fv_shape,
                         self.eccentric_max)

    def fp(self, lam):
        """(fp, dfp/dλ): passive fiber force per F0 (0 unless ``passive``)."""
        return _fp_array(_array(lam), self.passive, self.passive_shape, self.passive_strain)

    # ---------------------------------------------------------------- the force
    def force(self, a, lam, rate, fmax):
        """Segment tension and its partial derivatives.

        ``a``: activation (scalar), ``lam``: stretches, ``rate``: stretch rates (1/s),
        ``fmax``: F0/Nbf per segment (N). Returns (T, ∂T/∂λ, ∂T/∂λ̇) in N, with
        T = fmax (a fl fv + fp), ∂T/∂λ = fmax (a (fl′ fv + fl ∂fv/∂Vmax · Vvm Ver a fl′) + fp′).
        """
        lam = _array(lam)
        rate = np.ascontiguousarray(np.broadcast_to(_array(rate), lam.shape))
        return _force(float(a), lam, rate, float(fmax), self.fl_width ** 2,
                      self.force_length == ForceLength.GAUSSIAN, self.max_contraction_velocity,
                      self.velocity_activation_ratio, _FV_CODE[self.force_velocity],
                      self.fv_shape, self.eccentric_max, self.passive, self.passive_shape,
                      self.passive_strain)
