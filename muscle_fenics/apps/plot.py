"""``muscle-fenics plot RUN_DIR``: a run drawn into RUN_DIR/plots/ (matplotlib, off-screen).

- ``forces.FMT``: the tendon (insertion) and origin forces and the activation against time,
  from forces.csv; runs given with ``--compare`` (a wire run's folder among them) overlaid;
- ``deformed.FMT`` (a run with fields.xdmf): the deformed muscle at chosen times (default:
  rest, the peak tendon force, the end; each the nearest written step), two sections per time:
  sagittal (the plane y = y_c through the muscle's axis, seen along y) and transverse (the
  plane x = x_c at mid-length, seen along x). Each section is the plane cut through the
  reference cells, drawn at the deformed positions (exact on the cells' edges, where the
  displacement is interpolated linearly), coloured by the cell's maximum principal
  Green–Lagrange strain and as opaque as the cell is full of material; the fibers within a
  slab of the plane (a quarter of the muscle's extent across the plane) are drawn as deformed
  lines coloured by their segment tension, the aponeuroses' cut as black lines.

- ``load_displacement.FMT`` (a run with point loads or a box's stretch, which writes
  loads.csv): the applied load against its work-conjugate displacement, the compared runs'
  overlaid;
- ``registration.FMT`` (a ``register`` output folder, with registration.csv): the two-sided
  surface distances (mean, 95th percentile, max; muscle → target and target → muscle) and the
  smallest det F per stiffness stage.

A folder that holds neither a run (forces.csv) nor a registration is refused with one line.
Works on finished and interrupted runs alike (both leave complete series).
"""

from __future__ import annotations

import csv
import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from muscle_fenics.run.series import Series, read_series

FORMATS = ("png", "pdf", "svg")
EDGES = {"hexahedron": ((0, 1), (1, 2), (2, 3), (3, 0), (4, 5), (5, 6), (6, 7), (7, 4),
                        (0, 4), (1, 5), (2, 6), (3, 7)),
         "tetra": ((0, 1), (1, 2), (2, 0), (0, 3), (1, 3), (2, 3)),
         "triangle": ((0, 1), (1, 2), (2, 0))}
"""The edges of each cell type (VTK vertex order)."""


