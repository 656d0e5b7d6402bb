"""Outputs of a run: forces.csv (flushed every step), summary.json, fields.xdmf (+ fields.h5d/).

``fibers.xdmf`` (when the scene has fibers): the fibers as a line mesh in the reference
configuration with the displacement of each point and the tension of each segment (N) per
output step (XDMF with inline XML data, written by meshio on rank 0).

``forces.csv`` columns: time_s, activation, tendon_force_N (x reaction at the insertion end,
x max, positive in tension), origin_force_N (the same at x min), newton_iterations,
ksp_iterations, dt_s, substeps. ``fields.xdmf``: displacement u (m, at the vertices), the
maximum principal Green–Lagrange strain per cell (evaluated at its centre) and averaged at
the vertices, at every output step, and the volume fraction per cell (cell mean over its
Gauss points). The XDMF files are time series that survive a kill (muscle_fenics/run/series.py):
an index and an append-only binary file, the index naming only steps completely written.

Only rank 0 writes the CSV and JSON files; the series are written collectively.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
from mpi4py import MPI

from muscle_fenics.core.files import OutputError, collectively, write_atomically
from muscle_fenics.run.series import SeriesWriter

FORCE_COLUMNS = (
    "time_s",
    "activation",
    "tendon_force_N",
    "origin_force_N",
    "newton_iterations",
    "ksp_iterations",
    "dt_s",
    "substeps",
)


STO_COLUMNS = (("time", "time_s"), ("activation", "activation"),
               ("tendon_force", "tendon_force_N"), ("origin_force", "origin_force_N"))
"""forces.sto: OpenSim's labels and the forces.csv columns they hold (N, s)."""


LOAD_COLUMNS = ("time_s", "load_scale", "load_N", "load_displacement_m")
"""loads.csv: the load scale s(t), the applied load and its work-conjugate displacement
(muscle_fenics/physics/boundary.py: Boundary.load_point)."""


class RowsWriter:
    """A CSV of ``columns``, one row per accepted step, flushed as the run goes (rank 0).
    ``resume_rows``: continue the file of an interrupted run after its first ``resume_rows``
    rows (the later ones are dropped)."""

    def __init__(self, path: Path, columns: tuple[str, ...], comm,
                 resume_rows: int | None = None):
        self.rank = comm.rank
        self.comm = comm
        self.path = Path(path)
        self.columns = columns
        self.kept: list[str] = []
        self.file = None
        collectively(comm, lambda: self._open(resume_rows), self.path)

    def _open(self, resume_rows: int | None) -> None:
        if self.rank != 0:
            return
        header = ",".join(self.columns)
        if resume_rows is not None:  # checkpoint.load checked that the rows are there
            lines = self.path.read_text().splitlines()
            self.kept = lines[1: 1 + resume_rows]
        write_atomically(self.path, "\n".join([header, *self.kept]) + "\n")
        self.file = open(self.path, "a")

    def row(self, values: dict) -> None:
        """Append a row (collective: a failed write ends the run on every rank)."""
        for key in self.columns:
            if isinstance(values[key], float) and not math.isfinite(values[key]):
                raise ValueError(f"refusing to write a non-finite {key} = {values[key]}")
        collectively(self.comm, lambda: self._append(values), self.path)

    def _append(self, values: dict) -> None:
        if self.file:
            self.file.write(",".join(_fmt(values[k]) for k in self.columns) + "\n")
            self.file.flush()

    def close(self) -> None:
        if self.file:
            file, self.file = self.file, None
            file.close()


