# %% [markdown]
# # The paper's Fig. 4: transverse stiffness against activation
#
# The muscle, both tendon ends held, is activated isometrically to a ∈ {0, 0.1, …, 1}
# (quasi-static continuation from rest), then pulled transversally to its line of action by a
# force spread over a disc of the surface at mid-belly (`[[boundary.loads]] kind = "patch"`),
# in two load levels F/2 and F. The patch's displacement δ along the force gives the secant
# stiffness k = F/δ(F) and the tangent stiffness (F − F/2)/(δ(F) − δ(F/2)). The strain field:
# the maximum principal Green–Lagrange strain on the sagittal plane (the plane of the line of
# action and the pull, z = 0), sampled at points through the grid's own displacement gradient
# and drawn on the deformed plane, at a = 0, 0.5, 1 under F, with a shared colour scale.
#
# Run: `python demos/fig4_transverse.py [--out DIR] [--quick] [--force F] [--grid-cells N]`
# (`--quick`: a ∈ {0, 0.5, 1}, parallel only, what the test suite runs). Writes `fig4.csv`,
# `fig4.json` and `fig4.png` into `--out` (default `results/fig4`), and the fields of the
# strain-plane runs (`fields_a*/fields.xdmf`, with the nodal strain) for ParaView.

# %%
import argparse
import csv
import json
import logging
import sys
import time
from pathlib import Path

import numpy as np
from mpi4py import MPI

from muscle_fenics.apps.simulation import build
from muscle_fenics.config.scene import load_scene
from muscle_fenics.embedded.embedding import Embedding
from muscle_fenics.run.probes import max_principal_strain

SCENES = Path(__file__).resolve().parent / "scenes"
parser = argparse.ArgumentParser(description=__doc__)
parser.add_argument("--out", type=Path, default=Path("results/fig4"))
parser.add_argument("--quick", action="store_true")
parser.add_argument("--force", type=float, default=2.0, help="F, N (default 2)")
parser.add_argument("--radius", type=float, default=0.01, help="patch radius, m")
parser.add_argument("--grid-cells", type=int, default=18)
parser.add_argument("--architectures", nargs="+",
                    default=["parallel", "pennate", "bipennate"])
parser.add_argument("--activations", nargs="+", type=float, default=None,
                    help="default 0, 0.1, ..., 1 (--quick: 0, 0.5, 1)")
parser.add_argument("--no-strain", action="store_true", help="skip the strain-plane runs")
parser.add_argument("--replot", action="store_true",
                    help="redraw fig4.png from the rows stored in --out/fig4.json (no runs; "
                         "the strain planes are not stored, so none are drawn)")
parser.add_argument("--scene", type=Path, default=None,
                    help="one scene file instead of the shipped architectures (e.g. a "
                         "registered muscle's registered.toml)")
args = parser.parse_args(sys.argv[1:])
comm = MPI.COMM_WORLD
logging.getLogger().addFilter(lambda record: record.levelno >= logging.WARNING)
ACTIVATIONS = args.activations or ([0.0, 0.5, 1.0] if args.quick
                                   else [round(0.1 * k, 1) for k in range(11)])
ARCHS = ["parallel"] if args.quick else args.architectures
if args.scene is not None:
    ARCHS = [args.scene.stem]
STRAIN_ACTIVATIONS = (0.0, 0.5, 1.0)


def say(*text):
    if comm.rank == 0:
        print(*text, flush=True)


def scene_file(arch):
    return args.scene if args.scene is not None else SCENES / f"{arch}.toml"


def patch_position(path):
    """The top of the muscle (largest y) at mid-length: where the surface's vertices near
    the middle cross-section reach highest."""
    from muscle_fenics.config.describe import make_surface

    surface = make_surface(load_scene(path))
    lo, hi = surface.bounds
    v = surface.vertices
    mid = 0.5 * (lo[0] + hi[0])
    near = v[np.abs(v[:, 0] - mid) <= 0.02 * (hi[0] - lo[0])]
    return [float(c) for c in near[np.argmax(near[:, 1])]]


