"""Aponeurosis membrane: triangles embedded in the grid (paper Sec. 2.4), geometrically exact.

Each triangle has reference vertices X_0, X_1, X_2, area A0 and an orthonormal frame (t1, t2)
of its plane; with Dm = [t_α · (X_b − X_0)] (2×2, b = 1, 2) and the constant shape gradients
G = [[−1, −1], [1, 0], [0, 1]] Dm⁻¹ (3×2, row a for vertex a), the in-plane deformation
gradient of the current vertices x_a is

    F = Σ_a x_a ⊗ G_a  (3×2),   C = FᵀF  (2×2),   E = (C − I) / 2,   J = √det C,

and the sheet stores W = A0 h w(C) (forms/membrane.py states the same densities in UFL for a
surface integral) with, in plane stress, μ = E_T / (2 (1 + ν)), λ = E_T ν / (1 − ν²) (the
small-strain plane-stress constants of both laws, :class:`MembraneForm`):

- St Venant–Kirchhoff (the paper's Hookean sheet): w = μ E:E + λ/2 (tr E)²,
  S = 2 ∂w/∂C = λ tr(E) I + 2μ E; it loses stability in compression (uniaxial stress falls
  past λ = 1/√3, negative stiffness);
- compressible neo-Hookean: w = μ/2 (tr C − 2 − 2 ln J) + λ/2 (ln J)²,
  S = μ (I − C⁻¹) + λ ln J C⁻¹, whose stress grows without bound as the sheet is compressed
  (no loss of stability; an embedded sheet is held against wrinkling by the matrix);

plus, for an anisotropic sheet (E_L > E_T), collagen along the line of action: a unit
direction a (the x axis projected onto the triangle, in its frame), I4 = a·C a, and
w_f = κ/4 (I4 − 1)² in tension only (I4 > 1; C¹ at I4 = 1), κ = (E_L − E_T)/2, so that the
small-strain modulus along a is E_L and across it E_T; S_f = κ (I4 − 1) a⊗a. Vertex forces and
their exact tangent, with F_j the j-th row of F and dC_bj = G_b ⊗ F_j + F_j ⊗ G_b:

    r_a = ∂W/∂x_a = A0 h F S G_a,
    K_ab,ij = A0 h [ (G_a · S G_b) δ_ij + F_i · dS_bj G_a ],
    dS = λ/2 tr(dC) I + μ dC                                   (SVK),
    dS = (μ − λ ln J) C⁻¹ dC C⁻¹ + λ/2 (C⁻¹:dC) C⁻¹          (neo-Hookean),
    dS_f = κ (a·dC a) a⊗a                                    (I4 > 1).

C is invariant under rigid motions, so rotations of any size give zero force. The membrane is
elastic and rate-independent; embedded in a grid (muscle_fenics/embedded/aponeurosis.py) it enters
as
Jᵀ r and Jᵀ K J.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass

import numba
import numpy as np

from muscle_fenics.core.settings import SettingError


class MembraneForm(str, enum.Enum):
    """The sheet's strain energy: ``neo_hookean`` (compressible, compression-stable; the
    default) or ``svk`` (St Venant–Kirchhoff, the paper's Hookean sheet; unstable in strong
    compression). Both have the same small-strain plane-stress constants."""

    NEO_HOOKEAN = "neo_hookean"
    SVK = "svk"


@dataclass(frozen=True, slots=True)
class MembraneLaw:
    """Membrane law: longitudinal (along the line of action) Young's modulus E_L (Pa), the
    transverse one E_T (Pa; ``None``: E_L, isotropic), in-plane Poisson ratio ν, thickness
    h (m) and the energy's form."""

    youngs_modulus: float = 200e3
    poisson_ratio: float = 0.3
    thickness: float = 1e-3
    transverse_modulus: float | None = None
    form: MembraneForm = MembraneForm.NEO_HOOKEAN

    def __post_init__(self):
        if not self.youngs_modulus > 0:
            raise SettingError("youngs_modulus", self.youngs_modulus, "must be > 0")
        if not 0.0 <= self.poisson_ratio < 0.5:
            raise SettingError("poisson_ratio", self.poisson_ratio, "must be in [0, 0.5)")
        if not self.thickness > 0:
            raise SettingError("thickness", self.thickness, "must be > 0")
        if self.transverse_modulus is not None and not (
                0 < self.transverse_modulus <= self.youngs_modulus):
            raise SettingError("transverse_modulus", self.transverse_modulus,
                               f"must be in (0, youngs_modulus = {self.youngs_modulus}]")

    @property
    def transverse(self) -> float:
        return self.youngs_modulus if self.transverse_modulus is None else self.transverse_modulus

    @property
    def mu(self) -> float:
        return self.transverse / (2.0 * (1.0 + self.poisson_ratio))

    @property
    def lam(self) -> float:
        """Plane-stress λ = E_T ν / (1 − ν²)."""
        return self.transverse * self.poisson_ratio / (1.0 - self.poisson_ratio ** 2)

    @property
    def kappa(self) -> float:
        """The longitudinal reinforcement κ = (E_L − E_T)/2."""
        return 0.5 * (self.youngs_modulus - self.transverse)


