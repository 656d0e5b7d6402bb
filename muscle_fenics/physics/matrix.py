"""The tissue matrix: the fraction-weighted energy of forms/mooney_rivlin on a discretisation.

    Π_matrix(u) = Σ_t [ ∫ φ_t Ψ_dev^t(F) dx_d  +  ∫ φ̄_t Ψ_vol^t(F) dx_v ],   F = I + ∇u,

summed over the tissues t (muscle belly, tendon), with φ_t the volume fraction of tissue t at
the points of the deviatoric rule dx_d and φ̄_t at those of the volumetric rule dx_v. The
discretisation (muscle_fenics/discretise/discretisation.py) chooses both rules and hands them over
as a
:class:`MaterialQuadrature`:

- trilinear hexes: Ψ_dev at the 2×2×2 Gauss points (or 3³, 4³), Ψ_vol at one point per hex
  with the cell-mean fractions (selective reduced integration: one volume constraint per hex,
  no locking for K ≫ μ), or at the deviatoric points (``full``, the plain penalty, which locks);
- triquadratic hexes: Ψ_dev at 3×3×3 points, Ψ_vol at 2×2×2 (eight constraints per 81-dof
  hex);
- P2 tetrahedra (the reference): Ψ_dev at 4 points, Ψ_vol at one (the P2/P0 pair);
- energy sampling (trilinear hexes, ``grid.energy_sampling`` = s < 1; Krysl's mean-strain
  hexahedron with energy-sampling stabilisation, IJNME 2015/2016, the stabilising material
  the tissue's own law scaled by s):

      ∫ φ Ψ_dev dx  ≈  (1 − s) Σ_hex φ̄ |hex| Ψ_dev(F_c)  +  s Σ_hex Σ_g φ_g w_g |hex| Ψ_dev(F_g),

  F_c the deformation gradient at the hex centre (the hex's mean on the lattice's cubes),
  φ̄ the hex's mean fractions: the one-point (mean-strain) energy, which has no parasitic
  shear in bending, plus s times the difference between the full Gauss rule and the one
  point, which gives the 12 hourglass modes their stiffness (s = 1: the Gauss rule alone).

Ψ_dev is evaluated only at points that hold material (a UFL conditional on φ > 0): an empty
part of a hex may invert under large deformation (J < 0 there), and J^{-2/3} would make
0 · NaN = NaN of the whole residual (measured: the bipennate muscle at 35 % activation).
The residual uses the closed-form stress of forms/mooney_rivlin.py (equal to
``ufl.derivative`` of Π, tested); its Jacobian comes from ``ufl.derivative``.
"""

from __future__ import annotations

from dataclasses import dataclass

import dolfinx
import ufl

from muscle_fenics.forms.mooney_rivlin import (
    deviatoric_energy,
    deviatoric_stress,
    linearised_pressure,
    volumetric_energy,
    volumetric_work,
)
from muscle_fenics.laws.materials import MatrixLaw

TISSUES = ("muscle", "tendon")
LAW_KEYS = ("C10", "C01", "C20", "C02", "C11", "K")


@dataclass(frozen=True)
class MaterialQuadrature:
    """Where the matrix energy is integrated and how much of each tissue sits there.

    ``phi[t]`` (``phi_volumetric[t]``): tissue t's volume fraction at the points of the
    deviatoric (volumetric) rule of quadrature degree ``degree`` (``volumetric_degree``), as
    Quadrature or DG0 functions on ``mesh``. ``energy_sampling`` = s < 1 (with the one-point
    volumetric rule): Ψ_dev is sampled at the mean strain and stabilised, see :class:`Matrix`.
    """

    mesh: object
    degree: int
    phi: dict
    volumetric_degree: int
    phi_volumetric: dict
    energy_sampling: float = 1.0
    """s of the energy-sampling stabilisation of Ψ_dev (1: the deviatoric rule alone)."""
    phi_mass: dict | None = None
    """Tissue fractions the lumped mass takes instead of ``phi`` (None: ``phi``): each hex's
    mean fraction (DG0) on triquadratic lattice hexes. Their 3×3×3 points include the
    mid-planes, where every shape function but one vanishes along that axis, and a cut hex may
    hold material only at such points (a sliver the coarser sub-boxes of other rules do not
    even see), so that its own nodes got neither mass nor stiffness (measured: 36 massless
    dofs and a singular Jacobian on a 27-hex bipennate lattice). The HRZ diagonal of a
    constant density per hex is positive at every node of every hex that holds material."""

    def measures(self):
        """(dx_d, dx_v)."""
        return (ufl.Measure("dx", domain=self.mesh, metadata={"quadrature_degree": self.degree}),
                ufl.Measure("dx", domain=self.mesh,
                            metadata={"quadrature_degree": self.volumetric_degree}))

    def density(self):
        """Σ_t φ_t at the deviatoric points (material per unit mesh volume)."""
        return sum(self.phi[t] for t in TISSUES)

    def mass_fraction(self):
        """Σ_t φ_t where the lumped mass takes it (``phi_mass``, else the deviatoric points):
        its density per unit mesh volume over ρ."""
        phi = self.phi if self.phi_mass is None else self.phi_mass
        return sum(phi[t] for t in TISSUES)