def scene_for(arch, a):
    """The scene, held at both ends, activated to a by t = 1 (quasi-static), the patch force
    ramped from 0 at t = 1 to F at t = 3."""
    position = patch_position(scene_file(arch))
    patch = (f'[{{kind = "patch", position = {position}, radius = {args.radius}, '
             f'force = [0.0, {args.force}, 0.0]}}]')
    return load_scene(scene_file(arch), [
        f"grid.cells={args.grid_cells}", "grid.degree=1", "grid.element=lagrange",
        "solver.scheme=quasistatic", "solver.dt=1.0",
        "solver.t_end=3.0", "boundary.ramp_start=1.0", "boundary.ramp_time=2.0",
        f"activation.constant={a}", f"boundary.loads={patch}", "output.fields_every=1"])


def transverse(arch, a, fields_dir=None):
    """(δ(F/2), δ(F)) of the patch along the force (m), the simulation, its substeps."""
    sim = build(scene_for(arch, a))
    patch = sim.muscle.supports.patches[0]
    emb = Embedding(sim.disc.V, patch.points, what="patch points")
    direction = np.asarray(patch.force) / np.linalg.norm(patch.force)

    def delta():
        d = np.zeros((len(patch.points), 3))
        d[emb.owned] = emb.positions(sim.u.x.array)
        return float(patch.displacement(comm.allreduce(d, op=MPI.SUM)) @ direction)

    if fields_dir is not None:
        summary = sim.run(fields_dir, progress=False)
        if summary["status"] != "ok":
            raise RuntimeError(f"{arch}, a = {a}: {summary['message']}")
        return None, sim, summary["quasistatic_substeps"]
    values, substeps = [], 0
    for t0, t1 in ((0.0, 1.0), (1.0, 2.0), (2.0, 3.0)):
        reports = sim.stepper.advance(t0, t1)
        substeps += sum(r.substeps for r in reports)
        values.append(delta())
    base, half, full = values
    return (half - base, full - base), sim, substeps


# %% [markdown]
# ## Stiffness against activation

# %%
rows = []
t_start = time.perf_counter()
if args.replot:
    stored = json.loads((args.out / "fig4.json").read_text())
    rows = stored["rows"]
    args.force, args.radius = stored["force_N"], stored["radius_m"]
    ARCHS = list(dict.fromkeys(r["architecture"] for r in rows))
for arch in [] if args.replot else ARCHS:
    for a in ACTIVATIONS:
        (d_half, d_full), sim, substeps = transverse(arch, a)
        F = args.force
        rows.append({"architecture": arch, "activation": a, "hexes": sim.disc.summary.n_cells,
                     "delta_half_mm": 1e3 * d_half, "delta_full_mm": 1e3 * d_full,
                     "secant_N_per_m": F / d_full,
                     "tangent_N_per_m": 0.5 * F / (d_full - d_half), "substeps": substeps})
        say(f"{arch:9s} a = {a:.1f}: δ = {1e3 * d_full:.4f} mm, k = {F / d_full:.1f} N/m "
            f"(tangent {0.5 * F / (d_full - d_half):.1f}), {substeps} sub-steps")
elapsed = stored["seconds"] if args.replot else time.perf_counter() - t_start
say(f"{len(rows)} cases in {elapsed:.1f} s")

# %% [markdown]
# ## Strain on the sagittal plane (bipennate, or the first architecture)

