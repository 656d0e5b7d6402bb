"""Time series of a mesh's point and cell data that survive a kill: an XDMF 3 index and one
HDF5 file per step, which ParaView and meshio both read.

``NAME.xdmf`` is the index (XML). The folder ``NAME.h5d/`` beside it holds ``mesh.h5`` (the
points, the cells and the static arrays, written once) and ``step_KKKKKK.h5`` for step K (its
arrays). A step's file is written and closed before the index is rewritten to name it (a
temporary file renamed over the old one), so the index names only complete files: a run
killed at any moment (SIGKILL included) leaves every step it names readable. The index's
items are ``HDF`` references relative to the index (``NAME.h5d/step_000003.h5:/u``), which
meshio resolves against the index's folder, so the series opens from any working folder
(``meshio.xdmf.TimeSeriesReader``), and :func:`read_series` reads it back (h5py).

Distributed arrays: each rank gives its contiguous block of the global array (its owned rows,
in rank order). With an MPI-enabled h5py (Debian's ``python3-h5py-mpi``, chosen by h5py
under mpirun) every rank writes its own block into the step's file (MPI-IO, the row offset of
a rank the exclusive prefix sum of the row counts); with a serial h5py the blocks are
gathered to rank 0, which writes. Arrays gathered on one rank are the case in which the other
ranks give zero rows. A run of N output steps writes N + 1 files per series.

A resumed run (:meth:`SeriesWriter.reopen`) keeps the steps at t <= the checkpoint's time,
removes the files of later steps and appends from there.
"""

from __future__ import annotations

import errno
import os
import re
import shutil
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

import h5py
import numpy as np

from muscle_fenics.core.files import collectively, write_atomically

TOPOLOGY = {"hexahedron": ("Hexahedron", 8), "tetra": ("Tetrahedron", 4),
            "triangle": ("Triangle", 3), "line": ("Polyline", 2)}
"""meshio-style cell type → (XDMF TopologyType, nodes per element); vertex order is VTK's."""

STATIC = "muscle_fenics_static_arrays"
"""The index's Information element naming the arrays written once (shown at every step)."""

_DTYPES = {"f": ("Float", np.dtype("<f8")), "i": ("Int", np.dtype("<i8"))}
MESH = "mesh.h5"


def data_folder(path: Path) -> Path:
    """The folder of a series' HDF5 files, beside its index."""
    path = Path(path)
    return path.with_name(path.stem + ".h5d")


def _step_file(k: int) -> str:
    return f"step_{k:06d}.h5"


@dataclass(frozen=True, slots=True)
class Item:
    """One array: its HDF5 file (relative to the data folder), dataset, global shape, kind
    ('f' or 'i')."""

    file: str
    dataset: str
    shape: tuple[int, ...]
    kind: str

    def xml(self, folder: str) -> str:
        data_type, _ = _DTYPES[self.kind]
        dims = " ".join(str(d) for d in self.shape)
        return (f'<DataItem Format="HDF" DataType="{data_type}" Precision="8" '
                f'Dimensions="{dims}">{folder}/{self.file}:/{self.dataset}</DataItem>')


@dataclass(frozen=True, slots=True)
class Step:
    t: float
    arrays: tuple[tuple[str, str, Item], ...]
    """(name, 'Node' | 'Cell', item)."""


def _write_h5(path: Path, comm, arrays: list[tuple[str, np.ndarray, str]]) -> list[Item]:
    """Write ``arrays`` (dataset name, this rank's block, kind) into the new file ``path``
    (collective); returns their items (global shapes)."""
    blocks = []
    for name, local, kind in arrays:
        local = np.ascontiguousarray(local, dtype=_DTYPES[kind][1])
        rows = comm.allreduce(len(local))
        before = comm.exscan(len(local)) or 0
        blocks.append((name, local, kind, rows, before))
    items = [Item(path.name, name, (rows, *local.shape[1:]), kind)
             for name, local, kind, rows, _ in blocks]
    def write():
        room(path, sum(local.nbytes for _, local, _, _, _ in blocks) * (
            comm.size if comm.size > 1 and not h5py.get_config().mpi else 1))
        if comm.size == 1:
            with h5py.File(path, "w") as f:
                for name, local, _, _, _ in blocks:
                    f.create_dataset(name, data=local)
        elif h5py.get_config().mpi:
            with h5py.File(path, "w", driver="mpio", comm=comm) as f:
                for (name, local, kind, _, before), item in zip(blocks, items, strict=True):
                    d = f.create_dataset(name, item.shape, dtype=_DTYPES[kind][1])
                    if len(local):
                        d[before:before + len(local)] = local
        elif comm.rank == 0:
            with h5py.File(path, "w") as f:
                for (name, local, *_), parts in zip(blocks, gathered, strict=True):
                    f.create_dataset(name, data=np.concatenate(parts).reshape(
                        (-1, *local.shape[1:])))

    gathered = None
    if comm.size > 1 and not h5py.get_config().mpi:
        gathered = [comm.gather(local, root=0) for _, local, _, _, _ in blocks]
    # the file is complete and closed before the index names it; a failed write is every
    # rank's error (the collective is the barrier)
    collectively(comm, write, path)
    return items


