"""Coarse hexahedral grid by surface rasterisation, with per-Gauss-point volume fractions.

A regular lattice of cubes (spacing h, or h = size/n per axis for boxes given [nx, ny, nz]) is
laid over the surface's bounding box, centred on it. Each hex is split into the 2×2×2 octants
that belong to its 2×2×2 Gauss points (each Gauss point ξ = 1/2 ± 1/(2√3) lies in one octant
and carries weight |hex|/8, the octant's volume). The volume fraction of Gauss point g is the
fraction of s³ stratified samples of its octant that lie inside the surface, split by tissue
(muscle belly or tendon, from the geometry), so that

    ∫ φ dx ≈ Σ_cells Σ_g φ_g |hex|/8 = material volume,

and empty parts of a hex carry no energy. Hexes with no material sample are dropped. For an
integer target the spacing is chosen so that the number of kept hexes is closest to it.

The kept hexes become a DOLFINx mesh (built on rank 0, distributed by DOLFINx); the fractions
are held in Quadrature functions (degree 2: 8 values per hex in basix point order) and their
cell means in DG0 functions (for the one-point volumetric integral, see forms/).
"""

from __future__ import annotations

import typing
from dataclasses import dataclass

import numpy as np

from muscle_fenics.surface import Surface

QUADRATURE_DEGREE = 2
"""2×2×2 Gauss points on hexes; the measure of every fraction-weighted integral uses it."""

TISSUES = ("muscle", "tendon")


@dataclass(frozen=True, slots=True)
class Raster:
    """The rasterised lattice (identical on every rank).

    ``cells``: (n, 3) integer lattice indices of the kept hexes; ``fractions``: (n, 8, 2)
    volume fraction of each octant (index 4 ix + 2 iy + iz) per tissue (muscle, tendon).
    """

    origin: np.ndarray
    spacing: np.ndarray
    shape: tuple[int, int, int]
    cells: np.ndarray
    fractions: np.ndarray

    @property
    def n_cells(self) -> int:
        return len(self.cells)

    @property
    def hex_volume(self) -> float:
        return float(np.prod(self.spacing))

    @property
    def material_volume(self) -> float:
        return float(self.fractions.sum() * self.hex_volume / 8.0)

    def lookup(self) -> np.ndarray:
        """Lattice index (flattened) -> row in ``cells`` (-1 where no hex was kept)."""
        table = np.full(int(np.prod(self.shape)), -1, dtype=np.int64)
        table[np.ravel_multi_index(self.cells.T, self.shape)] = np.arange(self.n_cells)
        return table


def _octant_samples(samples: int) -> np.ndarray:
    """Reference positions in [0,1]³ of the stratified samples, shape (8, s³, 3)."""
    m = (np.arange(samples) + 0.5) / samples * 0.5
    sub = np.stack(np.meshgrid(m, m, m, indexing="ij"), axis=-1).reshape(-1, 3)
    corners = np.array([[ix, iy, iz] for ix in (0, 1) for iy in (0, 1) for iz in (0, 1)]) * 0.5
    return corners[:, None, :] + sub[None, :, :]


def _lattice(lo, hi, h, x_planes=None) -> tuple[np.ndarray, np.ndarray, tuple[int, int, int]]:
    """Cubes of size h centred on the box [lo, hi]; with ``x_planes = (x_a, x_b)`` the x
    spacing is instead (x_b − x_a)/n_b (n_b ≈ (x_b − x_a)/h cells) and x_a, x_b are node
    planes, so that no hex straddles those planes (the tendon–belly junctions)."""
    extent = hi - lo
    n = np.maximum(1, np.ceil(extent / h - 1e-9).astype(int))
    origin = 0.5 * (lo + hi) - 0.5 * n * h
    spacing = np.full(3, float(h))
    if x_planes is not None:
        x_a, x_b = x_planes
        n_b = max(1, int(round((x_b - x_a) / h)))
        hx = (x_b - x_a) / n_b
        n_lo = int(np.ceil((x_a - lo[0]) / hx - 1e-9))
        n_hi = int(np.ceil((hi[0] - x_b) / hx - 1e-9))
        origin[0] = x_a - n_lo * hx
        spacing[0] = hx
        n[0] = n_lo + n_b + n_hi
    return origin, spacing, tuple(int(k) for k in n)


