"""Coarse hexahedral grid by surface rasterisation, with volume fractions at the Gauss points.

A regular lattice of cubes (spacing h, or h = size/n per axis for boxes given [nx, ny, nz];
with ``aspect`` a < 1 boxes a h × h × h, shorter along the muscle's x axis) is laid over the
surface's bounding box, centred on it and shifted by ``offset`` cell fractions. A tensor
Gauss rule of m points per direction splits each hex into m³ sub-boxes, the box of point g
spanning the cumulated Gauss weights on each side of it, so that its volume is the point's
weight w_g |hex| (m = 2: the 8 octants of the 2×2×2 rule). The volume fraction φ_g of Gauss
point g is the share of s³ stratified samples of its sub-box that lie inside the surface,
split by tissue (muscle belly or tendon), so that

    ∫ φ dx ≈ Σ_cells Σ_g φ_g w_g |hex| = material volume,

and empty parts of a hex carry no energy. Hexes with no material sample are dropped. For an
integer target the spacing is chosen (on the unshifted lattice) so that the number of kept
hexes is closest to it. A raster holds the fractions of every rule it was asked for (the
deviatoric and the volumetric rule of the discretisation, see
muscle_fenics/discretise/discretisation.py).

The kept hexes become a DOLFINx mesh (built on rank 0, distributed by DOLFINx); fractions
live in Quadrature functions (m³ values per hex in basix point order) and their cell means in
DG0 functions.
"""

from __future__ import annotations

import hashlib
import typing
from dataclasses import dataclass

import numpy as np

from muscle_fenics.embedded.embedding import q1_shape
from muscle_fenics.model.surface import Surface

TISSUES = ("muscle", "tendon")


def rule_degree(m: int) -> int:
    """The basix/UFL quadrature degree whose hexahedral Gauss–Jacobi rule has m points per
    direction (basix takes (degree + 2) // 2 points)."""
    return 2 * (m - 1)


def gauss_1d(m: int) -> tuple[np.ndarray, np.ndarray]:
    """Gauss–Legendre points and weights on [0, 1] (m points)."""
    x, w = np.polynomial.legendre.leggauss(m)
    return 0.5 * (x + 1.0), 0.5 * w


def _subbox_samples(m: int, samples: int) -> np.ndarray:
    """Reference positions in [0,1]³ of the stratified samples of the m³ sub-boxes, shape
    (m³, s³, 3); sub-box (ix, iy, iz) has index (ix m + iy) m + iz and spans the cumulated
    Gauss weights around its point."""
    _, w = gauss_1d(m)
    edges = np.concatenate([[0.0], np.cumsum(w)])
    edges[-1] = 1.0
    t = (np.arange(samples) + 0.5) / samples
    axis = [edges[i] + t * (edges[i + 1] - edges[i]) for i in range(m)]  # (m, s)
    out = np.empty((m, m, m, samples ** 3, 3))
    for ix in range(m):
        for iy in range(m):
            for iz in range(m):
                g = np.stack(np.meshgrid(axis[ix], axis[iy], axis[iz], indexing="ij"), -1)
                out[ix, iy, iz] = g.reshape(-1, 3)
    return out.reshape(m ** 3, samples ** 3, 3)


def gauss_points(m: int) -> np.ndarray:
    """The m³ Gauss points in [0, 1]³, in sub-box order."""
    x, _ = gauss_1d(m)
    return np.stack(np.meshgrid(x, x, x, indexing="ij"), -1).reshape(-1, 3)


def subbox_weights(m: int) -> np.ndarray:
    """Gauss weight (volume share of the hex) of each sub-box, (m³,), in sub-box order."""
    _, w = gauss_1d(m)
    return np.einsum("i,j,k->ijk", w, w, w).ravel()


def subbox_index(m: int, xi: np.ndarray) -> np.ndarray:
    """The sub-box of reference points xi (..., 3) in [0,1]³."""
    _, w = gauss_1d(m)
    inner = np.cumsum(w)[:-1]
    i = np.searchsorted(inner, xi, side="right")
    return (i[..., 0] * m + i[..., 1]) * m + i[..., 2]


