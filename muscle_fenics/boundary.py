"""Boundary conditions, loads and the tendon (reaction) forces.

Dirichlet sets (see :class:`muscle_fenics.scene.BoundaryKind`) are located on the grid's nodes
in the reference configuration. A prescribed stretch λ at x max is the displacement
u_x = (λ − 1) L_x s(t) with the ramp s(t) = min(t / t_ramp, 1) (s = 1 when t_ramp = 0); loads
are scaled by the same s(t).

Loads: a point load is a force at an embedded point (Jᵀ f onto the grid nodes); an area load is
a dead traction t on the grid's boundary faces whose centres lie in a box region, entering the
potential as −∫ t·u ds.

Reactions: at each fixed end, R = Σ f_int(u) over its constrained nodes, f_int = ∂Π_int/∂u:
the force the support exerts on the tissue (at equilibrium the reactions and the loads sum to
zero). Tendon force: the x component of the reaction at the insertion end (x max), which is
positive when the muscle pulls on its insertion (tension); at the origin end (x min) the sign is
flipped so that tension is positive there too.
"""

from __future__ import annotations

from dataclasses import dataclass

import dolfinx
import numpy as np
import ufl

from muscle_fenics.embedding import Embedding
from muscle_fenics.scene import BoundaryKind, LoadKind, Scene, SceneError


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
    """Dirichlet conditions, loads and reaction bookkeeping of a scene on a grid."""

    def __init__(self, scene: Scene, V, u):
        from mpi4py import MPI

        self.scene = scene
        self.V = V
        mesh = V.mesh
        comm = mesh.comm
        self.mesh = mesh
        x = mesh.geometry.x
        lo = [comm.allreduce(x[:, k].min() if len(x) else np.inf, op=MPI.MIN) for k in range(3)]
        hi = comm.allreduce(x[:, 0].max() if len(x) else -np.inf, op=MPI.MAX)
        self.x_min, self.x_max, self.length = lo[0], hi, hi - lo[0]
        self.kind = scene.boundary_kind
        self.t_ramp = scene.ramp_time
        tol = 1e-9 * max(self.length, 1e-300)
        depth = scene.boundary.end_depth + tol
        facets_lo = dolfinx.mesh.locate_entities_boundary(mesh, 2, lambda p: p[0] <= lo[0] + depth)
        facets_hi = dolfinx.mesh.locate_entities_boundary(mesh, 2, lambda p: p[0] >= hi - depth)
        zero = dolfinx.fem.Constant(mesh, 0.0)
        self.ux_end = dolfinx.fem.Constant(mesh, 0.0)  # prescribed u_x at x max (box scenes)
        self.bcs = []
        if self.kind == BoundaryKind.FIXED_ENDS:
            for facets in (facets_lo, facets_hi):
                dofs = dolfinx.fem.locate_dofs_topological(V, 2, facets)
                self.bcs.append(dolfinx.fem.dirichletbc(np.zeros(3), dofs, V))
        else:
            for comp in range(3):
                if comp == 0 or self.kind == BoundaryKind.CLAMPED:
                    for facets, value in ((facets_lo, zero), (facets_hi, self.ux_end)):
                        value = value if comp == 0 else zero
                        dofs = dolfinx.fem.locate_dofs_topological(V.sub(comp), 2, facets)
                        self.bcs.append(dolfinx.fem.dirichletbc(value, dofs, V.sub(comp)))
            if self.kind == BoundaryKind.ROLLER:
                # the line x = y = 0 held in y, the line x = z = 0 held in z
                for comp in (1, 2):
                    Vc = V.sub(comp)
                    dofs = dolfinx.fem.locate_dofs_geometrical(
                        (Vc, Vc.collapse()[0]),
                        lambda p, c=comp: np.isclose(p[0], lo[0], atol=tol)
                        & np.isclose(p[c], lo[c], atol=tol),
                    )[0]
                    self.bcs.append(dolfinx.fem.dirichletbc(zero, dofs, Vc))
        self.ends = [self._end("origin", facets_lo, -1.0), self._end("insertion", facets_hi, 1.0)]
        self.load_scale = dolfinx.fem.Constant(mesh, 0.0)
        self.point_loads = self._point_loads()
        self._area_form = self._area_loads(u)

    def _end(self, name, facets, sign) -> EndSet:
        V = self.V
        blocks = dolfinx.fem.locate_dofs_topological(V, 2, facets)
        n_owned = V.dofmap.index_map.size_local
        return EndSet(name, blocks, blocks[blocks < n_owned], sign)

    def _point_loads(self):
        loads = [ld for ld in self.scene.boundary.loads if ld.kind == LoadKind.POINT]
        if not loads:
            return None
        positions = np.array([ld.position for ld in loads])
        forces = np.array([ld.force for ld in loads])
        emb = Embedding(self.V, positions, what="point loads (boundary.loads.position)")
        return emb, forces[emb.owned]

    def _area_loads(self, u):
        loads = [ld for ld in self.scene.boundary.loads if ld.kind == LoadKind.AREA]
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
                raise SceneError(
                    f"boundary.loads[{k}].region_min", list(ld.region_min),
                    f"the region up to region_max = {list(ld.region_max)} holds no boundary "
                    "face centre of the grid",
                )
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

    def external_energy(self):
        """The potential of the area loads, ∫ s(t) t·u ds (or None)."""
        return self._area_form

    def add_point_loads(self, b_local: np.ndarray) -> None:
        """b −= s(t) Jᵀ f: point loads enter the residual f_int − f_ext."""
        emb, forces = self.point_loads
        emb.add_forces(b_local, -float(self.load_scale.value) * forces)

    def update(self, t: float) -> None:
        """Set the prescribed displacements and the load scale for time t."""
        s = ramp(t, self.t_ramp)
        self.load_scale.value = s
        self.ux_end.value = (self.scene.boundary.stretch - 1.0) * self.length * s

    def end_force_vectors(self, f_int_local: np.ndarray) -> dict[str, np.ndarray]:
        """Σ f_int over each end's constrained nodes (N): the reaction, i.e. the force the
        support exerts on the tissue, as a 3-vector reduced over ranks."""
        f = f_int_local.reshape(-1, 3)
        return {
            end.name: self.mesh.comm.allreduce(f[end.owned_blocks].sum(axis=0))
            for end in self.ends
        }

    def end_forces(self, f_int_local: np.ndarray) -> dict[str, float]:
        """Tendon forces (N, positive in tension): the x components of the end force vectors,
        signed so that a stretched muscle pulls with a positive force at both ends."""
        vectors = self.end_force_vectors(f_int_local)
        return {end.name: float(end.sign * vectors[end.name][0]) for end in self.ends}
