"""summary.json: what ran and how it ended, one record for every kind of run.

:class:`RunSummary` holds what every run reports (the scene, the models, the time grid, the
outcome, the step count and rate, the tendon force); the parts that only some runs have are
typed records beside it (:class:`GridSetup` of a meshed model, :class:`FiberSummary`,
:class:`SolverStats`, :class:`WireSummary`, the pacing report of a real-time run). The file
is the flat JSON object of all of them (:meth:`RunSummary.to_dict`), written by rank 0.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass


@dataclass(frozen=True, slots=True)
class GridSetup:
    """The meshed model's set-up: ranks, scheme, end time, solver, element, grid, volumes."""

    n_ranks: int
    scheme: str
    t_end_s: float
    preconditioner: str
    displacement_degree: int
    displacement_element: str
    """``lagrange`` or ``serendipity`` (core/options.HexElement; the reference: lagrange)."""
    volumetric: str
    grid_spacing_m: list[float]
    surface_volume_m3: float
    material_volume_m3: float
    setup_s: float
    warnings: list[str]


@dataclass(frozen=True, slots=True)
class FiberSummary:
    """The fiber model: architecture (None: no fibers), counts, F0, insertion area, PCSA and
    F0 over it (0: no PCSA, fibers from a file)."""

    n_fibers: int = 0
    n_segments: int = 0
    F0_N: float = 0.0
    insertion_area_m2: float = 0.0
    architecture: str | None = None
    reference_insertion_area_m2: float | None = None
    pcsa_m2: float = 0.0
    F0_per_pcsa_Pa: float = 0.0

    @classmethod
    def of(cls, model, n_segments: int) -> FiberSummary:
        """From a fiber model (muscle_fenics/model/muscle.py's FiberModel; None: no fibers)
        and the number of segments that carry it."""
        if model is None:
            return cls()
        return cls(n_fibers=model.n_fibers, n_segments=n_segments, F0_N=model.F0,
                   insertion_area_m2=model.insertion_area,
                   architecture=model.architecture.value,
                   reference_insertion_area_m2=model.reference_area, pcsa_m2=model.pcsa,
                   F0_per_pcsa_Pa=model.stress_at_F0)


@dataclass(frozen=True, slots=True)
class SolverStats:
    """The solver's totals over the run (muscle_fenics/solve/, muscle_fenics/stepping/)."""

    petsc_events_s: dict[str, float]
    preconditioner_rebuilds: int
    capped_linear_solves: int
    factorisation_reused: bool
    newton_fallbacks: int
    quasistatic_substeps: int
    cost_ms_per_step: dict[str, float]


@dataclass(frozen=True, slots=True)
class WireSummary:
    """The 1D muscle–tendon unit (muscle_fenics/laws/mtu.py)."""

    path_length_m: float
    optimal_fiber_length_m: float
    rest_pennation_deg: float
    tendon_slack_length_m: float
    tendon_stiffness_N_per_m: float | None
    tendon: str
    max_abs_residual_N: float


@dataclass(frozen=True, slots=True)
class RunSummary:
    """What every run reports; ``parts``: the typed records of what only some runs have, and
    ``pacing`` the real-time report (muscle_fenics/signals/live.py), ``resumed_at_s`` where a
    resumed
    run started."""

    scene: str | None
    model: str
    models: list[str]
    n_cells: int
    n_dofs: int
    dt_s: float
    requested_dt_s: float
    activation: dict
    status: str
    message: str
    n_steps: int
    t_reached_s: float
    wall_s: float
    steps_per_s: float
    newton_iterations: int
    ksp_iterations: int
    final_tendon_force_N: float
    peak_tendon_force_N: float
    parts: tuple = ()
    pacing: dict | None = None
    resumed_at_s: float | None = None

    def to_dict(self) -> dict:
        """The flat summary.json object (a part's None entries and absent extras left out)."""
        out = {f.name: getattr(self, f.name) for f in dataclasses.fields(self)
               if f.name not in ("parts", "pacing", "resumed_at_s")}
        for part in self.parts:
            out.update({k: v for k, v in dataclasses.asdict(part).items()
                        if v is not None or isinstance(part, WireSummary)})
        if self.resumed_at_s is not None:
            out["resumed_at_s"] = self.resumed_at_s
        if self.pacing is not None:
            out.update(self.pacing)
        return out