@dataclass(frozen=True, slots=True)
class Raster:
    """The rasterised lattice (identical on every rank).

    ``cells``: (n, 3) integer lattice indices of the kept hexes; ``fractions[m]``: (n, m³, 2)
    volume fraction of each sub-box of the m-point rule per tissue (muscle, tendon).
    """

    origin: np.ndarray
    spacing: np.ndarray
    shape: tuple[int, int, int]
    cells: np.ndarray
    fractions: dict[int, np.ndarray]
    node_shift: np.ndarray | None = None
    """(nx + 1, ny + 1, nz + 1, 3) move of the lattice's nodes (the layers fitted to the
    sheets, muscle_fenics/discretise/fitting.py), or None: the regular lattice."""

    @property
    def n_cells(self) -> int:
        return len(self.cells)

    @property
    def hex_volume(self) -> float:
        return float(np.prod(self.spacing))

    @property
    def rules(self) -> tuple[int, ...]:
        return tuple(sorted(self.fractions))

    def cell_fractions(self, m: int | None = None) -> np.ndarray:
        """(n, 2): each hex's material fraction per tissue from the m-point rule (default: the
        finest held)."""
        m = max(self.rules) if m is None else m
        v = self.point_volumes(m)
        return np.einsum("cgt,cg->ct", self.fractions[m], v) / v.sum(axis=1)[:, None]

    def point_volumes(self, m: int) -> np.ndarray:
        """(n, m³) the volume w_g det J(ξ_g) of each Gauss point of the m-point rule in each
        kept hex (the regular lattice: w_g |hex|), in sub-box order."""
        w = subbox_weights(m)
        if self.node_shift is None:
            return np.tile(w * self.hex_volume, (self.n_cells, 1))
        corners = _corners(self.origin, self.spacing, self.node_shift, self.cells)
        return w * _trilinear(corners, gauss_points(m))[1]


    def material_volume_of(self, tissue: int | None = None, m: int | None = None) -> float:
        m = max(self.rules) if m is None else m
        f = self.fractions[m]
        f = f.sum(axis=2) if tissue is None else f[:, :, tissue]
        return float(np.sum(f * self.point_volumes(m)))

    @property
    def material_volume(self) -> float:
        return self.material_volume_of()

    def lookup(self) -> np.ndarray:
        """Lattice index (flattened) -> row in ``cells`` (-1 where no hex was kept)."""
        table = np.full(int(np.prod(self.shape)), -1, dtype=np.int64)
        table[np.ravel_multi_index(self.cells.T, self.shape)] = np.arange(self.n_cells)
        return table


CORNERS = np.array([[i, j, k] for k in (0, 1) for j in (0, 1) for i in (0, 1)])
"""The lattice offsets of a hex's 8 nodes (corner c = i + 2 j + 4 k)."""


