"""Elements whose vertices are embedded in the grid: the one mechanism behind fibers, tendon
springs and aponeurosis membranes.

An element has m vertices (segments m = 2, triangles m = 3), each a point embedded in a hex
(:class:`muscle_fenics.embedded.embedding.Embedding`, x_a = Σ_i N_a,i x_i). A model evaluates, from
the
vertex positions, its vertex forces r_a (3,) and tangents K_ab = ∂r_a/∂x_b (3×3); they go to
the grid as

    R_i += Σ_a N_a,i r_a,                     (Jᵀ r)
    A_ij += Σ_{a,b} N_a,i N_b,j K_ab          (Jᵀ K J)

for the nodes i, j of the vertices' cells. Per element the nodes of its vertices are merged
first (a triangle inside one hex touches 8 × 8 node pairs, not 9 × 64), with merged weights
G_a,i. A Jacobian update is then one compiled sparse product S·H, built once, and the blocks
added to the matrix (:class:`muscle_fenics.core.petsc.BlockPattern`: in place in a serial
BAIJ matrix, by one ``setValuesBlockedIJV`` call with global indices under MPI):

- general elements (triangles): H_aj = Σ_b K_ab G_b,j per element first ("folded"), then
  block(i, j) = Σ_a G_a,i H_aj — m·k² weights per element instead of m²·k²;
- line elements, whose tangents are K_ab = s_a s_b K with s = (−1, +1) ("collapsed"): H = K,
  block(i, j) = g_i g_j K with g = Σ_a s_a G_a, one K per element;
- where the tangent is symmetric (``symmetric = True``: K_ba = K_abᵀ, the hyperelastic
  membrane and rate-independent lines, K = α I + β ê êᵀ) only the blocks with i ≤ j are summed
  and block(j, i) = block(i, j)ᵀ is copied; a rate-dependent line's tangent is not symmetric
  (∂λ̇/∂x carries the velocity's component across ê).

MPI: every rank knows all vertex positions (one allreduce of the owned points' J u) and
evaluates all elements identically; each rank adds Jᵀ r for the vertices it owns, and the
Jacobian blocks of the elements whose first vertex it owns. Rows and columns of Dirichlet dofs
are masked out (the stepper puts 1 on their diagonal). The node pairs extend the FEM sparsity
pattern once (serially all of them; under MPI those whose column is not on the rank are
allocated by PETSc at the first assembly).

The loops are numba-compiled (``cache=True``); measured on the bipennate scene (150 × 20
segments, 20 hexes) the lines' S·K takes 0.4 ms against 1.0 ms for scipy's sparse product.
"""

from __future__ import annotations

import typing
from dataclasses import dataclass

import numba
import numpy as np
import scipy.sparse
from mpi4py import MPI

from muscle_fenics.core.petsc import BlockPattern
from muscle_fenics.core.state import StepState
from muscle_fenics.embedded.embedding import Embedding, csr_gather


@numba.njit(cache=True)
def _block_values(indptr, col, weight, K):
    """values[b] = Σ_j weight[j] K[col[j]] for the node-pair blocks b (CSR rows), K flattened
    to 9 per column (scalar accumulators: 2.7× faster than a 3×3 temporary, measured)."""
    n = indptr.shape[0] - 1
    values = np.empty((n, 9))
    for b in range(n):
        a0 = a1 = a2 = a3 = a4 = a5 = a6 = a7 = a8 = 0.0
        for j in range(indptr[b], indptr[b + 1]):
            w = weight[j]
            s = col[j]
            a0 += w * K[s, 0]
            a1 += w * K[s, 1]
            a2 += w * K[s, 2]
            a3 += w * K[s, 3]
            a4 += w * K[s, 4]
            a5 += w * K[s, 5]
            a6 += w * K[s, 6]
            a7 += w * K[s, 7]
            a8 += w * K[s, 8]
        values[b, 0] = a0
        values[b, 1] = a1
        values[b, 2] = a2
        values[b, 3] = a3
        values[b, 4] = a4
        values[b, 5] = a5
        values[b, 6] = a6
        values[b, 7] = a7
        values[b, 8] = a8
    return values


@numba.njit(cache=True)
def _mirror(upper, src, transposed, mask):
    """All blocks from the upper ones (row ≤ column): block b is upper[src[b]], transposed
    where ``transposed[b]`` (the tangent is symmetric: block(j, i) = block(i, j)ᵀ), times the
    Dirichlet mask."""
    n = src.shape[0]
    out = np.empty((n, 9))
    for b in range(n):
        u = upper[src[b]]
        m = mask[b]
        if transposed[b]:
            for r in range(3):
                for c in range(3):
                    out[b, 3 * r + c] = u[3 * c + r] * m[3 * r + c]
        else:
            for k in range(9):
                out[b, k] = u[k] * m[k]
    return out


