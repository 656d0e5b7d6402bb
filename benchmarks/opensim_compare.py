"""Our wire against OpenSim's Millard2012EquilibriumMuscle and Thelen2003Muscle.

    make opensim                      # the OpenSim wheel in its own venv (.venv-opensim)
    python benchmarks/opensim_compare.py --out docs/opensim [--arch parallel pennate bipennate]

One muscle, both path points on the ground (fixed ends), driven by the shipped scene's
activation (the EMG burst; OpenSim: a prescribed excitation, Millard's activation dynamics
ignored so that activation = excitation; Thelen's cannot be, its time constants are 1 ms),
with the wire's parameters: F0, optimal fiber length,
tendon slack length, pennation at optimal length, Vmax = Vvm = 10 l_opt/s, fiber damping 0.1
(Millard's default; our wire gets the same damping force β F0 λ̇/Vvm), an activation floor of
0.01 on both sides (OpenSim's Millard keeps its activation model's 0.01 floor even with
minimum_activation = 0 and activation dynamics ignored: measured),
and the tendon strain at one normalised force that gives OpenSim's tendon our tendon's stiffness
at F0 (ε = F0 / (K_T l_ts)). Three wires per architecture, all on Δt = 1 ms:

- ``ours``: the wire as shipped (Gaussian fl, the bounded hyperbola fv with an activation-
  dependent Vmax, a linear tendon);
- ``ours_millard_curves``: the same integrator with OpenSim's own curves (active fl, fv,
  passive fl and tendon force–strain, tabulated from OpenSim's calcValue on fine grids and
  interpolated): what is left is the formulation and the integration;
- OpenSim's Millard (and Thelen) integrated by OpenSim's Manager.

The OpenSim side runs in .venv-opensim (its wheel brings its own numpy 2: it never enters the
project's interpreter) as ``python benchmarks/opensim_compare.py --opensim-side``, reading and
writing JSON on stdin/stdout. Writes DIR/opensim_compare.json, DIR/opensim_compare.md and
DIR/opensim_compare.png.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
OPENSIM_PY = ROOT / ".venv-opensim" / "bin" / "python"
DT = 1e-3
DAMPING = 0.1
THELEN_TAU = 1e-3
MIN_ACTIVATION = 0.01


# ------------------------------------------------------------------ the OpenSim side
def opensim_side(job: dict) -> dict:
    """Integrate Millard's and Thelen's muscle in a one-muscle model (fixed ends); tabulate
    Millard's curves."""
    import opensim as osim

    p = job["params"]
    times, acts = np.array(job["times"]), np.array(job["activation"])
    out = {"curves": {}}
    for kind in ("millard", "thelen"):
        model = osim.Model()
        model.setName(f"wire_{kind}")
        if kind == "millard":
            m = osim.Millard2012EquilibriumMuscle("muscle", p["F0"], p["l_opt"], p["l_ts"],
                                                  p["alpha_opt"])
            m.set_fiber_damping(DAMPING)
            m.set_minimum_activation(0.0)
            m.set_min_control(0.0)  # min_control is set from minimum_activation (0.01) at build
            m.upd_TendonForceLengthCurve().set_strain_at_one_norm_force(p["tendon_strain"])
        else:
            m = osim.Thelen2003Muscle("muscle", p["F0"], p["l_opt"], p["l_ts"], p["alpha_opt"])
            m.set_FmaxTendonStrain(p["tendon_strain"])
            # Thelen's activation dynamics cannot be switched off: 1 ms time constants
            m.set_activation_time_constant(THELEN_TAU)
            m.set_deactivation_time_constant(THELEN_TAU)
        m.set_max_contraction_velocity(p["vmax"])
        if kind == "millard":
            m.set_ignore_activation_dynamics(True)
        m.addNewPathPoint("origin", model.getGround(), osim.Vec3(0, 0, 0))
        m.addNewPathPoint("insertion", model.getGround(), osim.Vec3(p["L_mt"], 0, 0))
        model.addForce(m)
        controller = osim.PrescribedController()
        controller.addActuator(m)
        fn = osim.PiecewiseLinearFunction()
        for t, a in zip(times, acts, strict=True):
            fn.addPoint(float(t), float(max(a, 0.0)))
        controller.prescribeControlForActuator("muscle", fn)
        model.addController(controller)
        state = model.initSystem()
        m.setActivation(state, float(max(acts[0], 0.0)))
        model.equilibrateMuscles(state)
        manager = osim.Manager(model)
        manager.setIntegratorAccuracy(1e-9)
        manager.initialize(state)
        force, fiber = [], []
        for t in times[1:]:
            state = manager.integrate(float(t))
            model.realizeDynamics(state)
            force.append(m.getTendonForce(state))
            fiber.append(m.getFiberLength(state))
        out[kind] = {"tendon_force": force, "fiber_length": fiber}
        if kind == "millard":
            x = np.linspace(0.3, 1.9, 1601)
            v = np.linspace(-1.0, 1.0, 2001)
            e = np.linspace(1.0 - 0.01, 1.0 + 2.0 * p["tendon_strain"], 1001)
            out["curves"] = {
                "fl_x": x.tolist(),
                "fl": [m.getActiveForceLengthCurve().calcValue(float(z)) for z in x],
                "fp": [m.getFiberForceLengthCurve().calcValue(float(z)) for z in x],
                "fv_x": v.tolist(),
                "fv": [m.getForceVelocityCurve().calcValue(float(z)) for z in v],
                "ft_x": e.tolist(),
                "ft": [m.getTendonForceLengthCurve().calcValue(float(z)) for z in e]}
    return out