def _trilinear(corners: np.ndarray, xi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Positions (n, q, 3) and Jacobian determinants (n, q) of the trilinear maps of hexes
    with ``corners`` (n, 8, 3) at reference points ``xi`` (q, 3) in [0, 1]³."""
    N, dN = q1_shape(xi)  # the corner order of CORNERS (x fastest)
    x = np.einsum("qn,cnd->cqd", N, corners)
    jac = np.einsum("qne,cnd->cqde", dN, corners)
    return x, np.linalg.det(jac)


def _corners(origin, spacing, node_shift, ijk: np.ndarray) -> np.ndarray:
    """(n, 8, 3) node positions of lattice hexes ``ijk`` (corner c = i + 2 j + 4 k), moved by
    ``node_shift`` (None: the regular lattice)."""
    nodes = ijk[:, None, :] + CORNERS[None]
    x = origin + nodes * spacing
    if node_shift is not None:
        x = x + node_shift[nodes[..., 0], nodes[..., 1], nodes[..., 2]]
    return x


def _lattice(lo, hi, h, x_planes=None, offset=(0.0, 0.0, 0.0), aspect: float = 1.0
             ) -> tuple[np.ndarray, np.ndarray, tuple[int, int, int]]:
    """Boxes of size (a h, h, h) (a = ``aspect``: cubes for a = 1, thinner along the
    muscle's x axis for a < 1) centred on the box [lo, hi], then shifted by −offset·size
    (offset in cell fractions, [0, 1)), with one more cell along each shifted axis so that the
    box stays covered; with ``x_planes = (x_a, x_b)`` the x spacing is instead (x_b − x_a)/n_b
    (n_b ≈ (x_b − x_a)/(a h) cells) and x_a, x_b are node planes, so that no hex straddles
    those planes (the tendon–belly junctions). A belly shorter than a h/2 cannot be spanned by
    node planes without cells much thinner than a h: the lattice is then not aligned."""
    size = np.array([aspect * h, h, h], dtype=np.float64)
    if x_planes is not None and x_planes[1] - x_planes[0] < 0.5 * size[0]:
        x_planes = None
    extent = hi - lo
    off = np.asarray(offset, dtype=np.float64)
    n = np.maximum(1, np.ceil(extent / size - 1e-9).astype(int))
    origin = 0.5 * (lo + hi) - 0.5 * n * size - off * size
    n = n + (off > 0)
    spacing = size
    if x_planes is not None:
        x_a, x_b = x_planes
        n_b = max(1, int(round((x_b - x_a) / size[0])))
        hx = (x_b - x_a) / n_b
        n_lo = int(np.ceil((x_a - lo[0]) / hx - 1e-9))
        n_hi = int(np.ceil((hi[0] - x_b) / hx - 1e-9))
        origin[0] = x_a - n_lo * hx - off[0] * hx
        spacing[0] = hx
        n[0] = n_lo + n_b + n_hi + (off[0] > 0)
    return origin, spacing, tuple(int(k) for k in n)


def _crossed_cells(surface, origin, spacing, shape) -> np.ndarray:
    """Mask of lattice hexes that a surface triangle's bounding box touches (conservative:
    every hex the surface passes through is marked)."""
    box_lo, box_hi = surface.triangle_boxes()
    shape_a = np.asarray(shape)
    i0 = np.clip(np.floor((box_lo - origin) / spacing).astype(np.int64), 0, shape_a - 1)
    i1 = np.clip(np.floor((box_hi - origin) / spacing).astype(np.int64), 0, shape_a - 1)
    span = i1 - i0 + 1
    counts = span.prod(axis=1)
    which = np.repeat(np.arange(len(box_lo)), counts)
    local = np.arange(counts.sum()) - np.repeat(np.cumsum(counts) - counts, counts)
    sx, sy = span[which, 0], span[which, 1]
    ijk = i0[which] + np.stack([local % sx, (local // sx) % sy, local // (sx * sy)], axis=1)
    mask = np.zeros(int(np.prod(shape)), dtype=bool)
    mask[np.ravel_multi_index(ijk.T, shape)] = True
    return mask


def _fractions(surface, tissue_of, origin, spacing, shape, samples, m, node_shift=None):
    """Per-sub-box, per-tissue fractions of the m-point rule for every lattice hex:
    (N, m³, 2), with the lattice indices (N, 3).

    Hexes the surface does not cross are wholly inside or outside: one inside test at the
    centre decides; only crossed hexes get the inside test at every sample. The tissue test
    is made at every sample of every material hex. Hexes with moved nodes (``node_shift``)
    are sampled through their trilinear map and always tested sample by sample; their
    fraction at Gauss point g is the sub-box's material volume (the samples weighted by the
    map's Jacobian) over w_g det J(ξ_g), so that the quadrature integrates it exactly.
    """
    ijk = np.stack(np.meshgrid(*(np.arange(k) for k in shape), indexing="ij"), -1).reshape(-1, 3)
    crossed = _crossed_cells(surface, origin, spacing, shape)
    moved = np.zeros(len(ijk), dtype=bool)
    if node_shift is not None:
        moved_node = np.any(node_shift != 0.0, axis=-1)
        moved = np.any(moved_node[tuple((ijk[:, None, :] + CORNERS[None]).T)].T, axis=1)
        crossed |= moved
    full = ~crossed
    full[full] = surface.inside(origin + (ijk[full] + 0.5) * spacing)
    ref = _subbox_samples(m, samples)  # (m³, S, 3)
    n_b, n_s = ref.shape[:2]
    out = np.zeros((len(ijk), n_b, 2))
    todo = np.flatnonzero(crossed | full)
    block = max(1, 400_000 // (n_b * n_s))
    for start in range(0, len(todo), block):
        rows = todo[start:start + block]
        flat = (origin + (ijk[rows][:, None, None, :] + ref[None]) * spacing).reshape(-1, 3)
        weight = np.ones((len(rows), n_b, n_s))
        bent = moved[rows]
        if np.any(bent):
            corners = _corners(origin, spacing, node_shift, ijk[rows][bent])
            x, det = _trilinear(corners, ref.reshape(-1, 3))
            flat = flat.reshape(len(rows), -1, 3)
            flat[bent] = x
            flat = flat.reshape(-1, 3)
            at_points = _trilinear(corners, gauss_points(m))[1]  # (bent, m³)
            weight[bent] = det.reshape(-1, n_b, n_s) / at_points[:, :, None]
        inside = np.repeat(full[rows], n_b * n_s)
        test = ~inside
        inside[test] = surface.inside(flat[test])
        tendon = np.zeros_like(inside)
        tendon[inside] = tissue_of(flat[inside])
        inside = inside.reshape(len(rows), n_b, n_s)
        tendon = tendon.reshape(len(rows), n_b, n_s)
        out[rows, :, 0] = (weight * (inside & ~tendon)).mean(axis=2)
        out[rows, :, 1] = (weight * tendon).mean(axis=2)
    return ijk, out


def rasterise(
    surface: Surface,
    cells: int | tuple[int, int, int],
    samples: int,
    tissue_of: typing.Callable[[np.ndarray], np.ndarray],
    x_planes: tuple[float, float] | None = None,
    offset: tuple[float, float, float] = (0.0, 0.0, 0.0),
    rules: tuple[int, ...] = (2,),
    pinned: tuple[tuple[int, float], ...] = (),
    aspect: float = 1.0,
    fit: typing.Callable[[np.ndarray, np.ndarray, tuple[int, int, int]], np.ndarray] | None
    = None,
) -> Raster:
    """Rasterise ``surface`` into hexes.

    ``cells``: target number of hexes, or (nx, ny, nz) to lay exactly that lattice on the
    bounding box. ``tissue_of(points)`` returns True where a material point is tendon.
    ``x_planes``: two x positions that must be node planes (see :func:`_lattice`);
    ``offset``: the lattice shift in cell fractions (see :func:`_lattice`); ``rules``: the
    Gauss rules (points per direction) to compute fractions for; the first decides which
    hexes hold material; ``pinned``: (axis, coordinate) pairs, axis 1 or 2, whose coordinate
    must be a node plane: the lattice's shift along that axis is chosen for it (replacing
    ``offset``'s entry; an integer target's spacing is kept); ``aspect``: the hexes' x edge
    over their y and z edges (an integer target); ``fit(origin, spacing, shape)``: the move
    of the lattice's nodes (muscle_fenics/discretise/fitting.py), applied before the fractions
    are sampled.
    """
    lo, hi = surface.bounds
    if isinstance(cells, tuple):
        spacing = (hi - lo) / np.asarray(cells, dtype=np.float64)
        origin, shape = lo.copy(), tuple(int(c) for c in cells)
    else:
        # the spacing is chosen on the unshifted lattice: an offset moves the lattice, it
        # does not change its resolution
        h = _choose_spacing(surface, int(cells), lo, hi, x_planes, aspect)
        if pinned:
            unshifted, _, _ = _lattice(lo, hi, h, x_planes, aspect=aspect)
            offset = list(offset)
            for axis, c in pinned:
                offset[axis] = float(((unshifted[axis] - c) / h) % 1.0)
                offset[axis] = 0.0 if offset[axis] > 1.0 - 1e-9 else offset[axis]
        origin, spacing, shape = _lattice(lo, hi, h, x_planes, tuple(offset), aspect)
    shift = None if fit is None else fit(origin, spacing, shape)
    if shift is not None and not np.any(shift):
        shift = None
    fractions = {}
    for m in rules:
        ijk, fractions[m] = _fractions(surface, tissue_of, origin, spacing, shape, samples, m,
                                       shift)
    keep = fractions[rules[0]].sum(axis=(1, 2)) > 0
    return Raster(origin, spacing, shape, ijk[keep], {m: f[keep] for m, f in fractions.items()},
                  shift)


def _count_cells(surface, lo, hi, h, x_planes, aspect=1.0) -> int:
    origin, spacing, shape = _lattice(lo, hi, h, x_planes, aspect=aspect)
    _, frac = _fractions(surface, lambda p: np.zeros(len(p), bool), origin, spacing, shape, 2, 2)
    return int(np.count_nonzero(frac.sum(axis=(1, 2)) > 0))


_SPACINGS: dict[bytes, float] = {}
"""The scan's results of this process, by the digest of its inputs: the scan is ≈ 40 % of a
scene's build, and a process (a study, the test suite) builds the same scenes many times."""


