"""The Hill fiber law of muscle_fenics/laws/hill.py in UFL, for fibers as a continuum (the
reference).

With a unit reference fiber direction a0, fiber stretch λ = |F a0|, current direction
f̂ = F a0 / λ and stretch rate λ̇ = f̂ · (F − F_n) a0 / Δt (backward Euler; the continuum form
of the segment rate ê · Δv / L0), a bundle of n_A fibers per unit reference area, each
carrying T = fmax (a fl(λ) fv(λ̇) + fp(λ)), exerts the nominal stress

    P = n_A T f̂ ⊗ a0,     δW = ∫ n_A T (F a0) · (∇v a0) / λ dX,

so that the force through any reference surface every fiber crosses once is Σ T (tested
against the discrete fibers' F0). fl, Vmax, fv (bounded / paper / none) and the Thelen passive
fp are the formulas of hill.py, written with UFL conditionals; the two implementations are
checked against each other at sample points.
"""

from __future__ import annotations

import ufl


def fiber_stretch(F, a0):
    """|F a0|: the stretch from the reference configuration."""
    return ufl.sqrt(ufl.dot(F * a0, F * a0))


def fiber_rate(F, F_n, a0, dt):
    """f̂ · (F − F_n) a0 / Δt (0 when dt is None): the rate of |F a0|."""
    if dt is None:
        return 0.0
    lam = fiber_stretch(F, a0)
    return ufl.dot(F * a0, (F - F_n) * a0) / (lam * dt)


def hill_tension(law, a, lam, rate, fmax):
    """T(λ, λ̇) of :class:`muscle_fenics.laws.hill.HillLaw` ``law`` as a UFL expression."""
    from muscle_fenics.laws.hill import POLE_FRACTION, ForceLength, ForceVelocity

    if law.force_length == ForceLength.GAUSSIAN:
        fl = ufl.exp(-((lam - 1.0) ** 2) / law.fl_width ** 2)
    else:
        fl = 1.0
    vmax = law.max_contraction_velocity * (1.0 - law.velocity_activation_ratio * (1.0 - a * fl))
    vsh, fe = law.fv_shape, law.eccentric_max
    if law.force_velocity == ForceVelocity.NONE:
        fv = 1.0
    else:
        hyper = vsh * (vmax + rate) / (vsh * vmax - rate)
        conc = ufl.conditional(ufl.lt(rate, -vmax), 0.0, hyper)
        if law.force_velocity == ForceVelocity.PAPER:
            xc = POLE_FRACTION * vsh  # past it, the tangent line (hill.py)
            line = vsh * (1.0 + xc) / (vsh - xc) \
                + vsh * (1.0 + vsh) / (vsh - xc) ** 2 * (rate / vmax - xc)
            fv = ufl.conditional(ufl.gt(rate, xc * vmax), line, conc)
        else:
            c = (fe - 1.0) * vsh / (1.0 + vsh)
            ecc = (fe * rate + c * vmax) / (rate + c * vmax)
            fv = ufl.conditional(ufl.le(rate, 0.0), conc, ecc)
    T = a * fl * fv
    if law.passive:
        import math

        k, e0 = law.passive_shape, law.passive_strain
        fp = (ufl.exp(k * (lam - 1.0) / e0) - 1.0) / (math.exp(k) - 1.0)
        T = T + ufl.conditional(ufl.gt(lam, 1.0), fp, 0.0)
    return fmax * T


def active_virtual_work(F, F_n, a0, density, law, a, fmax, dt, v, rest_stretch=1.0):
    """n_A T (F a0) · (∇v a0) / |F a0|: the fiber term of the residual density, with the Hill
    law at λ = λ_rest |F a0| (λ_rest: the fibers' stretch at rest, L/Lc0)."""
    stretch = fiber_stretch(F, a0)
    T = hill_tension(law, a, rest_stretch * stretch,
                     rest_stretch * fiber_rate(F, F_n, a0, dt), fmax)
    return density * T * ufl.dot(F * a0, ufl.grad(v) * a0) / stretch
