"""Barycentric embedding of points in the coarse grid (paper Sec. 2.1).

A point p with reference coordinates ξ in hex c follows the grid: its position and velocity are

    x_p = Σ_i N_i(ξ) x_i = (J x)_p,    v_p = (J v)_p,

with N_i the trilinear shape functions of c's nodes, and a force f_p on it acts on the grid as
the virtual-work equivalent nodal forces Jᵀ f (f_i = N_i(ξ) f_p). One :class:`Embedding` holds
many points; models (point loads here; fibers, springs and membranes later) keep one and ask it
for J u and Jᵀ f.

MPI: every point is owned by exactly one rank (the lowest rank that holds it in an owned cell);
that rank evaluates the point and adds its Jᵀ f into its local (owned + ghost) part of the
vector, which the assembler's reverse ghost scatter then sums. J u and Jᵀ f are compiled CSR
gathers (:func:`csr_gather`), shared with :mod:`muscle_fenics.embedded.elements`. Points that lie in
no cell are an error that says how many and where.
"""

from __future__ import annotations

import numba
import numpy as np
from dolfinx.mesh import CellType


@numba.njit(cache=True)
def csr_gather(indptr, indices, data, X, out):
    """out[r] += Σ_j data[j] X[indices[j]] over CSR row r, X and out (·, 3): each row sums in
    registers (a scatter into the few nodes of a coarse grid serialises on its stores: 4×
    slower, measured)."""
    for r in range(indptr.shape[0] - 1):
        a0 = a1 = a2 = 0.0
        for j in range(indptr[r], indptr[r + 1]):
            w = data[j]
            c = indices[j]
            a0 += w * X[c, 0]
            a1 += w * X[c, 1]
            a2 += w * X[c, 2]
        out[r, 0] += a0
        out[r, 1] += a1
        out[r, 2] += a2


class EmbeddingError(ValueError):
    """Points that cannot be embedded in the grid; ``what`` names them."""

    def __init__(self, message: str, what: str = "points"):
        self.what = what
        super().__init__(message)


def _pull_back(xc: np.ndarray, points: np.ndarray, shape_fn, iterations: int = 20):
    """Reference coordinates of ``points`` (n, 3) in cells with geometry nodes ``xc``
    (n, k, 3) and shape functions ``shape_fn`` (trilinear, or a higher-order geometry).

    Newton's method on X(ξ) = Σ N_i(ξ) x_i; exact in one step for parallelepipeds.
    """
    xi = np.full(points.shape, 0.5)
    for _ in range(iterations):
        N, dN = shape_fn(xi)
        r = np.einsum("pn,pnd->pd", N, xc) - points
        Jm = np.einsum("pnk,pnd->pdk", dN, xc)
        step = np.linalg.solve(Jm, r[..., None])[..., 0]
        xi -= step
        if np.max(np.abs(step), initial=0.0) < 1e-14:
            break
    return xi


def q1_shape(xi: np.ndarray):
    """Trilinear shape functions on [0,1]³ in DOLFINx/basix vertex order (x fastest).

    Returns N (n, 8) and dN/dξ (n, 8, 3).
    """
    x, y, z = xi[:, 0], xi[:, 1], xi[:, 2]
    fx = np.stack([1 - x, x], -1)
    fy = np.stack([1 - y, y], -1)
    fz = np.stack([1 - z, z], -1)
    d = np.array([-1.0, 1.0])
    N = np.empty((len(xi), 8))
    dN = np.empty((len(xi), 8, 3))
    for k in range(2):
        for j in range(2):
            for i in range(2):
                n = i + 2 * j + 4 * k
                N[:, n] = fx[:, i] * fy[:, j] * fz[:, k]
                dN[:, n, 0] = d[i] * fy[:, j] * fz[:, k]
                dN[:, n, 1] = fx[:, i] * d[j] * fz[:, k]
                dN[:, n, 2] = fx[:, i] * fy[:, j] * d[k]
    return N, dN


def _geometry_shape(cell_type, n_geo: int):
    """The shape functions (N, dN/dξ) of a higher-order geometry, from basix."""
    import basix

    cell = {CellType.hexahedron: basix.CellType.hexahedron,
            CellType.tetrahedron: basix.CellType.tetrahedron}.get(cell_type)
    degree = {(CellType.hexahedron, 27): 2, (CellType.tetrahedron, 10): 2}.get(
        (cell_type, n_geo))
    if cell is None or degree is None:  # pragma: no cover - not made here
        raise EmbeddingError(f"cannot embed points in {cell_type} cells of {n_geo} nodes")
    element = basix.create_element(basix.ElementFamily.P, cell, degree,
                                   basix.LagrangeVariant.gll_warped)

    def shape(xi):
        if len(xi) == 0:
            return np.zeros((0, n_geo)), np.zeros((0, n_geo, 3))
        t = element.tabulate(1, np.ascontiguousarray(xi))[..., 0]  # (4, n, k)
        return t[0], np.moveaxis(t[1:], 0, -1)

    return shape


