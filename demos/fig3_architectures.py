# %% [markdown]
# # The paper's Fig. 3: tendon force of three fiber architectures
#
# Parallel, pennate and bipennate fibers in the typical muscle, both tendon ends fixed, the
# activation an EMG-shaped burst (`demos/scenes/emg_burst.csv`). For each architecture: the
# 1D wire (the equilibrium muscle–tendon unit: same law, F0 and tendon), the embedded
# multi-fiber model on the coarse grid (≈20 trilinear hexes), on the same lattice kind with
# triquadratic hexes (≈46 hexes, `grid.degree = 2`), on the scene's own grid (the shipped
# scenes: 72 serendipity hexes for the pennate muscle, 72 triquadratic for the bipennate one)
# and on a fine grid (≈656 hexes), for two
# sets of scenes: the shipped ones (`demos/scenes/`: physiological tendons and aponeuroses)
# and the paper's settings (`demos/scenes/paper/`: its fiber counts and forces, its 200 kPa
# tendon springs and sheet). Writes `fig3.csv`
# (one column per run), `fig3_peaks.json` and `fig3.png` (one row per scene set) into `--out`
# (default `results/fig3`), and prints the peak forces.
#
# Run: `python demos/fig3_architectures.py [--out DIR] [--quick] [--sets shipped paper]`
# (`--quick`: the coarse grid and a shortened burst of the shipped scenes, for the test suite).
# Every run uses `newton` with the scenes' Δt = 5 ms, so that the grids differ by resolution
# only (`linearized` follows it on these scenes: README "Envelope").

# %%
import argparse
import csv
import json
import sys
from pathlib import Path

import numpy as np
from mpi4py import MPI

from muscle_fenics.apps.simulation import build
from muscle_fenics.apps.wire import run_wire
from muscle_fenics.config.describe import plan
from muscle_fenics.config.scene import load_scene

SCENES = Path(__file__).resolve().parent / "scenes"
SETS = {"shipped": SCENES, "paper": SCENES / "paper"}
ARCHITECTURES = ("parallel", "pennate", "bipennate")


def read_forces(path):
    with open(path) as f:
        rows = list(csv.DictReader(f))
    return (np.array([float(r["time_s"]) for r in rows]),
            np.array([float(r["tendon_force_N"]) for r in rows]))


# %% [markdown]
# ## The runs

# %%
def run_all(out: Path, sets, grids, overrides):
    curves, summaries = {}, {}
    comm = MPI.COMM_WORLD
    for set_name in sets:
        folder = SETS[set_name]
        for arch in ARCHITECTURES:
            scene = load_scene(folder / f"{arch}.toml",
                               overrides + ["output.fields_every=0", "model.kind=wire"])
            key = f"{set_name}_{arch}"
            wire_dir = out / f"{key}_wire"
            summaries[f"{key}_wire"] = run_wire(plan(scene), wire_dir, comm)
            curves[f"{key}_wire"] = read_forces(wire_dir / "forces.csv")
            for name, cells, degree in grids:
                if cells is None and set_name != "shipped":
                    continue  # the paper's scenes' own grid is the coarse one
                grid = [] if cells is None else [f"grid.cells={cells}", f"grid.degree={degree}",
                                                 "grid.element=lagrange"]
                sim = build(load_scene(folder / f"{arch}.toml", overrides + [
                    "output.fields_every=0", *grid]))
                run_dir = out / f"{key}_{name}"
                summaries[f"{key}_{name}"] = sim.run(run_dir, progress=False)
                curves[f"{key}_{name}"] = read_forces(run_dir / "forces.csv")
                s = summaries[f"{key}_{name}"]
                print(f"{set_name:7s} {arch:9s} {name:6s} {s['n_cells']:4d} hexes  "
                      f"peak {s['peak_tendon_force_N']:8.2f} N  "
                      f"({s['status']}, {s['steps_per_s']:.1f} steps/s)", flush=True)
            w = summaries[f"{key}_wire"]
            print(f"{set_name:7s} {arch:9s} wire              peak "
                  f"{w['peak_tendon_force_N']:8.2f} N  (F0 = {w['F0_N']:.1f} N, "
                  f"{w['n_fibers']} fibers)", flush=True)
    return curves, summaries


# %% [markdown]
# ## Table, CSV and figure

# %%
def write_outputs(out: Path, sets, curves, summaries):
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

    fig, axes = plt.subplots(len(sets), 3, figsize=(13, 3.8 * len(sets)), sharey=False,
                             squeeze=False)
    styles = {"wire": ("C0", "-"), "coarse": ("C3", "-"), "triquadratic": ("C2", "-"),
              "shipped": ("C1", ":"), "fine": ("k", "--")}
    for row, set_name in zip(axes, sets, strict=True):
        for ax, arch in zip(row, ARCHITECTURES, strict=True):
            for n in names:
                if n.startswith(f"{set_name}_{arch}_"):
                    kind = n.rsplit("_", 1)[1]
                    color, ls = styles[kind]
                    cells = summaries[n]["n_cells"]
                    label = ("1D Hill wire" if kind == "wire" else f"as shipped ({cells} hexes)"
                             if kind == "shipped" else f"{kind} grid ({cells} hexes)")
                    ax.plot(*curves[n], color=color, ls=ls, label=label)
            ax.set_title(f"{arch} ({set_name} scene)")
            ax.set_xlabel("time (s)")
            ax.grid(alpha=0.3)
        row[0].set_ylabel("tendon force (N)")
        row[0].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out / "fig3.png", dpi=120)


# %%
if __name__ == "__main__":
    parser = argparse.ArgumentParser()
    parser.add_argument("--out", type=Path, default=Path("results/fig3"))
    parser.add_argument("--quick", action="store_true")
    parser.add_argument("--sets", nargs="+", default=list(SETS), choices=list(SETS))
    args = parser.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    if args.quick:
        sets, grids = ["shipped"], [("coarse", 18, 1)]
        overrides = ["solver.t_end=0.2", "fibers.segments_per_fiber=8"]
    else:
        sets, grids = args.sets, [("coarse", 18, 1), ("triquadratic", 30, 2),
                                  ("shipped", None, None), ("fine", 608, 1)]
        overrides = ["solver.scheme=newton"]
    curves, summaries = run_all(args.out, sets, grids, overrides)
    write_outputs(args.out, sets, curves, summaries)
    failed = [n for n, s in summaries.items() if s["status"] != "ok"]
    print(f"wrote {args.out}/fig3.csv, fig3.png" + (f"; FAILED: {failed}" if failed else ""))
    sys.exit(1 if failed else 0)