H5_OVERHEAD = 65536
"""Bytes an HDF5 step file needs beyond its arrays (headers, B-trees; measured: ≈ 6 kB)."""


def room(path: Path, nbytes: int) -> None:
    """Refuse (ENOSPC, before HDF5 starts) a file of ``nbytes`` where the disk has not the
    room: HDF5 left by a failed write can crash the interpreter at exit (measured: a
    segmentation fault after ENOSPC inside a step file)."""
    need = int(1.1 * nbytes) + H5_OVERHEAD
    if shutil.disk_usage(path.parent).free < need:
        raise OSError(errno.ENOSPC, f"{os.strerror(errno.ENOSPC)} (a step file needs "
                      f"{need} bytes)", str(path))


class SeriesWriter:
    """See the module docstring. ``points`` (n_local, 3) and ``cells`` (m_local, k; global
    point indices, VTK order) are this rank's blocks; ``static`` arrays (name → (center,
    local block)) are written once and shown at every step."""

    def __init__(self, path: Path, comm, points: np.ndarray, cells: np.ndarray,
                 cell_type: str, static: dict | None = None):
        self._open(path, comm)
        if comm.rank == 0:
            shutil.rmtree(self.folder, ignore_errors=True)
            self.folder.mkdir(parents=True)
        comm.barrier()
        self.cell_type = cell_type
        self.steps: list[Step] = []
        n_nodes = TOPOLOGY[cell_type][1]
        static = static or {}
        items = _write_h5(self.folder / MESH, comm, [
            ("geometry", np.asarray(points, dtype=np.float64).reshape(-1, 3), "f"),
            ("topology", np.asarray(cells, dtype=np.int64).reshape(-1, n_nodes), "i"),
            *((name, np.asarray(a, dtype=np.float64), "f") for name, (_, a) in static.items())])
        self.geometry, self.topology = items[0], items[1]
        self.static = tuple((name, center, it)
                            for (name, (center, _)), it in zip(static.items(), items[2:],
                                                               strict=True))
        self._write_index()

    @classmethod
    def reopen(cls, path: Path, comm, until: float) -> SeriesWriter:
        """The series of an interrupted run, cut after the last step at t <= ``until``; the
        next :meth:`write` appends after it."""
        self = cls.__new__(cls)
        self._open(path, comm)
        index = read_index(self.path)
        self.cell_type = index.cell_type
        self.geometry, self.topology, self.static = index.geometry, index.topology, index.static
        self.steps = [s for s in index.steps if s.t <= until + 1e-12 * max(abs(until), 1.0)]
        self._write_index()
        if comm.rank == 0:  # the files of the dropped steps (and of one being written)
            kept = {it.file for s in self.steps for _, _, it in s.arrays} | {MESH}
            for f in self.folder.glob("step_*.h5"):
                if f.name not in kept:
                    f.unlink()
        comm.barrier()
        return self

    def _open(self, path: Path, comm) -> None:
        self.path = Path(path)
        self.folder = data_folder(self.path)
        self.comm = comm
        self._mesh_xml: str | None = None
        self._rendered: list[str] = []

    def write(self, t: float, point_data: dict | None = None, cell_data: dict | None = None
              ) -> None:
        """Append one step (collective): name → this rank's block."""
        named = [(name, center, np.asarray(a, dtype=np.float64))
                 for center, data in (("Node", point_data or {}), ("Cell", cell_data or {}))
                 for name, a in data.items()]
        items = _write_h5(self.folder / _step_file(len(self.steps)), self.comm,
                          [(name, a, "f") for name, _, a in named])
        self.steps.append(Step(float(t), tuple((name, center, it) for (name, center, _), it
                                               in zip(named, items, strict=True))))
        collectively(self.comm, self._write_index, self.path)

    def _write_index(self) -> None:
        """Rewrite the index (rank 0): the steps' XML is rendered once each and kept, so a
        rewrite costs one write of the file, not a rendering of every step again."""
        if self.comm.rank != 0:
            return
        d = self.folder.name
        if self._mesh_xml is None:
            topo, per = TOPOLOGY[self.cell_type]
            self._mesh_xml = (
                f'<Topology TopologyType="{topo}" NumberOfElements="{self.topology.shape[0]}" '
                f'NodesPerElement="{per}">{self.topology.xml(d)}</Topology>'
                f'<Geometry GeometryType="XYZ">{self.geometry.xml(d)}</Geometry>'
                + "".join(_attribute(n, c, it, d) for n, c, it in self.static))
        for k in range(len(self._rendered), len(self.steps)):
            st = self.steps[k]
            self._rendered.append(
                f'<Grid Name="step_{k}" GridType="Uniform"><Time Value="{st.t!r}"/>'
                + self._mesh_xml + "".join(_attribute(n, c, it, d) for n, c, it in st.arrays)
                + "</Grid>\n")
        grids = self._rendered or [  # the mesh alone, until the first step
            f'<Grid Name="mesh" GridType="Uniform">{self._mesh_xml}</Grid>\n']
        names = ",".join(n for n, _, _ in self.static)
        # the Information sits beside the collection: meshio takes every child of the
        # collection for a step
        write_atomically(self.path, '<?xml version="1.0"?>\n<Xdmf Version="3.0"><Domain>\n'
                         f'<Information Name="{STATIC}" Value="{names}"/>\n'
                         f'<Grid Name="{self.path.stem}" GridType="Collection" '
                         f'CollectionType="Temporal">\n'
                         + "".join(grids) + "</Grid></Domain></Xdmf>\n")

    def close(self) -> None:
        """Collective: after it, every rank sees the whole series (rank 0's last index
        included). No file stays open between steps."""
        self.comm.barrier()