class Matrix:
    """The matrix contribution: a UFL potential energy Π(u)."""

    def __init__(self, quadrature: MaterialQuadrature, laws: dict[str, MatrixLaw]):
        self.quadrature = quadrature
        self.laws = laws
        mesh = quadrature.mesh
        self.constants = {
            t: {k: dolfinx.fem.Constant(mesh, float(getattr(law, k))) for k in LAW_KEYS}
            for t, law in laws.items()
        }

    def _weighted(self, key, fractions, tissues=TISSUES):
        """Σ_t φ_t c_t: Ψ_dev and Ψ_vol are linear in the material constants, so the tissues
        share one energy with fraction-weighted constants (one kernel, not one per tissue)."""
        return sum(fractions[t] * self.constants[t][key] for t in tissues)

    def _occupied(self, phi=None):
        phi = self.quadrature.phi if phi is None else phi
        return ufl.gt(sum(phi[t] for t in TISSUES), 0.0)

    def _volumetric(self, F, tissues=TISSUES):
        return volumetric_energy(F, self._weighted("K", self.quadrature.phi_volumetric, tissues))

    def _sampled(self, integrand):
        """∫ integrand(φ, occupied) over the deviatoric rule, or, with energy sampling s < 1,
        s ∫_d integrand(φ) + (1 − s) ∫_v integrand(φ̄): the mean-strain value (the one-point
        rule, F at the hex centre = the hex's mean F on the lattice's cubes) stabilised by
        s × (full rule − one point)."""
        q = self.quadrature
        dx_d, dx_v = q.measures()
        full = integrand(q.phi) * dx_d
        s = q.energy_sampling
        if s >= 1.0:
            return full
        return s * full + (1.0 - s) * integrand(q.phi_volumetric) * dx_v

    def energy_parts(self, u, tissues=TISSUES) -> dict[str, ufl.Form]:
        """The deviatoric and the volumetric part of Π_matrix(u) (of ``tissues`` only), as UFL
        forms."""
        _, dx_v = self.quadrature.measures()
        F = ufl.Identity(3) + ufl.grad(u)

        def psi_dev(phi):
            c = [self._weighted(k, phi, tissues) for k in LAW_KEYS[:5]]
            return ufl.conditional(self._occupied(phi), deviatoric_energy(F, *c), 0.0)

        return {"deviatoric": self._sampled(psi_dev),
                "volumetric": self._volumetric(F, tissues) * dx_v}

    def energy(self, u) -> ufl.Form:
        """Π_matrix(u) as a UFL form (a functional of u)."""
        parts = self.energy_parts(u)
        return parts["deviatoric"] + parts["volumetric"]

    def internal_force(self, u, v, linearisation=None) -> ufl.Form:
        """∂Π_matrix/∂u in direction v: the deviatoric part from its closed-form stress
        (forms/mooney_rivlin.deviatoric_stress; equal to ``ufl.derivative`` of
        :meth:`energy`, tested), the volumetric part by ``ufl.derivative``; or, with a
        ``linearisation`` (u_l, u_p), the volumetric part of the mixed form's residual
        linearised at u_l with the pressure carried from u_p (forms/mooney_rivlin.py): equal
        to the above at u = u_l, its derivative there the condensed mixed tangent."""
        _, dx_v = self.quadrature.measures()
        F = ufl.Identity(3) + ufl.grad(u)

        def work(phi):
            P = deviatoric_stress(F, *[self._weighted(k, phi) for k in LAW_KEYS[:5]])
            return ufl.conditional(self._occupied(phi), ufl.inner(P, ufl.grad(v)), 0.0)

        if linearisation is None:
            return self._sampled(work) + ufl.derivative(self._volumetric(F) * dx_v, u, v)
        u_l, u_p = linearisation
        K = self._weighted("K", self.quadrature.phi_volumetric)
        F_l = ufl.Identity(3) + ufl.grad(u_l)
        p_c = linearised_pressure(F_l, ufl.Identity(3) + ufl.grad(u_p), K)
        p_l = K * (ufl.det(F_l) - 1.0)
        carried = (p_c - p_l) * (volumetric_work(F, 1.0, v) - volumetric_work(F_l, 1.0, v))
        return self._sampled(work) \
            + (volumetric_work(F, linearised_pressure(F, F_l, K), v) + carried) * dx_v

    def mass_density(self, density: float):
        """ρ φ (kg/m³ of mesh volume) at the deviatoric points (or per hex,
        ``quadrature.phi_mass``), for the inertia term."""
        return density * self.quadrature.mass_fraction()
