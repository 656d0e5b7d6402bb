"""Line elements embedded in the grid: the shared machinery of fibers and tendon springs.

Points are embedded once (:class:`muscle_fenics.embedding.Embedding`); segments join them.
Per residual evaluation:

1. each rank maps its owned points down, x = X + J u (and x_n from u_n), and one allreduce
   gives every rank all point positions;
2. every rank evaluates all segments (compiled loops, :mod:`muscle_fenics.segments`,
   identical on every rank);
3. each rank adds Jᵀ f for the segment ends it owns into its local residual (the assembler's
   reverse ghost scatter completes it).

Jacobian: the segment tangents K (3×3, see :mod:`muscle_fenics.segments`) go up as JᵀKJ: block
(i, j) of node pair (i ∈ hex(a), j ∈ hex(b)) receives ± N_a,i N_b,j K for point pair (a, b).
The weights from segment tangents to node-pair blocks form a sparse matrix S built once, so a
Jacobian update is one compiled product S·K and one ``setValuesBlockedIJV`` call with global
indices. Each segment is written by the rank that owns its first point; rows and columns of
Dirichlet dofs are masked out (the stepper puts 1 on their diagonal). The node pairs extend
the FEM sparsity pattern once (serially, all of them; under MPI those whose column is not on
the rank are allocated by PETSc at the first assembly).

The loops are numba-compiled (``cache=True``); measured on the bipennate scene (150 × 20
segments, 20 hexes), S·K takes 0.4 ms against 1.0 ms for scipy's sparse product.
"""

from __future__ import annotations

import typing

import numba
import numpy as np
import scipy.sparse
from mpi4py import MPI

from muscle_fenics.embedding import Embedding
from muscle_fenics.petsc import ADD
from muscle_fenics.segments import line_forces
from muscle_fenics.state import StepState


@numba.njit(cache=True)
def _gather(out, rows, N, dofs, u3):
    """out[rows[r]] += Σ_k N[r, k] u3[dofs[r, k]]: J u for the owned points."""
    for r in range(rows.shape[0]):
        i = rows[r]
        for k in range(8):
            w = N[r, k]
            d = dofs[r, k]
            out[i, 0] += w * u3[d, 0]
            out[i, 1] += w * u3[d, 1]
            out[i, 2] += w * u3[d, 2]


@numba.njit(cache=True)
def _add_segment_forces(b3, seg, T, e, row_of_point, N, dofs):
    """b3[dofs] += Nᵀ (±T ê) for the segment ends this rank owns (row_of_point ≥ 0)."""
    for s in range(seg.shape[0]):
        for side in range(2):
            r = row_of_point[seg[s, side]]
            if r < 0:
                continue
            f = T[s] if side == 1 else -T[s]
            for k in range(8):
                w = f * N[r, k]
                d = dofs[r, k]
                b3[d, 0] += w * e[s, 0]
                b3[d, 1] += w * e[s, 1]
                b3[d, 2] += w * e[s, 2]


@numba.njit(cache=True)
def _block_values(indptr, seg, weight, K, mask):
    """values[b] = mask[b] ∘ Σ_j weight[j] K[seg[j]] for the node-pair blocks b (CSR rows);
    K and mask flattened to 9 per segment/block (scalar accumulators: 2.7× faster than a 3×3
    temporary, measured)."""
    n = indptr.shape[0] - 1
    values = np.empty((n, 9))
    for b in range(n):
        a0 = a1 = a2 = a3 = a4 = a5 = a6 = a7 = a8 = 0.0
        for j in range(indptr[b], indptr[b + 1]):
            w = weight[j]
            s = seg[j]
            a0 += w * K[s, 0]
            a1 += w * K[s, 1]
            a2 += w * K[s, 2]
            a3 += w * K[s, 3]
            a4 += w * K[s, 4]
            a5 += w * K[s, 5]
            a6 += w * K[s, 6]
            a7 += w * K[s, 7]
            a8 += w * K[s, 8]
        m = mask[b]
        values[b, 0] = a0 * m[0]
        values[b, 1] = a1 * m[1]
        values[b, 2] = a2 * m[2]
        values[b, 3] = a3 * m[3]
        values[b, 4] = a4 * m[4]
        values[b, 5] = a5 * m[5]
        values[b, 6] = a6 * m[6]
        values[b, 7] = a7 * m[7]
        values[b, 8] = a8 * m[8]
    return values


