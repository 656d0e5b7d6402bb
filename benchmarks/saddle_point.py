"""The reference's Newton system as an exactly equivalent u–p saddle point, block-preconditioned.

    python benchmarks/saddle_point.py --out benchmarks/results/saddle_point
                                      [--cases tetrahedra:0.006 ogrid:0.006 ...]
                                      [--gammas 0 10 100] [--inner-rtol 1e-2]

The reference integrates Ψ_vol = K/2 (J − 1)² at one point per tetrahedron (P2/P0) or 2×2×2
per O-grid hex, so its displacement Jacobian A is already the condensed form of a mixed
system with a pressure per volumetric quadrature point. With B the derivative of J at those
points times their weights (rows: points, columns: displacement dofs), W the weights and any
positive d per point,

    [ A − Bᵀ diag(d/W) B    Bᵀ      ] [δu]   [r]
    [ B                  −diag(W/d) ] [δp] = [0]

eliminates to A δu = r exactly (δp = d B δu / W). d = K − γ keeps an augmented part γ of the
bulk modulus in the displacement block (γ = 0: the plain u–p split). The pressure rows and
columns are scaled by μ0/h so that the blocks are of one size. Solved by FGMRES with
PCFIELDSPLIT (Schur, upper factorisation), the Schur complement preconditioned by the
diagonal −W (1/d + 1/(μ + γ)); the displacement block by an exact LU (what the Schur
approximation alone gives) or by GMRES + GAMG (rigid-body near-nullspace) to 1e-2 (what a
scalable solver would use). Compared with MUMPS LU of A at the same state (the shipped
solver), the error of δu relative to LU's and the wall time, set-up included.

The state: the parallel muscle's shipped scene, activation ramped 0 → 0.5 over four 5 ms
``newton`` steps, then the predictor of the fifth step (the first Newton system of a step).
Each case is added to ``saddle_point.json`` as it ends (a case run again replaces its row);
``saddle_point.md`` is written from all of them.
"""

from __future__ import annotations

import argparse
import itertools
import json
import time
from pathlib import Path

import dolfinx
import dolfinx.fem.petsc
import ufl
from mpi4py import MPI
from petsc4py import PETSc

from muscle_fenics.apps.simulation import build
from muscle_fenics.config.scene import load_scene
from muscle_fenics.core import petsc as mp
from muscle_fenics.physics.matrix import TISSUES

ROOT = Path(__file__).resolve().parents[1]
SCENE = ROOT / "demos" / "scenes" / "parallel.toml"
STEPS = 4
DT = 0.005
GAMMAS = (0.0, 10.0, 100.0)
"""γ / μ of the point's tissue."""
RTOL = 1e-10
MAX_IT = 500
"""Outer iterations at most (the inner GMRES + GAMG: 200)."""
_prefixes = itertools.count()


def newton_system(mesh_kind: str, h: float):
    """The simulation and its first Newton system (A, r) of step STEPS + 1."""
    t_end = DT * STEPS
    sets = ["model.kind=\"reference\"", f"reference.mesh=\"{mesh_kind}\"",
            f"reference.cell_size={h}", f"solver.dt={DT}", f"solver.t_end={t_end}",
            f"activation.ramp={{t0=0.0, t1={t_end}, a0=0.0, a1=0.5}}",
            "output.fields_every=0", "solver.scheme=\"newton\""]
    sim = build(load_scene(SCENE, sets))
    for k in range(STEPS):
        sim.stepper.advance(k * DT, (k + 1) * DT)
    A, r = sim.stepper.first_newton_system(t_end + DT, DT)
    return sim, A, r