@numba.njit(cache=True)
def _fold(mine, starts, counts, G, K):
    """H[m·starts[e] + a·k + j] = Σ_b G[starts[e] + j, b] K[mine[e], a, b] (9 values): the
    vertex-pair tangents summed against the column weights once per element, so that the
    node-pair product needs m·k² instead of m²·k² weights per element (≈3× fewer for
    triangles)."""
    m = K.shape[1]
    H = np.zeros((m * G.shape[0], 9))
    for e in range(mine.shape[0]):
        k, s0, el = counts[e], starts[e], mine[e]
        for a in range(m):
            for j in range(k):
                row = m * s0 + a * k + j
                for b in range(m):
                    g = G[s0 + j, b]
                    if g == 0.0:
                        continue
                    for c in range(9):
                        H[row, c] += g * K[el, a, b, c]
    return H


@dataclass(slots=True)
class JacobianMap:
    """Where an embedded model's element tangents go in the global matrix: ``S`` maps the
    element blocks to the unique upper (or all) node pairs; ``pattern``: the node pairs of
    every block added to the matrix (:class:`BlockPattern`: ``rows``, ``cols``); ``src``,
    ``transposed``: each stored block's source pair and whether it is mirrored; ``mask``:
    zero where a row or column is Dirichlet-constrained; ``fold``: the merged-node weights of
    the folded path (None: direct)."""

    S: typing.Any
    pattern: BlockPattern
    mask: np.ndarray
    src: np.ndarray
    transposed: np.ndarray
    fold: tuple | None


