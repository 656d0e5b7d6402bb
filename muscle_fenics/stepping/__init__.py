"""Time discretisation over the step problem: the schemes (backward Euler, linearized,
quasi-static continuation), their step control (safeguard, Newton fallback, Δt cut-back) and
the state ↔ checkpoint arrays."""
