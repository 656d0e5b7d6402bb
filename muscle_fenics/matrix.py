"""The tissue matrix on the coarse grid: the fraction-weighted energy of forms/mooney_rivlin.

    Π_matrix(u) = Σ_t [ ∫ φ_t Ψ_dev^t(F) dx₂  +  ∫ φ̄_t Ψ_vol^t(F) dx_v ],   F = I + ∇u,

summed over the tissues t (muscle belly, tendon), with φ_t the per-Gauss-point volume fraction
(Quadrature function) and dx₂ the 2×2×2 Gauss rule. The volumetric part is integrated

- ``reduced`` (default): with one point per hex (dx_v = dx₁, φ̄_t = cell mean of φ_t),
  selective reduced integration: the trilinear hex then carries a single volume constraint
  and does not lock for K ≫ μ;
- ``full``: at the 2×2×2 points (dx_v = dx₂, φ̄_t = φ_t), the plain penalty, which locks.

Ψ_dev is evaluated only at Gauss points that hold material (a UFL conditional on φ_t > 0): an
empty octant of a hex may invert under large deformation (J < 0 there), and J^{-2/3} would make
0 · NaN = NaN of the whole residual (measured: the bipennate muscle at 35 % activation).

Both agree exactly for homogeneous deformations. Residual and Jacobian come from
``ufl.derivative`` of Π.
"""

from __future__ import annotations

import dolfinx
import ufl

from muscle_fenics.forms.mooney_rivlin import deviatoric_energy, volumetric_energy
from muscle_fenics.grid import QUADRATURE_DEGREE, TISSUES, Grid
from muscle_fenics.materials import MatrixLaw
from muscle_fenics.scene import Volumetric


def measures(mesh):
    """(dx₂, dx₁): the 2×2×2 Gauss rule and the one-point rule on the hexes."""
    dx2 = ufl.Measure("dx", domain=mesh, metadata={"quadrature_degree": QUADRATURE_DEGREE})
    dx1 = ufl.Measure("dx", domain=mesh, metadata={"quadrature_degree": 1})
    return dx2, dx1


class Matrix:
    """The matrix contribution: a UFL potential energy Π(u)."""

    def __init__(self, grid: Grid, laws: dict[str, MatrixLaw], volumetric: Volumetric):
        self.grid = grid
        self.laws = laws
        self.volumetric = volumetric
        mesh = grid.mesh
        self.constants = {
            t: {
                k: dolfinx.fem.Constant(mesh, float(getattr(law, k)))
                for k in ("C10", "C01", "C20", "C02", "C11", "K")
            }
            for t, law in laws.items()
        }

    def energy(self, u) -> ufl.Form:
        """Π_matrix(u) as a UFL form (a functional of u)."""
        dx2, dx1 = measures(self.grid.mesh)
        F = ufl.Identity(3) + ufl.grad(u)
        total = 0
        for t in TISSUES:
            c = self.constants[t]
            psi_dev = deviatoric_energy(F, c["C10"], c["C01"], c["C20"], c["C02"], c["C11"])
            psi_vol = volumetric_energy(F, c["K"])
            phi = self.grid.phi[t]
            total += ufl.conditional(ufl.gt(phi, 0.0), phi * psi_dev, 0.0) * dx2
            if self.volumetric == Volumetric.REDUCED:
                total += self.grid.phi_cell[t] * psi_vol * dx1
            else:
                total += self.grid.phi[t] * psi_vol * dx2
        return total

    def mass_density(self, density: float):
        """ρ φ (kg/m³ of grid volume) at the Gauss points, for the inertia term."""
        return density * sum(self.grid.phi[t] for t in TISSUES)
