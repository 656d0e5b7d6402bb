"""``muscle-fenics register SCENE --target SURFACE --out DIR``: a subject-specific scene.

The generic scene's muscle is discretised on its grid (the embedded model), registered onto
the target (muscle_fenics/apps/registration.py), and everything embedded in the grid follows the
registration's displacement: the surface, the fibers, the tendon springs, the aponeurosis
sheets, the held points of the tendon ends and the tendon regions (the generic tendons as
closed tubes just inside the surface). Written into DIR:

- ``registered.stl``: the registered surface in the target's frame (overlays the target);
  ``fibers.xdmf`` and ``membrane.xdmf``: the registered fibers and sheets there;
- ``registered.toml``: a runnable scene of the personalised muscle in the muscle frame (line of
  action along x) with its files in ``DIR/scene/``: the surface, the tendon regions
  (``geometry.tendon_files``), the fibers (``fibers.file``, the generic Nbf and F0), the
  springs, the sheets, the held points (``boundary.ends_file``); the rest of the generic scene
  (materials, activation, solver, outputs) unchanged;
- ``placement.json``: the rigid placement of the muscle frame in the target's;
- ``registration.csv``: per stage the stiffness, the two-sided surface distances (mean, 95th
  percentile, max), the volume, the smallest det F over the Gauss points and the wall time;
  ``registration.png``: the target with the generic (pre-aligned) and registered outlines, and
  the target coloured by its distance to the registered surface.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
from mpi4py import MPI

from muscle_fenics.apps.registration import (
    RegistrationError,
    RegistrationResult,
    register,
    write_placement,
    write_report,
)
from muscle_fenics.config import describe
from muscle_fenics.config.scene import Scene, SceneError, dumps_toml, scene_to_dict
from muscle_fenics.config.sections import GeometryKind
from muscle_fenics.core.options import ModelKind
from muscle_fenics.discretise.discretisation import DiscretisationError, discretise
from muscle_fenics.embedded.embedding import Embedding, EmbeddingError
from muscle_fenics.meshes.cylinder import generalized_cylinder
from muscle_fenics.physics.boundary import end_cap_points


def personalise(scene: Scene, out: Path, target_file: str | None = None, comm=None,
                log=print) -> dict:
    """Register ``scene``'s muscle onto the target and write DIR (see the module docstring);
    returns a summary (final distances, volume, min det F, wall time)."""
    comm = comm or MPI.COMM_WORLD
    t0 = time.perf_counter()
    out = Path(out)
    target = describe.registration_target(scene, target_file)
    options = describe.registration_options(scene)
    plan = describe.plan(scene)
    muscle = plan.muscle
    try:
        disc = discretise(muscle, ModelKind.EMBEDDED, plan.grid, plan.reference, comm)
    except DiscretisationError as exc:
        raise SceneError(exc.key, exc.value, exc.reason) from None
    try:
        result = register(disc, muscle, target, options, plan.grid.ghost_penalty,
                          plan.grid.ghost_band, log=log)
    except RegistrationError as exc:
        raise SceneError(exc.key, exc.value, exc.reason) from None
    except EmbeddingError as exc:
        raise SceneError("grid.cells", scene.grid.cells, str(exc)) from None
    if comm.rank == 0:
        (out / "scene").mkdir(parents=True, exist_ok=True)
    comm.barrier()
    internals = _internals(scene, plan, disc)
    moved = {k: (_follow(disc, result, p, k), extra) for k, (p, extra) in internals.items()}
    summary = dict(result.rows[-1])
    summary.update(wall_s=time.perf_counter() - t0, n_cells=disc.summary.n_cells,
                   target_volume_m3=target.volume, generic_volume_m3=muscle.surface.volume)
    if comm.rank == 0:
        _write(scene, out, result, moved, plan,
               target_file or scene.registration.target)
        write_report(result.rows, out / "registration.csv")
        write_placement(result.placement, out / "placement.json")
        _figure(result, muscle.surface, moved["surface"][0], out / "registration.png")
    comm.barrier()
    return summary


def _tendon_tubes(scene: Scene, surface) -> list[tuple[np.ndarray, np.ndarray]]:
    """The generic tendon regions as closed tubes just inside the surface (x within
    tendon_length of either end)."""
    g = scene.geometry
    if g.tendon_length <= 0:
        return []
    lo, hi = surface.bounds
    v = surface.vertices
    tubes = []
    for x0 in (lo[0], hi[0] - g.tendon_length):
        near = (v[:, 0] >= x0 - 1e-9) & (v[:, 0] <= x0 + g.tendon_length + 1e-9)
        r = float(np.min(np.hypot(v[near, 1], v[near, 2]))) if g.kind != GeometryKind.MUSCLE \
            else g.tendon_radius
        pts, tri = generalized_cylinder(g.tendon_length, r, r, 0.0, 4, g.n_around)
        pts = pts * np.array([1.0, 1.0 - 1e-6, 1.0 - 1e-6])
        pts[:, 0] = x0 + np.clip(pts[:, 0], 1e-6 * g.tendon_length,
                                 (1.0 - 1e-6) * g.tendon_length)
        tubes.append((pts, tri))
    return tubes


def _internals(scene: Scene, plan, disc) -> dict:
    """Generic points to carry: name -> (points (n, 3), connectivity or areas)."""
    m = plan.muscle
    items = {"surface": (m.surface.vertices, m.surface.triangles)}
    if m.fibers is not None:
        items["fibers"] = (m.fibers.fibers.points, m.fibers.fibers.segments)
    if m.springs is not None:
        items["springs"] = (m.springs.springs.points, m.springs.springs.segments)
    if m.membrane is not None:
        items["membrane"] = (m.membrane.sheet.points, m.membrane.sheet.triangles)
    for i, (p, t) in enumerate(_tendon_tubes(scene, m.surface)):
        items[f"tendon_{i}"] = (p, t)
    caps = end_cap_points(m.surface, disc.spacing, m.supports.end_depth)
    for name, (p, area) in caps.items():
        items[f"held_{name}"] = (p, np.full(len(p), area))
    return items


def _follow(disc, result: RegistrationResult, points: np.ndarray, what: str) -> np.ndarray:
    """Registered positions (generic frame) of the points, on every rank."""
    emb = Embedding(disc.V, points, what=f"registered {what}", tolerance=disc.embed_tolerance)
    d = np.zeros((len(points), 3))
    d[emb.owned] = emb.positions(result.u.x.array)
    return points + disc.comm.allreduce(d, op=MPI.SUM)


def _write(scene: Scene, out: Path, result: RegistrationResult, moved: dict, plan,
           target_name: str) -> None:
    import meshio

    P = result.placement
    x_s, tri = moved["surface"]
    meshio.write(out / "registered.stl", meshio.Mesh(P.forward(x_s), [("triangle", tri)]))
    files = {}
    base = out / "scene"
    meshio.write(base / "registered_muscle.stl",
                 meshio.Mesh(P.muscle_frame(x_s), [("triangle", tri)]))
    files["surface"] = "scene/registered_muscle.stl"
    for key, cell in (("fibers", "line"), ("springs", "line"), ("membrane", "triangle")):
        if key in moved:
            x, conn = moved[key]
            if key != "springs":
                meshio.write(out / f"{key}.xdmf", meshio.Mesh(P.forward(x), [(cell, conn)]))
            meshio.write(base / f"{key}.vtu", meshio.Mesh(P.muscle_frame(x), [(cell, conn)]))
            files[key] = f"scene/{key}.vtu"
    tendons = []
    for i in range(2):
        if f"tendon_{i}" in moved:
            x, t = moved[f"tendon_{i}"]
            name = f"scene/tendon_{('origin', 'insertion')[i]}.stl"
            meshio.write(out / name, meshio.Mesh(P.muscle_frame(x), [("triangle", t)]))
            tendons.append(name)
    area_scale = float(np.linalg.det(P.U)) ** (2.0 / 3.0)
    lines = ["end,x,y,z,area_m2"]
    for end in ("origin", "insertion"):
        x, area = moved[f"held_{end}"]
        for p, a in zip(P.muscle_frame(x), area * area_scale, strict=True):
            lines.append(f"{end},{p[0]:.9g},{p[1]:.9g},{p[2]:.9g},{a:.6g}")
    (base / "ends.csv").write_text("\n".join(lines) + "\n")
    files["ends"] = "scene/ends.csv"
    data = scene_to_dict(scene)
    data.pop("registration", None)
    g = data["geometry"]
    for k in ("size", "length", "belly_radius", "tendon_radius", "n_axial", "n_around"):
        g.pop(k, None)
    g.update(kind="surface", file=files["surface"], scale=1.0, tendon_length=0.0,
             tendon_files=tendons)
    data["grid"]["offset"] = [0.0, 0.0, 0.0]
    data["boundary"]["ends_file"] = files["ends"]
    m = plan.muscle
    if m.fibers is not None:
        data["fibers"].update(file=files["fibers"], n_fibers=m.fibers.n_fibers,
                              max_isometric_force=m.fibers.F0, specific_tension=0.0)
    if m.springs is not None:
        data["tendon_springs"].update(file=files["springs"], strain_at_max_force=0.0,
                                      cross_section=m.springs.cross_section * area_scale)
    if m.membrane is not None:
        data["membrane"]["file"] = files["membrane"]
    act = data["activation"]
    if "file" in act:
        act["file"] = str(scene.resolve(act["file"]).resolve())
    header = ("# The generic scene " + (str(scene.path) if scene.path else "(built in code)")
              + " registered onto " + str(target_name) + ".\n# Muscle frame: line of "
              "action along x; placement.json places it in the target's frame. Nbf and F0 "
              "are the generic muscle's.")
    (out / "registered.toml").write_text(dumps_toml(data, header))


def _figure(result: RegistrationResult, generic, x_registered: np.ndarray, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from muscle_fenics.apps.registration import solid_moments
    from muscle_fenics.model.closest import TriangleSearch

    target = result.target
    P = result.placement
    before = P.forward(generic.vertices)
    after = P.forward(x_registered)
    _, c, cov = solid_moments(target.vertices, target.triangles)
    w, E = np.linalg.eigh(cov)
    E = E[:, ::-1]  # long axis first

    def plane(x):
        y = (x - c) @ E
        return y[:, 0], y[:, 1]

    d = TriangleSearch(after, generic.triangles).query(target.vertices).distance
    fig, ax = plt.subplots(1, 2, figsize=(12, 4.5))
    for a, (pts, label, style) in zip((ax[0],) * 3, (
            (target.vertices, "target", dict(s=1, c="0.6")),
            (before, "generic, pre-aligned", dict(s=1, c="tab:blue")),
            (after, "registered", dict(s=1, c="tab:red"))), strict=True):
        a.scatter(*plane(pts), label=label, **style)
    ax[0].set_aspect("equal")
    ax[0].legend(markerscale=8)
    ax[0].set_title("principal plane of the target (m)")
    sc = ax[1].scatter(*plane(target.vertices), c=1e3 * d, s=2, cmap="viridis")
    ax[1].set_aspect("equal")
    fig.colorbar(sc, ax=ax[1], label="distance to the registered surface (mm)")
    ax[1].set_title(f"target vertices: mean {1e3 * d.mean():.2f} mm, "
                    f"95 % {1e3 * np.percentile(d, 95):.2f} mm")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