class ForcesWriter(RowsWriter):
    """forces.csv, one row per accepted step, flushed as the run goes; at close, the same
    rows as an OpenSim storage file ``forces.sto`` (muscle_fenics/signals/opensim.py) beside
    it."""

    def __init__(self, path: Path, comm, resume_rows: int | None = None):
        super().__init__(path, FORCE_COLUMNS, comm, resume_rows)
        index = [FORCE_COLUMNS.index(k) for _, k in STO_COLUMNS]
        self.rows: list[list[float]] = [[float(line.split(",")[i]) for i in index]
                                        for line in self.kept]

    def row(self, values: dict) -> None:
        super().row(values)
        if self.file:
            self.rows.append([float(values[k]) for _, k in STO_COLUMNS])

    def close(self) -> None:
        """forces.csv closed, forces.sto written (collective)."""
        from muscle_fenics.signals.opensim import write_sto

        def finish():
            if self.file:
                super(ForcesWriter, self).close()
                write_sto(self.path.with_suffix(".sto"), "muscle_fenics tendon force",
                          [label for label, _ in STO_COLUMNS],
                          np.array(self.rows).reshape(-1, 4),
                          "units: s, N; activation in [0, 1]")

        collectively(self.comm, finish, self.path.with_suffix(".sto"))


def _fmt(v) -> str:
    return f"{v:.10g}" if isinstance(v, float) else str(v)


def write_summary(path: Path, summary: dict, comm) -> None:
    """summary.json, written atomically (a temporary file renamed); non-finite numbers become
    null (NaN is not JSON) and are named under ``non_finite``."""
    if comm.rank == 0:
        bad: list[str] = []
        clean = _finite(summary, "", bad)
        if bad:
            clean["non_finite"] = bad
        text = json.dumps(clean, indent=2, sort_keys=True, allow_nan=False) + "\n"
        try:
            write_atomically(path, text)
        except OutputError:  # no room for a second copy: over the reserved one, in place
            if not path.exists() or path.stat().st_size < len(text.encode()):
                raise
            with open(path, "r+") as f:
                f.write(text)
                f.truncate()


SUMMARY_RESERVE = 65536
"""Bytes summary.json holds while the run goes (a provisional summary padded with spaces),
so that the final one fits where the disk has filled meanwhile."""


def reserve_summary(path: Path, comm, scene: str) -> None:
    """A provisional summary.json (status ``running``) of :data:`SUMMARY_RESERVE` bytes."""
    if comm.rank == 0:
        text = json.dumps({"status": "running", "scene": scene,
                           "message": "the run is going (or ended without a summary: killed)"},
                          indent=2)
        write_atomically(path, text + " " * max(SUMMARY_RESERVE - len(text) - 1, 0) + "\n")


def _finite(value, key: str, bad: list):
    if isinstance(value, dict):
        return {k: _finite(v, f"{key}.{k}" if key else str(k), bad) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_finite(v, f"{key}[{i}]", bad) for i, v in enumerate(value)]
    if isinstance(value, float) and not math.isfinite(value):
        bad.append(key)
        return None
    return value