LINE_OF_ACTION = np.array([1.0, 0.0, 0.0])
"""The muscle's long axis: the collagen direction of anisotropic sheets (projected)."""


def reference_geometry(points: np.ndarray, triangles: np.ndarray,
                       axis: np.ndarray = LINE_OF_ACTION):
    """(G (t, 3, 2), A0 (t,), a (t, 2)) of the triangles: shape gradients, areas and the
    ``axis`` projected onto each triangle, in its frame (zero where the axis is normal to
    it); degenerate triangles are an error."""
    X = points[triangles]  # (t, 3, 3)
    e1, e2 = X[:, 1] - X[:, 0], X[:, 2] - X[:, 0]
    n = np.cross(e1, e2)
    twice_area = np.linalg.norm(n, axis=1)
    scale = np.maximum(np.linalg.norm(e1, axis=1), np.linalg.norm(e2, axis=1)) ** 2
    bad = twice_area <= 1e-12 * scale
    if np.any(bad):
        raise ValueError(f"{int(bad.sum())} of {len(triangles)} membrane triangles are "
                         f"degenerate (zero area), e.g. triangle {int(np.flatnonzero(bad)[0])}")
    t1 = e1 / np.linalg.norm(e1, axis=1)[:, None]
    t2 = np.cross(n / twice_area[:, None], t1)
    Dm = np.stack([np.stack([np.einsum("ij,ij->i", t1, e1), np.einsum("ij,ij->i", t1, e2)], 1),
                   np.stack([np.einsum("ij,ij->i", t2, e1), np.einsum("ij,ij->i", t2, e2)], 1)],
                  axis=1)  # (t, α, b)
    G = np.einsum("ab,tbc->tac", np.array([[-1.0, -1.0], [1.0, 0.0], [0.0, 1.0]]),
                  np.linalg.inv(Dm))
    a = np.stack([t1 @ axis, t2 @ axis], axis=1)
    norm = np.linalg.norm(a, axis=1)
    a = np.where(norm[:, None] > 1e-12, a / np.maximum(norm, 1e-300)[:, None], 0.0)
    return np.ascontiguousarray(G), 0.5 * twice_area, np.ascontiguousarray(a)


