"""UFL energies of muscle_fenics (installed as ``muscle_fenics.forms``).

Energy first: each module states a stored-energy density Ψ(F) in UFL; residuals and Jacobians
are obtained from it with ``ufl.derivative``, never written by hand.
"""
