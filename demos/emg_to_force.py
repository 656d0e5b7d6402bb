# %% [markdown]
# # From raw EMG to tendon force
#
# The whole chain on the shipped synthetic record (`demos/scenes/emg_raw.csv`, made by
# `muscle_fenics/signals/synthetic_emg.py`: band-limited noise modulated by two bursts to 60 % and
# 90 % of MVC, with an MVC recording `emg_mvc.csv`): band-pass 20–450 Hz, rectification, 6 Hz
# envelope, normalisation by the MVC envelope peak, Zajac's activation dynamics — zero-phase
# (offline) and causal (what a live stream allows) — then the bipennate muscle on its coarse
# grid (`demos/scenes/emg_bipennate.toml`). Writes into `--out` (default `results/emg`):
# `run/forces.csv`, `run/forces.sto` (OpenSim), `emg_to_force.png` (raw EMG; envelope,
# excitation and activation; tendon force) and `emg_to_force.json` (the envelope's correlation
# with the generator's, the causal chain's lag).
#
# Run: `python demos/emg_to_force.py [--out DIR] [--quick]` (`--quick`: the first 0.5 s).

# %%
import argparse
import json
import logging
import sys
from pathlib import Path

import numpy as np
from mpi4py import MPI

from muscle_fenics.apps.simulation import build
from muscle_fenics.config.scene import load_scene
from muscle_fenics.signals import emg
from muscle_fenics.signals.synthetic_emg import envelope_of_record

SCENES = Path(__file__).resolve().parent / "scenes"
parser = argparse.ArgumentParser(description=__doc__)
parser.add_argument("--out", type=Path, default=Path("results/emg"))
parser.add_argument("--quick", action="store_true")
args = parser.parse_args(sys.argv[1:])
comm = MPI.COMM_WORLD
logging.getLogger().addFilter(lambda record: record.levelno >= logging.WARNING)

# %% [markdown]
# ## The processing chain, offline and causal

# %%
t, x, name = emg.read_record(SCENES / "emg_raw.csv", None)
tm, xm, _ = emg.read_record(SCENES / "emg_mvc.csv", None)
offline = emg.process(t, x, emg.EmgProcessing(), mvc_record=(tm, xm))
causal = emg.process(t, x, emg.EmgProcessing(causal=True), mvc_record=(tm, xm))
m = envelope_of_record(t)
fs = emg.sampling_rate(t)


def lag(y, ref):
    c = np.correlate(y - y.mean(), ref - ref.mean(), "full")
    return float((np.argmax(c) - (len(ref) - 1)) / fs)


report = {"envelope_correlation_offline": float(np.corrcoef(offline.envelope, m)[0, 1]),
          "envelope_correlation_causal": float(np.corrcoef(causal.envelope, m)[0, 1]),
          "envelope_lag_offline_s": lag(offline.envelope, m),
          "envelope_lag_causal_s": lag(causal.envelope, m),
          "activation_lag_offline_s": lag(offline.activation, m),
          "activation_lag_causal_s": lag(causal.activation, m), "mvc": offline.mvc}

# %% [markdown]
# ## The muscle

# %%
overrides = ["solver.t_end=0.5"] if args.quick else []
sim = build(load_scene(SCENES / "emg_bipennate.toml", overrides))
summary = sim.run(args.out / "run", progress=False)
report.update(status=summary["status"], peak_tendon_force_N=summary["peak_tendon_force_N"])
if comm.rank == 0:
    print(json.dumps(report, indent=1))
    (args.out / "emg_to_force.json").write_text(json.dumps(report, indent=1))
    rows = np.loadtxt(args.out / "run" / "forces.csv", delimiter=",", skiprows=1)
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(3, 1, figsize=(9, 8), sharex=True)
    ax[0].plot(t, x, lw=0.3, color="0.3")
    ax[0].set_ylabel(f"raw EMG ({name.split('_')[-1]})")
    ax[1].plot(t, m, "k:", label="generator's excitation")
    ax[1].plot(t, offline.excitation, label="excitation (zero-phase)")
    ax[1].plot(t, causal.excitation, label="excitation (causal)", alpha=0.7)
    ax[1].plot(offline.activation_times, offline.activation, label="activation (Zajac)")
    ax[1].set_ylabel("normalised")
    ax[1].legend(fontsize=8, ncol=2)
    ax[2].plot(rows[:, 0], rows[:, 2], color="tab:red")
    ax[2].set_ylabel("tendon force (N)")
    ax[2].set_xlabel("time (s)")
    ax[0].set_title("raw EMG → envelope → activation → bipennate muscle (20 hexes)")
    fig.tight_layout()
    fig.savefig(args.out / "emg_to_force.png", dpi=120)
    print(f"wrote {args.out}/emg_to_force.png, run/forces.csv, run/forces.sto")
