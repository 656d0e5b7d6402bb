"""The 1D equilibrium muscle–tendon unit (muscle_fenics/laws/mtu.py) against closed forms, its
equilibrium at every step, its step-size convergence; the tendon derived from the strain at F0
(muscle_fenics/model/tendon.py)."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import SCENES
from scipy.optimize import brentq

from muscle_fenics.config.describe import plan
from muscle_fenics.config.scene import SceneError, load_scene
from muscle_fenics.laws.hill import ForceLength, HillLaw
from muscle_fenics.laws.mtu import MuscleTendonUnit, integrate
from muscle_fenics.model.tendon import matrix_youngs_modulus, spring_cross_section

pytestmark = pytest.mark.skip_in_parallel  # the wire is numpy: alike on every rank

F0 = 800.0


def _unit(law=None, alpha0=0.0, stiffness=2e5, rest_stretch=1.0, damping=0.0):
    l_m0 = 0.05
    return MuscleTendonUnit(law or HillLaw(), F0, l_m0 / rest_stretch, l_m0, alpha0, 0.1,
                            stiffness, damping)


def test_rigid_tendon_gives_a_fl_fv_F0_cos_alpha():
    """Fixed ends, rigid tendon: l_m stays at rest, λ̇ = 0, F = a fl(λ0) F0 cos α0 with
    fl = exp(−(λ0 − 1)²/b²) (b = 0.5), for a pennate unit started off its optimum."""
    lam0, alpha0 = 1.15, np.radians(25.0)
    unit = _unit(alpha0=alpha0, stiffness=None, rest_stretch=lam0)
    times = np.linspace(0, 0.2, 41)
    states = integrate(unit, lambda t: min(1.0, 5 * t), times)
    expected = [min(1.0, 5 * t) * np.exp(-(lam0 - 1) ** 2 / 0.25) * F0 * np.cos(alpha0)
                for t in times[1:]]
    assert np.allclose([s.tendon_force for s in states], expected, rtol=1e-12)
    assert all(s.fiber_length == 0.05 and s.fiber_rate == 0 for s in states)


def _closed_form_force(t, a, unit, law):
    """Tendon force after a step of activation a at t = 0 from a slack tendon, fl = 1, α = 0,
    the concentric hyperbola fv = Vsh (Vmax + λ̇)/(Vsh Vmax − λ̇): with F = K (l_t − l_ts) and
    f = F/(a F0), df/dt = D (1 − f)/(f + Vsh), D = K l_opt Vsh Vmax/(a F0), so
    t(f) = (−f − (1 + Vsh) ln(1 − f)) / D, inverted here by bracketing."""
    vsh = law.fv_shape
    vmax = law.max_contraction_velocity * (1 - law.velocity_activation_ratio * (1 - a))
    D = unit.tendon_stiffness * unit.optimal_length * vsh * vmax / (a * F0)

    def t_of(f):
        return (-f - (1 + vsh) * np.log1p(-f)) / D

    return a * F0 * brentq(lambda f: t_of(f) - t, 0.0, 1 - 1e-15, xtol=1e-15)


def test_linear_tendon_against_its_closed_form_converges_at_first_order():
    law = HillLaw(force_length=ForceLength.NONE)
    unit = _unit(law=law)
    a, t_end = 0.7, 0.05
    exact = _closed_form_force(t_end, a, unit, law)
    errors = []
    steps = (20, 40, 80, 160, 320)
    for n in steps:
        states = integrate(unit, lambda t: a, np.linspace(0, t_end, n + 1))
        errors.append(abs(states[-1].tendon_force - exact))
    order = np.polyfit(np.log(t_end / np.array(steps)), np.log(errors), 1)[0]
    assert 0.9 < order < 1.1, (order, errors)
    assert errors[-1] / exact < 2e-3
    # mid-rise the closed form is far from both 0 and a F0: the test is not trivially met
    assert 0.2 < exact / (a * F0) < 0.95


def test_equilibrium_holds_at_every_step():
    """A pennate unit with the Gaussian fl, the bounded fv and fiber damping, under a burst
    that rises, holds and falls to 0: the tendon force equals the fiber force times cos α at
    every step, both recomputed here from the state (fiber: the Hill law; tendon:
    K (L − l_m cos α − l_ts); constant thickness l_m sin α = l_m0 sin α0)."""
    law = HillLaw()
    unit = _unit(law=law, alpha0=np.radians(20), damping=0.1)

    def burst(t):
        return float(np.clip(np.sin(np.pi * t / 0.4), 0, 1) ** 2) if t < 0.4 else 0.0

    states = integrate(unit, burst, np.linspace(0, 0.6, 241))
    h = 0.05 * np.sin(np.radians(20))
    l_ts = 0.1 - 0.05 * np.cos(np.radians(20))
    worst = 0.0
    for s in states:
        assert np.sin(s.pennation) * s.fiber_length == pytest.approx(h, rel=1e-12)
        T = law.force(s.activation, np.array([s.fiber_length / unit.optimal_length]),
                      np.array([s.fiber_rate]), F0)[0][0] + 0.1 * F0 * s.fiber_rate / 10.0
        F_t = 2e5 * max(0.1 - s.fiber_length * np.cos(s.pennation) - l_ts, 0.0)
        assert s.tendon_force == pytest.approx(F_t, rel=1e-12, abs=1e-9)
        worst = max(worst, abs(T * np.cos(s.pennation) - F_t))
    assert worst < 1e-8 * F0
    peak = max(s.tendon_force for s in states)
    assert 0.5 * F0 * np.cos(np.radians(20)) < peak < F0
    assert states[-1].tendon_force < 1e-3 * peak  # relaxed after the burst


@pytest.mark.parametrize("a, l_m, l_prev", [(0.6, 0.0495, 0.0499), (1.0, 0.047, 0.046),
                                             (0.2, 0.0498, 0.0493), (0.0, 0.0499, 0.05)])
def test_equilibrium_tangent_against_central_differences(a, l_m, l_prev):
    """dR/dl_m of the backward-Euler equilibrium (fiber force with fl, fv and damping,
    constant-thickness pennation, taut tendon) and d cos α/d l_m against central differences;
    the states cover shortening, lengthening and a = 0."""
    unit = _unit(alpha0=np.radians(30), damping=0.1)
    dt, h = 0.005, 1e-8
    r, dr = unit.residual(a, l_m, l_prev, dt)
    fd = (unit.residual(a, l_m + h, l_prev, dt)[0] - unit.residual(a, l_m - h, l_prev, dt)[0])
    assert unit.tendon_force(unit.path_length - l_m * unit.cos_pennation(l_m)[0])[0] > 0
    assert dr == pytest.approx(fd / (2 * h), rel=1e-6)
    c_fd = (unit.cos_pennation(l_m + h)[0] - unit.cos_pennation(l_m - h)[0]) / (2 * h)
    assert unit.cos_pennation(l_m)[1] == pytest.approx(c_fd, rel=1e-6)


def test_pennate_time_course_converges_with_the_step():
    """Successive halvings of Δt: the differences shrink by ≈ 2 (first order)."""
    unit = _unit(alpha0=np.radians(30))
    finals = []
    for n in (25, 50, 100, 200):
        states = integrate(unit, lambda t: min(1.0, 20 * t), np.linspace(0, 0.1, n + 1))
        finals.append(np.array([s.tendon_force for s in states])[n // 25 - 1::n // 25])
    d = [np.max(np.abs(finals[k + 1] - finals[k])) for k in range(3)]
    assert 1.6 < d[0] / d[1] < 2.4 and 1.6 < d[1] / d[2] < 2.4, d


def test_spring_cross_section_gives_the_strain_at_F0():
    E_m = matrix_youngs_modulus(2.2e6)
    A_s = spring_cross_section(166.0, 0.049, 1.2e9, E_m, 2.27e-4)
    assert (1.2e9 * A_s + E_m * 2.27e-4) * 0.049 == pytest.approx(166.0, rel=1e-12)
    with pytest.raises(ValueError, match="stiffer than"):
        spring_cross_section(10.0, 0.049, 1.2e9, E_m, 2.27e-4)


def test_shipped_tendon_strain_at_F0_and_the_wire_from_the_scene():
    """The shipped parallel scene: each tendon (springs and matrix) has F0 / ε0 stiffness;
    its wire uses that tendon over the path the fibers leave, and a rigid wire at a
    constant activation gives a F0 (parallel fibers: α0 = 0, λ0 = 1)."""
    p = plan(load_scene(SCENES / "parallel.toml", ["model.kind=wire"]))
    tendon, unit = p.muscle.tendon, p.wire
    assert tendon.stiffness * 0.049 == pytest.approx(p.muscle.fibers.F0, rel=1e-12)
    assert tendon.rest_lengths == pytest.approx((0.015, 0.015))
    assert unit.rest_pennation == pytest.approx(0.0, abs=1e-9)
    assert unit.tendon_stiffness == pytest.approx(tendon.stiffness / 0.03)
    rigid = plan(load_scene(SCENES / "parallel.toml", ["model.kind=wire", "wire.tendon=rigid",
                                                       "activation.constant=0.4"])).wire
    s = integrate(rigid, lambda t: 0.4, np.linspace(0, 0.01, 3))
    assert s[-1].tendon_force == pytest.approx(0.4 * p.muscle.fibers.F0, rel=1e-9)


@pytest.mark.parametrize("overrides, key", [
    (["tendon_springs.cross_section=1e-6"], "tendon_springs.cross_section"),
    (["tendon_springs.strain_at_max_force=0.9"], "tendon_springs.strain_at_max_force"),
    (["tendon_springs.strain_at_max_force=0.005", "materials.tendon.C10=3e8"],
     "tendon_springs.strain_at_max_force"),
    (["model.kind=wire", "geometry.tendon_length=0", "tendon_springs.enabled=false"],
     "wire.tendon"),
])
def test_bad_tendon_inputs_name_their_key(overrides, key):
    with pytest.raises(SceneError) as exc:
        plan(load_scene(SCENES / "parallel.toml", overrides))
    assert exc.value.key == key


def test_paper_scenes_keep_the_paper_tendon():
    p = plan(load_scene(SCENES / "paper" / "parallel.toml"))
    s = p.muscle.springs
    assert s.youngs_modulus == 200e3
    assert s.cross_section * 24 == pytest.approx(np.pi * 0.0085 ** 2, rel=1e-9)  # the tendon's
