"""Supports, loads and the tendon (reaction) forces on a discretisation.

Supports (:class:`muscle_fenics.model.muscle.Supports`) are realised in one of two ways:

- nodal Dirichlet conditions where the mesh conforms to the held faces: the box's x faces
  (``roller``, ``clamped``; the lattice is laid on the box) and the tendon extremities of the
  conforming reference mesh (``fixed_ends``: the nodes within ``end_depth`` of its extreme x
  planes);
- embedded anchors (:mod:`muscle_fenics.embedded.anchors`) where it does not: ``fixed_ends`` on a
  rasterised lattice holds the material points of the end caps (a square grid of spacing
  h/``ANCHOR_REFINEMENT`` over each cap, one more layer per h/``ANCHOR_REFINEMENT`` of
  ``end_depth``), wherever the lattice cuts them.

A prescribed stretch λ at x max is the displacement u_x = (λ − 1) L_x s(t) with the ramp
s(t) = min(t / t_ramp, 1) (s = 1 when t_ramp = 0); loads are scaled by the same s(t), and so
is ``fixed_ends``' prescribed insertion displacement d (the held insertion nodes, or its
anchors' targets, moved by d s(t)).

Loads: a point load is a force at an embedded point (Jᵀ f onto the grid nodes); an area load is
a dead traction t on the mesh's boundary faces whose centres lie in a box region, entering the
potential as −∫ t·u ds.

Reactions: at each held end, the force the support exerts on the tissue: Σ f_int(u) over its
constrained nodes (Dirichlet; f_int = ∂Π_int/∂u), or −Σ k (J u) over its anchors. At
equilibrium the reactions and the loads sum to zero. Tendon force: the x component of the
reaction at the insertion end (x max), positive when the muscle pulls on its insertion
(tension); at the origin end (x min) the sign is flipped so that tension is positive there too.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass

import dolfinx
import numpy as np
import ufl

from muscle_fenics.embedded.anchors import PENALTY, Anchors, cap_points
from muscle_fenics.embedded.embedding import Embedding, EmbeddingError
from muscle_fenics.model.muscle import BoundaryKind, Supports

ANCHOR_REFINEMENT = 8
"""Anchor points per grid spacing across the end caps."""


class EndHolding(str, enum.Enum):
    """How ``fixed_ends`` is realised: ``nodes`` (the mesh conforms to the end caps) or
    ``anchors`` (embedded points of the caps, a non-conforming lattice)."""

    NODES = "nodes"
    ANCHORS = "anchors"


class PointLoadError(ValueError):
    """Point loads that cannot be embedded in the grid (outside it)."""


class LoadRegionError(ValueError):
    """An area load whose region holds no boundary face (``index`` of the load)."""

    def __init__(self, index: int, message: str):
        self.index = index
        super().__init__(message)


def end_cap_points(surface, spacing: float, end_depth: float
                   ) -> dict[str, tuple[np.ndarray, float]]:
    """The held material of ``fixed_ends`` on a non-conforming grid: points over the two end
    caps (and ``end_depth`` deep, in layers) at spacing/``ANCHOR_REFINEMENT``, and the area
    each stands for; ``origin`` at x min, ``insertion`` at x max."""
    lo, hi = surface.bounds
    step = spacing / ANCHOR_REFINEMENT
    layers = np.arange(0.0, end_depth + 0.5 * step, step) if end_depth > 0 else np.zeros(1)
    out = {}
    for name, x0, inward in (("origin", lo[0], 1.0), ("insertion", hi[0], -1.0)):
        pts, area = [], 0.0
        for depth in layers:
            p, area = cap_points(surface, x0 + inward * depth, step, inward)
            pts.append(p)
        out[name] = (np.concatenate(pts), area)
    return out


def ramp(t: float, t_ramp: float) -> float:
    """s(t) = min(t / t_ramp, 1), and 1 when t_ramp = 0."""
    return 1.0 if t_ramp <= 0.0 else min(max(t / t_ramp, 0.0), 1.0)


@dataclass
class EndSet:
    """Constrained dofs of one end: local block indices of its nodes (owned only for sums)."""

    name: str
    blocks: np.ndarray
    owned_blocks: np.ndarray
    sign: float


class Boundary:
    """Dirichlet conditions, anchors, loads and reaction bookkeeping on a mesh.

    ``holding``: how ``fixed_ends`` is realised; ``surface``, ``spacing`` and
    ``youngs_modulus`` (the held tissue's small-strain E) size the anchors, which are
    embedded with ``tolerance`` (:class:`muscle_fenics.embedded.embedding.Embedding`).
    """

    def __init__(self, supports: Supports, V, u, holding: EndHolding = EndHolding.NODES,
                 surface=None, spacing: float = 0.0, youngs_modulus: float = 0.0,
                 tolerance: float = 0.0):
        from mpi4py import MPI

        self.supports = supports
        self.V = V
        mesh = V.mesh
        comm = mesh.comm
        self.mesh = mesh
        x = mesh.geometry.x
        lo = [comm.allreduce(x[:, k].min() if len(x) else np.inf, op=MPI.MIN) for k in range(3)]
        hi = comm.allreduce(x[:, 0].max() if len(x) else -np.inf, op=MPI.MAX)
        self.x_min, self.x_max, self.length = lo[0], hi, hi - lo[0]
        self.kind = supports.kind
        self.t_ramp = supports.ramp_time
        tol = 1e-9 * max(self.length, 1e-300)
        depth = supports.end_depth + tol
        facets_lo = dolfinx.mesh.locate_entities_boundary(mesh, 2, lambda p: p[0] <= lo[0] + depth)
        facets_hi = dolfinx.mesh.locate_entities_boundary(mesh, 2, lambda p: p[0] >= hi - depth)
        zero = dolfinx.fem.Constant(mesh, 0.0)
        self.ux_end = dolfinx.fem.Constant(mesh, 0.0)  # prescribed u_x at x max (box scenes)
        self.insertion_displacement = np.asarray(supports.insertion_displacement, dtype=float)
        self.u_insertion = dolfinx.fem.Constant(mesh, np.zeros(3))  # fixed_ends, nodes
        self.bcs = []
        self._moment_values = []  # (Function, Constant): Dirichlet values of moment dofs
        self.anchors = None
        self.ends = []
        if self.kind == BoundaryKind.FIXED_ENDS and holding == EndHolding.ANCHORS:
            self.anchors = self._anchors(surface, spacing, youngs_modulus, tolerance)
        elif self.kind == BoundaryKind.FIXED_ENDS:
            for facets, value in ((facets_lo, dolfinx.fem.Constant(mesh, np.zeros(3))),
                                  (facets_hi, self.u_insertion)):
                self.bcs.append(self._dirichlet(value, facets, None))
        else:
            for comp in range(3):
                if comp == 0 or self.kind == BoundaryKind.CLAMPED:
                    for facets, value in ((facets_lo, zero), (facets_hi, self.ux_end)):
                        value = value if comp == 0 else zero
                        self.bcs.append(self._dirichlet(value, facets, comp))
            if self.kind == BoundaryKind.ROLLER:
                # the line x = y = 0 held in y, the line x = z = 0 held in z
                for comp in (1, 2):
                    edges = dolfinx.mesh.locate_entities(
                        mesh, 1, lambda p, c=comp: np.isclose(p[0], lo[0], atol=tol)
                        & np.isclose(p[c], lo[c], atol=tol))
                    self.bcs.append(self._dirichlet(zero, edges, comp, 1))
        if self.anchors is None:
            self.ends = [self._end("origin", facets_lo, -1.0),
                         self._end("insertion", facets_hi, 1.0)]
        self.signs = {"origin": -1.0, "insertion": 1.0}
        self.load_scale = dolfinx.fem.Constant(mesh, 0.0)
        self.point_loads = self._point_loads()
        self._load_norm = 0.0
        """|Σ f_i| of the point loads (their directions are fixed; :meth:`load_point`)."""
        if self.point_loads is not None:
            forces = self.point_loads[1]
            self._load_norm = float(np.linalg.norm(comm.allreduce(
                forces.sum(axis=0) if len(forces) else np.zeros(3))))
        self._area_form = self._area_loads(u)

    def _dirichlet(self, value, entities, comp, dim=2):
        """u (comp None) or u_comp = the Constant ``value`` on the dofs of the entities of
        dimension ``dim`` (facets; edges: with their vertices' dofs). An element
        without point evaluations (the serendipity hex: edge moments) takes it through a
        Function whose dofs are the constant's (a constant's moments are the constant: basix's
        Legendre variant), refreshed from ``value`` by :meth:`set_scale`."""
        V = self.V if comp is None else self.V.sub(comp)
        if self.V.element.interpolation_ident:
            return dolfinx.fem.dirichletbc(value, dolfinx.fem.locate_dofs_topological(
                V, dim, entities), V)
        Vc = V.collapse()[0]
        g = dolfinx.fem.Function(Vc)
        self._moment_values.append((g, value))
        dofs = dolfinx.fem.locate_dofs_topological((V, Vc), dim, entities)
        return dolfinx.fem.dirichletbc(g, dofs, V)

    def _refresh_moment_values(self) -> None:
        for g, value in self._moment_values:
            g.x.array.reshape(-1, g.function_space.dofmap.index_map_bs)[:] = value.value

    def _anchors(self, surface, spacing: float, youngs_modulus: float,
                 tolerance: float) -> Anchors:
        """Anchor points over the two end caps (and ``end_depth`` deep), or the supports'
        explicit held points."""
        held = self.supports.held_points
        if held is not None:
            k = PENALTY * youngs_modulus / spacing
            return Anchors(self.V, {"origin": (held.origin, k * held.origin_area),
                                    "insertion": (held.insertion, k * held.insertion_area)},
                           tolerance)
        groups = {}
        for name, (p, area) in end_cap_points(surface, spacing, self.supports.end_depth).items():
            groups[name] = (p, np.full(len(p), PENALTY * youngs_modulus * area / spacing))
        return Anchors(self.V, groups, tolerance)

    def _end(self, name, facets, sign) -> EndSet:
        V = self.V
        blocks = dolfinx.fem.locate_dofs_topological(V, 2, facets)
        n_owned = V.dofmap.index_map.size_local
        return EndSet(name, blocks, blocks[blocks < n_owned], sign)

    def _point_loads(self):
        loads = self.supports.point_loads
        if not loads:
            return None
        positions = np.array([ld.position for ld in loads])
        forces = np.array([ld.force for ld in loads])
        try:
            emb = Embedding(self.V, positions, what="point loads (boundary.loads.position)")
        except EmbeddingError as exc:
            raise PointLoadError(str(exc)) from None
        return emb, forces[emb.owned]

    def _area_loads(self, u):
        loads = self.supports.area_loads
        if not loads:
            return None
        mesh = self.mesh
        indices, values = [], []
        mesh.topology.create_connectivity(2, 3)
        boundary = dolfinx.mesh.exterior_facet_indices(mesh.topology)
        centres = dolfinx.mesh.compute_midpoints(mesh, 2, boundary)
        for k, ld in enumerate(loads):
            lo, hi = np.array(ld.region_min), np.array(ld.region_max)
            facets = boundary[np.all((centres >= lo) & (centres <= hi), axis=1)]
            if mesh.comm.allreduce(len(facets)) == 0:
                raise LoadRegionError(
                    k, f"the region up to region_max = {list(ld.region_max)} holds no "
                    "boundary face centre of the mesh")
            indices.append(facets)
            values.append(np.full(len(facets), k + 1, dtype=np.int32))
        idx = np.concatenate(indices)
        order = np.argsort(idx)
        tags = dolfinx.mesh.meshtags(mesh, 2, idx[order], np.concatenate(values)[order])
        self._area_tags = tags
        ds = ufl.Measure("ds", domain=mesh, subdomain_data=tags)
        form = 0
        for k, ld in enumerate(loads):
            t = dolfinx.fem.Constant(mesh, np.array(ld.traction, dtype=np.float64))
            form += self.load_scale * ufl.dot(t, u) * ds(k + 1)
        return form

    @property
    def has_point_loads(self) -> bool:
        return self.point_loads is not None

    def vector_terms(self) -> list:
        """The supports that are stepper vector terms (the anchors), if any."""
        return [] if self.anchors is None else [self.anchors]

    def external_energy(self):
        """The potential of the area loads, ∫ s(t) t·u ds (or None)."""
        return self._area_form

    def add_point_loads(self, b_local: np.ndarray) -> None:
        """b −= s(t) Jᵀ f: point loads enter the residual f_int − f_ext."""
        emb, forces = self.point_loads
        emb.add_forces(b_local, -float(self.load_scale.value) * forces)

    @property
    def has_load_curve(self) -> bool:
        """Point loads (patches included), or a box's prescribed stretch: a load with a
        displacement it works on (:meth:`load_point`)."""
        return self.point_loads is not None or (
            self.kind != BoundaryKind.FIXED_ENDS and self.supports.stretch != 1.0)

    def load_point(self, f_int_local: np.ndarray, u_local: np.ndarray) -> tuple[float, float]:
        """(applied load N, its work-conjugate displacement m) of a state: for point loads
        s |Σ f_i| and Σ f_i · u(x_i) / |Σ f_i| (a patch: its points' weighted mean
        displacement along its force); for a box's stretch, the insertion's reaction and the
        prescribed end displacement. Collective."""
        if self.point_loads is None:
            return (self.end_forces(f_int_local, u_local)["insertion"],
                    float(self.ux_end.value))
        emb, forces = self.point_loads
        norm = self._load_norm
        work = self.mesh.comm.allreduce(float(np.sum(forces * emb.positions(u_local))))
        return float(self.load_scale.value) * norm, work / norm if norm > 0 else 0.0

    def scale_at(self, t: float) -> float:
        """The load scale s(t) of stretch and loads: 0 until ``ramp_start``, then linear over
        ``ramp_time``."""
        return ramp(t - self.supports.ramp_start, self.t_ramp)

    def set_scale(self, s: float) -> None:
        """Set the prescribed displacements and the loads to the scale s."""
        self.load_scale.value = s
        self.ux_end.value = (self.supports.stretch - 1.0) * self.length * s
        if np.any(self.insertion_displacement):
            d = self.insertion_displacement * s
            self.u_insertion.value = d
            if self.anchors is not None:
                self.anchors.move("insertion", d)
        self._refresh_moment_values()

    def update(self, t: float) -> None:
        """Set the prescribed displacements and the load scale for time t."""
        self.set_scale(self.scale_at(t))

    def end_force_vectors(self, f_int_local: np.ndarray, u_local: np.ndarray
                          ) -> dict[str, np.ndarray]:
        """The reaction at each end, i.e. the force the support exerts on the tissue (N), as
        a 3-vector reduced over ranks (collective): from the internal force at the held nodes
        (Dirichlet) or from the anchors' stretch."""
        if self.anchors is not None:
            return self.anchors.reactions(u_local)
        f = f_int_local.reshape(-1, 3)
        return {
            end.name: self.mesh.comm.allreduce(f[end.owned_blocks].sum(axis=0))
            for end in self.ends
        }

    def end_forces(self, f_int_local: np.ndarray, u_local: np.ndarray) -> dict[str, float]:
        """Tendon forces (N, positive in tension): the x components of the end force vectors,
        signed so that a stretched muscle pulls with a positive force at both ends."""
        vectors = self.end_force_vectors(f_int_local, u_local)
        return {name: float(self.signs[name] * v[0]) for name, v in vectors.items()}