@numba.njit(cache=True)
def _membrane(x, tri, G, A0, a2, h, lam, mu, kappa, neo, with_tangent):
    """Energy W (t,), forces r (t, 3, 3) and tangents K (t, 3, 3, 3, 3) [t, a, b, i, j]."""
    n = tri.shape[0]
    W = np.empty(n)
    r = np.empty((n, 3, 3))
    K = np.zeros((n, 3, 3, 3, 3)) if with_tangent else np.zeros((0, 3, 3, 3, 3))
    F = np.empty((3, 2))
    S = np.empty((2, 2))
    Ci = np.empty((2, 2))
    dC = np.empty((2, 2))
    dS = np.empty((2, 2))
    tmp = np.empty((2, 2))
    for t in range(n):
        for i in range(3):
            for al in range(2):
                F[i, al] = (x[tri[t, 0], i] * G[t, 0, al] + x[tri[t, 1], i] * G[t, 1, al]
                            + x[tri[t, 2], i] * G[t, 2, al])
        C00 = F[0, 0] ** 2 + F[1, 0] ** 2 + F[2, 0] ** 2
        C11 = F[0, 1] ** 2 + F[1, 1] ** 2 + F[2, 1] ** 2
        C01 = F[0, 0] * F[0, 1] + F[1, 0] * F[1, 1] + F[2, 0] * F[2, 1]
        c = A0[t] * h
        detC = C00 * C11 - C01 * C01
        lnJ = 0.5 * np.log(detC)
        Ci[0, 0], Ci[1, 1] = C11 / detC, C00 / detC
        Ci[0, 1] = Ci[1, 0] = -C01 / detC
        if neo:
            W[t] = c * (0.5 * mu * (C00 + C11 - 2.0 - 2.0 * lnJ) + 0.5 * lam * lnJ * lnJ)
            for p in range(2):
                for q in range(2):
                    S[p, q] = (mu * ((1.0 if p == q else 0.0) - Ci[p, q])
                               + lam * lnJ * Ci[p, q])
        else:
            E00, E11, E01 = 0.5 * (C00 - 1.0), 0.5 * (C11 - 1.0), 0.5 * C01
            tr = E00 + E11
            W[t] = c * (mu * (E00 * E00 + E11 * E11 + 2.0 * E01 * E01) + 0.5 * lam * tr * tr)
            S[0, 0] = lam * tr + 2.0 * mu * E00
            S[1, 1] = lam * tr + 2.0 * mu * E11
            S[0, 1] = S[1, 0] = 2.0 * mu * E01
        a0, a1 = a2[t, 0], a2[t, 1]
        I4 = a0 * a0 * C00 + 2.0 * a0 * a1 * C01 + a1 * a1 * C11
        fib = kappa > 0.0 and I4 > 1.0
        if fib:
            W[t] += c * 0.25 * kappa * (I4 - 1.0) ** 2
            g = kappa * (I4 - 1.0)
            S[0, 0] += g * a0 * a0
            S[0, 1] += g * a0 * a1
            S[1, 0] += g * a0 * a1
            S[1, 1] += g * a1 * a1
        for a in range(3):
            s0 = S[0, 0] * G[t, a, 0] + S[0, 1] * G[t, a, 1]
            s1 = S[1, 0] * G[t, a, 0] + S[1, 1] * G[t, a, 1]
            for i in range(3):
                r[t, a, i] = c * (F[i, 0] * s0 + F[i, 1] * s1)
        if not with_tangent:
            continue
        for b in range(3):
            gb0, gb1 = G[t, b, 0], G[t, b, 1]
            for j in range(3):
                fj0, fj1 = F[j, 0], F[j, 1]
                dC[0, 0] = 2.0 * gb0 * fj0
                dC[1, 1] = 2.0 * gb1 * fj1
                dC[0, 1] = dC[1, 0] = gb0 * fj1 + fj0 * gb1
                if neo:
                    # C⁻¹ dC C⁻¹ and C⁻¹ : dC
                    for p in range(2):
                        for q in range(2):
                            tmp[p, q] = Ci[p, 0] * dC[0, q] + Ci[p, 1] * dC[1, q]
                    cdc = Ci[0, 0] * dC[0, 0] + 2.0 * Ci[0, 1] * dC[0, 1] + Ci[1, 1] * dC[1, 1]
                    for p in range(2):
                        for q in range(2):
                            dS[p, q] = ((mu - lam * lnJ) * (tmp[p, 0] * Ci[0, q]
                                                            + tmp[p, 1] * Ci[1, q])
                                        + 0.5 * lam * cdc * Ci[p, q])
                else:
                    trd = 0.5 * (dC[0, 0] + dC[1, 1])
                    for p in range(2):
                        for q in range(2):
                            dS[p, q] = mu * dC[p, q] + (lam * trd if p == q else 0.0)
                if fib:
                    ada = a0 * a0 * dC[0, 0] + 2.0 * a0 * a1 * dC[0, 1] + a1 * a1 * dC[1, 1]
                    dS[0, 0] += kappa * ada * a0 * a0
                    dS[0, 1] += kappa * ada * a0 * a1
                    dS[1, 0] += kappa * ada * a0 * a1
                    dS[1, 1] += kappa * ada * a1 * a1
                for a in range(3):
                    ga0, ga1 = G[t, a, 0], G[t, a, 1]
                    d0 = dS[0, 0] * ga0 + dS[0, 1] * ga1
                    d1 = dS[1, 0] * ga0 + dS[1, 1] * ga1
                    for i in range(3):
                        K[t, a, b, i, j] += c * (F[i, 0] * d0 + F[i, 1] * d1)
            for a in range(3):
                geo = c * (G[t, a, 0] * (S[0, 0] * gb0 + S[0, 1] * gb1)
                           + G[t, a, 1] * (S[1, 0] * gb0 + S[1, 1] * gb1))
                for i in range(3):
                    K[t, a, b, i, i] += geo
    return W, r, K


def membrane_forces(x, triangles, G, A0, law: MembraneLaw, with_tangent=True, axis2=None):
    """(W (t,), r (t, 3, 3), K (t, 3, 3, 3, 3) or None) at vertex positions x (n, 3);
    ``axis2``: the collagen direction per triangle in its frame (from
    :func:`reference_geometry`; needed only for anisotropic laws)."""
    if axis2 is None:
        if law.kappa > 0:
            raise ValueError("an anisotropic membrane law needs the triangles' axis")
        axis2 = np.zeros((len(triangles), 2))
    W, r, K = _membrane(np.ascontiguousarray(x, dtype=np.float64),
                        np.ascontiguousarray(triangles, dtype=np.int64), G,
                        np.ascontiguousarray(A0, dtype=np.float64),
                        np.ascontiguousarray(axis2, dtype=np.float64), float(law.thickness),
                        float(law.lam), float(law.mu), float(law.kappa),
                        law.form == MembraneForm.NEO_HOOKEAN, with_tangent)
    return W, r, (K if with_tangent else None)


@dataclass(frozen=True, slots=True)
class TriangleMesh:
    """A triangulated sheet: ``points`` (n, 3), ``triangles`` (t, 3)."""

    points: np.ndarray
    triangles: np.ndarray


def merge(sheets: list[TriangleMesh]) -> TriangleMesh:
    """One mesh of several sheets (no shared vertices)."""
    offsets = np.cumsum([0] + [len(s.points) for s in sheets[:-1]])
    return TriangleMesh(np.concatenate([s.points for s in sheets]),
                        np.concatenate([s.triangles + o for s, o in zip(sheets, offsets,
                                                                        strict=True)]))