class EmbeddedElements:
    """m-vertex elements on embedded points; models supply vertex forces and tangents.

    ``collapse_signs``: for line elements, the vertex signs s (K_ab = s_a s_b K, one K per
    element); None for general elements (K_ab given per vertex pair).
    """

    def __init__(self, V, points: np.ndarray, elements: np.ndarray, what: str,
                 collapse_signs: tuple[float, ...] | None = None, tolerance: float = 0.0,
                 symmetric: bool = False):
        self.V = V
        self.symmetric = symmetric
        self.comm = V.mesh.comm
        self.points = np.ascontiguousarray(points, dtype=np.float64)
        self.elements = np.ascontiguousarray(elements, dtype=np.int64)
        if self.elements.ndim != 2 or len(self.elements) == 0:
            raise ValueError(f"no {what} elements")
        self.collapse_signs = collapse_signs
        self.emb = Embedding(V, self.points, what=what, tolerance=tolerance)
        n = len(self.points)
        imap = V.dofmap.index_map
        # every point's global node indices and shape values, known on every rank
        n_shape = self.emb.N.shape[1]  # 8 (Q1 hex), 4 or 10 (P1, P2 tetrahedron)
        self.n_shape = n_shape
        dofs = np.zeros((n, n_shape), dtype=np.int64)
        shape = np.zeros((n, n_shape))
        dofs[self.emb.owned] = imap.local_to_global(self.emb.dofs.ravel()).reshape(-1, n_shape)
        shape[self.emb.owned] = self.emb.N
        self.point_dofs = self.comm.allreduce(dofs, op=MPI.SUM)
        self.point_shape = self.comm.allreduce(shape, op=MPI.SUM)
        self.owned_mask = np.zeros(n, dtype=bool)
        self.owned_mask[self.emb.owned] = True
        self.row_of_point = np.full(n, -1, dtype=np.int64)
        self.row_of_point[self.emb.owned] = np.arange(len(self.emb.owned))
        self._jacobian_map = None
        self._previous = None
        self._cache = None
        # residual path, two CSR gathers: element-vertex forces → owned points → local nodes
        # (the second is the embedding's Jᵀ)
        m_v = self.elements.shape[1]
        row = self.row_of_point[self.elements]  # (e, m)
        ev = np.flatnonzero(row.ravel() >= 0)
        if collapse_signs is None:
            cols, vals = ev, np.ones(len(ev))
        else:
            cols = ev // m_v
            vals = np.asarray(collapse_signs, dtype=np.float64)[ev % m_v]
        n_cols = len(self.elements) * (m_v if collapse_signs is None else 1)
        self._vertex_to_point = scipy.sparse.csr_matrix(
            (vals, (row.ravel()[ev], cols)), shape=(len(self.emb.owned), n_cols))

    # ------------------------------------------------------------------ kinematics
    def positions(self, u_local: np.ndarray) -> np.ndarray:
        """x = X + J u for every point, (n, 3), on every rank (collective under MPI)."""
        owned = self.emb.positions(u_local)
        if self.comm.size == 1:
            return self.points + owned
        out = np.zeros((len(self.points), 3))
        out[self.emb.owned] = owned
        return self.points + self.comm.allreduce(out, op=MPI.SUM)

    def invalidate(self) -> None:
        """Forget the cached evaluation (the model's data changed, not the state)."""
        self._cache = None

    def cached(self, state: StepState, compute):
        """``compute()``, reused while ``state.version`` is unchanged (version < 0: never
        cached): SNES asks for the Jacobian at the state of the last residual."""
        if state.version >= 0 and self._cache is not None and self._cache[0] == state.version:
            return self._cache[1]
        result = compute()
        self._cache = (state.version, result)
        return result

    def previous_positions(self, state: StepState) -> np.ndarray:
        """Positions at u_n, computed once per step attempt ((t, Δt) fixed)."""
        key = (state.t, state.dt)
        if self._previous is None or self._previous[0] != key:
            self._previous = (key, self.positions(state.u_n))
        return self._previous[1]

    # ------------------------------------------------------------------ residual
    def add_vertex_forces(self, b_local: np.ndarray, r: np.ndarray) -> None:
        """b += Jᵀ r for the owned vertices; r is (elements, m, 3), or (elements, 3) when
        collapsed (r_a = s_a r)."""
        r = np.ascontiguousarray(r, dtype=np.float64).reshape(-1, 3)
        V2P, P2N = self._vertex_to_point, self.emb.JT
        f = np.zeros((V2P.shape[0], 3))
        csr_gather(V2P.indptr, V2P.indices, V2P.data, r, f)
        csr_gather(P2N.indptr, P2N.indices, P2N.data, f, b_local.reshape(-1, 3))

    # ------------------------------------------------------------------ Jacobian
    def node_pairs(self) -> tuple[np.ndarray, np.ndarray]:
        """(row, column) global node indices of every block this rank writes."""
        p = self._map().pattern
        return p.rows, p.cols

    def _map(self):
        if self._jacobian_map is not None:
            return self._jacobian_map
        el_all = self.elements
        n_el, m_v = el_all.shape
        mine = np.flatnonzero(self.owned_mask[el_all[:, 0]])
        n_nodes = self.V.dofmap.index_map.size_global
        el = el_all[mine]
        ns = self.n_shape
        nodes = self.point_dofs[el].reshape(len(mine), ns * m_v)
        shape = self.point_shape[el]  # (e, m, ns)
        # merge each element's nodes: (element, node) keys → merged index
        el_of = np.repeat(np.arange(len(mine)), ns * m_v)
        key, inv = np.unique(el_of * n_nodes + nodes.ravel(), return_inverse=True)
        inv = inv.reshape(len(mine), m_v, ns)
        el_m, node_m = key // n_nodes, key % n_nodes
        counts = np.bincount(el_m, minlength=len(mine))
        starts = np.concatenate([[0], np.cumsum(counts)[:-1]])
        # G[a, merged node] per element, flattened over merged keys: (keys, m)
        G = np.zeros((len(key), m_v))
        for a in range(m_v):
            np.add.at(G[:, a], inv[:, a, :].ravel(), shape[:, a, :].ravel())
        folded = self.collapse_signs is None
        if not folded:
            G = G @ np.asarray(self.collapse_signs, dtype=np.float64)[:, None]  # (keys, 1)
        rows_l, cols_l, w_l, col_l = [], [], [], []
        for k in np.unique(counts):
            group = np.flatnonzero(counts == k)
            idx = starts[group][:, None] + np.arange(k)[None, :]  # (g, k)
            nd, gw = node_m[idx], G[idx]  # (g, k), (g, k, n_w)
            if folded:
                # block(i, j) = Σ_a G_ai H_aj with H_aj = Σ_b K_ab G_bj (stage 1, per element):
                # columns index H, laid out as m·starts[e] + a·k + j
                shape4 = (len(group), k, k, m_v)
                rows_l.append(np.broadcast_to(nd[:, :, None, None], shape4).reshape(-1))
                cols_l.append(np.broadcast_to(nd[:, None, :, None], shape4).reshape(-1))
                w_l.append(np.broadcast_to(gw[:, :, None, :], shape4).reshape(-1))
                column = (m_v * starts[group])[:, None, None] + \
                    np.arange(m_v)[None, None, :] * k + np.arange(k)[None, :, None]  # (g, j, a)
                col_l.append(np.broadcast_to(column[:, None, :, :], shape4).reshape(-1))
            else:  # collapsed: block(i, j) = g_i g_j K, one column per element
                shape3 = (len(group), k, k)
                rows_l.append(np.broadcast_to(nd[:, :, None], shape3).reshape(-1))
                cols_l.append(np.broadcast_to(nd[:, None, :], shape3).reshape(-1))
                w_l.append((gw[:, :, None, 0] * gw[:, None, :, 0]).reshape(-1))
                col_l.append(np.broadcast_to(mine[group][:, None, None], shape3).reshape(-1))
        rows, cols = np.concatenate(rows_l), np.concatenate(cols_l)
        w, col = np.concatenate(w_l), np.concatenate(col_l)
        # a symmetric tangent: only the blocks with row ≤ column are summed
        keep = (w != 0.0) & ((rows <= cols) if self.symmetric else True)
        rows, cols, w, col = rows[keep], cols[keep], w[keep], col[keep]
        upper, inverse = np.unique(rows * n_nodes + cols, return_inverse=True)
        n_cols = m_v * len(key) if folded else n_el
        S = scipy.sparse.csr_matrix((w, (inverse.reshape(-1), col)), shape=(len(upper), n_cols))
        r_up, c_up = upper // n_nodes, upper % n_nodes
        off = np.flatnonzero(r_up != c_up) if self.symmetric else np.zeros(0, dtype=np.int64)
        every = np.concatenate([upper, c_up[off] * n_nodes + r_up[off]])
        order = np.argsort(every)
        unique = every[order]
        src = np.concatenate([np.arange(len(upper)), off])[order]
        transposed = (np.arange(len(every)) >= len(upper))[order]
        urows, ucols = unique // n_nodes, unique % n_nodes
        row_ids, ncol = np.unique(urows, return_counts=True)
        indptr = np.concatenate([[0], np.cumsum(ncol)]).astype(np.int32)
        self._jacobian_map = JacobianMap(
            S=S, pattern=BlockPattern(row_ids, indptr, ucols, urows, ucols),
            mask=np.ones((len(unique), 9)),
            src=src.astype(np.int64), transposed=transposed,
            fold=(mine, starts.astype(np.int64), counts.astype(np.int64),
                  np.ascontiguousarray(G)) if folded else None)
        return self._jacobian_map

    def set_dirichlet_mask(self, constrained_global: typing.Callable[[np.ndarray], np.ndarray]):
        """Zero rows/columns of constrained dofs: ``constrained_global(nodes)`` -> (n, 3) bool."""
        m = self._map()
        rc = constrained_global(m.pattern.rows)
        cc = constrained_global(m.pattern.cols)
        m.mask = ((~rc)[:, :, None] * (~cc)[:, None, :]).reshape(-1, 9).astype(np.float64)

    def add_tangents(self, A, K: np.ndarray) -> None:
        """A += Jᵀ K J (global indices, ADD; A is not assembled here). K is (elements, 3, 3)
        when collapsed, else (elements, m, m, 3, 3) with K[e, a, b] = ∂r_a/∂x_b."""
        m = self._map()
        S = m.S
        K = np.ascontiguousarray(K, dtype=np.float64)
        if m.fold is not None:
            K = _fold(*m.fold, K.reshape(len(self.elements), self.elements.shape[1], -1, 9))
        upper = _block_values(S.indptr, S.indices, S.data, K.reshape(-1, 9))
        values = _mirror(upper, m.src, m.transposed, m.mask)
        m.pattern.add(A, values)  # each 3×3 block's values row-major

    def bind_matrix(self, A) -> None:
        """Let the blocks go straight into A's value array from now on (A assembled with its
        final pattern; :meth:`BlockPattern.bind`)."""
        self._map().pattern.bind(A)


