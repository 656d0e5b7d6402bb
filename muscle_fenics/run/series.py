"""Time series of a mesh's point and cell data that survive a kill: an XDMF 3 index and one
append-only raw binary file.

``NAME.xdmf`` is the index (XML); ``NAME.bin`` holds little-endian float64 / int64 arrays
back to back. The mesh (points, cells) and the static arrays are written once at the start of
the .bin file; each step appends its arrays, and only then is the index rewritten (a
temporary file renamed over the old one), so the index names only arrays that are completely
on disk. A run killed at any moment (SIGKILL included) leaves every step before the one being
written readable, by ParaView's XDMF readers and by :func:`read_series` (numpy only).

Distributed arrays are written collectively with MPI-IO: each rank gives its contiguous block
of the global array (its owned rows, in rank order); the global row offset of a rank is the
exclusive prefix sum of the row counts. Arrays gathered on one rank are the special case in
which the other ranks give zero rows.

A resumed run (:meth:`SeriesWriter.reopen`) keeps the steps at t <= the checkpoint's time,
truncates the binary file after the last array they name and appends from there.
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from mpi4py import MPI

TOPOLOGY = {"hexahedron": ("Hexahedron", 8), "tetra": ("Tetrahedron", 4),
            "triangle": ("Triangle", 3), "line": ("Polyline", 2)}
"""meshio-style cell type → (XDMF TopologyType, nodes per element); vertex order is VTK's."""

STATIC = "muscle_fenics_static_arrays"
"""The index's Information element naming the arrays written once (shown at every step)."""

_DTYPES = {"f": ("Float", np.dtype("<f8")), "i": ("Int", np.dtype("<i8"))}


@dataclass(frozen=True, slots=True)
class Item:
    """One array in the binary file: byte offset, global shape, kind ('f' or 'i')."""

    seek: int
    shape: tuple[int, ...]
    kind: str

    @property
    def nbytes(self) -> int:
        return int(np.prod(self.shape)) * 8

    def xml(self, bin_name: str) -> str:
        data_type, _ = _DTYPES[self.kind]
        dims = " ".join(str(d) for d in self.shape)
        return (f'<DataItem Format="Binary" DataType="{data_type}" Precision="8" '
                f'Endian="Little" Seek="{self.seek}" Dimensions="{dims}">{bin_name}</DataItem>')


@dataclass(frozen=True, slots=True)
class Step:
    t: float
    arrays: tuple[tuple[str, str, Item], ...]
    """(name, 'Node' | 'Cell', item)."""


class SeriesWriter:
    """See the module docstring. ``points`` (n_local, 3) and ``cells`` (m_local, k; global
    point indices, VTK order) are this rank's blocks; ``static`` arrays (name → (center,
    local block)) are written once and shown at every step."""

    def __init__(self, path: Path, comm, points: np.ndarray, cells: np.ndarray,
                 cell_type: str, static: dict | None = None):
        self._open(path, comm, fresh=True)
        self.cell_type = cell_type
        self.steps: list[Step] = []
        self.end = 0
        self.geometry = self._append(np.asarray(points, dtype=np.float64).reshape(-1, 3), "f")
        n_nodes = TOPOLOGY[cell_type][1]
        self.topology = self._append(np.asarray(cells, dtype=np.int64).reshape(-1, n_nodes), "i")
        self.static = tuple((name, center, self._append(np.asarray(a, dtype=np.float64), "f"))
                            for name, (center, a) in (static or {}).items())
        self._write_index()

    @classmethod
    def reopen(cls, path: Path, comm, until: float) -> SeriesWriter:
        """The series of an interrupted run, cut after the last step at t <= ``until``; the
        next :meth:`write` appends after it."""
        self = cls.__new__(cls)
        index = read_index(Path(path))
        self.cell_type = index.cell_type
        self.geometry, self.topology, self.static = index.geometry, index.topology, index.static
        self.steps = [s for s in index.steps if s.t <= until + 1e-12 * max(abs(until), 1.0)]
        items = [self.geometry, self.topology] + [it for _, _, it in self.static]
        items += [it for s in self.steps for _, _, it in s.arrays]
        self.end = max(it.seek + it.nbytes for it in items)
        self._open(path, comm, fresh=False)
        self.file.Set_size(self.end)
        self._write_index()
        return self

    def _open(self, path: Path, comm, fresh: bool) -> None:
        self.path = Path(path)
        self.bin = self.path.with_suffix(".bin")
        self.comm = comm
        self._mesh_xml: str | None = None
        self._rendered: list[str] = []
        if fresh and comm.rank == 0:
            self.bin.unlink(missing_ok=True)
        comm.barrier()
        self.file = MPI.File.Open(comm, str(self.bin), MPI.MODE_WRONLY | MPI.MODE_CREATE)

    def _append(self, local: np.ndarray, kind: str) -> Item:
        """Write this rank's block of a global array at the end of the file (collective)."""
        dtype = _DTYPES[kind][1]
        local = np.ascontiguousarray(local, dtype=dtype)
        cols = local.shape[1:]
        row_bytes = int(np.prod(cols, dtype=np.int64)) * 8
        rows = self.comm.allreduce(len(local))
        before = self.comm.exscan(len(local)) or 0
        self.file.Write_at_all(self.end + before * row_bytes, local)
        item = Item(self.end, (rows, *cols), kind)
        self.end += rows * row_bytes
        return item

    def write(self, t: float, point_data: dict | None = None, cell_data: dict | None = None
              ) -> None:
        """Append one step (collective): name → this rank's block."""
        arrays = []
        for center, data in (("Node", point_data or {}), ("Cell", cell_data or {})):
            for name, a in data.items():
                arrays.append((name, center, self._append(np.asarray(a, dtype=np.float64),
                                                          "f")))
        self.comm.Barrier()  # every rank's block is on disk before the index names it
        self.steps.append(Step(float(t), tuple(arrays)))
        self._write_index()

    def _write_index(self) -> None:
        """Rewrite the index (rank 0): the steps' XML is rendered once each and kept, so a
        rewrite costs one write of the file, not a rendering of every step again."""
        if self.comm.rank != 0:
            return
        b = self.bin.name
        if self._mesh_xml is None:
            topo, per = TOPOLOGY[self.cell_type]
            self._mesh_xml = (
                f'<Topology TopologyType="{topo}" NumberOfElements="{self.topology.shape[0]}" '
                f'NodesPerElement="{per}">{self.topology.xml(b)}</Topology>'
                f'<Geometry GeometryType="XYZ">{self.geometry.xml(b)}</Geometry>'
                + "".join(_attribute(n, c, it, b) for n, c, it in self.static))
        for k in range(len(self._rendered), len(self.steps)):
            st = self.steps[k]
            self._rendered.append(
                f'<Grid Name="step_{k}" GridType="Uniform"><Time Value="{st.t!r}"/>'
                + self._mesh_xml + "".join(_attribute(n, c, it, b) for n, c, it in st.arrays)
                + "</Grid>\n")
        grids = self._rendered or [  # the mesh alone, until the first step
            f'<Grid Name="mesh" GridType="Uniform">{self._mesh_xml}</Grid>\n']
        names = ",".join(n for n, _, _ in self.static)
        tmp = self.path.with_name(self.path.name + ".tmp")
        tmp.write_text('<?xml version="1.0"?>\n<Xdmf Version="3.0"><Domain>\n'
                       f'<Grid Name="{self.path.stem}" GridType="Collection" '
                       f'CollectionType="Temporal">\n'
                       f'<Information Name="{STATIC}" Value="{names}"/>\n'
                       + "".join(grids) + "</Grid></Domain></Xdmf>\n")
        tmp.replace(self.path)

    def close(self) -> None:
        if self.file is not None:
            self.file.Close()
            self.file = None


