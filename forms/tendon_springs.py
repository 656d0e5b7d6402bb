"""The tendon springs as a continuum, for the reference.

The embedded model carries each tendon's collagen as discrete springs T = E A (λ − 1) along x
(muscle_fenics/embedded/fibers.py, the law muscle_fenics/laws/springs.py). On a mesh much
finer than the springs' spacing those lines are 1D inclusions in a 3D continuum: a line has no
capacity in H¹(ℝ³), the matrix around a spring deforms like log(1/h), and the springs' share
of the tendon's stiffness fades with every refinement, so that a reference built on them
converges to no limit. As a continuum (n_A springs per unit reference area, each of axial
stiffness E A, along the unit direction a0) the same springs store

    Ψ_s = ½ n_A E A (λ − 1)²,    λ = |F a0|,

(for ``tension_only`` springs only where λ > 1: collagen slack in compression) per unit
reference volume: the stress n_A E A (λ − 1) f̂ ⊗ a0 (f̂ = F a0 / λ), so that a
cross-section of the tendon carries Σ E A (λ − 1), the discrete springs' force, and the
tendon's stiffness is the one the springs were sized for (muscle_fenics/model/tendon.py)
at every cell size. The residual and Jacobian are ``ufl.derivative`` of ∫ Ψ_s.

With the ``linear`` law Ψ_s resists compression too. Under a compressive T its geometric
stiffness T / λ is negative for transverse waves along a0, so with the tendon matrix's shear
modulus μ the sum loses ellipticity past 1 − λ ≈ μ / (n_A E A), 2–3 % for the shipped tendons
(measured: a mixed and a displacement Newton then end 1.3 % apart on a suddenly activated
bipennate reference); the ``tension_only`` law does not.
"""

from __future__ import annotations

import ufl

from muscle_fenics.forms.active_fiber import fiber_stretch
from muscle_fenics.laws.springs import SpringLaw


def spring_energy(F, a0, stiffness, law: SpringLaw):
    """Ψ_s = ½ k (λ − 1)², λ = |F a0| (the fibers' stretch), k = n_A E A (N per unit area:
    the springs' stiffness density); for ``tension_only`` 0 where λ < 1 (its tangent at λ = 1
    the tension side's k, as laws/springs.py)."""
    e = fiber_stretch(F, a0) - 1.0
    if law == SpringLaw.LINEAR:
        return 0.5 * stiffness * e ** 2
    return ufl.conditional(ufl.ge(e, 0.0), 0.5 * stiffness * e ** 2, 0.0)