class EmbeddedTerm:
    """The one base of the models on :class:`EmbeddedElements` (``self.elements``): a
    residual and tangent term of the step problem (muscle_fenics/solve/problem.py) from the
    model's vertex forces and tangents at a state (the shapes of
    :meth:`EmbeddedElements.add_vertex_forces` and :meth:`EmbeddedElements.add_tangents`).
    ``evaluations``: what the model reports of a state, per element (none by default)."""

    name: str
    elements: EmbeddedElements

    def vertex_forces(self, state: StepState) -> np.ndarray:
        raise NotImplementedError

    def vertex_tangents(self, state: StepState) -> np.ndarray:
        raise NotImplementedError

    def evaluations(self, state: StepState) -> dict[str, np.ndarray]:
        return {}

    def add_residual(self, b_local: np.ndarray, state: StepState) -> None:
        self.elements.add_vertex_forces(b_local, self.vertex_forces(state))

    def add_jacobian(self, A, state: StepState) -> None:
        self.elements.add_tangents(A, self.vertex_tangents(state))

    def node_pairs(self):
        return self.elements.node_pairs()

    def bind_matrix(self, A) -> None:
        self.elements.bind_matrix(A)

    def set_dirichlet_mask(self, constrained):
        self.elements.set_dirichlet_mask(constrained)
