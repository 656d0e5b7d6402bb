"""Registration of the generic muscle onto a target surface (paper §3.3).

The generic model (its grid, its embedded surface, fibers, sheets and springs) is deformed
onto a target surface by data attraction (muscle_fenics/embedded/attraction.py): springs from the
generic surface's vertices to their closest points on the target's triangles and, with
``symmetric``, from the target's vertices to their closest points on the deformed generic
surface. The grid's matrix is the regulariser. Its law is a compressible neo-Hookean solid
with the muscle's small-strain shear modulus μ0 for every tissue and Poisson ratio ν
(``poisson_ratio``, K = 2μ0(1 + ν) / (3(1 − 2ν))): the target's volume differs from the
generic one, so the regulariser must let the volume change (the simulation's
quasi-incompressible law would not), the paper's muscle constants lose ellipticity at the
strains a registration needs, and a 40× stiffer tendon would keep the tendons from the
target's ends.

Schedule: the stiffness per unit area κ rises geometrically over ``stages`` stages from
β0 μ0/h to β1 μ0/h (h the grid spacing; "data attraction is privileged" at the end); in each
stage ``icp_iterations`` times: closest points frozen, the quasi-static equilibrium of
matrix + springs solved by Newton (SNES, line search), closest points recomputed. A stage
whose equilibrium Newton does not find is retried from the last equilibrium with an
intermediate stiffness (the geometric mean), up to ``MAX_SPLITS`` times.

Pre-alignment (``prealign = principal_axes``): the affine map x ↦ c_t + R U (x − c_g) that
takes the generic solid's centroid c_g and principal axes (volume moments, exact for the
polyhedron) onto the target's, with U the stretch along the generic axes (across the muscle
by the ratio of the principal radii of gyration, along it by the ratio of the extents, tip to
tip) and R the rotation; of the proper sign choices of the axes (and both orders of the minor
axes of an axisymmetric generic muscle) the one with the smallest mean distance, and among
equals (symmetric bodies) the one closest to the generic orientation. The registration runs
in the generic muscle's frame: the target is brought there by the inverse map, and the results
are mapped back. The
registered muscle is written in two frames: the target's (``registered.stl``, the XDMF files,
for overlays) and the muscle frame m = c_g + U (x − c_g) (line of action along x, as every
scene has it), in which ``registered.toml`` runs; ``placement.json`` holds R and the
translation from the muscle frame to the target's.
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass
from pathlib import Path

import dolfinx
import numpy as np
import ufl

from muscle_fenics.core.options import Prealign, RegistrationOptions, Scheme, SolverOptions
from muscle_fenics.embedded.attraction import Attraction
from muscle_fenics.laws.materials import MatrixLaw
from muscle_fenics.model.closest import TriangleSearch
from muscle_fenics.model.surface import Surface, vertex_areas
from muscle_fenics.physics.matrix import TISSUES, Matrix
from muscle_fenics.solve.problem import Physics
from muscle_fenics.stepping.report import StepFailure
from muscle_fenics.stepping.stepper import Stepper


class RegistrationError(ValueError):
    """A registration that cannot run or did not converge; ``key`` names the setting."""

    def __init__(self, key: str, value: object, reason: str):
        self.key, self.value, self.reason = key, value, reason
        super().__init__(f"{key} = {value!r}: {reason}")


# ------------------------------------------------------------------ geometry
def solid_moments(vertices: np.ndarray, triangles: np.ndarray):
    """(volume, centroid, covariance about the centroid) of the solid a closed, outward
    oriented triangle surface bounds: exact, by signed tetrahedra from the origin
    (∫ x xᵀ dV = V/20 (Σ_k v_k v_kᵀ + s sᵀ) per tetrahedron, s = Σ_k v_k)."""
    a, b, c = (vertices[triangles[:, k]] for k in range(3))
    vol = np.einsum("ij,ij->i", a, np.cross(b, c)) / 6.0
    V = float(vol.sum())
    centroid = (vol[:, None] * (a + b + c) / 4.0).sum(axis=0) / V
    s = a + b + c
    second = (vol[:, None, None] / 20.0 * (
        np.einsum("ni,nj->nij", a, a) + np.einsum("ni,nj->nij", b, b)
        + np.einsum("ni,nj->nij", c, c) + np.einsum("ni,nj->nij", s, s))).sum(axis=0)
    cov = second / V - np.outer(centroid, centroid)
    return V, centroid, cov


@dataclass(frozen=True)
class Placement:
    """x_target = c_t + R U (x − c_g); the muscle frame is m = c_g + U (x − c_g)."""

    c_g: np.ndarray
    c_t: np.ndarray
    R: np.ndarray
    U: np.ndarray

    @staticmethod
    def identity() -> Placement:
        z = np.zeros(3)
        return Placement(z, z, np.eye(3), np.eye(3))

    def forward(self, x: np.ndarray) -> np.ndarray:
        return self.c_t + (x - self.c_g) @ (self.R @ self.U).T

    def inverse(self, y: np.ndarray) -> np.ndarray:
        return self.c_g + (y - self.c_t) @ np.linalg.inv(self.R @ self.U).T

    def muscle_frame(self, x: np.ndarray) -> np.ndarray:
        return self.c_g + (x - self.c_g) @ self.U.T

    def to_json(self) -> dict:
        """The rigid placement of the muscle frame in the target's: y = R m + d."""
        return {"rotation": self.R.tolist(),
                "translation_m": (self.c_t - self.R @ self.c_g).tolist(),
                "stretch_of_generic": self.U.tolist()}