class EmbeddedLines:
    """Segments between embedded points, with a tension law per segment set by the owner."""

    def __init__(self, V, points: np.ndarray, segments: np.ndarray, what: str):
        self.V = V
        self.comm = V.mesh.comm
        self.points = np.ascontiguousarray(points, dtype=np.float64)
        self.segments = np.ascontiguousarray(segments, dtype=np.int64)
        if len(self.segments) == 0:
            raise ValueError(f"no {what} segments")
        self.emb = Embedding(V, self.points, what=what)
        n = len(self.points)
        imap = V.dofmap.index_map
        # every point's 8 global node indices and shape values, known on every rank
        dofs = np.zeros((n, 8), dtype=np.int64)
        shape = np.zeros((n, 8))
        dofs[self.emb.owned] = imap.local_to_global(self.emb.dofs.ravel()).reshape(-1, 8)
        shape[self.emb.owned] = self.emb.N
        self.point_dofs = self.comm.allreduce(dofs, op=MPI.SUM)
        self.point_shape = self.comm.allreduce(shape, op=MPI.SUM)
        self.owned_mask = np.zeros(n, dtype=bool)
        self.owned_mask[self.emb.owned] = True
        self._jacobian_map = None
        self._cache = None
        self._previous = None
        L0 = np.linalg.norm(self.points[self.segments[:, 1]] - self.points[self.segments[:, 0]],
                            axis=1)
        if np.any(L0 <= 0):
            raise ValueError(f"{what}: {int(np.sum(L0 <= 0))} segments have zero length")
        self.rest_length = L0
        self.row_of_point = np.full(n, -1, dtype=np.int64)
        self.row_of_point[self.emb.owned] = np.arange(len(self.emb.owned))
        self._N = np.ascontiguousarray(self.emb.N, dtype=np.float64)
        self._dofs = np.ascontiguousarray(self.emb.dofs, dtype=np.int64)
        self._owned = np.ascontiguousarray(self.emb.owned, dtype=np.int64)

    # ------------------------------------------------------------------ kinematics
    def positions(self, u_local: np.ndarray) -> np.ndarray:
        """x = X + J u for every point, (n, 3), on every rank."""
        if self.comm.size == 1:
            out = self.points.copy()
            _gather(out, self._owned, self._N, self._dofs, u_local.reshape(-1, 3))
            return out
        out = np.zeros((len(self.points), 3))
        _gather(out, self._owned, self._N, self._dofs, u_local.reshape(-1, 3))
        return self.points + self.comm.allreduce(out, op=MPI.SUM)

    def evaluate(self, state: StepState, tension):
        """Segment tensions, directions and tangents at ``state``. The tangent is always
        computed (SNES asks for the Jacobian at the state of the last residual), and the result
        is reused while ``state.version`` is unchanged."""
        if state.version >= 0 and self._cache is not None and self._cache[0] == state.version:
            return self._cache[1]
        result = self._evaluate(state, tension)
        self._cache = (state.version, result)
        return result

    def _evaluate(self, state: StepState, tension):
        x = self.positions(state.u)
        if state.dt is None:
            xn = x
        else:  # u_n is fixed while (t, Δt) is: one step attempt
            key = (state.t, state.dt)
            if self._previous is None or self._previous[0] != key:
                self._previous = (key, self.positions(state.u_n))
            xn = self._previous[1]
        return line_forces(x, xn, self.segments, self.rest_length, state.dt, tension)

    # ------------------------------------------------------------------ residual
    def add_residual(self, b_local: np.ndarray, state: StepState, tension) -> np.ndarray:
        """b += Jᵀ r for the owned points; returns the segment tensions."""
        T, e, _ = self.evaluate(state, tension)
        _add_segment_forces(b_local.reshape(-1, 3), self.segments, T, e, self.row_of_point,
                            self._N, self._dofs)
        return T

    # ------------------------------------------------------------------ Jacobian
    def node_pairs(self) -> tuple[np.ndarray, np.ndarray]:
        """(row, column) global node indices of every block this rank writes."""
        m = self._map()
        return m["rows"], m["cols"]

    def _map(self):
        if self._jacobian_map is not None:
            return self._jacobian_map
        # Segment s couples the nodes of hex(p) and hex(q) through g = N_q − N_p (K_pp = K_qq =
        # K, K_pq = K_qp = −K): its node-level tangent is (g gᵀ) ⊗ K. Nodes shared by both hexes
        # are merged first, so a segment inside one hex touches 8 × 8 node pairs, not 4 × 64.
        # The rank owning the segment's first point writes all of it.
        p, q = self.segments[:, 0], self.segments[:, 1]
        mine = np.flatnonzero(self.owned_mask[p])
        n_nodes = self.V.dofmap.index_map.size_global
        nodes = np.concatenate([self.point_dofs[p[mine]], self.point_dofs[q[mine]]], axis=1)
        g = np.concatenate([-self.point_shape[p[mine]], self.point_shape[q[mine]]], axis=1)
        seg_of = np.repeat(mine, 16)
        pair_key, inv = np.unique(seg_of * n_nodes + nodes.ravel(), return_inverse=True)
        g_merged = np.bincount(inv.reshape(-1), weights=g.ravel(), minlength=len(pair_key))
        seg_m, node_m = pair_key // n_nodes, pair_key % n_nodes
        counts = np.bincount(np.searchsorted(mine, seg_m), minlength=len(mine))
        starts = np.concatenate([[0], np.cumsum(counts)[:-1]])
        rows_l, cols_l, w_l, seg_l = [], [], [], []
        for k in np.unique(counts):
            group = np.flatnonzero(counts == k)
            idx = starts[group][:, None] + np.arange(k)[None, :]  # (m, k)
            nd, gw = node_m[idx], g_merged[idx]
            rows_l.append(np.repeat(nd, k, axis=1).reshape(-1))
            cols_l.append(np.tile(nd, (1, k)).reshape(-1))
            w_l.append((gw[:, :, None] * gw[:, None, :]).reshape(-1))
            seg_l.append(np.repeat(mine[group], k * k))
        rows, cols = np.concatenate(rows_l), np.concatenate(cols_l)
        w, seg = np.concatenate(w_l), np.concatenate(seg_l)
        key = rows * n_nodes + cols
        unique, inverse = np.unique(key, return_inverse=True)
        S = scipy.sparse.csr_matrix((w, (inverse.reshape(-1), seg)),
                                    shape=(len(unique), len(self.segments)))
        urows, ucols = unique // n_nodes, unique % n_nodes
        row_ids, ncol = np.unique(urows, return_counts=True)
        indptr = np.concatenate([[0], np.cumsum(ncol)]).astype(np.int32)
        self._jacobian_map = {
            "S": S, "rows": urows, "cols": ucols, "rowmap": row_ids.astype(np.int32),
            "indptr": indptr, "indices": ucols.astype(np.int32),
            "mask": np.ones((len(unique), 9)),
        }
        return self._jacobian_map

    def set_dirichlet_mask(self, constrained_global: typing.Callable[[np.ndarray], np.ndarray]):
        """Zero rows/columns of constrained dofs: ``constrained_global(nodes)`` -> (n, 3) bool."""
        m = self._map()
        rc = constrained_global(m["rows"])
        cc = constrained_global(m["cols"])
        m["mask"] = ((~rc)[:, :, None] * (~cc)[:, None, :]).reshape(-1, 9).astype(np.float64)

    def add_jacobian(self, A, state: StepState, tension) -> None:
        """A += Jᵀ K J (global indices, ADD; A is not assembled here)."""
        _, _, K = self.evaluate(state, tension)
        m = self._map()
        # petsc4py's blocked IJV takes each 3×3 block's values contiguously (row-major)
        S = m["S"]
        values = _block_values(S.indptr, S.indices, S.data, K.reshape(-1, 9), m["mask"])
        A.setValuesBlockedIJV(m["indptr"], m["indices"], values.reshape(-1),
                              addv=ADD, rowmap=m["rowmap"])