# ------------------------------------------------------------------ our side
@dataclass(frozen=True)
class TabulatedLaw:
    """OpenSim's Millard curves as a Hill law for the wire (the interface of
    :class:`muscle_fenics.laws.hill.HillLaw` that :mod:`muscle_fenics.laws.mtu` uses): F = F0
    (a fl(λ)
    fv(λ̇ / Vmax) + fp(λ)), Vmax constant; derivatives by central differences of the
    interpolants."""

    curves: dict
    max_contraction_velocity: float

    def _interp(self, name, x):
        xs = self.curves["fl_x" if name == "fp" else f"{name}_x"]
        return np.interp(x, xs, self.curves[name])

    def _d(self, name, x, h=1e-6):
        return (self._interp(name, x + h) - self._interp(name, x - h)) / (2 * h)

    def force(self, a, lam, rate, F0):
        v = rate / self.max_contraction_velocity
        fl, fv, fp = self._interp("fl", lam), self._interp("fv", v), self._interp("fp", lam)
        T = F0 * (a * fl * fv + fp)
        T_lam = F0 * (a * self._d("fl", lam) * fv + self._d("fp", lam))
        T_rate = F0 * a * fl * self._d("fv", v) / self.max_contraction_velocity
        return T, T_lam, T_rate


def millard_curves_unit(unit, curves: dict):
    """``unit`` with OpenSim's Millard curves: the tabulated Hill law and the normalised
    tendon curve F = F0 f_T(l_t / l_ts)."""
    from muscle_fenics.laws.mtu import MuscleTendonUnit

    @dataclass(frozen=True)
    class CurveTendonUnit(MuscleTendonUnit):
        def tendon_force(self, l_t):
            xs, fs, h = curves["ft_x"], curves["ft"], 1e-7
            x = l_t / self.tendon_slack_length
            df = (np.interp(x + h, xs, fs) - np.interp(x - h, xs, fs)) / (2 * h)
            return (self.F0 * float(np.interp(x, xs, fs)),
                    self.F0 * float(df) / self.tendon_slack_length)

    fields = {k: getattr(unit, k) for k in MuscleTendonUnit.__dataclass_fields__}
    fields["law"] = TabulatedLaw(curves, unit.law.max_contraction_velocity)
    return CurveTendonUnit(**fields)


def compare(arch: str) -> dict:
    from muscle_fenics.config.describe import plan
    from muscle_fenics.config.scene import load_scene
    from muscle_fenics.laws.mtu import integrate

    p = plan(load_scene(ROOT / "demos" / "scenes" / f"{arch}.toml",
                        ["model.kind=wire", f"wire.fiber_damping={DAMPING}"]))
    unit = p.wire

    def activation(t):  # OpenSim's floor, for both sides
        return max(float(p.muscle.activation(t)), MIN_ACTIVATION)

    n = round(p.t_end / DT)
    times = np.linspace(0.0, p.t_end, n + 1)
    acts = np.array([float(activation(t)) for t in times])
    params = {"F0": unit.F0, "l_opt": unit.optimal_length, "l_ts": unit.tendon_slack_length,
              "alpha_opt": unit.rest_pennation, "L_mt": unit.path_length,
              "vmax": unit.law.max_contraction_velocity,
              "tendon_strain": unit.F0 / (unit.tendon_stiffness * unit.tendon_slack_length)}
    with tempfile.TemporaryDirectory() as scratch:  # OpenSim writes opensim.log in its cwd
        proc = subprocess.run([str(OPENSIM_PY), str(Path(__file__).resolve()), "--opensim-side"],
                              text=True, cwd=scratch, capture_output=True,
                              input=json.dumps({"params": params, "times": times.tolist(),
                                                "activation": acts.tolist()}))
    if proc.returncode != 0:
        raise RuntimeError(f"the OpenSim side failed: {proc.stderr[-2000:]}")
    osim = json.loads(proc.stdout.strip().splitlines()[-1])
    ours = [s.tendon_force for s in integrate(unit, activation, times)]
    ours_mc = [s.tendon_force for s in integrate(millard_curves_unit(unit, osim["curves"]),
                                                  activation, times)]
    F0 = unit.F0

    def diff(a, b):
        a, b = np.asarray(a), np.asarray(b)
        return {"max_abs_over_F0": float(np.max(np.abs(a - b)) / F0),
                "peak_rel": float((a.max() - b.max()) / b.max())}

    return {"arch": arch, "params": params, "times": times[1:].tolist(),
            "activation": acts[1:].tolist(),
            "forces": {"ours": ours, "ours_millard_curves": ours_mc,
                       "opensim_millard": osim["millard"]["tendon_force"],
                       "opensim_thelen": osim["thelen"]["tendon_force"]},
            "peaks_N": {"ours": max(ours), "ours_millard_curves": max(ours_mc),
                        "opensim_millard": max(osim["millard"]["tendon_force"]),
                        "opensim_thelen": max(osim["thelen"]["tendon_force"])},
            "differences": {
                "ours_millard_curves vs opensim_millard": diff(ours_mc,
                                                              osim["millard"]["tendon_force"]),
                "ours vs opensim_millard": diff(ours, osim["millard"]["tendon_force"]),
                "ours vs opensim_thelen": diff(ours, osim["thelen"]["tendon_force"])}}


