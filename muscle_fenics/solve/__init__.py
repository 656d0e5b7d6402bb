"""One step's discrete problem (residual, Jacobian, sparsity, Dirichlet masks) and its Newton
solve (SNES, KSP, the factorisation rule); no time loop, no muscles."""
