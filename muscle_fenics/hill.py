"""Hill-type contractile element (paper eq. 4; the law of SOFA's Flexible plugin).

Pure numpy on arrays, with exact derivatives; no PETSc, no DOLFINx. For a segment of current
length L, optimal length Lc0, stretch λ = L / Lc0 and stretch rate λ̇ = L̇ / Lc0 (1/s):

    F = a · fl(λ) · fv(λ̇, a·fl) · F0 / Nbf  (+ fp(λ) · F0 / Nbf if passive fibers are on)

- force–length (``ForceLength.GAUSSIAN``): fl = exp(−(λ − 1)² / b²), b = 0.5;
- maximum shortening velocity Vmax = Vvm (1 − Ver (1 − a fl)), Vvm = 10 Lc0/s, Ver = 0.5
  (the paper's "Vmax = 5 (1 + a fl)");
- force–velocity, concentric branch (λ̇ ≤ 0), all forms:
      fv = Vsh (Vmax + λ̇) / (Vsh Vmax − λ̇),  Vsh = 0.3,  clipped at 0 for λ̇ < −Vmax;
  eccentric branch (λ̇ > 0):
  ``ForceVelocity.PAPER``: the same hyperbola, which has a pole at λ̇ = Vsh Vmax;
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
        """(fl, dfl/dλ)."""
        lam = np.asarray(lam, dtype=np.float64)
        if self.force_length == ForceLength.NONE:
            return np.ones_like(lam), np.zeros_like(lam)
        b2 = self.fl_width ** 2
        f = np.exp(-((lam - 1.0) ** 2) / b2)
        return f, f * (-2.0 * (lam - 1.0) / b2)

    def vmax(self, a, fl):
        """(Vmax, dVmax/d(fl)) = Vvm (1 − Ver (1 − a fl))."""
        vvm, ver = self.max_contraction_velocity, self.velocity_activation_ratio
        return vvm * (1.0 - ver * (1.0 - a * fl)), vvm * ver * a

    def fv(self, rate, vmax):
        """(fv, ∂fv/∂λ̇, ∂fv/∂Vmax) for stretch rates ``rate`` (1/s)."""
        rate = np.asarray(rate, dtype=np.float64)
        vmax = np.broadcast_to(np.asarray(vmax, dtype=np.float64), rate.shape)
        if self.force_velocity == ForceVelocity.NONE:
            z = np.zeros_like(rate)
            return np.ones_like(rate), z, z
        vsh = self.fv_shape
        f = np.empty_like(rate)
        d_rate = np.empty_like(rate)
        d_vmax = np.empty_like(rate)
        conc = rate <= 0.0
        if self.force_velocity == ForceVelocity.PAPER:
            conc = np.ones_like(conc)
        # hyperbola Vsh (V + r) / (Vsh V − r)
        r, v = rate[conc], vmax[conc]
        den = vsh * v - r
        f[conc] = vsh * (v + r) / den
        d_rate[conc] = vsh * (den + (v + r)) / den ** 2
        d_vmax[conc] = vsh * (den - (v + r) * vsh) / den ** 2
        stalled = conc & (rate < -vmax)
        f[stalled], d_rate[stalled], d_vmax[stalled] = 0.0, 0.0, 0.0
        ecc = ~conc
        if np.any(ecc):
            fe = self.eccentric_max
            c = (fe - 1.0) * vsh / (1.0 + vsh)
            r, v = rate[ecc], vmax[ecc]
            den = r + c * v
            f[ecc] = (fe * r + c * v) / den
            d_rate[ecc] = (fe * den - (fe * r + c * v)) / den ** 2
            d_vmax[ecc] = (c * den - (fe * r + c * v) * c) / den ** 2
        return f, d_rate, d_vmax

    def fp(self, lam):
        """(fp, dfp/dλ): passive fiber force per F0 (0 unless ``passive``)."""
        lam = np.asarray(lam, dtype=np.float64)
        if not self.passive:
            return np.zeros_like(lam), np.zeros_like(lam)
        k, e0 = self.passive_shape, self.passive_strain
        s = np.maximum(lam - 1.0, 0.0)
        scale = 1.0 / (np.exp(k) - 1.0)
        e = np.exp(k * s / e0)
        return (e - 1.0) * scale, np.where(lam > 1.0, e * k / e0 * scale, 0.0)

    # ---------------------------------------------------------------- the force
    def force(self, a, lam, rate, fmax):
        """Segment tension and its partial derivatives.

        ``a``: activation (scalar or array), ``lam``: stretch, ``rate``: stretch rate (1/s),
        ``fmax``: F0/Nbf per segment (N). Returns (T, ∂T/∂λ, ∂T/∂λ̇) in N.
        """
        fl, dfl = self.fl(lam)
        vmax, dv_dfl = self.vmax(a, fl)
        fv, dfv_rate, dfv_vmax = self.fv(rate, vmax)
        fp, dfp = self.fp(lam)
        T = fmax * (a * fl * fv + fp)
        dT_lam = fmax * (a * (dfl * fv + fl * dfv_vmax * dv_dfl * dfl) + dfp)
        dT_rate = fmax * a * fl * dfv_rate
        return T, dT_lam, dT_rate
