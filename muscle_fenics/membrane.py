"""Aponeurosis membrane: triangles embedded in the grid (paper Sec. 2.4), geometrically exact.

Each triangle has reference vertices X_0, X_1, X_2, area A0 and an orthonormal frame (t1, t2)
of its plane; with Dm = [t_α · (X_b − X_0)] (2×2, b = 1, 2) and the constant shape gradients
G = [[−1, −1], [1, 0], [0, 1]] Dm⁻¹ (3×2, row a for vertex a), the in-plane deformation
gradient of the current vertices x_a is

    F = Σ_a x_a ⊗ G_a  (3×2),   C = FᵀF,   E = (C − I) / 2   (2×2 Green–Lagrange strain),

and St Venant–Kirchhoff in plane stress stores (forms/membrane.py states the same energy in
UFL for a surface integral)

    W = A0 h [ μ E:E + λ/2 (tr E)² ],   μ = Y / (2 (1 + ν)),   λ = Y ν / (1 − ν²),

with Young's modulus Y, Poisson ratio ν and thickness h. Vertex forces and their exact tangent
(S = λ tr(E) I + 2μ E):

    r_a = ∂W/∂x_a = A0 h F S G_a,
    K_ab = ∂r_a/∂x_b = A0 h [ (G_a · S G_b) I + F ∂S_b G_a ],
    (F ∂S_b G_a)_ij = F_i · (λ (G_b · F_j) I + μ (G_b ⊗ F_j + F_j ⊗ G_b)) G_a,

F_j the j-th row of F. E is invariant under rigid motions, so rotations of any size give zero
force (no small-rotation assumption). The membrane is elastic and rate-independent; it enters
the grid as Jᵀ r and Jᵀ K J through :class:`muscle_fenics.embedded.EmbeddedElements`.

SVK is the right law for the small in-plane strains of an aponeurosis; it is not meant for
large compression (a free membrane would wrinkle; embedded, the matrix holds it).
"""

from __future__ import annotations

from dataclasses import dataclass

import numba
import numpy as np

from muscle_fenics.embedded import EmbeddedElements
from muscle_fenics.state import StepState


@dataclass(frozen=True, slots=True)
class MembraneLaw:
    """Hookean (St Venant–Kirchhoff, plane stress) membrane: Y (Pa), ν, thickness h (m)."""

    youngs_modulus: float = 200e3
    poisson_ratio: float = 0.3
    thickness: float = 1e-3

    def __post_init__(self):
        if not self.youngs_modulus > 0:
            raise ValueError(f"youngs_modulus = {self.youngs_modulus}: must be > 0")
        if not 0.0 <= self.poisson_ratio < 0.5:
            raise ValueError(f"poisson_ratio = {self.poisson_ratio}: must be in [0, 0.5)")
        if not self.thickness > 0:
            raise ValueError(f"thickness = {self.thickness}: must be > 0")

    @property
    def mu(self) -> float:
        return self.youngs_modulus / (2.0 * (1.0 + self.poisson_ratio))

    @property
    def lam(self) -> float:
        """Plane-stress λ = Y ν / (1 − ν²)."""
        return self.youngs_modulus * self.poisson_ratio / (1.0 - self.poisson_ratio ** 2)


def reference_geometry(points: np.ndarray, triangles: np.ndarray):
    """(G (t, 3, 2), A0 (t,)) of the triangles; degenerate ones are an error."""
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
    return np.ascontiguousarray(G), 0.5 * twice_area


@numba.njit(cache=True)
def _svk(x, tri, G, A0, h, lam, mu, with_tangent):
    """Energy W (t,), forces r (t, 3, 3) and tangents K (t, 3, 3, 3, 3) [t, a, b, i, j]."""
    n = tri.shape[0]
    W = np.empty(n)
    r = np.empty((n, 3, 3))
    K = np.zeros((n, 3, 3, 3, 3)) if with_tangent else np.zeros((0, 3, 3, 3, 3))
    F = np.empty((3, 2))
    S = np.empty((2, 2))
    dS = np.empty((2, 2))
    for t in range(n):
        for i in range(3):
            for al in range(2):
                F[i, al] = (x[tri[t, 0], i] * G[t, 0, al] + x[tri[t, 1], i] * G[t, 1, al]
                            + x[tri[t, 2], i] * G[t, 2, al])
        E00 = 0.5 * (F[0, 0] ** 2 + F[1, 0] ** 2 + F[2, 0] ** 2 - 1.0)
        E11 = 0.5 * (F[0, 1] ** 2 + F[1, 1] ** 2 + F[2, 1] ** 2 - 1.0)
        E01 = 0.5 * (F[0, 0] * F[0, 1] + F[1, 0] * F[1, 1] + F[2, 0] * F[2, 1])
        tr = E00 + E11
        c = A0[t] * h
        W[t] = c * (mu * (E00 * E00 + E11 * E11 + 2.0 * E01 * E01) + 0.5 * lam * tr * tr)
        S[0, 0] = lam * tr + 2.0 * mu * E00
        S[1, 1] = lam * tr + 2.0 * mu * E11
        S[0, 1] = S[1, 0] = 2.0 * mu * E01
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
                trace = gb0 * fj0 + gb1 * fj1
                dS[0, 0] = lam * trace + 2.0 * mu * gb0 * fj0
                dS[1, 1] = lam * trace + 2.0 * mu * gb1 * fj1
                dS[0, 1] = dS[1, 0] = mu * (gb0 * fj1 + fj0 * gb1)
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


def membrane_forces(x, triangles, G, A0, law: MembraneLaw, with_tangent=True):
    """(W (t,), r (t, 3, 3), K (t, 3, 3, 3, 3) or None) at vertex positions x (n, 3)."""
    W, r, K = _svk(np.ascontiguousarray(x, dtype=np.float64),
                   np.ascontiguousarray(triangles, dtype=np.int64), G,
                   np.ascontiguousarray(A0, dtype=np.float64), float(law.thickness),
                   float(law.lam), float(law.mu), with_tangent)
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


class Membrane:
    """The membrane model: a :class:`TriangleMesh` embedded in V with a :class:`MembraneLaw`
    (a vector term of the stepper with an exact tangent)."""

    name = "membrane"

    def __init__(self, V, sheet: TriangleMesh, law: MembraneLaw, tolerance: float = 0.0):
        self.sheet = sheet
        self.law = law
        self.G, self.A0 = reference_geometry(sheet.points, sheet.triangles)
        self.elements = EmbeddedElements(V, sheet.points, sheet.triangles,
                                         what="membrane points", tolerance=tolerance,
                                         symmetric=True)

    def evaluate(self, state: StepState):
        """(W, r, K) at ``state`` (cached by ``state.version``)."""
        return self.elements.cached(state, lambda: membrane_forces(
            self.elements.positions(state.u), self.sheet.triangles, self.G, self.A0, self.law))

    def last_energy(self) -> np.ndarray:
        """Strain energy per triangle (J) of the last evaluation (zeros before any)."""
        last = self.elements.last_evaluation
        return np.zeros(len(self.sheet.triangles)) if last is None else last[0]

    def add_residual(self, b_local: np.ndarray, state: StepState) -> None:
        self.elements.add_vertex_forces(b_local, self.evaluate(state)[1])

    def add_jacobian(self, A, state: StepState) -> None:
        self.elements.add_tangents(A, self.evaluate(state)[2])

    def node_pairs(self):
        return self.elements.node_pairs()

    def set_dirichlet_mask(self, constrained):
        self.elements.set_dirichlet_mask(constrained)