def _attribute(name: str, center: str, item: Item, bin_name: str) -> str:
    kind = {1: "Scalar", 3: "Vector"}.get(int(np.prod(item.shape[1:], dtype=np.int64)),
                                          "Matrix")
    return (f'<Attribute Name="{name}" AttributeType="{kind}" Center="{center}">'
            f"{item.xml(bin_name)}</Attribute>")


@dataclass(frozen=True, slots=True)
class Index:
    cell_type: str
    geometry: Item
    topology: Item
    static: tuple
    steps: list


def read_index(path: Path) -> Index:
    """The items an index names (see :class:`SeriesWriter`)."""
    collection = ET.parse(path).getroot().find("Domain").find("Grid")
    info = [e.get("Value") for e in collection.findall("Information") if e.get("Name") == STATIC]
    static_names = set(filter(None, info[0].split(","))) if info else set()
    first = collection.find("Grid")
    grids = [g for g in collection.findall("Grid") if g.find("Time") is not None]
    topo = first.find("Topology")
    cell_type = {v[0]: k for k, v in TOPOLOGY.items()}[topo.get("TopologyType")]
    geometry = _item(first.find("Geometry").find("DataItem"))
    topology = _item(topo.find("DataItem"))
    per_step = [[(a.get("Name"), a.get("Center"), _item(a.find("DataItem")))
                 for a in g.findall("Attribute")] for g in [first, *grids]]
    static = tuple(a for a in per_step[0] if a[0] in static_names)
    per_step = per_step[1:]
    steps = [Step(float(g.find("Time").get("Value")),
                  tuple(a for a in s if a[0] not in static_names))
             for g, s in zip(grids, per_step, strict=True)]
    return Index(cell_type, geometry, topology, static, steps)


def _item(e) -> Item:
    kind = "i" if e.get("DataType") == "Int" else "f"
    shape = tuple(int(d) for d in e.get("Dimensions").split())
    return Item(int(e.get("Seek", "0")), shape, kind)


@dataclass(frozen=True, slots=True)
class Series:
    """A series as read back: mesh, times and per step {name: array} of point and cell data
    (static arrays appear in every step)."""

    points: np.ndarray
    cells: np.ndarray
    cell_type: str
    times: np.ndarray
    point_data: list
    cell_data: list


def read_series(path: Path) -> Series:
    """Read a series written by :class:`SeriesWriter` (numpy only)."""
    path = Path(path)
    index = read_index(path)
    raw = np.memmap(path.with_suffix(".bin"), dtype=np.uint8, mode="r")

    def load(item: Item) -> np.ndarray:
        dtype = _DTYPES[item.kind][1]
        end = item.seek + item.nbytes
        if end > len(raw):
            raise ValueError(f"{path}: an array ends at byte {end}, after the end of the "
                             f"binary file ({len(raw)} bytes)")
        return np.frombuffer(raw[item.seek:end], dtype=dtype).reshape(item.shape).copy()

    point_data, cell_data = [], []
    static = [(n, c, load(it)) for n, c, it in index.static]
    for s in index.steps:
        arrays = static + [(n, c, load(it)) for n, c, it in s.arrays]
        point_data.append({n: a for n, c, a in arrays if c == "Node"})
        cell_data.append({n: a for n, c, a in arrays if c == "Cell"})
    return Series(load(index.geometry), load(index.topology), index.cell_type,
                  np.array([s.t for s in index.steps]), point_data, cell_data)
