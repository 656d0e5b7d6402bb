"""Embedded Hill fibers and tendon springs: line models inside the coarse hexes (paper Sec. 2.3).

With ``linearize_rates`` (the ``linearized`` scheme) the fibers' velocity dependence is
linearised about the last accepted step's rates, as SOFA's implicit Euler linearises forces
about (x_n, v_n): within a step T̃(λ, λ̇) = T(λ, λ̇_n) + D_n (λ̇ − λ̇_n), D_n = ∂T/∂λ̇ at
(λ_n, λ̇_n), so that the one Newton iteration, which starts from u_n (λ̇ = 0), sees the fv
slope of the motion under way instead of the one at rest (measured, verification protocol:
`linearized` against `newton` from −3.5 / −12.3 / −2.6 % to +0.4 / −0.2 / +0.04 % for the
parallel / pennate / bipennate coarse models).

Every segment of every fiber is a Hill contractile element (:mod:`muscle_fenics.laws.hill`) with
optimal length Lc0 = its initial length (the paper: "Lc0 was automatically set as initial fiber
length"; ``fibers.rest_stretch`` = λ_rest sets Lc0 = L_initial / λ_rest instead) and maximal
force F0 / Nbf, so that a fiber carries F0 / Nbf in isometric tetanus and
the Nbf fibers together F0. Tendon springs follow :mod:`muscle_fenics.laws.springs`
(T = E A (λ − 1), by default in tension only). Positions and
velocities come from the grid through the embedding, forces go up as Jᵀf and tangents as JᵀKJ
(:mod:`muscle_fenics.embedded.lines`). The activation a(t) is uniform over the muscle.
"""

from __future__ import annotations

import typing

import numpy as np

from muscle_fenics.core.state import StepState
from muscle_fenics.embedded.elements import EmbeddedTerm
from muscle_fenics.embedded.lines import EmbeddedLines
from muscle_fenics.embedded.segments import stretches_and_rates
from muscle_fenics.laws.hill import ForceVelocity, HillLaw
from muscle_fenics.laws.springs import SpringLaw, spring_tension
from muscle_fenics.model.architecture import FiberSet


class _LineModel(EmbeddedTerm):
    """A term made of embedded segments (``self.lines``, its elements) with a tension law
    ``tension(state)``: vertex forces T ê (r_q = T ê = −r_p, collapsed) and tangents K."""

    lines: EmbeddedLines

    @property
    def elements(self) -> EmbeddedLines:
        return self.lines

    def tension(self, state: StepState):
        """(λ, λ̇) -> (T, ∂T/∂λ, ∂T/∂λ̇) at ``state``."""
        raise NotImplementedError

    def evaluate(self, state: StepState):
        """(T, ê, K) of every segment at ``state`` (cached by ``state.version``)."""
        return self.lines.evaluate(state, self.tension(state))

    def vertex_forces(self, state: StepState) -> np.ndarray:
        T, e, _ = self.evaluate(state)
        return T[:, None] * e

    def vertex_tangents(self, state: StepState) -> np.ndarray:
        return self.evaluate(state)[2]


class Fibers(_LineModel):
    """The fiber model: a :class:`FiberSet` embedded in V with a Hill law."""

    name = "fibers"

    def __init__(self, V, fibers: FiberSet, law: HillLaw, max_isometric_force: float,
                 activation: typing.Callable[[float], float], rest_stretch: float = 1.0,
                 linearize_rates: bool = False, tolerance: float = 0.0):
        if max_isometric_force <= 0:
            raise ValueError(f"fibers.max_isometric_force = {max_isometric_force}: must be > 0")
        self.fibers = fibers
        self.law = law
        self.activation = activation
        self.F0 = max_isometric_force
        rate_dependent = law.force_velocity != ForceVelocity.NONE
        self.lines = EmbeddedLines(V, fibers.points, fibers.segments, what="fiber points",
                                   tolerance=tolerance, rate_dependent=rate_dependent)
        if rest_stretch <= 0:
            raise ValueError(f"fibers.rest_stretch = {rest_stretch}: must be > 0")
        self.lines.rest_length = self.lines.rest_length / rest_stretch  # Lc0 = L_initial / λ_rest
        self.fmax = max_isometric_force / fibers.n_fibers
        self.linearize_rates = linearize_rates and rate_dependent
        self._rates_n = None

    def tension(self, state: StepState):
        a = float(self.activation(state.t))
        if (self.linearize_rates and state.dt is not None and state.v_n is not None
                and not state.iterated):
            rate_n, D_n = self._linearization(state, a)

            def T_lin(lam, rate):  # T(λ, λ̇_n) + D_n (λ̇ − λ̇_n)
                T, T_lam, _ = self.law.force(a, lam, rate_n, self.fmax)
                return T + D_n * (rate - rate_n), T_lam, D_n

            return T_lin

        def T(lam, rate):  # rate is 0 when quasi-static (see segments.segment_state)
            return self.law.force(a, lam, rate, self.fmax)

        return T

    def _linearization(self, state: StepState, a: float):
        """(λ̇_n, D_n = ∂T/∂λ̇ at (λ_n, λ̇_n)) per segment, once per step attempt."""
        key = (state.t, state.dt)
        if self._rates_n is None or self._rates_n[0] != key:
            lines = self.lines
            lam_n, rate_n = stretches_and_rates(
                lines.previous_positions(state), lines.positions(state.v_n) - lines.points,
                lines.segments, lines.rest_length)
            _, _, D_n = self.law.force(a, lam_n, rate_n, self.fmax)
            self._rates_n = (key, (rate_n, D_n))
        return self._rates_n[1]

    def evaluations(self, state: StepState) -> dict[str, np.ndarray]:
        """``fiber_tension_N``: the tension T of every segment."""
        return {"fiber_tension_N": self.evaluate(state)[0]}


class TendonSprings(_LineModel):
    """Springs T = E A (λ − 1) (:class:`SpringLaw`: in tension only, or also in compression)
    embedded inside the tendons."""

    name = "tendon_springs"

    def __init__(self, V, springs: FiberSet, youngs_modulus: float, cross_section: float,
                 law: SpringLaw, tolerance: float = 0.0):
        self.springs = springs
        self.EA = youngs_modulus * cross_section
        self.law = law
        self.lines = EmbeddedLines(V, springs.points, springs.segments,
                                   what="tendon spring points", tolerance=tolerance,
                                   rate_dependent=False)

    def tension(self, state: StepState):
        def T(lam, rate):
            tension, stiffness = spring_tension(lam, self.EA, self.law)
            return tension, stiffness, np.zeros_like(lam)

        return T
