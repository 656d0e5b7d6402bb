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

from muscle_fenics.forms.mooney_rivlin import (
    deviatoric_energy,
    deviatoric_stress,
    volumetric_energy,
)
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

    def _weighted(self, key, fractions):
        """Σ_t φ_t c_t: Ψ_dev and Ψ_vol are linear in the material constants, so the tissues
        share one energy with fraction-weighted constants (one kernel, not one per tissue)."""
        return sum(fractions[t] * self.constants[t][key] for t in TISSUES)

    def _deviatoric_constants(self):
        return [self._weighted(k, self.grid.phi) for k in ("C10", "C01", "C20", "C02", "C11")]

    def _volumetric(self, F):
        """(Ψ_vol, its measure): one point per hex with cell-mean fractions, or 2×2×2."""
        dx2, dx1 = measures(self.grid.mesh)
        if self.volumetric == Volumetric.REDUCED:
            return volumetric_energy(F, self._weighted("K", self.grid.phi_cell)), dx1
        return volumetric_energy(F, self._weighted("K", self.grid.phi)), dx2

    def _occupied(self):
        return ufl.gt(sum(self.grid.phi[t] for t in TISSUES), 0.0)

    def energy(self, u) -> ufl.Form:
        """Π_matrix(u) as a UFL form (a functional of u)."""
        dx2, _ = measures(self.grid.mesh)
        F = ufl.Identity(3) + ufl.grad(u)
        psi_dev = deviatoric_energy(F, *self._deviatoric_constants())
        psi_vol, dx_v = self._volumetric(F)
        return ufl.conditional(self._occupied(), psi_dev, 0.0) * dx2 + psi_vol * dx_v

    def internal_force(self, u, v) -> ufl.Form:
        """∂Π_matrix/∂u in direction v: the deviatoric part from its closed-form stress
        (forms/mooney_rivlin.deviatoric_stress; equal to ``ufl.derivative`` of
        :meth:`energy`, tested), the volumetric part by ``ufl.derivative``."""
        dx2, _ = measures(self.grid.mesh)
        F = ufl.Identity(3) + ufl.grad(u)
        P = deviatoric_stress(F, *self._deviatoric_constants())
        psi_vol, dx_v = self._volumetric(F)
        dev = ufl.conditional(self._occupied(), ufl.inner(P, ufl.grad(v)), 0.0) * dx2
        return dev + ufl.derivative(psi_vol * dx_v, u, v)

    def mass_density(self, density: float):
        """ρ φ (kg/m³ of grid volume) at the Gauss points, for the inertia term."""
        return density * sum(self.grid.phi[t] for t in TISSUES)