class FieldsWriter:
    """fields.xdmf (+ fields.h5d/, muscle_fenics/run/series.py): displacement and max principal
    Green–Lagrange strain (per cell, and averaged at the vertices) per output step, and the
    volume fraction per cell (static).

    Meshes of linear geometry (the grid, the tetrahedra) are written from each rank's owned
    vertices and cells (MPI-IO); the displacement as P1 (interpolated from P2). The curved
    O-grid's fields are written on its hexes' vertices (exact nodal values; the cells drawn
    straight), gathered to rank 0. ``resume_until``: reopen the series of an interrupted run,
    cut after that time."""

    def __init__(self, path: Path, grid, u, resume_until: float | None = None):
        import basix
        import dolfinx
        import ufl

        mesh = grid.mesh
        self.u = u
        self.comm = mesh.comm
        F = ufl.Identity(3) + ufl.grad(u)
        self._F = dolfinx.fem.Expression(F, grid.reference_centroid)
        imap = mesh.topology.index_map(3)
        self.n_cells = imap.size_local
        self._cells = np.arange(imap.size_local + imap.num_ghosts, dtype=np.int32)
        dofs = grid.DG0.dofmap.list.array[: len(self._cells)]
        fraction = sum(f.x.array for f in grid.phi_cell.values())[dofs][: self.n_cells]
        self.linear = mesh.geometry.cmap.degree == 1
        if self.linear:
            name = mesh.topology.cell_name()
            cell = getattr(basix.CellType, name)
            self._F_vertices = dolfinx.fem.Expression(F, basix.geometry(cell))
            self.V1 = dolfinx.fem.FunctionSpace(mesh, ("Lagrange", 1))
            self.u_out = u
            if u.function_space.ufl_element().degree() != 1:
                self.u_out = dolfinx.fem.Function(
                    dolfinx.fem.VectorFunctionSpace(mesh, ("Lagrange", 1)), name="displacement")
            if not np.array_equal(self.u_out.function_space.dofmap.list.array,
                                  self.V1.dofmap.list.array):
                raise RuntimeError("the P1 vector and scalar spaces number their nodes apart")
            n_v = len(basix.geometry(cell))
            self._vdofs = self.V1.dofmap.list.array.reshape(-1, n_v)[: self.n_cells]
            vmap = self.V1.dofmap.index_map
            self.n_nodes = vmap.size_local
            cells = vmap.local_to_global(self._vdofs.ravel()).reshape(-1, n_v)
            cell_type = "hexahedron" if name == "hexahedron" else "tetra"
            if cell_type == "hexahedron":
                cells = cells[:, VTK_HEX]
            points = self.V1.tabulate_dof_coordinates()[: self.n_nodes]
            self.gather = None
        else:
            self.gather = _VertexGather(mesh, u.function_space)
            points, cells = self.gather.mesh()
            fraction = self.gather.cells(fraction)
            cell_type = "hexahedron"
        if resume_until is None:
            self.series = SeriesWriter(path, self.comm, points, cells, cell_type,
                                       {"volume_fraction": ("Cell", fraction)})
        else:
            self.series = SeriesWriter.reopen(path, self.comm, resume_until)

    def max_principal_strain(self) -> np.ndarray:
        """Largest eigenvalue of E = ½(FᵀF − I) at each local cell centre."""
        F = self._F.eval(self._cells).reshape(-1, 3, 3)
        E = 0.5 * (np.einsum("cki,ckj->cij", F, F) - np.eye(3))
        return np.linalg.eigvalsh(E)[:, -1]

    def write(self, t: float) -> None:
        values = self.max_principal_strain()[: self.n_cells]
        ok = np.all(np.isfinite(values)) and np.all(np.isfinite(self.u.x.array))
        if not self.comm.allreduce(bool(ok), op=MPI.LAND):
            raise ValueError(f"refusing to write non-finite fields at t = {t}")
        name = "max_principal_green_lagrange_strain"
        if self.gather is not None:
            self.series.write(t, {"displacement": self.gather.nodes(self.u.x.array)},
                              {name: self.gather.cells(values)})
            return
        if self.u_out is not self.u:
            self.u_out.interpolate(self.u)
        disp = self.u_out.x.array.reshape(-1, 3)[: self.n_nodes]
        self.series.write(t, {"displacement": disp,
                              name + "_nodal": self._nodal_strain()[: self.n_nodes]},
                          {name: values})

    def _nodal_strain(self) -> np.ndarray:
        """Max principal E at the vertices, averaged over the owned cells around each (sums and
        counts gathered across ranks)."""
        import dolfinx
        import dolfinx.la

        n = len(self._vdofs)
        F = self._F_vertices.eval(np.arange(n, dtype=np.int32)).reshape(n, -1, 3, 3)
        E = 0.5 * (np.einsum("cvki,cvkj->cvij", F, F) - np.eye(3))
        e = np.linalg.eigvalsh(E)[..., -1]
        f, count = dolfinx.fem.Function(self.V1), dolfinx.fem.Function(self.V1)
        np.add.at(f.x.array, self._vdofs.ravel(), e.ravel())
        np.add.at(count.x.array, self._vdofs.ravel(), 1.0)
        for g in (f, count):
            g.x.scatter_reverse(dolfinx.la.ScatterMode.add)
            g.x.scatter_forward()
        return f.x.array / np.maximum(count.x.array, 1.0)

    def close(self) -> None:
        self.series.close()