def _pyplot():
    """matplotlib's pyplot on the off-screen Agg backend."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


class PlotError(ValueError):
    """A folder or an option that cannot be drawn (one line)."""


@dataclass(frozen=True, slots=True)
class Figure:
    """A written figure: its file and the titles of its panels."""

    path: Path
    panels: tuple[str, ...]


def _forces(run: Path) -> dict[str, np.ndarray]:
    path = run / "forces.csv"
    if not path.is_file():
        raise PlotError(f"{run} holds no run (no forces.csv) and no registration "
                        "(no registration.csv)")
    with open(path, newline="") as f:
        rows = list(csv.DictReader(f))
    if not rows:
        raise PlotError(f"{path} has no steps")
    return {k: np.array([float(r[k]) for r in rows]) for k in rows[0]}


def _label(run: Path) -> str:
    try:
        s = json.loads((run / "summary.json").read_text())
    except (OSError, ValueError):
        return run.name
    model = s.get("model", "")
    what = "wire" if model == "wire" else f"{model}, {s.get('n_cells', 0)} cells"
    scene = Path(s.get("scene") or run.name).stem
    return f"{scene} ({what}, {s.get('status', '?')})"


def plot_forces(run: Path, compare: tuple[Path, ...], out: Path, fmt: str) -> Figure:
    """Tendon and origin force, and activation, against time (see the module docstring)."""
    plt = _pyplot()

    fig, (ax, axa) = plt.subplots(2, 1, figsize=(8, 6), sharex=True,
                                  gridspec_kw={"height_ratios": [3, 1]})
    for k, r in enumerate((run, *compare)):
        f = _forces(r)
        color = f"C{k}"
        ax.plot(f["time_s"], f["tendon_force_N"], color=color, label=f"{_label(r)}: tendon")
        ax.plot(f["time_s"], f["origin_force_N"], color=color, ls="--", lw=1,
                label=f"{_label(r)}: origin")
        axa.plot(f["time_s"], f["activation"], color=color)
    ax.set_ylabel("force (N)")
    ax.set_title(f"Tendon (insertion) and origin forces: {_label(run)}")
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    axa.set_ylabel("activation")
    axa.set_xlabel("time (s)")
    axa.set_title("Activation a(t)", fontsize=10)
    axa.grid(alpha=0.3)
    fig.tight_layout()
    path = out / f"forces.{fmt}"
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return Figure(path, (ax.get_title(), axa.get_title()))


def _cut(series: Series, k: int, axis: int, value: float) -> list[tuple[np.ndarray, int]]:
    """The cut of series step k's cells by the reference plane X[axis] = value: (deformed
    polygon or segment (m, 3), cell index) per cut cell of a type in EDGES, the polygon's
    vertices ordered around the cut."""
    X = series.points
    x = X + series.point_data[k]["displacement"]
    out = []
    d = X[:, axis] - value
    plane = [q for q in range(3) if q != axis]
    for c, cell in enumerate(series.cells):
        dc = d[cell]
        if dc.min() > 0 or dc.max() < 0:
            continue
        ref, cur = [], []
        for i, j in EDGES[series.cell_type]:
            a, b = dc[i], dc[j]
            if (a < 0) != (b < 0) or a == 0:
                s = 0.0 if a == b else a / (a - b)
                ref.append((1 - s) * X[cell[i]] + s * X[cell[j]])
                cur.append((1 - s) * x[cell[i]] + s * x[cell[j]])
        if len(ref) < 2:
            continue
        ref, cur = np.array(ref), np.array(cur)
        centre = ref[:, plane].mean(axis=0)
        order = np.argsort(np.arctan2(ref[:, plane[1]] - centre[1], ref[:, plane[0]] - centre[0]))
        out.append((cur[order], c))
    return out


def section(series: Series, k: int, axis: int, value: float, data: str | None = None):
    """The cut of series step k's cells by the reference plane X[axis] = value (:func:`_cut`)
    as a list of (deformed polygon or segment, the cell's value of ``data`` or None)."""
    values = series.cell_data[k].get(data) if data else None
    return [(poly, None if values is None else float(values[c]))
            for poly, c in _cut(series, k, axis, value)]


def _step_near(times: np.ndarray, t: float) -> int:
    return int(np.argmin(np.abs(times - t)))


def plot_deformed(run: Path, times: tuple[float, ...] | None, out: Path, fmt: str) -> Figure:
    """The deformed muscle's sections at ``times`` (see the module docstring)."""
    plt = _pyplot()
    from matplotlib.collections import LineCollection, PolyCollection

    fields = read_series(run / "fields.xdmf")
    if len(fields.times) == 0:
        raise PlotError(f"{run}/fields.xdmf has no steps")
    fibers = read_series(run / "fibers.xdmf") if (run / "fibers.xdmf").exists() else None
    sheets = read_series(run / "membrane.xdmf") if (run / "membrane.xdmf").exists() else None
    if times is None:
        f = _forces(run)
        peak = float(f["time_s"][int(np.argmax(np.abs(f["tendon_force_N"])))])
        times = (0.0, peak, float(fields.times[-1]))
    steps = list(dict.fromkeys(_step_near(fields.times, t) for t in times))  # each once
    lo, hi = fields.points.min(axis=0), fields.points.max(axis=0)
    # just off the middle: a plane on a node plane would cut the cells on both of its sides
    centre = 0.5 * (lo + hi) + 1e-6 * (hi - lo)
    strain = "max_principal_green_lagrange_strain"
    vmax = max(float(np.max(np.abs(fields.cell_data[k][strain]))) for k in steps) or 1.0
    tmax = 1.0
    if fibers is not None:
        tmax = max(float(np.max(np.abs(fibers.cell_data[_step_near(fibers.times,
                                                                    fields.times[k])]
                                       ["tension_N"]))) for k in steps) or 1.0
    views = (("sagittal", 1, (0, 2), "x (mm)", "z (mm)"),
             ("transverse", 0, (1, 2), "y (mm)", "z (mm)"))
    fig, axes = plt.subplots(len(steps), 2, figsize=(12, 3.4 * len(steps)), squeeze=False,
                             gridspec_kw={"width_ratios": [2.2, 1]})
    titles = []
    for row, k in enumerate(steps):
        t = float(fields.times[k])
        for col, (name, axis, (p, q), xl, yl) in enumerate(views):
            ax = axes[row, col]
            cut = _cut(fields, k, axis, centre[axis])  # once: its cells index both arrays
            cells = np.array([c for _, c in cut], dtype=np.int64)
            polys = PolyCollection([1e3 * poly[:, [p, q]] for poly, _ in cut], cmap="viridis",
                                   edgecolors="0.4", linewidths=0.3)
            polys.set_array(fields.cell_data[k][strain][cells])
            polys.set_clim(0.0, vmax)
            # a cell's opacity is its material fraction: the lattice's empty parts stay pale
            polys.set_alpha(np.clip(fields.cell_data[k]["volume_fraction"][cells], 0.1, 1.0))
            ax.add_collection(polys)
            if col == 0:
                fig.colorbar(polys, ax=ax, label="max principal strain (Green–Lagrange)",
                             fraction=0.05)
            if fibers is not None:
                kf = _step_near(fibers.times, t)
                x = fibers.points + fibers.point_data[kf]["displacement"]
                mid = 0.5 * (fibers.points[fibers.cells[:, 0]]
                             + fibers.points[fibers.cells[:, 1]])
                slab = np.abs(mid[:, axis] - centre[axis]) < 0.125 * (hi[axis] - lo[axis])
                segs = 1e3 * x[fibers.cells[slab]][:, :, [p, q]]
                lines = LineCollection(segs, cmap="inferno", linewidths=1.2)
                lines.set_array(fibers.cell_data[kf]["tension_N"][slab])
                lines.set_clim(0.0, tmax)
                ax.add_collection(lines)
                if col == 0:
                    fig.colorbar(lines, ax=ax, label="fiber tension (N)", fraction=0.05)
            if sheets is not None:
                ks = _step_near(sheets.times, t)
                for seg, _ in section(sheets, ks, axis, centre[axis]):
                    ax.plot(1e3 * seg[:, p], 1e3 * seg[:, q], color="k", lw=1.5)
            ax.set_aspect("equal")
            ax.autoscale_view()
            ax.set_xlabel(xl)
            ax.set_ylabel(yl)
            where = f"y = {1e3 * centre[1]:.1f} mm" if axis == 1 else \
                f"x = {1e3 * centre[0]:.1f} mm"
            title = f"{name} section ({where}), t = {t:.3g} s"
            ax.set_title(title, fontsize=10)
            titles.append(title)
    fig.suptitle(f"Deformed muscle: {_label(run)}; cells by strain"
                 + (", fibers by tension" if fibers is not None else "")
                 + (", aponeuroses in black" if sheets is not None else ""))
    fig.tight_layout()
    path = out / f"deformed.{fmt}"
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return Figure(path, tuple(titles))


def plot_load_displacement(run: Path, compare: tuple[Path, ...], out: Path, fmt: str
                           ) -> Figure:
    """The applied load against its displacement (see the module docstring)."""
    plt = _pyplot()

    fig, ax = plt.subplots(figsize=(6.5, 4.5))
    for k, r in enumerate((run, *compare)):
        if not (r / "loads.csv").is_file():
            continue
        with open(r / "loads.csv", newline="") as f:
            rows = list(csv.DictReader(f))
        d = np.array([0.0] + [float(x["load_displacement_m"]) for x in rows])
        load = np.array([0.0] + [float(x["load_N"]) for x in rows])
        ax.plot(1e3 * d, load, "o-", ms=3, color=f"C{k}", label=_label(r))
    ax.set_xlabel("load displacement along the load (mm)")
    ax.set_ylabel("applied load (N)")
    ax.set_title(f"Load against displacement: {_label(run)}", fontsize=10)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    path = out / f"load_displacement.{fmt}"
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return Figure(path, (ax.get_title(),))


def plot_registration(run: Path, out: Path, fmt: str) -> Figure:
    """The registration's convergence per stage (see the module docstring)."""
    plt = _pyplot()

    with open(run / "registration.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    if not rows:
        raise PlotError(f"{run}/registration.csv has no stages")
    col = {k: np.array([float(r[k]) for r in rows]) for k in rows[0]}
    fig, (ax, axd) = plt.subplots(1, 2, figsize=(11, 4))
    for side, color in (("forward", "C0"), ("backward", "C1")):
        label = "muscle → target" if side == "forward" else "target → muscle"
        ax.plot(col["stage"], col[f"mean_{side}_mm"], "o-", color=color, label=f"{label}: mean")
        ax.plot(col["stage"], col[f"p95_{side}_mm"], "s--", color=color, label="95th percentile")
        ax.plot(col["stage"], col[f"max_{side}_mm"], ":", color=color, label="max")
    ax.set_yscale("log")
    ax.set_xlabel("stage (0: after the pre-alignment)")
    ax.set_ylabel("surface distance (mm)")
    ax.set_title("Two-sided surface distance per stiffness stage", fontsize=10)
    ax.legend(fontsize=7, ncol=2)
    ax.grid(alpha=0.3, which="both")
    axd.plot(col["stage"], col["min_det_F"], "o-", color="C2")
    axd.set_xlabel("stage")
    axd.set_ylabel("smallest det F")
    axd.set_title("Smallest det F over the Gauss points", fontsize=10)
    axd.grid(alpha=0.3)
    from matplotlib.ticker import MaxNLocator

    for a in (ax, axd):
        a.xaxis.set_major_locator(MaxNLocator(integer=True))
    axd.ticklabel_format(axis="y", useOffset=False)
    fig.suptitle(f"Registration of {run.name}")
    fig.tight_layout()
    path = out / f"registration.{fmt}"
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return Figure(path, (ax.get_title(), axd.get_title()))


def plot_run(run: Path, compare: tuple[Path, ...] = (), times: tuple[float, ...] | None = None,
             fmt: str = "png") -> list[Figure]:
    """Every figure of the run (or registration) in ``run``/plots/ (see the module
    docstring)."""
    run = Path(run)
    if fmt not in FORMATS:
        raise PlotError(f"--format {fmt}: must be one of {', '.join(FORMATS)}")
    if not run.is_dir():
        raise PlotError(f"{run} is not a folder")
    registration = (run / "registration.csv").is_file()
    if not registration:
        _forces(run)
    for c in compare:
        _forces(Path(c))
    out = run / "plots"
    out.mkdir(exist_ok=True)
    figures = []
    if registration:
        figures.append(plot_registration(run, out, fmt))
    if (run / "forces.csv").is_file():
        figures.append(plot_forces(run, tuple(Path(c) for c in compare), out, fmt))
        if (run / "loads.csv").is_file():
            figures.append(plot_load_displacement(run, tuple(Path(c) for c in compare), out,
                                                  fmt))
        if (run / "fields.xdmf").exists():
            figures.append(plot_deformed(run, times, out, fmt))
    return figures