def _choose_spacing(surface, target, lo, hi, x_planes=None, aspect=1.0) -> float:
    """The transverse size h (hexes of a h × h × h) whose kept-hex count is closest to
    ``target`` (a scan; remembered for the same surface and arguments)."""
    digest = hashlib.sha1()
    for a in (surface.vertices, surface.triangles, lo, hi,
              np.asarray(x_planes if x_planes is not None else [], dtype=np.float64),
              np.array([target, aspect], dtype=np.float64)):
        digest.update(np.ascontiguousarray(a).tobytes())
    key = digest.digest()
    if key not in _SPACINGS:
        if len(_SPACINGS) > 256:
            _SPACINGS.clear()
        _SPACINGS[key] = _scan_spacing(surface, target, lo, hi, x_planes, aspect)
    return _SPACINGS[key]


def _scan_spacing(surface, target, lo, hi, x_planes, aspect) -> float:
    h0 = (surface.volume / (aspect * target)) ** (1.0 / 3.0)
    candidates = h0 * np.geomspace(0.6, 1.6, 28)
    counts = np.array([_count_cells(surface, lo, hi, h, x_planes, aspect)
                       for h in candidates])
    best = int(np.argmin(np.abs(counts - target) + 1e-6 * np.arange(len(counts))))
    return float(candidates[best])


