# %% [markdown]
# # The paper's Fig. 3: tendon force of three fiber architectures
#
# Parallel, pennate and bipennate fibers in the typical muscle, both tendon ends fixed, the
# activation an EMG-shaped burst (`demos/scenes/emg_burst.csv`). For each architecture: the
# classical 1D Hill wire (same law, same F0), the embedded multi-fiber model on the coarse grid
# (≈18 hexes) and on a fine grid (≈608 hexes). Writes `fig3.csv` (one column per run) and
# `fig3.png` into `--out` (default `results/fig3`), and prints the peak forces.
#
# Run: `python demos/fig3_architectures.py [--out DIR] [--quick]` (`--quick`: coarse grid and a
# shortened burst only, for the test suite). Both grids run `newton` with Δt = 10 ms, so that
# they differ by resolution only: with the scenes' `linearized` the 640-hex runs are cut back to
# failure near a ≈ 0.4, and on the coarse grid `linearized` lagged `newton` by ≈10 % (before its
# fv linearisation about the last step's rates, README "Findings").

# %%
import argparse
import csv
import json
import sys
from pathlib import Path

import numpy as np
from mpi4py import MPI

from muscle_fenics.scene import load_scene
from muscle_fenics.simulation import build
from muscle_fenics.wire import run_wire

SCENES = Path(__file__).resolve().parent / "scenes"
ARCHITECTURES = ("parallel", "pennate", "bipennate")


def read_forces(path):
    with open(path) as f:
        rows = list(csv.DictReader(f))
    return (np.array([float(r["time_s"]) for r in rows]),
            np.array([float(r["tendon_force_N"]) for r in rows]))


# %% [markdown]
# ## The runs

# %%
def run_all(out: Path, grids, overrides, fine_architectures):
    curves, summaries = {}, {}
    comm = MPI.COMM_WORLD
    for arch in ARCHITECTURES:
        scene = load_scene(SCENES / f"{arch}.toml", overrides + ["output.fields_every=0"])
        wire_dir = out / f"{arch}_wire"
        summaries[f"{arch}_wire"] = run_wire(scene, wire_dir, comm)
        curves[f"{arch}_wire"] = read_forces(wire_dir / "forces.csv")
        for name, cells, extra in grids:
            if name == "fine" and arch not in fine_architectures:
                continue
            sim = build(load_scene(SCENES / f"{arch}.toml", overrides + extra + [
                "output.fields_every=0", f"grid.cells={cells}"]))
            run_dir = out / f"{arch}_{name}"
            summaries[f"{arch}_{name}"] = sim.run(run_dir, progress=False)
            curves[f"{arch}_{name}"] = read_forces(run_dir / "forces.csv")
            s = summaries[f"{arch}_{name}"]
            print(f"{arch:9s} {name:6s} {s['n_cells']:4d} hexes  "
                  f"peak {s['peak_tendon_force_N']:8.2f} N  "
                  f"({s['status']}, {s['steps_per_s']:.1f} steps/s)", flush=True)
        w = summaries[f"{arch}_wire"]
        print(f"{arch:9s} wire              peak {w['peak_tendon_force_N']:8.2f} N  "
              f"(F0 = {w['F0_N']:.1f} N, {w['n_fibers']} fibers)", flush=True)
    return curves, summaries


# %% [markdown]
# ## Table, CSV and figure

# %%
def write_outputs(out: Path, curves, summaries):
    names = list(curves)
    t = curves[names[0]][0]
    with open(out / "fig3.csv", "w") as f:
        f.write("time_s," + ",".join(f"{n}_N" for n in names) + "\n")
        for k in range(len(t)):
            f.write(f"{t[k]:.6g}," + ",".join(
                f"{np.interp(t[k], *curves[n]):.6g}" for n in names) + "\n")
    peaks = {n: summaries[n]["peak_tendon_force_N"] for n in names}
    (out / "fig3_peaks.json").write_text(json.dumps(peaks, indent=2) + "\n")
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 3, figsize=(13, 3.8), sharey=False)
    styles = {"wire": ("C0", "-"), "coarse": ("C3", "-"), "fine": ("k", "--")}
    for ax, arch in zip(axes, ARCHITECTURES, strict=True):
        for n in names:
            if n.startswith(arch + "_"):
                kind = n.split("_", 1)[1]
                color, ls = styles[kind]
                cells = summaries[n]["n_cells"]
                label = "1D Hill wire" if kind == "wire" else f"{kind} grid ({cells} hexes)"
                ax.plot(*curves[n], color=color, ls=ls, label=label)
        ax.set_title(arch)
        ax.set_xlabel("time (s)")
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("tendon force (N)")
    axes[0].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out / "fig3.png", dpi=120)


# %%
if __name__ == "__main__":
    parser = argparse.ArgumentParser()
    parser.add_argument("--out", type=Path, default=Path("results/fig3"))
    parser.add_argument("--quick", action="store_true")
    parser.add_argument("--fine-architectures", nargs="*", default=list(ARCHITECTURES),
                        help="which architectures also run on the fine grid (slow: pennate and "
                             "bipennate need dt cut-backs there)")
    args = parser.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    if args.quick:
        grids = [("coarse", 18, [])]
        overrides = ["solver.t_end=0.2", "fibers.segments_per_fiber=8"]
    else:
        grids = [("coarse", 18, []), ("fine", 608, [])]
        overrides = ["solver.scheme=newton", "solver.dt=0.01"]
    curves, summaries = run_all(args.out, grids, overrides, args.fine_architectures)
    write_outputs(args.out, curves, summaries)
    failed = [n for n, s in summaries.items() if s["status"] != "ok"]
    print(f"wrote {args.out}/fig3.csv, fig3.png" + (f"; FAILED: {failed}" if failed else ""))
    sys.exit(1 if failed else 0)
