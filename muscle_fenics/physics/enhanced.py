"""Enhanced assumed strain on the lattice's trilinear hexes, condensed hex by hex.

The deviatoric energy of a hex sees the compatible gradient enhanced by incompatible modes
(Wilson–Taylor's x(1 − x) modes, in the finite-strain form of Simo & Armero 1992):

    F = I + ∇u + G(α),   G_ij = α_ij g_j(x),   g_j = 1 − 2 ξ_j − m_j,

with ξ_j ∈ [0, 1] the hex's lattice coordinate along axis j (the hexes are axis-aligned boxes:
ξ_j = (x_j − c_j)/h_j), α a constant 3×3 matrix per hex (9 parameters: the displacement modes
α_ij h_j ξ_j (1 − ξ_j) differentiated) and m_j the φ-weighted mean of 1 − 2 ξ_j over the
hex's material (0 in a full hex), so that ∫ φ G dx = 0: a homogeneous deformation keeps
α = 0 (the patch test holds in cut hexes too). Only Ψ_dev is enhanced; the one-point volume
term of the trilinear hex is left as it is (it does not lock).

α is condensed out hex by hex. Before every assembly at a new state, α(u) solves the hexes'
equations R_α(u, α) = ∂Π_dev/∂α = 0 (Newton on 9 unknowns per hex, the 9 × 9 blocks of
K_αα = ∂R_α/∂α inverted together); the residual is then ∂Π/∂u at (u, α(u)) — the matrix's
own form with α a coefficient — and its tangent

    dR_u/du = K_uu − K_uα K_αα⁻¹ K_αu,

K_uu the matrix's form's Jacobian at fixed α, the second term added here per hex
(K_uα = K_αuᵀ: one energy). Measured purpose: the trilinear hex's kinematics next to the
sheets and in the tapers are what keeps the pennate coarse grids 6–8 % off
(docs/findings.md); triquadratic hexes on the same lattice remove that at 5–12× the cost,
the enhanced modes are the same quadratic displacements at the trilinear hex's dof count.
"""

from __future__ import annotations

import dolfinx
import dolfinx.fem.petsc
import numpy as np
import ufl
from mpi4py import MPI

from muscle_fenics.core import petsc as mp
from muscle_fenics.core.state import StepState

TOLERANCE = 1e-12
"""The local Newton stops when its decrement Σ_hexes Δα·R_α (an energy) has fallen by this
factor from the first iteration's (quadratic convergence: 3–4 iterations)."""
MAX_ITERATIONS = 25
RCOND = 1e-10
"""K_αα's blocks are inverted as pseudo-inverses with this relative cut-off: a hex whose
material does not see all nine modes (a sliver, a tendon hex one cell thick) leaves the
others at α = 0, which carry no energy."""


class EnhancedStrainError(RuntimeError):
    """The hexes' enhanced parameters did not converge."""


