"""What a scene will cost, estimated from its plan before anything is built, and the machine's
limit it must fit.

Memory (all ranks together), fitted to peak resident sizes measured on this code
(``/usr/bin/time -f %M``, docs/benchmarks.md "Memory"):

    M ≈ M_base·n_ranks + c·N^1.35 + m_seg·(segments + 2·triangles) + m_step·steps

with M_base = 250 MB (Python, DOLFINx, the compiled forms), N the displacement dofs, c =
1 200 B on the embedded lattice and 420 B on the reference (the sparse LU factor grows as
≈ N^1.35 in 3D: measured exponents 1.32–1.36), m_seg = 9 kB per embedded segment or
triangle on trilinear hexes (embedding weights, Jacobian maps), × (n_e / 8)^1.6 for hexes of
n_e nodes (27 triquadratic, 20 serendipity: every point's weights and every segment's JᵀKJ
blocks span the hex's nodes; the exponent fitted to the shipped quadratic scenes' peaks, 578 MB
for 68–72 triquadratic bipennate hexes and 386 MB for 70–81 serendipity pennate ones, under
their EMG bursts: 543 / 394 MB estimated), m_step = 150 B per step (the rows kept for
forces.sto). The dofs: 3·1.1·(n^⅓ + 1)³ for a lattice of n trilinear hexes (a compact blob;
its vertices), 3·1.1·(2 n^⅓ + 1)³ triquadratic, 3·1.1·((n^⅓ + 1)³ + 3 n^⅓ (n^⅓ + 1)²)
serendipity (vertices and edges; the shipped lattice, grid.cells = 18: 156 / 802 / 496
estimated, 162 / 825 / 513 built; the LU's c was fitted on trilinear grids, whose rows are 3×
sparser), 3·V/h³·57
on a Q2 reference of cell size h (measured 50–57) and a quarter of that for P1.

Time per step (order of magnitude, reported, never refused): 3 ms + 1 µs·N^1.5 + 1 µs per
segment.

The limit is the memory the kernel reports available (``MemAvailable`` in /proc/meminfo) or
``--max-memory``.
"""

from __future__ import annotations

from dataclasses import dataclass

from muscle_fenics.core.options import HexElement, ModelKind

BASE_BYTES = 250e6
LU_COEFFICIENT = {ModelKind.EMBEDDED: 1200.0, ModelKind.REFERENCE: 420.0}
LU_EXPONENT = 1.35
SEGMENT_BYTES = 9e3
SEGMENT_NODES_EXPONENT = 1.6
STEP_BYTES = 150.0
REFERENCE_DOFS_PER_H3 = 57.0


@dataclass(frozen=True, slots=True)
class Estimate:
    """The estimated cost of a run and the scene key that drives each part."""

    dofs: int
    steps: int
    segments: int
    memory_bytes: float
    seconds_per_step: float
    driver: str
    """The scene key of the largest size-dependent part (what to reduce)."""
    driver_value: object

    def describe(self) -> str:
        return (f"≈ {self.dofs} dofs, {self.segments} embedded segments/triangles, "
                f"{self.steps} steps; memory ≈ {_gb(self.memory_bytes)}, "
                f"≈ {_duration(self.seconds_per_step * self.steps)} "
                f"({self.seconds_per_step * 1e3:.3g} ms/step, an order of magnitude)")


class BudgetError(Exception):
    """A run that would exceed the machine: names the key, the estimate and the limit."""

    def __init__(self, key: str, value: object, reason: str):
        self.key, self.value = key, value
        super().__init__(f"{key} = {value!r}: {reason}")


