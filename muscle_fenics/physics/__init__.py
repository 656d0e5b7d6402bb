"""The physics on a discretisation: the fraction-weighted matrix energy, supports, loads and
reactions, and the one owner of the activation and the load scale."""