def blocks(sim, A, gamma_ratio: float, h: float):
    """(A00 as AIJ with the near-nullspace, Bᵀ, B, −C, Ŝ) of the split above."""
    st, q = sim.stepper, sim.disc.quadrature
    V, mesh, u = st.problem.V, st.problem.V.mesh, sim.u
    dx_v = q.measures()[1]

    def tissue_sum(value):
        return sum(q.phi_volumetric[t] * dolfinx.fem.Constant(mesh, float(value(t)))
                   for t in TISSUES)

    K = tissue_sum(lambda t: sim.muscle.laws[t].K)
    mu = tissue_sum(lambda t: sim.muscle.laws[t].shear_modulus)
    gamma = gamma_ratio * mu
    d = K - gamma
    s = dolfinx.fem.Constant(mesh, float(sim.muscle.laws["muscle"].shear_modulus) / h)
    J = ufl.det(ufl.Identity(3) + ufl.grad(u))

    def dJ(w):  # the derivative of J at u in direction w
        return ufl.derivative(J, u, w)

    Q = dolfinx.fem.FunctionSpace(mesh, ufl.FiniteElement(
        "Quadrature", mesh.ufl_cell(), degree=q.volumetric_degree, quad_scheme="default"))
    du, v = ufl.TrialFunction(V), ufl.TestFunction(V)
    p, w = ufl.TrialFunction(Q), ufl.TestFunction(Q)
    bcs = st.physics.bcs

    def assemble(form, with_bcs=True):
        M = dolfinx.fem.petsc.assemble_matrix(dolfinx.fem.form(form), bcs if with_bcs else [])
        M.assemble()
        return M

    B = assemble(s * w * dJ(du) * dx_v)
    Bt = assemble(s * p * dJ(v) * dx_v)
    C = assemble(-s * s * p * w / d * dx_v, False)
    S = assemble(-s * s * p * w * (1.0 / d + 1.0 / (mu + gamma)) * dx_v, False)
    A00 = A.copy()
    # the Dirichlet rows keep A's 1 on the diagonal
    dolfinx.fem.petsc.assemble_matrix(A00, dolfinx.fem.form(-d * dJ(du) * dJ(v) * dx_v), bcs,
                                      diagonal=1.0)
    A00.assemble()
    A00 = A00.convert("aij")
    A00.setBlockSize(3)
    A00.setNearNullSpace(mp.rigid_body_nullspace(V))
    return A00, Bt, B, C, S


def elimination_error(A, A00, Bt, B, C) -> float:
    """‖A00 + Bᵀ(−C)⁻¹B − A‖ / ‖A‖ (0 to round-off: the split is exact)."""
    c = C.getDiagonal()
    c.reciprocal()
    c.scale(-1.0)
    DB = B.copy()
    DB.diagonalScale(L=c)
    E = Bt.matMult(DB)
    E.axpy(1.0, A00.convert(A.getType()), structure=PETSc.Mat.Structure.DIFFERENT_NONZERO_PATTERN)
    E.axpy(-1.0, A, structure=PETSc.Mat.Structure.DIFFERENT_NONZERO_PATTERN)
    return E.norm() / A.norm()


def lu(A, r):
    ksp = PETSc.KSP().create(A.comm)
    ksp.setOperators(A)
    ksp.setType("preonly")
    ksp.getPC().setType("lu")
    ksp.getPC().setFactorSolverType("mumps")
    x = A.createVecRight()
    t0 = time.perf_counter()
    ksp.solve(r, x)
    return x, time.perf_counter() - t0


def fieldsplit(A, r, x_lu, A00, Bt, B, C, S, inner: str, inner_rtol: float = 1e-2) -> dict:
    """FGMRES + Schur fieldsplit on the saddle point; δu compared with LU's."""
    K = PETSc.Mat().createNest([[A00, Bt], [B, C]], comm=A.comm)
    is_u, is_p = K.getNestISs()[0]
    K = K.convert("aij")
    ksp = PETSc.KSP().create(A.comm)
    prefix = f"saddle{next(_prefixes)}_"
    ksp.setOptionsPrefix(prefix)
    ksp.setOperators(K, K)
    ksp.setType("fgmres")
    ksp.setTolerances(rtol=RTOL, atol=0.0, max_it=MAX_IT)
    ksp.setGMRESRestart(200)
    pc = ksp.getPC()
    pc.setType("fieldsplit")
    pc.setFieldSplitIS(("u", is_u), ("p", is_p))
    pc.setFieldSplitType(PETSc.PC.CompositeType.SCHUR)
    pc.setFieldSplitSchurFactType(PETSc.PC.SchurFactType.UPPER)
    pc.setFieldSplitSchurPreType(PETSc.PC.SchurPreType.USER, S)
    # the blocks' solvers through the options database (they exist only after set-up)
    opts = PETSc.Options(prefix)
    settings = {"fieldsplit_p_ksp_type": "preonly", "fieldsplit_p_pc_type": "jacobi"}
    if inner == "lu":
        settings.update(fieldsplit_u_ksp_type="preonly", fieldsplit_u_pc_type="lu",
                        fieldsplit_u_pc_factor_mat_solver_type="mumps")
    else:
        settings.update(fieldsplit_u_ksp_type="gmres", fieldsplit_u_ksp_rtol=inner_rtol,
                        fieldsplit_u_ksp_max_it=200, fieldsplit_u_pc_type="gamg")
    for k, v in settings.items():
        opts[k] = v
    ksp.setFromOptions()
    ksp.setUp()
    for k in settings:
        del opts[k]
    rhs, sol = K.createVecRight(), K.createVecRight()
    n = r.getLocalSize()
    rhs.set(0.0)
    rhs.array[:n] = r.array  # the nest's AIJ numbering: each rank's u rows, then its p rows
    t0 = time.perf_counter()
    ksp.solve(rhs, sol)
    elapsed = time.perf_counter() - t0
    du = r.duplicate()
    du.array[:] = sol.array[:n]
    err = du.copy()
    err.axpy(-1.0, x_lu)
    res = r.duplicate()
    A.mult(du, res)
    res.axpy(-1.0, r)
    return {"inner": inner, "iterations": ksp.getIterationNumber(),
            "reason": mp.ksp_reason_name(ksp.getConvergedReason()), "s": elapsed,
            "error_vs_lu": err.norm() / x_lu.norm(), "condensed_residual": res.norm() / r.norm()}


