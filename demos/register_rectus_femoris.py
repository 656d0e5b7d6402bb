# %% [markdown]
# # A subject-specific bipennate muscle: registration onto a rectus femoris
#
# The paper (§3.3) personalises its typical muscle onto a rectus femoris segmented from MRI
# and simulates the result. Here the target is `meshes/rectus_femoris.stl`, a procedurally
# generated rectus-femoris-like surface (longer, curved, asymmetric, placed along a tilted
# axis away from the origin: `meshes/rectus_femoris.py` says how), and the generic model is
# the shipped bipennate scene with its fibers, aponeuroses and tendon springs.
#
# 1. `muscle-fenics register`: principal-axes pre-alignment, then stiffness stages of
#    two-sided closest-point springs with the grid's matrix as regulariser; it writes the
#    registered surface, fibers and sheets, `registration.csv` / `.png` and a runnable scene.
# 2. The registered scene runs the isometric EMG burst (both tendon ends held).
#
# Run: `python demos/register_rectus_femoris.py [--out DIR] [--quick]` (`--quick`: three
# stages and the burst's onset to 0.2 s, what the test suite runs). Writes into `--out` (default
# `results/rectus_femoris`): `registration/` (the registration's outputs) and `run/` (the
# simulation's forces.csv, summary.json, fields, fibers).

# %%
import argparse
import json
import logging
import sys
from pathlib import Path

from mpi4py import MPI

from muscle_fenics.apps.bench import TRILINEAR_20
from muscle_fenics.apps.personalise import personalise
from muscle_fenics.apps.simulation import build
from muscle_fenics.config.scene import load_scene

ROOT = Path(__file__).resolve().parents[1]

parser = argparse.ArgumentParser(description=__doc__)
parser.add_argument("--out", type=Path, default=Path("results/rectus_femoris"))
parser.add_argument("--quick", action="store_true")
args = parser.parse_args(sys.argv[1:])
comm = MPI.COMM_WORLD
logging.getLogger().addFilter(lambda record: record.levelno >= logging.WARNING)  # FFCx builds


def say(*text):
    if comm.rank == 0:
        print(*text, flush=True)


# %% [markdown]
# ## Registration

# %%
# --quick: 3 stages and the paper's 20 trilinear hexes (the scene ships quadratic ones)
overrides = ["registration.stages=3", *TRILINEAR_20] if args.quick else []
generic = load_scene(ROOT / "demos" / "scenes" / "bipennate.toml", overrides)
summary = personalise(generic, args.out / "registration",
                      str(ROOT / "meshes" / "rectus_femoris.stl"), comm, log=say)
say(f"registered in {summary['wall_s']:.1f} s: mean distance {summary['mean_forward_mm']:.3f} "
    f"mm (muscle → target) / {summary['mean_backward_mm']:.3f} mm (target → muscle), 95th "
    f"percentile {summary['p95_forward_mm']:.3f} / {summary['p95_backward_mm']:.3f} mm, "
    f"volume {1e6 * summary['volume_m3']:.2f} cm³ (target "
    f"{1e6 * summary['target_volume_m3']:.2f} cm³), min det F {summary['min_det_F']:.3f}")

# %% [markdown]
# ## The personalised muscle under the EMG burst

# %%
run_overrides = ["solver.t_end=0.2"] if args.quick else []
scene = load_scene(args.out / "registration" / "registered.toml", run_overrides)
result = build(scene).run(args.out / "run", progress=False)
say(f"{result['status']}: {result['n_steps']} steps on {result['n_cells']} hexes, peak tendon "
    f"force {result['peak_tendon_force_N']:.1f} N (F0 = {result['F0_N']:.0f} N)")
if comm.rank == 0:
    (args.out / "demo.json").write_text(json.dumps(
        {"registration": summary, "run": {k: result[k] for k in (
            "status", "n_steps", "n_cells", "peak_tendon_force_N", "F0_N")}}, indent=1))