def write_outputs(results: list[dict], out: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out.mkdir(parents=True, exist_ok=True)
    (out / "opensim_compare.json").write_text(json.dumps(results, indent=1))
    lines = ["| architecture | F0 (N) | α_opt | peak: ours / ours + Millard's curves / OpenSim "
             "Millard / OpenSim Thelen (N) | max \\|Δ\\| / F0: ours + Millard's curves vs "
             "Millard | ours vs Millard | ours vs Thelen |", "|---|---|---|---|---|---|---|"]
    for r in results:
        pk, d = r["peaks_N"], r["differences"]
        lines.append(
            f"| {r['arch']} | {r['params']['F0']:.1f} | "
            f"{np.degrees(r['params']['alpha_opt']):.1f}° | {pk['ours']:.1f} / "
            f"{pk['ours_millard_curves']:.1f} / {pk['opensim_millard']:.1f} / "
            f"{pk['opensim_thelen']:.1f} | "
            f"{100 * d['ours_millard_curves vs opensim_millard']['max_abs_over_F0']:.2f} % | "
            f"{100 * d['ours vs opensim_millard']['max_abs_over_F0']:.2f} % | "
            f"{100 * d['ours vs opensim_thelen']['max_abs_over_F0']:.2f} % |")
    (out / "opensim_compare.md").write_text("\n".join(lines) + "\n")
    fig, axes = plt.subplots(1, len(results), figsize=(5 * len(results), 4.2), squeeze=False)
    labels = {"ours": "muscle_fenics wire, its own curves",
              "ours_millard_curves": "muscle_fenics wire, Millard's curves",
              "opensim_millard": "OpenSim 4.6 Millard2012Equilibrium",
              "opensim_thelen": "OpenSim 4.6 Thelen2003"}
    for ax, r in zip(axes[0], results, strict=True):
        t = np.array(r["times"])
        for key, style in (("ours", "-"), ("ours_millard_curves", "--"),
                           ("opensim_millard", ":"), ("opensim_thelen", "-.")):
            ax.plot(t, r["forces"][key], style, label=labels[key])
        ax.set_title(f"{r['arch']} scene's unit (F0 = {r['params']['F0']:.0f} N)", fontsize=10)
        ax.set_xlabel("time (s)")
        ax.set_ylabel("tendon force (N)")
    axes[0][0].legend(fontsize=7)
    fig.suptitle("1D equilibrium muscle–tendon units under the shipped EMG burst, both ends "
                 "fixed: muscle_fenics' wire against OpenSim 4.6", fontsize=11)
    fig.tight_layout()
    fig.savefig(out / "opensim_compare.png", dpi=120)
    print("\n".join(lines))


def main():
    if "--opensim-side" in sys.argv:
        print(json.dumps(opensim_side(json.loads(sys.stdin.read()))))
        return
    parser = argparse.ArgumentParser()
    parser.add_argument("--out", type=Path, default=Path("docs/opensim"))
    parser.add_argument("--arch", nargs="+", default=["parallel", "pennate", "bipennate"])
    parser.add_argument("--replot", action="store_true",
                        help="redraw the figure and table from --out/opensim_compare.json")
    args = parser.parse_args()
    if args.replot:
        write_outputs(json.loads((args.out / "opensim_compare.json").read_text()), args.out)
        return
    if not OPENSIM_PY.exists():
        sys.exit(f"{OPENSIM_PY} is missing: run `make opensim` first")
    write_outputs([compare(a) for a in args.arch], args.out)


if __name__ == "__main__":
    main()
