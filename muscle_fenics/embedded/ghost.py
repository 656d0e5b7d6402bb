"""Ghost penalty on the faces of cut hexes: the rasterised grid's weakly held nodes.

A lattice node whose hexes hold material only in their far corners (the lattice corners
beside a round belly, the rim of a thin tendon) is held by a stiffness that vanishes with
that material: measured on the 88-hex pennate muscle, 0.01 N/m against 3·10⁷ N/m for the
stiffest modes. Newton's step moves such nodes by tens of millimetres (the residual there is
small, but not its ratio to that stiffness), the material in those corners is torn, and the
line search crawls (20–25 iterations per step, most steps cut back). Dropping the slivers or
a fictitious stiffness in the empty parts (the finite cell method's α, up to 1e-2) did not
help. Burman's ghost penalty does (Burman 2010, "Ghost penalty", C. R. Acad. Sci. Paris
348): it ties the gradient of the displacement across the faces of cut cells,

    Π_g = ½ Σ_F ∫_F γ w_F |[∇u]|² dS,   γ = ``grid.ghost_penalty`` · μ0 · h,
    w_F = max(0, 1 − min(φ⁺, φ⁻) / φ_full)  (φ: the material fraction of the hexes on either
    side, φ_full = ``grid.ghost_band``, 0.5 by default),

so that a weakly held node follows its neighbours. w_F vanishes between hexes at least half
full; [∇u] vanishes for every affine field (rigid motions, homogeneous strains), so the term
leaves them exact. On triquadratic hexes the jump of the second derivatives is penalised too,
h² γ w_F |[∇∇u]|² (Burman's h^{2j−1} scaling of the j-th normal derivative's jump): the first
derivatives' jump leaves a cut hex's mid-side nodes free to bulge where its material is a
sliver. It is quadratic in u: its matrix G is assembled once, the residual is G u.
Measured on the 88-hex pennate muscle (verification protocol): 4 Newton iterations per 5 ms
step and no cut-back (γ/(μ0 h) = 0.3, φ_full = 0.5; 3.5 with 1 and w_F = 1 − min φ), against
11 and half the steps cut back without; the parallel muscle's peak force moves by ≤ 0.7 % on
20 and 88 hexes and by −1.1 % on 46 (1 and w_F = 1 − min φ: −0.9 %, −0.7 %, −3.3 %).
"""

from __future__ import annotations

import dolfinx
import dolfinx.fem.petsc
import numpy as np
import ufl

from muscle_fenics.core import petsc as mp
from muscle_fenics.core.state import StepState

GHOST_PENALTY = 0.3
"""γ / (μ0 h): the default of ``grid.ghost_penalty``."""
FULL = 0.5
"""Faces between hexes at least this full carry no penalty (w_F = max(0, 1 − min φ / FULL))."""


class GhostPenalty:
    """The ghost penalty as a stepper vector term with a constant tangent G."""

    name = "ghost_penalty"

    def __init__(self, V, fraction, shear_modulus: float, spacing: float,
                 scale: float = GHOST_PENALTY, full: float = FULL, second: bool = True):
        """``fraction``: the DG0 material fraction of the cells; ``full``: φ_full;
        ``second``: on triquadratic hexes, the second derivatives' jump too."""
        du, v = ufl.TrialFunction(V), ufl.TestFunction(V)
        w = ufl.max_value(0.0, 1.0 - ufl.min_value(fraction("+"), fraction("-")) / full)
        gamma = scale * shear_modulus * spacing
        integrand = ufl.inner(ufl.jump(ufl.grad(du)), ufl.jump(ufl.grad(v)))
        if second and V.ufl_element().degree() >= 2:  # the second derivatives' jump, × h²
            integrand += spacing**2 * ufl.inner(ufl.jump(ufl.grad(ufl.grad(du))),
                                                ufl.jump(ufl.grad(ufl.grad(v))))
        form = dolfinx.fem.form(gamma * w * integrand * ufl.dS, jit_params=mp.JIT_PARAMS)
        self.G = dolfinx.fem.petsc.assemble_matrix(form)
        self.G.assemble()
        self.V = V
        self._x = self.G.createVecRight()
        self._y = self.G.createVecLeft()
        self._mask = None
        self._n_owned = V.dofmap.index_map.size_local * V.dofmap.index_map_bs
        self._keep_blocks()

    def _keep_blocks(self):
        """Keep G's nonzero 3×3 blocks as the blocks added to the Jacobian
        (:class:`muscle_fenics.core.petsc.BlockPattern`, global node indices) and their values
        (each block's 9 row-major)."""
        ai, aj, av = self.G.getValuesCSR()
        r0 = self.G.getOwnershipRange()[0]
        rows = np.repeat(np.arange(len(ai) - 1), np.diff(ai)) + r0
        key = (rows // 3) * (self.G.getSize()[1] // 3) + aj // 3
        blocks, inverse = np.unique(key, return_inverse=True)
        values = np.zeros((len(blocks), 9))
        np.add.at(values, (inverse, 3 * (rows % 3) + aj % 3), av)
        # the faces between hexes at least φ_full full (w_F = 0) leave exact zeros in G's
        # pattern (the form runs over every interior face): they do not widen the Jacobian's
        keep = np.any(values != 0.0, axis=1)
        blocks, values = blocks[keep], values[keep]
        n_col = self.G.getSize()[1] // 3
        brow, bcol = blocks // n_col, blocks % n_col
        row_ids, counts = np.unique(brow, return_counts=True)
        indptr = np.concatenate([[0], np.cumsum(counts)])
        self._pattern = mp.BlockPattern(row_ids, indptr, bcol, brow, bcol)
        self._values = values

    def node_pairs(self):
        return self._pattern.rows, self._pattern.cols

    def set_dirichlet_mask(self, constrained_global) -> None:
        """Rows and columns of Dirichlet dofs are zeroed (the stepper puts 1 on their
        diagonal), as for the assembled forms."""
        r0, r1 = self.G.getOwnershipRange()
        dofs = np.arange(r0, r1)
        nodes = dofs // 3
        mask = constrained_global(nodes)[np.arange(len(dofs)), dofs % 3]
        if np.any(mask):
            self._mask = np.flatnonzero(mask).astype(np.int32) + r0
            self.G.zeroRowsColumns(self._mask, diag=0.0)
            self._keep_blocks()

    def add_residual(self, b_local: np.ndarray, state: StepState) -> None:
        """b += G u on the owned entries."""
        n = self._n_owned
        self._x.array[:] = state.u[:n]
        self.G.mult(self._x, self._y)
        b_local[:n] += self._y.array

    def add_jacobian(self, A, state: StepState) -> None:
        self._pattern.add(A, self._values)

    def bind_matrix(self, A) -> None:
        self._pattern.bind(A)


def on_discretisation(disc, shear_modulus: float, scale: float, full: float = FULL,
                      second: bool = True) -> GhostPenalty:
    """The ghost penalty of a discretisation's cut cells, their material fraction the sum of
    the tissues' cell fractions."""
    fraction = dolfinx.fem.Function(disc.cells.DG0)
    fraction.x.array[:] = sum(f.x.array for f in disc.cells.phi_cell.values())
    return GhostPenalty(disc.V, fraction, shear_modulus, disc.spacing, scale, full, second)