def rotation_matrix(angles) -> np.ndarray:
    """R = Rz Ry Rx for rotations (rad) about x, y and z."""
    ax, ay, az = angles
    cx, sx, cy, sy, cz, sz = (np.cos(ax), np.sin(ax), np.cos(ay), np.sin(ay), np.cos(az),
                              np.sin(az))
    Rx = np.array([[1, 0, 0], [0, cx, -sx], [0, sx, cx]])
    Ry = np.array([[cy, 0, sy], [0, 1, 0], [-sy, 0, cy]])
    Rz = np.array([[cz, -sz, 0], [sz, cz, 0], [0, 0, 1]])
    return Rz @ Ry @ Rx


def _axes(cov: np.ndarray, snap: bool):
    w, E = np.linalg.eigh(cov)
    if snap:  # keep the coordinate axes when they are principal (axisymmetric bodies)
        off = np.abs(cov - np.diag(np.diag(cov))).max()
        if off <= 1e-9 * np.abs(cov).max():
            order = np.argsort(np.diag(cov))
            return np.diag(cov)[order], np.eye(3)[:, order]
    return w, E


def principal_placements(generic: Surface, target: Surface) -> list[Placement]:
    """The proper sign choices (and, for an axisymmetric generic muscle, the two orders of its
    minor axes) of the principal-axes placement; the caller chooses."""
    _, c_g, cov_g = solid_moments(generic.vertices, generic.triangles)
    _, c_t, cov_t = solid_moments(target.vertices, target.triangles)
    w_g, E_g = _axes(cov_g, snap=True)
    w_t, E_t = _axes(cov_t, snap=True)
    ratio = np.sqrt(np.maximum(w_t, 1e-300) / np.maximum(w_g, 1e-300))
    # along the long axis the extents (tendon tip to tendon tip) are matched: the radii of
    # gyration weigh the belly, whose shape differs more between muscles than their length
    ext_g = np.ptp(generic.vertices @ E_g[:, 2])
    ext_t = np.ptp(target.vertices @ E_t[:, 2])
    ratio[2] = ext_t / ext_g
    options = []
    orders = [(0, 1, 2)]
    if np.isclose(w_g[0], w_g[1], rtol=1e-6):  # an axisymmetric generic: either minor axis
        orders.append((1, 0, 2))
    for order in orders:
        Eg = E_g[:, order]
        U = Eg @ np.diag(ratio) @ Eg.T
        for s in ((1, 1, 1), (-1, -1, 1), (-1, 1, -1), (1, -1, -1)):
            R = E_t @ np.diag(s) @ Eg.T
            if np.linalg.det(R) < 0:
                R = E_t @ np.diag(s) @ np.diag((1, 1, -1)) @ Eg.T
            options.append(Placement(c_g, c_t, R, U))
    return options


def two_sided(x_vertices, triangles, target: Surface, target_search: TriangleSearch):
    """Distances generic → target (each vertex of the deformed generic surface to the
    target's triangles) and target → generic (each target vertex to the deformed surface)."""
    forward = target_search.query(x_vertices).distance
    backward = TriangleSearch(x_vertices, triangles).query(target.vertices).distance
    return forward, backward


def _stats(d: np.ndarray) -> tuple[float, float, float]:
    return float(np.mean(d)), float(np.percentile(d, 95)), float(np.max(d))


# ------------------------------------------------------------------ the registration
@dataclass
class RegistrationResult:
    """The registered generic model: its displacement, placement and per-stage report."""

    placement: Placement
    u: dolfinx.fem.Function
    attraction: Attraction
    rows: list[dict]
    target: Surface


