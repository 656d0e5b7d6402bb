"""The discretisations: the rasterised lattice, the conforming reference, the one factory, the
memory budget."""