# %%
arch_s = "bipennate" if "bipennate" in ARCHS else ARCHS[0]
z_plane = 0.0 if args.scene is None else patch_position(scene_file(arch_s))[2]
planes = []
for a in () if args.no_strain or args.replot else STRAIN_ACTIVATIONS:
    _, sim, _ = transverse(arch_s, a, args.out / f"fields_a{a:.1f}")
    surface = sim.muscle.surface
    lo, hi = surface.bounds
    xs = np.linspace(lo[0], hi[0], 161)
    ys = np.linspace(lo[1], hi[1], 61)
    X, Y = np.meshgrid(xs, ys, indexing="ij")
    P = np.column_stack([X.ravel(), Y.ravel(), np.full(X.size, z_plane)])
    inside = surface.inside(P)
    P = P[inside]
    from muscle_fenics.run.probes import probe

    u = probe(sim.u, P)
    e = max_principal_strain(sim.u, P)
    tol = 0.01 * (hi[2] - lo[2])
    ring = surface.vertices[np.abs(surface.vertices[:, 2] - z_plane) < tol]
    planes.append((a, P + u, e, ring + probe(sim.u, ring)))

if comm.rank == 0:
    args.out.mkdir(parents=True, exist_ok=True)
    with open(args.out / "fig4.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    ratios = {}
    for arch in ARCHS:
        k = [r["secant_N_per_m"] for r in rows if r["architecture"] == arch]
        ratios[arch] = {"k0_N_per_m": k[0], "k1_N_per_m": k[-1], "ratio": k[-1] / k[0],
                        "increasing": bool(np.all(np.diff(k) > 0))}
    (args.out / "fig4.json").write_text(json.dumps(
        {"force_N": args.force, "radius_m": args.radius, "seconds": elapsed, "rows": rows,
         "stiffness_ratio": ratios}, indent=1))
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig = plt.figure(figsize=(13, 7.5) if planes else (11, 4.5))
    ax = fig.add_subplot(2, 1, 1) if planes else fig.add_subplot(1, 1, 1)
    for arch in ARCHS:
        rs = [r for r in rows if r["architecture"] == arch]
        ax.plot([r["activation"] for r in rs], [r["secant_N_per_m"] for r in rs], "o-",
                label=f"{arch} (secant)")
        ax.plot([r["activation"] for r in rs], [r["tangent_N_per_m"] for r in rs], "x--",
                color=ax.lines[-1].get_color(), alpha=0.6, label=f"{arch} (tangent)")
    ax.set_xlabel("activation a")
    ax.set_ylabel("transverse stiffness (N/m)")
    hexes = sorted({r["hexes"] for r in rows})
    grid = (f"{hexes[0]} hexes" if len(hexes) == 1 else
            f"{hexes[0]}–{hexes[-1]} hexes")
    ax.set_title(f"{'(a) ' if planes else ''}transverse stiffness: a pull of {args.force:g} N "
                 f"over a {1e3 * args.radius:g} mm patch at mid-belly, both tendon ends held, "
                 f"quasi-static, {grid}", fontsize=10)
    ax.legend(ncol=3, fontsize=8)
    vmax = max((float(np.nanmax(p[2])) for p in planes), default=1.0)
    for i, (a, pts, e, ring) in enumerate(planes):
        axp = fig.add_subplot(2, 3, 4 + i)
        sc = axp.scatter(1e3 * pts[:, 0], 1e3 * pts[:, 1], c=e, s=3, vmin=0.0, vmax=vmax,
                         cmap="magma")
        axp.plot(1e3 * ring[:, 0], 1e3 * ring[:, 1], "k.", ms=1.5)
        axp.set_aspect("equal")
        axp.set_title(f"(b) {arch_s}, a = {a:g}, plane z = {1e3 * z_plane:g} mm",
                      fontsize=10)
        axp.set_xlabel("x (mm)")
        if i == 0:
            axp.set_ylabel("y (mm)")
    if planes:
        fig.colorbar(sc, ax=fig.axes[1:], shrink=0.8,
                     label="max principal Green–Lagrange strain")
    if not planes:
        fig.tight_layout()
    fig.savefig(args.out / "fig4.png", dpi=120)
    print(f"wrote {args.out}/fig4.csv, fig4.json, fig4.png")