def regulariser_laws(laws: dict[str, MatrixLaw], poisson_ratio: float) -> dict[str, MatrixLaw]:
    """One compressible neo-Hookean law for every tissue, with the muscle's μ0 and the given
    ν: the registration is a shape fit, and a 40× stiffer tendon would keep the tendons from
    reaching the target's (measured: the tendon tips 7 mm short)."""
    mu = laws["muscle"].shear_modulus
    K = 2.0 * mu * (1.0 + poisson_ratio) / (3.0 * (1.0 - 2.0 * poisson_ratio))
    law = MatrixLaw(0.5 * mu, 0.0, 0.0, 0.0, 0.0, K)
    return {t: law for t in laws}


def register(disc, muscle, target: Surface, options: RegistrationOptions,
             ghost_penalty: float, ghost_band: float, log=None) -> RegistrationResult:
    """Deform the generic ``muscle`` on its embedded discretisation ``disc`` onto ``target``
    (already in metres), with the grid's ghost penalty (γ/(μ0 h), its band φ_full) on its
    cut cells; returns
    the result with one report row per stage."""
    generic = muscle.surface
    comm = disc.comm
    ratio = (target.volume / generic.volume) ** (1.0 / 3.0)
    if not 0.1 <= ratio <= 10.0:
        raise RegistrationError(
            "registration.scale", None,
            f"the target is {ratio:.3g}× the generic muscle's size (volume ratio "
            f"{ratio ** 3:.3g}): a unit mismatch? (a file in mm needs registration.scale = 1e-3)")
    search_t = TriangleSearch(target.vertices, target.triangles)
    if options.prealign == Prealign.PRINCIPAL_AXES:
        candidates = principal_placements(generic, target)
        scores = np.array([np.mean(search_t.query(p.forward(generic.vertices)).distance)
                           for p in candidates])
        # where the shapes do not decide (symmetric bodies), the orientation closest to the
        # generic one
        tied = np.flatnonzero(scores <= scores.min() * (1 + 1e-3) + 1e-12)
        placement = candidates[max(tied, key=lambda i: np.trace(candidates[i].R))]
    else:
        placement = Placement.identity()
        (glo, ghi), (tlo, thi) = generic.bounds, target.bounds
        if np.any(tlo > ghi) or np.any(thi < glo):
            raise RegistrationError(
                "registration.prealign", "none",
                f"the target (bounding box {np.round(tlo, 4).tolist()} – "
                f"{np.round(thi, 4).tolist()} m) does not overlap the generic muscle "
                f"({np.round(glo, 4).tolist()} – {np.round(ghi, 4).tolist()} m); use "
                "registration.prealign = \"principal_axes\"")
    target_g = Surface(placement.inverse(target.vertices), target.triangles)
    target_areas = vertex_areas(target_g.vertices, target_g.triangles)
    search_g = TriangleSearch(target_g.vertices, target_g.triangles)

    V = disc.V
    u = dolfinx.fem.Function(V, name="displacement")
    laws = regulariser_laws(muscle.laws, options.poisson_ratio)
    matrix = Matrix(disc.quadrature, laws)
    attraction = Attraction(V, generic.vertices, generic.triangles, disc.embed_tolerance)
    terms = [attraction]
    if disc.cut_cells and ghost_penalty > 0:
        from muscle_fenics.embedded import ghost

        terms.insert(0, ghost.on_discretisation(disc, laws["muscle"].shear_modulus,
                                                ghost_penalty, ghost_band))
    physics = Physics(u=u, energy=matrix.energy(u), bcs=[], update=lambda t: None,
                      vector_terms=terms)
    solver = SolverOptions(Scheme.QUASISTATIC, newton_max_it=options.newton_max_it,
                           max_cutbacks=0, newton_rtol=1e-8, newton_atol=1e-10)
    stepper = Stepper(physics, solver, 1.0)
    mu0, h = laws["muscle"].shear_modulus, disc.spacing
    detF = _det_f_probe(disc, u)
    rows = []
    t = 0.0
    t0 = time.perf_counter()
    rows.append(_row(0, 0.0, placement.forward(attraction.positions(u.x.array)), generic,
                     target, search_t, detF, time.perf_counter() - t0, 0))
    queue = list(options.stage_stiffness())
    stage, beta_ok, splits = 0, None, 0
    while queue:
        beta = queue.pop(0)
        kappa = beta * mu0 / h
        saved = u.x.array.copy()
        try:
            newton = _stage(stepper, attraction, u, kappa, search_g, target_g, target_areas,
                            options, t)
        except StepFailure as exc:
            # too large a jump in stiffness: back to the last equilibrium, half the step
            stepper.reset_to(saved)
            if splits >= MAX_SPLITS:
                raise RegistrationError(
                    "registration.stiffness", list(options.stiffness),
                    f"no equilibrium at β = {beta:.3g} after {splits} stiffness refinements "
                    f"(last reached: β = {beta_ok if beta_ok is not None else 0:.3g}): "
                    f"{exc}") from None
            splits += 1
            lower = beta_ok if beta_ok is not None else beta / 4.0
            queue[:0] = [float(np.sqrt(lower * beta)), beta]
            continue
        t += options.icp_iterations
        stage += 1
        beta_ok = beta
        row = _row(stage, kappa, placement.forward(attraction.positions(u.x.array)), generic,
                   target, search_t, detF, time.perf_counter() - t0, newton)
        rows.append(row)
        if log is not None and comm.rank == 0:
            log(f"stage {stage}: β = {beta:.3g} (κ = {kappa:.3g} N/m³), mean distance "
                f"{row['mean_forward_mm']:.3f} / {row['mean_backward_mm']:.3f} mm, "
                f"min det F {row['min_det_F']:.3f}, {newton} Newton iterations")
    return RegistrationResult(placement, u, attraction, rows, target)