class Grid:
    """The DOLFINx hex mesh of a :class:`Raster` with its fraction functions.

    ``phi[m][t]``: Quadrature function (m³ values per hex, the m-point rule, degree
    :func:`rule_degree`) of tissue t's volume fraction, for every rule of the raster;
    ``phi_cell[t]``: DG0 function of its cell mean (the one-point rule, and the output).
    """

    reference_centroid = np.array([[0.5, 0.5, 0.5]])

    def __init__(self, comm, raster: Raster):
        import dolfinx
        import ufl

        self.comm = comm
        self.raster = raster
        self.mesh = _build_mesh(comm, raster)
        mesh = self.mesh
        self.DG0 = dolfinx.fem.FunctionSpace(mesh, ("DG", 0))
        self.phi: dict[int, dict[str, dolfinx.fem.Function]] = {}
        rows, xq = self._cell_rows_and_points()
        if raster.node_shift is not None:
            _bend(mesh, raster)
        n_local = len(rows)
        for m in raster.rules:
            qe = ufl.FiniteElement("Quadrature", mesh.ufl_cell(), degree=rule_degree(m),
                                   quad_scheme="default")
            Q = dolfinx.fem.FunctionSpace(mesh, qe)
            box = subbox_index(m, xq[m])  # (local cells, m³)
            dofs = Q.dofmap.list.array.reshape(-1, m ** 3)[:n_local]
            self.phi[m] = {}
            for k, t in enumerate(TISSUES):
                f = dolfinx.fem.Function(Q, name=f"phi_{t}")
                f.x.array[dofs] = raster.fractions[m][rows[:, None], box, k]
                f.x.scatter_forward()
                self.phi[m][t] = f
        cell = raster.cell_fractions()
        self.phi_cell = {}
        for k, t in enumerate(TISSUES):
            f = dolfinx.fem.Function(self.DG0, name=f"phi_cell_{t}")
            f.x.array[self.DG0.dofmap.list.array[:n_local]] = cell[rows, k]
            f.x.scatter_forward()
            self.phi_cell[t] = f

    def _cell_rows_and_points(self) -> tuple[np.ndarray, dict[int, np.ndarray]]:
        """For each local (owned + ghost) cell: its raster row, and for every rule the lattice
        reference coordinates of the cell's basix quadrature points (robust to any node
        reordering by DOLFINx)."""
        import basix

        mesh, r = self.mesh, self.raster
        n_local = mesh.topology.index_map(3).size_local + mesh.topology.index_map(3).num_ghosts
        gdofs = mesh.geometry.dofmap.array.reshape(-1, 8)[:n_local]
        xc = mesh.geometry.x[gdofs]  # (c, 8, 3)
        centre = xc.mean(axis=1)
        ijk = np.floor((centre - r.origin) / r.spacing).astype(np.int64)
        rows = r.lookup()[np.ravel_multi_index(ijk.T, r.shape)]
        if np.any(rows < 0):  # pragma: no cover - would be a bug in mesh construction
            raise RuntimeError("a mesh cell does not match a rasterised hex")
        q1 = basix.create_element(basix.ElementFamily.P, basix.CellType.hexahedron, 1)
        xq = {}
        for m in r.rules:
            points, _ = basix.make_quadrature(basix.CellType.hexahedron, rule_degree(m))
            shape = q1.tabulate(0, points)[0, :, :, 0]  # (points, 8 nodes)
            x = np.einsum("qn,cnd->cqd", shape, xc)
            xq[m] = (x - (r.origin + ijk * r.spacing)[:, None, :]) / r.spacing
        return rows, xq

    def material_volume(self, tissue: str | None = None, m: int | None = None) -> float:
        """∫ φ dx over the mesh (all tissues, or one) with the m-point rule's fractions
        (default: the finest), reduced over ranks."""
        import dolfinx
        import ufl

        m = max(self.raster.rules) if m is None else m
        dx = ufl.dx(domain=self.mesh, metadata={"quadrature_degree": rule_degree(m)})
        phi = self.phi[m]
        f = sum(phi[t] for t in TISSUES) if tissue is None else phi[tissue]
        from muscle_fenics.core.petsc import JIT_PARAMS

        local = dolfinx.fem.assemble_scalar(dolfinx.fem.form(f * dx, jit_params=JIT_PARAMS))
        return self.comm.allreduce(local)


def _bend(mesh, raster: Raster) -> None:
    """Move the mesh's nodes (on the lattice) by the raster's fitted node shift."""
    x = mesh.geometry.x
    node = np.rint((x - raster.origin) / raster.spacing).astype(np.int64)
    x += raster.node_shift[node[:, 0], node[:, 1], node[:, 2]]


def _build_mesh(comm, raster: Raster):
    import dolfinx
    import ufl

    if comm.rank == 0:
        node_ijk = (raster.cells[:, None, :] + CORNERS[None]).reshape(-1, 3)
        node_shape = tuple(s + 1 for s in raster.shape)
        keys = np.ravel_multi_index(node_ijk.T, node_shape)
        unique, inverse = np.unique(keys, return_inverse=True)
        x = raster.origin + np.stack(np.unravel_index(unique, node_shape), -1) * raster.spacing
        topology = inverse.reshape(-1, 8).astype(np.int64)
    else:
        x = np.zeros((0, 3))
        topology = np.zeros((0, 8), dtype=np.int64)
    domain = ufl.Mesh(ufl.VectorElement("Lagrange", "hexahedron", 1))
    return dolfinx.mesh.create_mesh(comm, topology, x, domain)