def case(mesh_kind: str, h: float, gammas=GAMMAS, inner_rtol: float = 1e-2) -> dict:
    sim, A, r = newton_system(mesh_kind, h)
    x_lu, t_lu = lu(A, r)
    row = {"mesh": mesh_kind, "cell_size_m": h, "dofs": sim.n_dofs, "lu_s": t_lu,
           "splits": []}
    for g in gammas:
        A00, Bt, B, C, S = blocks(sim, A, g, h)
        row["pressure_dofs"] = C.getSize()[0]
        entry = {"gamma_over_mu": g, "elimination_error": elimination_error(A, A00, Bt, B, C)}
        for inner in ("lu", "gamg"):
            entry[inner] = fieldsplit(A, r, x_lu, A00, Bt, B, C, S, inner, inner_rtol)
        row["splits"].append(entry)
        print(json.dumps({"mesh": mesh_kind, "h": h, **entry}), flush=True)
    return row


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", type=Path,
                    default=ROOT / "benchmarks" / "results" / "saddle_point")
    ap.add_argument("--cases", nargs="+",
                    default=["tetrahedra:0.006", "tetrahedra:0.004", "ogrid:0.006"])
    ap.add_argument("--gammas", type=float, nargs="+", default=list(GAMMAS))
    ap.add_argument("--inner-rtol", type=float, default=1e-2,
                    help="tolerance of the GMRES + GAMG displacement solves")
    args = ap.parse_args()
    path = args.out / "saddle_point.json"
    for c in args.cases:
        kind, h = c.split(":")
        row = case(kind, float(h), tuple(args.gammas), args.inner_rtol)
        if MPI.COMM_WORLD.rank == 0:  # kept as each case ends, merged with the stored ones
            args.out.mkdir(parents=True, exist_ok=True)
            rows = json.loads(path.read_text()) if path.exists() else []
            rows = [r for r in rows if (r["mesh"], r["cell_size_m"]) != (kind, float(h))]
            rows.append(row)
            path.write_text(json.dumps(rows, indent=2) + "\n")
    if MPI.COMM_WORLD.rank:
        return
    rows = json.loads(path.read_text())
    lines = ["| mesh | dofs (u + p) | LU of A | γ/μ | elimination error | exact u-block: its | "
             "error vs LU | GMRES+GAMG u-block: its | s | error vs LU |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    for row in rows:
        for e in row["splits"]:
            a, g = e["lu"], e["gamg"]
            lines.append(
                f"| {row['mesh']} {1e3 * row['cell_size_m']:g} mm | {row['dofs']} + "
                f"{row['pressure_dofs']} | {row['lu_s']:.2f} s | {e['gamma_over_mu']:g} | "
                f"{e['elimination_error']:.0e} | {a['iterations']} | {a['error_vs_lu']:.0e} | "
                f"{g['iterations']}{'' if g['reason'].startswith('CONVERGED') else ' (cap)'} | "
                f"{g['s']:.2f} | {g['error_vs_lu']:.0e} |")
    (args.out / "saddle_point.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
