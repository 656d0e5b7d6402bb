"""The foundation every room uses: settings fields and their typed error, the numerical options,
the state a step term sees, the one thin module over petsc4py."""
