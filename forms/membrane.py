"""St Venant–Kirchhoff membrane energy (plane stress) as a UFL surface density.

On a surface of reference unit normal N, with the tangential projector P = I − N ⊗ N and the
surface deformation gradient F_s = F P, the in-plane Green–Lagrange strain and the stored energy
per unit reference area are

    E_s = (F_sᵀ F_s − P) / 2,    w = h [ μ E_s:E_s + λ/2 (tr E_s)² ],
    μ = Y / (2 (1 + ν)),  λ = Y ν / (1 − ν²),

the continuum statement of muscle_fenics/membrane.py (which evaluates it per flat triangle):
∫_Γ w ds over grid faces and the same faces as embedded triangles store the same energy for an
affine deformation, and converge to each other under refinement otherwise (tested).
"""

from __future__ import annotations

import ufl


def membrane_energy_density(F, N, youngs_modulus, poisson_ratio, thickness):
    """w(F) per unit reference area of a surface with reference normal N."""
    P = ufl.Identity(3) - ufl.outer(N, N)
    Fs = F * P
    E = 0.5 * (Fs.T * Fs - P)
    mu = youngs_modulus / (2.0 * (1.0 + poisson_ratio))
    lam = youngs_modulus * poisson_ratio / (1.0 - poisson_ratio ** 2)
    return thickness * (mu * ufl.inner(E, E) + 0.5 * lam * ufl.tr(E) ** 2)