VTK_HEX = np.array([0, 1, 3, 2, 4, 5, 7, 6])
"""DOLFINx's (tensor-order) hexahedron vertices in VTK order."""


class _VertexGather:
    """A curved hex mesh's corner vertices, their displacements and the cell values, gathered
    to rank 0 (the others give empty blocks)."""

    def __init__(self, mesh, V):
        self.comm = mesh.comm
        n_owned = mesh.topology.index_map(3).size_local
        n_geo = mesh.geometry.dofmap.links(0).size
        geo = mesh.geometry.dofmap.array.reshape(-1, n_geo)[:n_owned, :8]
        self.dofs = V.dofmap.list.array.reshape(-1, V.dofmap.dof_layout.num_dofs)[:n_owned, :8]
        ids = np.asarray(mesh.geometry.input_global_indices, dtype=np.int64)[geo]
        data = self.comm.gather((ids, mesh.geometry.x[geo]), root=0)
        self._points, self._cells = np.zeros((0, 3)), np.zeros((0, 8), dtype=np.int64)
        if self.comm.rank == 0:
            ids = np.concatenate([d[0] for d in data])
            x = np.concatenate([d[1] for d in data]).reshape(-1, 3)
            unique, first, inverse = np.unique(ids.ravel(), return_index=True,
                                               return_inverse=True)
            self.n_points = len(unique)
            self.point_of = inverse
            self._points = x[first]
            self._cells = inverse.reshape(-1, 8)[:, VTK_HEX]

    def mesh(self) -> tuple[np.ndarray, np.ndarray]:
        return self._points, self._cells

    def cells(self, values: np.ndarray) -> np.ndarray:
        data = self.comm.gather(values, root=0)
        return np.concatenate(data) if self.comm.rank == 0 else np.zeros(0)

    def nodes(self, u_local: np.ndarray) -> np.ndarray:
        data = self.comm.gather(u_local.reshape(-1, 3)[self.dofs], root=0)
        if self.comm.rank != 0:
            return np.zeros((0, 3))
        point = np.zeros((self.n_points, 3))
        point[self.point_of] = np.concatenate(data).reshape(-1, 3)
        return point


class EmbeddedWriter:
    """An embedded model's own mesh over time (muscle_fenics/run/series.py; rank 0 holds the
    data): its points' displacements and one cell value per element, ``value_name`` in the
    file, ``evaluation`` its key in the step report's evaluations (zeros at the initial state).
    fibers.xdmf: polylines with the segment tension (N); membrane.xdmf: the aponeurosis
    triangles with their strain energy (J)."""

    def __init__(self, path: Path, elements, cell_type: str, value_name: str, evaluation: str,
                 comm, resume_until: float | None = None):
        self.elements = elements
        self.value_name = value_name
        self.evaluation = evaluation
        self.comm = comm
        if resume_until is not None:
            self.series = SeriesWriter.reopen(path, comm, resume_until)
            return
        root = comm.rank == 0
        self.series = SeriesWriter(
            path, comm, elements.points if root else np.zeros((0, 3)),
            elements.elements if root else np.zeros((0, elements.elements.shape[1])),
            cell_type)

    def write(self, t: float, u_local: np.ndarray, evaluations: dict[str, np.ndarray]) -> None:
        """The state u_local at t with its step report's ``evaluations`` ({}: zeros)."""
        disp = self.elements.positions(u_local) - self.elements.points  # collective
        values = np.asarray(evaluations.get(self.evaluation, np.zeros(len(self.elements.elements))),
                            dtype=np.float64)
        ok = bool(np.all(np.isfinite(disp)) and np.all(np.isfinite(values)))
        if not self.comm.allreduce(ok, op=MPI.LAND):
            raise ValueError(f"refusing to write non-finite {self.value_name} data at t = {t}")
        root = self.comm.rank == 0
        self.series.write(t, {"displacement": disp if root else np.zeros((0, 3))},
                          {self.value_name: values if root else np.zeros(0)})

    def close(self) -> None:
        self.series.close()