MAX_SPLITS = 6
"""Stiffness refinements (an intermediate stage inserted) before a registration gives up."""


def _stage(stepper, attraction, u, kappa, search_g, target_g, target_areas, options,
           t: float) -> int:
    """One stiffness stage: ``icp_iterations`` times closest points frozen, equilibrium
    solved; returns the Newton iterations (StepFailure if a solve fails)."""
    newton = 0
    for k in range(options.icp_iterations):
        x = attraction.positions(u.x.array)
        forward = search_g.query(x).points
        backward = None
        if options.symmetric:
            c = TriangleSearch(x, attraction.triangles).query(target_g.vertices)
            backward = (target_g.vertices, target_areas, c.triangles, c.barycentric)
        attraction.set_targets(kappa, forward, backward)
        reports = stepper.advance(t + k, t + k + 1.0)
        newton += sum(r.newton_iterations for r in reports)
    return newton


def _row(stage, kappa, x, generic, target, search_t, detF, wall, newton) -> dict:
    """The report of the registered surface x (target frame)."""
    fwd, bwd = two_sided(x, generic.triangles, target, search_t)
    mf, pf, xf = _stats(fwd)
    mb, pb, xb = _stats(bwd)
    vol = abs(float(solid_moments(x, generic.triangles)[0]))
    return {"stage": stage, "stiffness_N_per_m3": kappa,
            "mean_forward_mm": 1e3 * mf, "p95_forward_mm": 1e3 * pf, "max_forward_mm": 1e3 * xf,
            "mean_backward_mm": 1e3 * mb, "p95_backward_mm": 1e3 * pb,
            "max_backward_mm": 1e3 * xb, "volume_m3": vol, "min_det_F": detF(),
            "newton_iterations": newton, "wall_s": wall}


def _det_f_probe(disc, u):
    """() -> min det F over the deviatoric Gauss points that hold material (every rank)."""
    import basix
    from mpi4py import MPI

    q = disc.quadrature
    points, _ = basix.make_quadrature(basix.CellType.hexahedron, q.degree)
    expr = dolfinx.fem.Expression(ufl.det(ufl.Identity(3) + ufl.grad(u)), points)
    n_local = disc.mesh.topology.index_map(3).size_local
    cells = np.arange(n_local, dtype=np.int32)
    nq = len(points)
    phi = np.zeros((n_local, nq))
    for t in TISSUES:
        f = q.phi[t]
        dofs = f.function_space.dofmap.list.array.reshape(-1, nq)[:n_local]
        phi += f.x.array[dofs]

    def compute() -> float:
        vals = expr.eval(cells).reshape(n_local, nq)
        vals = np.where(phi > 0, vals, np.inf)
        local = float(vals.min()) if vals.size else np.inf
        return disc.comm.allreduce(local, op=MPI.MIN)

    return compute


def write_report(rows: list[dict], path: Path) -> None:
    """registration.csv: one row per stage (stage 0: after the pre-alignment)."""
    keys = list(rows[0])
    with open(path, "w") as f:
        f.write(",".join(keys) + "\n")
        for r in rows:
            f.write(",".join(f"{r[k]:.6g}" if isinstance(r[k], float) else str(r[k])
                             for k in keys) + "\n")


def write_placement(placement: Placement, path: Path) -> None:
    path.write_text(json.dumps(placement.to_json(), indent=1))
