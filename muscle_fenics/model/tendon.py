"""The tendon as a series-elastic element, its stiffness derived from one number: the strain at F0.

Each tendon of the muscle (rest length L_s, cross-section A_t) holds the soft tendon matrix and,
in parallel, embedded linear springs of modulus E_s and total cross-section A_s. For small
strains ε the matrix (quasi-incompressible Mooney–Rivlin, Young's modulus E_m = 3 μ0 =
6 (C10 + C01)) and the springs carry

    F = k ε,    k = E_s A_s + E_m A_t    (N per unit strain).

Biomechanists characterise a tendon by its strain at the muscle's maximal isometric force:
2–6 % in humans (Maganaris & Paul 1999, J Physiol 521:307), ε0 = 0.049 in OpenSim's tendon
curves (Millard et al. 2013, J Biomech Eng 135:021005). Given ε0
(``tendon_springs.strain_at_max_force``) and the fibers' summed F0, the springs get the
cross-section that makes k ε0 = F0:

    A_s = (F0 / ε0 − E_m A_t) / E_s,

so the tendon follows from the scene's own muscle instead of constants that hold for one muscle
only (human tendon: E_s ≈ 1.2 GPa, Maganaris & Paul 1999). A matrix that alone is stiffer than
F0 / ε0 leaves no room for springs: an error. Both tendons get the same k (their strains are
equal in series); the 1D wire (:mod:`muscle_fenics.apps.wire`) uses the same k over the total tendon
length L_s,o + L_s,i.
"""

from __future__ import annotations

from dataclasses import dataclass


def matrix_youngs_modulus(shear_modulus: float) -> float:
    """Small-strain Young's modulus E = 3 μ0 of the quasi-incompressible matrix (Pa)."""
    return 3.0 * shear_modulus


def spring_cross_section(F0: float, strain_at_F0: float, spring_modulus: float,
                         matrix_modulus: float, tendon_area: float) -> float:
    """A_s (m², all springs of one tendon) with (E_s A_s + E_m A_t) ε0 = F0.

    Raises ValueError (the reason) when the matrix alone is as stiff as that."""
    if F0 <= 0:
        raise ValueError("the tendon derives from the fibers' F0: the muscle has no fibers")
    k = F0 / strain_at_F0
    k_matrix = matrix_modulus * tendon_area
    if k_matrix >= k:
        raise ValueError(
            f"the tendon matrix alone (E_m A_t = {k_matrix:.4g} N) is stiffer than "
            f"F0 / ε0 = {F0:.4g} / {strain_at_F0:g} = {k:.4g} N: a larger strain at F0, or a "
            "softer materials.tendon")
    return (k - k_matrix) / spring_modulus


@dataclass(frozen=True, slots=True)
class Tendon:
    """Both tendons of a muscle as series-elastic elements: rest lengths ``rest_lengths``
    (origin, insertion; m), each with the springs' E_s A_s and the matrix's E_m A_t (N per
    unit strain)."""

    rest_lengths: tuple[float, float]
    spring_stiffness: float
    matrix_stiffness: float

    def __post_init__(self):
        if any(L < 0 for L in self.rest_lengths):
            raise ValueError(f"rest_lengths = {self.rest_lengths}: must be >= 0")
        if self.spring_stiffness < 0 or self.matrix_stiffness < 0 or self.stiffness <= 0:
            raise ValueError(f"spring_stiffness = {self.spring_stiffness}, matrix_stiffness "
                             f"= {self.matrix_stiffness}: must be >= 0, their sum > 0")

    @property
    def stiffness(self) -> float:
        """k = E_s A_s + E_m A_t (N per unit strain)."""
        return self.spring_stiffness + self.matrix_stiffness

    @property
    def slack_length(self) -> float:
        """Total tendon rest length L_s,o + L_s,i (m)."""
        return float(sum(self.rest_lengths))
