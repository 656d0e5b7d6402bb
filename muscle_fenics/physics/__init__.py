"""Laws and loads: the matrix energy, the Hill law, the membrane law, supports and loads, the
activation's owner, the 1D muscle-tendon unit."""
