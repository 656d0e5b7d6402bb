"""The tendon springs' law: the tension of one spring of axial stiffness E A at stretch λ.

- ``tension_only`` (the default): collagen carries no compression, its fibrils crimp and
  buckle, so

      T = E A max(λ − 1, 0),    W = ½ E A L0 max(λ − 1, 0)²,

  as the aponeurosis' collagen in muscle_fenics/laws/membrane.py (I4 > 1), FEBio's fiber
  materials, the Holzapfel–Gasser–Ogden switch and OpenSim's tendon force–length curve (zero
  below the slack length). W is C¹ in λ; the tangent ∂T/∂λ jumps from E A to 0 at λ = 1
  (Newton is semismooth there) and is E A at λ = 1 itself: at rest, where every spring sits
  on the switch, the first Newton iteration then sees the tendon it is about to load (with
  the slack side's 0 it stretched the tendons unresisted and the line search cut the steps
  back: 12 instead of 6 iterations for the first step of the pennate scene).
- ``linear``: T = E A (λ − 1) in tension and in compression (the paper's springs). A
  compressed spring's geometric stiffness T / l is negative across it: with E A ≫ the tendon
  matrix's shear stiffness the tendon then loses ellipticity past 1 − λ ≈ μ / (n_A E A), 2–3 %
  for the shipped tendons (forms/tendon_springs.py), and the pennate muscle's tendons bend
  under the eccentric pull of the aponeurosis (116 of the 192 spring segments of the shipped
  pennate scene in compression at a = 0.5, measured).

The continuum form of the same law (the reference's springs) is forms/tendon_springs.py.
"""

from __future__ import annotations

import enum

import numpy as np


class SpringLaw(str, enum.Enum):
    """``tension_only`` (collagen: slack in compression; the default) or ``linear`` (the
    paper's: T = E A (λ − 1) in compression too)."""

    TENSION_ONLY = "tension_only"
    LINEAR = "linear"


def _strain(lam, law: SpringLaw) -> np.ndarray:
    """The strain the springs carry: λ − 1, or max(λ − 1, 0) in tension only."""
    e = np.asarray(lam, dtype=np.float64) - 1.0
    return e if law == SpringLaw.LINEAR else np.maximum(e, 0.0)


def spring_tension(lam: np.ndarray, EA: float, law: SpringLaw) -> tuple[np.ndarray, np.ndarray]:
    """(T, ∂T/∂λ) of springs of axial stiffness ``EA`` at stretches ``lam``."""
    e = _strain(lam, law)
    if law == SpringLaw.LINEAR:
        return EA * e, np.full_like(e, EA)
    return EA * e, np.where(np.asarray(lam) >= 1.0, EA, 0.0)  # λ = 1: the loaded side


def segments_energy(lam: np.ndarray, rest_length: np.ndarray, EA: float,
                    law: SpringLaw) -> float:
    """Σ ½ E A L0 (λ − 1)² over spring segments of rest lengths L0 (only λ > 1 for
    ``tension_only``)."""
    e = _strain(lam, law)
    return float(np.sum(0.5 * EA * np.asarray(rest_length) * e * e))