def estimate(plan, n_ranks: int = 1) -> Estimate:
    """The cost of running ``plan`` (muscle_fenics/config/describe.py) on ``n_ranks`` ranks."""
    muscle = plan.muscle
    if plan.model == ModelKind.REFERENCE:
        h = plan.reference.cell_size
        per = REFERENCE_DOFS_PER_H3 if plan.reference.degree == 2 else REFERENCE_DOFS_PER_H3 / 4
        dofs = per * muscle.surface.volume / h ** 3
        size = ("reference.cell_size", h)
    elif plan.model == ModelKind.EMBEDDED:
        cells = plan.grid.cells
        if not isinstance(cells, int):
            nx, ny, nz = cells
            cells = 0.6 * nx * ny * nz  # kept hexes of a lattice around a spindle
        m = cells ** (1 / 3)
        nodes = (m + 1) ** 3  # the vertices of an m³ blob, and its edges or the Q2 nodes
        if plan.grid.degree == 2:
            nodes = ((m + 1) ** 3 + 3 * m * (m + 1) ** 2
                     if plan.grid.element == HexElement.SERENDIPITY else (2 * m + 1) ** 3)
        dofs = 3 * 1.1 * nodes
        size = ("grid.cells", plan.grid.cells)
    else:
        dofs, size = 0.0, ("model.kind", plan.model.value)
    per_segment = SEGMENT_BYTES
    if plan.model == ModelKind.EMBEDDED and plan.grid.degree == 2:
        hex_nodes = 20 if plan.grid.element == HexElement.SERENDIPITY else 27
        per_segment *= (hex_nodes / 8) ** SEGMENT_NODES_EXPONENT
    segments = 0
    parts = {}
    if muscle.fibers is not None:
        n = len(muscle.fibers.fibers.segments)
        segments += n
        parts["fibers.segments_per_fiber"] = n
    if muscle.springs is not None:
        n = len(muscle.springs.springs.segments)
        segments += n
        parts["tendon_springs.n_springs"] = n
    if muscle.membrane is not None:
        n = 2 * len(muscle.membrane.sheet.triangles)
        segments += n
        parts["membrane.resolution"] = n
    if plan.model == ModelKind.REFERENCE:
        segments = 0  # the reference carries the fibers as a continuum
    steps = max(1, round(plan.t_end / plan.dt))
    solver = LU_COEFFICIENT.get(plan.model, 0.0) * dofs ** LU_EXPONENT
    embedded = per_segment * segments
    memory = BASE_BYTES * n_ranks + solver + embedded + STEP_BYTES * steps
    driver, value = size
    if embedded > solver and parts:
        driver = max(parts, key=parts.get)
        value = _scene_value(plan, driver)
    if STEP_BYTES * steps > max(solver, embedded):
        driver, value = "solver.dt", plan.dt
    if BASE_BYTES * n_ranks > max(solver, embedded, STEP_BYTES * steps):
        driver, value = "", None  # the interpreter and DOLFINx themselves
    seconds = 3e-3 + 1e-6 * dofs ** 1.5 + 1e-6 * segments
    return Estimate(int(dofs), steps, segments, memory, seconds, driver, value)


def _scene_value(plan, key: str):
    m = plan.muscle
    if key == "fibers.segments_per_fiber":
        return m.fibers.fibers.segments_per_fiber
    if key == "tendon_springs.n_springs":
        return len(m.springs.springs.segments)
    return f"({len(m.membrane.sheet.triangles)} triangles)"


def available_memory() -> float:
    """Bytes the kernel reports available (MemAvailable), or +inf where it does not say."""
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return float(line.split()[1]) * 1024.0
    except OSError:
        pass
    return float("inf")


def parse_size(text: str) -> float:
    """'16G', '800M', '2.5e9' -> bytes (K, M, G, T: powers of 1024)."""
    t = text.strip().upper().removesuffix("B")
    factor = 1.0
    if t and t[-1] in "KMGT":
        factor = 1024.0 ** ("KMGT".index(t[-1]) + 1)
        t = t[:-1]
    try:
        value = float(t) * factor
    except ValueError:
        raise ValueError(f"--max-memory {text!r}: give bytes or a size like 16G, 800M") from None
    if not value > 0:
        raise ValueError(f"--max-memory {text!r}: must be > 0")
    return value


def check_budget(est: Estimate, limit: float) -> None:
    """Refuse an estimate above ``limit`` bytes, naming the key to reduce."""
    if est.memory_bytes > limit:
        if not est.driver:
            raise BudgetError("--max-memory", _gb(limit),
                              f"the run needs ≈ {_gb(est.memory_bytes)}, of which "
                              f"{_gb(BASE_BYTES)} per rank are Python and DOLFINx themselves")
        raise BudgetError(est.driver, est.driver_value,
                          f"the run needs ≈ {_gb(est.memory_bytes)} ({est.dofs} dofs, "
                          f"{est.segments} embedded segments/triangles, {est.steps} steps), "
                          f"more than the {_gb(limit)} available (--max-memory to change the "
                          "limit)")


def _gb(b: float) -> str:
    return f"{b / 1e9:.3g} GB" if b >= 1e8 else f"{b / 1e6:.3g} MB"


def _duration(s: float) -> str:
    if s < 120:
        return f"{s:.3g} s"
    if s < 7200:
        return f"{s / 60:.3g} min"
    return f"{s / 3600:.3g} h"