class EnhancedStrain:
    """The enhanced parameters α of the hexes (a DG0 tensor function), the enhanced gradient
    G(α) for the matrix's deviatoric energy, the condensation (module docstring)."""

    name = "enhanced_strain"

    def __init__(self, mesh, spacing, density, dx_d):
        """``spacing``: the lattice's (hx, hy, hz); ``density``: Σ_t φ_t at the deviatoric
        points; ``dx_d``: their measure."""
        self.mesh = mesh
        self.space = dolfinx.fem.TensorFunctionSpace(mesh, ("DG", 0))
        self.alpha = dolfinx.fem.Function(self.space, name="enhanced_strain")
        self._dx = dx_d
        cmap = mesh.topology.index_map(3)
        n_local = cmap.size_local + cmap.num_ghosts
        self._n_owned = cmap.size_local
        corner = mesh.geometry.x[mesh.geometry.dofmap.array.reshape(-1, 8)[:n_local]].min(axis=1)
        W = dolfinx.fem.VectorFunctionSpace(mesh, ("DG", 0))
        origin = dolfinx.fem.Function(W, name="hex_origin")
        origin.x.array[W.dofmap.list.array.reshape(-1)[:n_local, None] * 3
                       + np.arange(3)] = corner
        x = ufl.SpatialCoordinate(mesh)
        s = ufl.as_vector([1.0 - 2.0 * (x[j] - origin[j]) / float(spacing[j]) for j in range(3)])
        self.mean_slope = mean = dolfinx.fem.Function(W, name="hex_mean_slope")
        """m_j per hex: the φ-weighted mean of 1 − 2 ξ_j (0 in a full hex)."""
        w = ufl.TestFunction(W)
        held = dolfinx.fem.petsc.assemble_vector(dolfinx.fem.form(
            density * ufl.inner(s, w) * dx_d, jit_params=mp.JIT_PARAMS))
        volume = dolfinx.fem.petsc.assemble_vector(dolfinx.fem.form(
            density * w[0] * dx_d, jit_params=mp.JIT_PARAMS))
        n = len(held.array)
        mean.x.array[:n] = held.array / np.repeat(volume.array[0::3], 3)
        mean.x.scatter_forward()
        g = s - mean
        self.gradient = ufl.dot(self.alpha, ufl.diag(g))
        """G(α): the enhancement added to ∇u in the matrix's deviatoric energy."""
        self._forms = None
        self._u = None
        self._state = None
        self._mask = None
        self.iterations = 0
        """Local Newton iterations since construction (all hexes together)."""

    def condense(self, u, deviatoric_energy) -> None:
        """Compile the hexes' forms from the matrix's deviatoric energy Π_dev(u, α)."""
        a, b = ufl.TrialFunction(self.space), ufl.TestFunction(self.space)
        du = ufl.TrialFunction(u.function_space)
        residual = ufl.derivative(deviatoric_energy, self.alpha, b)
        jit = mp.JIT_PARAMS
        self._forms = (dolfinx.fem.form(residual, jit_params=jit),
                       dolfinx.fem.form(ufl.derivative(residual, self.alpha, a), jit_params=jit),
                       dolfinx.fem.form(ufl.derivative(residual, u, du), jit_params=jit))
        self._u = u

    # ------------------------------------------------------------------ the hexes' solve
    def _blocks(self, form) -> np.ndarray:
        """The owned hexes' 9 × 9 blocks of K_αα (block-diagonal: DG0 parameters)."""
        K = dolfinx.fem.petsc.assemble_matrix(form)
        K.assemble()
        _, _, values = K.getValuesCSR()
        K.destroy()
        return values.reshape(self._n_owned, 9, 9)

    def _inverse(self, form) -> np.ndarray:
        return np.linalg.pinv(self._blocks(form), rcond=RCOND, hermitian=True)

    def update(self) -> None:
        """α := α(u) at the current u (nothing to do if u has not changed)."""
        u = self._u.x.array
        if self._state is not None and np.array_equal(self._state, u):
            return
        R_form, K_form, _ = self._forms
        n = 9 * self._n_owned
        first = None
        for _ in range(MAX_ITERATIONS):
            R = dolfinx.fem.petsc.assemble_vector(R_form)
            r = R.array.reshape(-1, 9).copy()
            R.destroy()
            K = self._blocks(K_form)
            step = np.einsum("cab,cb->ca", np.linalg.pinv(K, rcond=RCOND, hermitian=True), r)
            decrement, scale = self.mesh.comm.allreduce(
                np.array([np.sum(step * r), np.trace(K, axis1=1, axis2=2).sum()]), op=MPI.SUM)
            if not np.isfinite(decrement):
                break
            first = decrement if first is None else first
            # converged: the decrement fell by TOLERANCE, or is that of α errors below
            # TOLERANCE (a strain) at the hexes' own stiffness (round-off)
            if decrement <= TOLERANCE * max(first, TOLERANCE * scale):
                self._state = u.copy()
                return
            self.alpha.x.array[:n] -= step.reshape(-1)
            self.alpha.x.scatter_forward()
            self.iterations += 1
        raise EnhancedStrainError(
            f"the hexes' enhanced strain did not converge in {MAX_ITERATIONS} iterations "
            f"(Newton decrement {decrement:.3g} J, the first {first:.3g} J)")

    # ------------------------------------------------------------------ TangentTerm
    def add_residual(self, b_local: np.ndarray, state: StepState) -> None:
        """Nothing: the matrix's form is the condensed residual at α(u)."""

    def node_pairs(self):
        return np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64)

    def set_dirichlet_mask(self, constrained) -> None:
        self._mask = constrained

    def add_jacobian(self, A, state: StepState) -> None:
        """A −= K_uα K_αα⁻¹ K_αu, hex by hex (global indices, ADD)."""
        self.update()
        _, K_form, C_form = self._forms
        inverse = self._inverse(K_form)
        Kau = dolfinx.fem.petsc.assemble_matrix(C_form)
        Kau.assemble()
        _, cols, values = Kau.getValuesCSR()
        Kau.destroy()
        nc = self._n_owned
        values = values.reshape(nc, 9, -1)
        cols = cols.reshape(nc, 9, -1)[:, 0, :]
        blocks = np.einsum("cai,cab,cbj->cij", values, inverse, values)
        if self._mask is not None:
            free = ~self._mask(cols.reshape(-1) // 3)[np.arange(cols.size), cols.reshape(-1) % 3]
            free = free.reshape(cols.shape).astype(np.float64)
            blocks *= free[:, :, None] * free[:, None, :]
        for c in range(nc):
            A.setValues(cols[c], cols[c], -blocks[c], addv=mp.ADD)