def _crossed_cells(surface, origin, spacing, shape) -> np.ndarray:
    """Mask of lattice hexes that a surface triangle's bounding box touches (conservative:
    every hex the surface passes through is marked)."""
    v, t = surface.vertices, surface.triangles
    tri = v[t]  # (m, 3, 3)
    shape_a = np.asarray(shape)
    i0 = np.clip(np.floor((tri.min(axis=1) - origin) / spacing).astype(np.int64), 0, shape_a - 1)
    i1 = np.clip(np.floor((tri.max(axis=1) - origin) / spacing).astype(np.int64), 0, shape_a - 1)
    span = i1 - i0 + 1
    counts = span.prod(axis=1)
    which = np.repeat(np.arange(len(t)), counts)
    local = np.arange(counts.sum()) - np.repeat(np.cumsum(counts) - counts, counts)
    sx, sy = span[which, 0], span[which, 1]
    ijk = i0[which] + np.stack([local % sx, (local // sx) % sy, local // (sx * sy)], axis=1)
    mask = np.zeros(int(np.prod(shape)), dtype=bool)
    mask[np.ravel_multi_index(ijk.T, shape)] = True
    return mask


def _fractions(surface, tissue_of, origin, spacing, shape, samples):
    """Per-octant, per-tissue fractions for every lattice hex: (N, 8, 2).

    Hexes the surface does not cross are wholly inside or outside: one inside test at the
    centre decides; only crossed hexes get the inside test at every sample. The tissue test
    is made at every sample of every material hex.
    """
    ijk = np.stack(np.meshgrid(*(np.arange(k) for k in shape), indexing="ij"), -1).reshape(-1, 3)
    crossed = _crossed_cells(surface, origin, spacing, shape)
    full = ~crossed
    full[full] = surface.inside(origin + (ijk[full] + 0.5) * spacing)
    ref = _octant_samples(samples)  # (8, S, 3)
    n_s = ref.shape[1]
    out = np.zeros((len(ijk), 8, 2))
    todo = np.flatnonzero(crossed | full)
    block = max(1, 400_000 // (8 * n_s))
    for start in range(0, len(todo), block):
        rows = todo[start:start + block]
        flat = (origin + (ijk[rows][:, None, None, :] + ref[None]) * spacing).reshape(-1, 3)
        inside = np.repeat(full[rows], 8 * n_s)
        test = ~inside
        inside[test] = surface.inside(flat[test])
        tendon = np.zeros_like(inside)
        tendon[inside] = tissue_of(flat[inside])
        inside = inside.reshape(len(rows), 8, n_s)
        tendon = tendon.reshape(len(rows), 8, n_s)
        out[rows, :, 0] = (inside & ~tendon).mean(axis=2)
        out[rows, :, 1] = tendon.mean(axis=2)
    return ijk, out


def rasterise(
    surface: Surface,
    cells: int | tuple[int, int, int],
    samples: int,
    tissue_of: typing.Callable[[np.ndarray], np.ndarray],
    x_planes: tuple[float, float] | None = None,
) -> Raster:
    """Rasterise ``surface`` into hexes.

    ``cells``: target number of hexes, or (nx, ny, nz) to lay exactly that lattice on the
    bounding box. ``tissue_of(points)`` returns True where a material point is tendon.
    ``x_planes``: two x positions that must be node planes (see :func:`_lattice`).
    """
    lo, hi = surface.bounds
    if isinstance(cells, tuple):
        spacing = (hi - lo) / np.asarray(cells, dtype=np.float64)
        origin, shape = lo.copy(), tuple(int(c) for c in cells)
    else:
        h = _choose_spacing(surface, int(cells), lo, hi, x_planes)
        origin, spacing, shape = _lattice(lo, hi, h, x_planes)
    ijk, frac = _fractions(surface, tissue_of, origin, spacing, shape, samples)
    keep = frac.sum(axis=(1, 2)) > 0
    return Raster(origin, spacing, shape, ijk[keep], frac[keep])


def _count_cells(surface, lo, hi, h, x_planes) -> int:
    origin, spacing, shape = _lattice(lo, hi, h, x_planes)
    _, frac = _fractions(surface, lambda p: np.zeros(len(p), bool), origin, spacing, shape, 2)
    return int(np.count_nonzero(frac.sum(axis=(1, 2)) > 0))


def _choose_spacing(surface, target, lo, hi, x_planes=None) -> float:
    """The cube size whose kept-hex count is closest to ``target`` (a scan)."""
    h0 = (surface.volume / target) ** (1.0 / 3.0)
    candidates = h0 * np.geomspace(0.6, 1.6, 28)
    counts = np.array([_count_cells(surface, lo, hi, h, x_planes) for h in candidates])
    best = int(np.argmin(np.abs(counts - target) + 1e-6 * np.arange(len(counts))))
    return float(candidates[best])


class Grid:
    """The DOLFINx hex mesh of a :class:`Raster` with its fraction functions.

    ``phi[t]``: Quadrature function (8 values per hex) of tissue t's volume fraction;
    ``phi_cell[t]``: DG0 function of its cell mean (the one-point volumetric integral).
    """

    reference_centroid = np.array([[0.5, 0.5, 0.5]])

    def __init__(self, comm, raster: Raster):
        import dolfinx
        import ufl

        self.comm = comm
        self.raster = raster
        self.mesh = _build_mesh(comm, raster)
        mesh = self.mesh
        qe = ufl.FiniteElement(
            "Quadrature", mesh.ufl_cell(), degree=QUADRATURE_DEGREE, quad_scheme="default"
        )
        self.Q = dolfinx.fem.FunctionSpace(mesh, qe)
        self.DG0 = dolfinx.fem.FunctionSpace(mesh, ("DG", 0))
        self.phi = {t: dolfinx.fem.Function(self.Q, name=f"phi_{t}") for t in TISSUES}
        self.phi_cell = {t: dolfinx.fem.Function(self.DG0, name=f"phi_cell_{t}") for t in TISSUES}
        rows, octant = self._cell_rows_and_octants()
        n_local = len(rows)
        for k, t in enumerate(TISSUES):
            values = raster.fractions[rows[:, None], octant, k]  # (local cells, 8 points)
            dofs = self.Q.dofmap.list.array.reshape(-1, 8)[:n_local]
            self.phi[t].x.array[dofs] = values
            self.phi[t].x.scatter_forward()
            self.phi_cell[t].x.array[self.DG0.dofmap.list.array[:n_local]] = values.mean(axis=1)
            self.phi_cell[t].x.scatter_forward()

    def _cell_rows_and_octants(self) -> tuple[np.ndarray, np.ndarray]:
        """For each local (owned + ghost) cell: its raster row, and for each basix quadrature
        point the octant of the lattice hex it falls in (robust to any node reordering)."""
        import basix

        mesh, r = self.mesh, self.raster
        n_local = mesh.topology.index_map(3).size_local + mesh.topology.index_map(3).num_ghosts
        gdofs = mesh.geometry.dofmap.array.reshape(-1, 8)[:n_local]
        xc = mesh.geometry.x[gdofs]  # (c, 8, 3)
        points, _ = basix.make_quadrature(basix.CellType.hexahedron, QUADRATURE_DEGREE)
        shape = basix.create_element(
            basix.ElementFamily.P, basix.CellType.hexahedron, 1
        ).tabulate(0, points)[0, :, :, 0]  # (8 points, 8 nodes)
        xq = np.einsum("qn,cnd->cqd", shape, xc)
        centre = xc.mean(axis=1)
        ijk = np.floor((centre - r.origin) / r.spacing).astype(np.int64)
        rows = r.lookup()[np.ravel_multi_index(ijk.T, r.shape)]
        if np.any(rows < 0):  # pragma: no cover - would be a bug in mesh construction
            raise RuntimeError("a mesh cell does not match a rasterised hex")
        local = (xq - (r.origin + ijk * r.spacing)[:, None, :]) / r.spacing > 0.5
        octant = 4 * local[..., 0] + 2 * local[..., 1] + local[..., 2]
        return rows, octant

    def material_volume(self, tissue: str | None = None) -> float:
        """∫ φ dx over the mesh (all tissues, or one), reduced over ranks."""
        import dolfinx
        import ufl

        dx = ufl.dx(metadata={"quadrature_degree": QUADRATURE_DEGREE})
        phi = sum(self.phi[t] for t in TISSUES) if tissue is None else self.phi[tissue]
        local = dolfinx.fem.assemble_scalar(dolfinx.fem.form(phi * dx))
        return self.comm.allreduce(local)


def _build_mesh(comm, raster: Raster):
    import dolfinx
    import ufl

    if comm.rank == 0:
        corners = np.array([[i, j, k] for k in (0, 1) for j in (0, 1) for i in (0, 1)])
        node_ijk = (raster.cells[:, None, :] + corners[None]).reshape(-1, 3)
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
