"""Second-order polynomial (Mooney–Rivlin type) matrix energy, paper eq. 6.

    C = FᵀF,  J = det F,  I1 = tr C,  I2 = ½ (I1² − tr C²),
    Ī1 = J^{-2/3} I1,  Ī2 = J^{-4/3} I2,
    Ψ_dev = C10 (Ī1−3) + C01 (Ī2−3) + C20 (Ī1−3)² + C02 (Ī2−3)² + C11 (Ī1−3)(Ī2−3),
    Ψ_vol = K/2 (J − 1)².

The split lets the discretisation integrate Ψ_vol differently from Ψ_dev (selective reduced
integration against volumetric locking, see muscle_fenics/physics/matrix.py).

Newton in the mixed form. Ψ_vol is the penalty of the perturbed-Lagrangian pair
Ψ_vol = max_p [p (J − 1) − p²/(2K)] with the pressure p an unknown per volumetric point;
eliminated point by point it gives back K (J − 1), so the mixed and the displacement
problems have the same solutions. Their Newton iterates differ: from a linearisation point
F_l the mixed update of p is linear in the step,

    p(F) = K (J_l − 1 + J_l F_l⁻ᵀ : (F − F_l))          (``linearised_pressure``),

where the displacement form evaluates K (J(F) − 1), whose second-order term, times K ≈ 10⁴ μ,
is what a full Newton step trips over. The residual density at F, linearised at F_l with the
pressure carried from the previous iterate F_p, p_c = p(F_l; F_p), p_l = K (J_l − 1), is

    r = P_dev : ∇v + [p(F) J F⁻ᵀ + (p_c − p_l) (J F⁻ᵀ − J_l F_l⁻ᵀ)] : ∇v:

at F = F_l it is the residual of Π, and its derivative there is the condensed mixed tangent
K (J_l F_l⁻ᵀ : ∇δu)(J_l F_l⁻ᵀ : ∇v) + p_c ∂(J F⁻ᵀ)[δu] : ∇v (muscle_fenics/physics/matrix.py
assembles it; muscle_fenics/solve/newton.py moves F_l and F_p).

The energy is the definition. For speed the deviatoric part also has its stress in closed form,
S = 2 ∂Ψ_dev/∂C with ψ1 = ∂Ψ/∂Ī1 = C10 + 2 C20 (Ī1−3) + C11 (Ī2−3),
ψ2 = ∂Ψ/∂Ī2 = C01 + 2 C02 (Ī2−3) + C11 (Ī1−3):

    S = 2 ψ1 J^{-2/3} (I − I1/3 C⁻¹) + 2 ψ2 J^{-4/3} (I1 I − C − 2/3 I2 C⁻¹),   P = F S.

``ufl.derivative`` of ∫ P : ∇v gives the Jacobian from a 3× smaller generated kernel than the
second derivative of Ψ (measured: 19 vs 53 µs per hex, 2×2×2 points); the test suite checks
that ∫ P : ∇v equals ``ufl.derivative`` of ∫ Ψ_dev to round-off.
"""

from __future__ import annotations

import ufl


def invariants(F):
    """(J, Ī1, Ī2) of the deformation gradient F."""
    C = F.T * F
    J = ufl.det(F)
    I1 = ufl.tr(C)
    I2 = 0.5 * (I1 * I1 - ufl.tr(C * C))
    return J, J ** (-2.0 / 3.0) * I1, J ** (-4.0 / 3.0) * I2


def deviatoric_energy(F, C10, C01, C20, C02, C11):
    """Ψ_dev(F) per unit reference volume; the constants may be floats or UFL constants."""
    _, I1b, I2b = invariants(F)
    a, b = I1b - 3.0, I2b - 3.0
    return C10 * a + C01 * b + C20 * a * a + C02 * b * b + C11 * a * b


def volumetric_energy(F, K):
    """Ψ_vol(F) = K/2 (J − 1)² per unit reference volume."""
    J = ufl.det(F)
    return 0.5 * K * (J - 1.0) ** 2


def volumetric_work(F, p, v):
    """p J F⁻ᵀ : ∇v, the virtual work of a pressure p (Ψ_vol's: p = K (J − 1))."""
    return p * ufl.det(F) * ufl.inner(ufl.inv(F).T, ufl.grad(v))


def linearised_pressure(F, F_lin, K):
    """K (J_l − 1 + J_l F_l⁻ᵀ : (F − F_l)): the mixed form's pressure after its Newton update
    from the linearisation point F_l (module docstring); K (J − 1) at F = F_l."""
    J_l = ufl.det(F_lin)
    return K * (J_l - 1.0 + J_l * ufl.inner(ufl.inv(F_lin).T, F - F_lin))


def deviatoric_stress(F, C10, C01, C20, C02, C11):
    """First Piola–Kirchhoff stress P = F S of Ψ_dev (closed form, see the module docstring)."""
    C = F.T * F
    J = ufl.det(F)
    I1 = ufl.tr(C)
    I2 = 0.5 * (I1 * I1 - ufl.tr(C * C))
    Cinv = ufl.inv(C)
    Id = ufl.Identity(3)
    a = J ** (-2.0 / 3.0) * I1 - 3.0
    b = J ** (-4.0 / 3.0) * I2 - 3.0
    psi1 = C10 + 2.0 * C20 * a + C11 * b
    psi2 = C01 + 2.0 * C02 * b + C11 * a
    S = 2.0 * psi1 * J ** (-2.0 / 3.0) * (Id - I1 / 3.0 * Cinv) \
        + 2.0 * psi2 * J ** (-4.0 / 3.0) * (I1 * Id - C - 2.0 / 3.0 * I2 * Cinv)
    return F * S
