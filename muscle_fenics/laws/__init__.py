"""Constitutive laws as pure functions and frozen dataclasses: the matrix laws, the Hill law,
the membrane laws, the 1D muscle-tendon unit."""