def locate(mesh, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(cell, owner) of points (n, 3): the owner is the lowest rank holding the point in one of
    its owned cells (``comm.size``: none does), ``cell`` that rank's lowest such local cell
    (−1 on the other ranks)."""
    import dolfinx.geometry
    from mpi4py import MPI

    comm = mesh.comm
    tdim = mesh.topology.dim
    n_owned = mesh.topology.index_map(tdim).size_local
    tree = dolfinx.geometry.BoundingBoxTree(mesh, tdim)
    candidates = dolfinx.geometry.compute_collisions(tree, points)
    cell = np.full(len(points), -1, dtype=np.int32)
    n_geo = mesh.geometry.dofmap.links(0).size if n_owned else 0
    if n_geo in (8, 4) or n_owned == 0:  # affine-ish cells: DOLFINx's GJK test
        colliding = dolfinx.geometry.compute_colliding_cells(mesh, candidates, points)
        for p in range(len(points)):
            links = colliding.links(p)
            links = links[links < n_owned]
            if len(links):
                cell[p] = links.min()
    else:  # curved cells (GJK needs convex hulls): pull back into each candidate
        cell = _locate_curved(mesh, candidates, points, n_owned, n_geo)
    have = np.where(cell >= 0, comm.rank, comm.size).astype(np.int32)
    owner = np.empty_like(have)
    comm.Allreduce(have, owner, op=MPI.MIN)
    cell[owner != comm.rank] = -1
    return cell, owner


def _locate_curved(mesh, candidates, points, n_owned: int, n_geo: int) -> np.ndarray:
    """The lowest owned cell whose reference coordinates of the point lie in the reference
    cell (to 1e-9), from the bounding-box candidates; −1 where none."""
    shape = _geometry_shape(mesh.topology.cell_type, n_geo)
    gdofs = mesh.geometry.dofmap.array.reshape(-1, n_geo)
    offsets, links = candidates.offsets, candidates.array
    point_of = np.repeat(np.arange(len(points)), np.diff(offsets))
    keep = links < n_owned
    point_of, links = point_of[keep], links[keep]
    cell = np.full(len(points), -1, dtype=np.int32)
    if len(links) == 0:
        return cell
    xi = _pull_back(mesh.geometry.x[gdofs[links]], points[point_of], shape)
    tol = 1e-9
    inside = np.all((xi >= -tol) & (xi <= 1 + tol), axis=1)
    if mesh.topology.cell_type == CellType.tetrahedron:
        inside &= xi.sum(axis=1) <= 1 + tol
    best = np.full(len(points), np.iinfo(np.int32).max, dtype=np.int64)
    np.minimum.at(best, point_of[inside], links[inside])
    found = best < np.iinfo(np.int32).max
    cell[found] = best[found]
    return cell


def shape_values(V, xi: np.ndarray) -> np.ndarray:
    """Values (n, n_shape) of the scalar basis of V's element at reference points xi (n, 3),
    in V's cell-dof order (basix's, which DOLFINx uses)."""
    import basix.ufl_wrapper

    e = V.ufl_element()
    scalar = e.sub_elements()[0] if e.num_sub_elements() else e
    # the basix element FFCx compiles for V (its family's variants: gll_warped Lagrange,
    # Legendre serendipity), so that J uses V's own basis
    element = basix.ufl_wrapper.convert_ufl_element(scalar).element
    if len(xi) == 0:  # basix 0.5 aborts on an empty point set (a rank owning no points)
        return np.zeros((0, element.dim))
    return element.tabulate(0, np.ascontiguousarray(xi, dtype=np.float64))[0, :, :, 0]


class Embedding:
    """Points embedded in the cells of a vector Lagrange space ``V`` (Q1 hexes of the grid, or
    the reference's P1/P2 tetrahedra); ``tolerance`` > 0 also takes points that far outside
    the mesh, in their nearest cell.

    After construction, on each rank: ``owned`` (indices of the points this rank owns),
    ``cells`` (their local cells), ``xi`` (reference coordinates), ``N`` (shape values,
    (n, n_shape): 8 on hexes, 10 on P2 tetrahedra) and ``dofs`` (local block indices of the cell
    nodes, (n, n_shape)).
    """

    def __init__(self, V, points: np.ndarray, what: str = "points", tolerance: float = 0.0):
        import dolfinx.geometry

        mesh = V.mesh
        comm = mesh.comm
        points = np.ascontiguousarray(points, dtype=np.float64).reshape(-1, 3)
        self.n_points = len(points)
        n_owned_cells = mesh.topology.index_map(3).size_local
        cell, owner = locate(mesh, points)
        from mpi4py import MPI

        lost = np.flatnonzero(owner == comm.size)
        if len(lost) and tolerance > 0:
            # within `tolerance` of the mesh (a conforming mesh's chords cut inside the
            # surface): the nearest owned cell takes the point (its ξ extrapolates slightly)
            owned_cells = np.arange(n_owned_cells, dtype=np.int32)
            if n_owned_cells:
                own_tree = dolfinx.geometry.BoundingBoxTree(mesh, 3, owned_cells)
                mid = dolfinx.geometry.create_midpoint_tree(mesh, 3, owned_cells)
                near = dolfinx.geometry.compute_closest_entity(own_tree, mid, mesh, points[lost])
                dist = np.sqrt(dolfinx.geometry.squared_distance(mesh, 3, near, points[lost]))
            else:
                near, dist = np.zeros(len(lost), dtype=np.int32), np.full(len(lost), np.inf)
            best = np.empty_like(dist)
            comm.Allreduce(dist, best, op=MPI.MIN)
            take = (dist == best) & (dist <= tolerance)
            claim = np.where(take, comm.rank, comm.size).astype(np.int32)
            winner = np.empty_like(claim)
            comm.Allreduce(claim, winner, op=MPI.MIN)
            mine = winner == comm.rank
            cell[lost[mine]] = near[mine]
            owner[lost] = winner
            lost = np.flatnonzero(owner == comm.size)
        if len(lost):
            sample = ", ".join(f"({p[0]:.4g}, {p[1]:.4g}, {p[2]:.4g})" for p in points[lost[:3]])
            raise EmbeddingError(
                f"{len(lost)} of {len(points)} {what} lie outside the grid, e.g. at {sample} m"
                + (f" (farther than {tolerance:.3g} m)" if tolerance > 0 else ""), what)
        self.owned = np.flatnonzero(owner == comm.rank)
        self.cells = cell[self.owned]
        cell_type = mesh.topology.cell_type
        n_geo = mesh.geometry.dofmap.links(0).size
        gdofs = mesh.geometry.dofmap.array.reshape(-1, n_geo)
        xc = mesh.geometry.x[gdofs[self.cells]]
        if cell_type == CellType.hexahedron and n_geo == 8:
            self.xi = _pull_back(xc, points[self.owned], q1_shape)
        elif cell_type == CellType.tetrahedron and n_geo == 4:
            # affine: x = x0 + [x1 − x0, x2 − x0, x3 − x0] ξ
            Jm = np.transpose(xc[:, 1:] - xc[:, :1], (0, 2, 1))
            self.xi = np.linalg.solve(Jm, (points[self.owned] - xc[:, 0])[..., None])[..., 0]
        else:  # curved cells (the O-grid reference's 27-node hexes)
            self.xi = _pull_back(xc, points[self.owned], _geometry_shape(cell_type, n_geo))
        self.N = shape_values(V, self.xi)
        n_shape = self.N.shape[1]
        self.dofs = V.dofmap.list.array.reshape(-1, n_shape)[self.cells]
        # J as a sparse (owned points × local nodes) matrix: J u and Jᵀ f are products
        import scipy.sparse

        n_nodes = V.dofmap.index_map.size_local + V.dofmap.index_map.num_ghosts
        rows = np.repeat(np.arange(len(self.owned)), n_shape)
        self.J = scipy.sparse.csr_matrix((self.N.ravel(), (rows, self.dofs.ravel())),
                                         shape=(len(self.owned), n_nodes))
        self.JT = self.J.T.tocsr()

    def positions(self, u_local: np.ndarray) -> np.ndarray:
        """J u for the owned points: displacement of each point from the local dof array
        (blocked, owned + ghost) ``u_local``; shape (n_owned, 3)."""
        out = np.zeros((len(self.owned), 3))
        csr_gather(self.J.indptr, self.J.indices, self.J.data, u_local.reshape(-1, 3), out)
        return out

    def add_forces(self, b_local: np.ndarray, forces: np.ndarray) -> None:
        """b += Jᵀ f for the owned points' forces (n_owned, 3), into the local array."""
        csr_gather(self.JT.indptr, self.JT.indices, self.JT.data,
                   np.ascontiguousarray(forces, dtype=np.float64), b_local.reshape(-1, 3))