def _attribute(name: str, center: str, item: Item, folder: str) -> str:
    kind = {1: "Scalar", 3: "Vector"}.get(int(np.prod(item.shape[1:], dtype=np.int64)),
                                          "Matrix")
    return (f'<Attribute Name="{name}" AttributeType="{kind}" Center="{center}">'
            f"{item.xml(folder)}</Attribute>")


@dataclass(frozen=True, slots=True)
class Index:
    cell_type: str
    geometry: Item
    topology: Item
    static: tuple
    steps: list


def read_index(path: Path) -> Index:
    """The items an index names (see :class:`SeriesWriter`)."""
    domain = ET.parse(path).getroot().find("Domain")
    collection = domain.find("Grid")
    info = [e.get("Value") for e in domain.findall("Information") if e.get("Name") == STATIC]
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


_REFERENCE = re.compile(r"^\s*[^/]+/(?P<file>[^:]+):/(?P<dataset>.+?)\s*$")


def _item(e) -> Item:
    kind = "i" if e.get("DataType") == "Int" else "f"
    shape = tuple(int(d) for d in e.get("Dimensions").split())
    m = _REFERENCE.match(e.text or "")
    if e.get("Format") != "HDF" or m is None:
        raise ValueError(f"not a series of this version (a {e.get('Format')} item "
                         f"{(e.text or '').strip()!r}): rerun to rewrite it")
    return Item(m["file"], m["dataset"], shape, kind)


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
    """Read a series written by :class:`SeriesWriter` (every step its index names)."""
    path = Path(path)
    index = read_index(path)
    folder = data_folder(path)

    def load(item: Item) -> np.ndarray:
        with h5py.File(folder / item.file, "r") as f:
            a = f[item.dataset][...]
        if a.shape != item.shape:
            raise ValueError(f"{path}: {item.file}:/{item.dataset} has shape {a.shape}, the "
                             f"index says {item.shape}")
        return a

    point_data, cell_data = [], []
    static = [(n, c, load(it)) for n, c, it in index.static]
    for s in index.steps:
        arrays = static + [(n, c, load(it)) for n, c, it in s.arrays]
        point_data.append({n: a for n, c, a in arrays if c == "Node"})
        cell_data.append({n: a for n, c, a in arrays if c == "Cell"})
    return Series(load(index.geometry), load(index.topology), index.cell_type,
                  np.array([s.t for s in index.steps]), point_data, cell_data)
