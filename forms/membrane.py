"""The aponeurosis membrane's energy as a UFL surface density (plane stress).

On a surface of reference unit normal N, with the tangential projector P = I − N ⊗ N and the
surface deformation gradient F_s = F P, the in-plane right Cauchy–Green tensor, Green strain
and area stretch are

    C = F_sᵀ F_s,   E = (C − P) / 2,   J = √det(C + N ⊗ N),

and the stored energy per unit reference area, with μ = E_T / (2 (1 + ν)),
λ = E_T ν / (1 − ν²), is h times

    St Venant–Kirchhoff:   μ E:E + λ/2 (tr E)²,
    neo-Hookean:           μ/2 (tr C − 2 − 2 ln J) + λ/2 (ln J)²,

plus, when the longitudinal modulus E_L exceeds E_T, κ/4 (I4 − 1)² for I4 > 1 with
κ = (E_L − E_T)/2, I4 = a·C a and a the unit projection of ``axis`` onto the surface: the
continuum statement of muscle_fenics/laws/membrane.py (which evaluates the same laws per flat
triangle): ∫_Γ w ds over mesh faces and the same faces as embedded triangles store the same
energy for an affine deformation, and converge to each other under refinement otherwise
(tested).
"""

from __future__ import annotations

import ufl

from muscle_fenics.laws.membrane import MembraneForm


def membrane_energy_density(F, N, youngs_modulus, poisson_ratio, thickness,
                            form=MembraneForm.NEO_HOOKEAN, transverse_modulus=None,
                            axis=(1.0, 0.0, 0.0)):
    """w(F) per unit reference area of a surface with reference normal N."""
    E_T = youngs_modulus if transverse_modulus is None else transverse_modulus
    P = ufl.Identity(3) - ufl.outer(N, N)
    Fs = F * P
    C = Fs.T * Fs
    mu = E_T / (2.0 * (1.0 + poisson_ratio))
    lam = E_T * poisson_ratio / (1.0 - poisson_ratio ** 2)
    if form == MembraneForm.SVK:
        E = 0.5 * (C - P)
        w = mu * ufl.inner(E, E) + 0.5 * lam * ufl.tr(E) ** 2
    else:
        lnJ = 0.5 * ufl.ln(ufl.det(C + ufl.outer(N, N)))
        w = 0.5 * mu * (ufl.tr(C) - 2.0 - 2.0 * lnJ) + 0.5 * lam * lnJ ** 2
    kappa = 0.5 * (youngs_modulus - E_T)
    if kappa > 0:
        e = P * ufl.as_vector(axis)
        a = e / ufl.sqrt(ufl.dot(e, e))
        I4 = ufl.dot(a, C * a)
        w = w + ufl.conditional(ufl.gt(I4, 1.0), 0.25 * kappa * (I4 - 1.0) ** 2, 0.0)
    return thickness * w
