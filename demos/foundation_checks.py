# %% [markdown]
# # Foundation checks: homogeneous stretch and volumetric locking
#
# Two verifications of the matrix on the coarse grid, printed as the markdown tables that the
# README quotes. Run with `python demos/foundation_checks.py` (add `--quick` for the small
# version that the test suite runs).
#
# 1. **Uniaxial stretch** of a 3 × 1 × 1 cm box (roller boundaries) against the closed form of
#    the same energy: F = diag(λ, μ, μ) with ∂W/∂μ = 0, nominal stress P11 = ∂W/∂λ, computed
#    by complex-step differentiation of W written independently in `tests/analytic.py`.
# 2. **Locking**: the same box clamped at both ends and stretched by 20 %, nearly
#    incompressible (K/μ0 ≈ 1e4), on refined grids, with the volumetric term integrated at one
#    point per hex (selective reduced integration, the default) and at 2×2×2 points (the plain
#    penalty).

# %%
import argparse
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

from analytic import uniaxial
from boxes import box_scene as box
from boxes import solve

from muscle_fenics.laws.materials import MUSCLE, TENDON


def reaction(scene):
    return solve(scene).tendon_forces()["insertion"]


# %% [markdown]
# ## Uniaxial stretch

# %%
def stretch_table():
    print("| tissue | λ | closed form P11·A (N) | computed (N) | relative error |")
    print("|---|---|---|---|---|")
    worst = 0.0
    for tissue, law in (("muscle", MUSCLE), ("tendon", TENDON)):
        for lam in (0.8, 1.3) if tissue == "muscle" else (0.9, 1.1):
            exact = uniaxial(lam, law)[0] * 1e-4
            got = reaction(box(tissue, lam, (3, 1, 1), "roller", "reduced"))
            err = abs(got - exact) / abs(exact)
            worst = max(worst, err)
            print(f"| {tissue} | {lam} | {exact:.6f} | {got:.6f} | {err:.1e} |")
    return worst


# %% [markdown]
# ## Volumetric locking

# %%
def locking_table(grids):
    print("| grid | hexes | reduced (N) | full / plain penalty (N) | full ÷ reduced |")
    print("|---|---|---|---|---|")
    rows = []
    for g in grids:
        r = reaction(box("muscle", 1.2, g, "clamped", "reduced"))
        f = reaction(box("muscle", 1.2, g, "clamped", "full"))
        rows.append((g, r, f))
        print(f"| {g[0]}×{g[1]}×{g[2]} | {g[0] * g[1] * g[2]} | {r:.4f} | {f:.3f} | {f / r:.1f} |")
    return rows


# %%
if __name__ == "__main__":
    parser = argparse.ArgumentParser()
    parser.add_argument("--quick", action="store_true")
    args = parser.parse_args()
    t0 = time.perf_counter()
    worst = stretch_table()
    print()
    grids = [(3, 1, 1), (6, 2, 2)] if args.quick else \
        [(3, 1, 1), (6, 2, 2), (12, 4, 4), (18, 6, 6), (24, 8, 8)]
    rows = locking_table(grids)
    print(f"\nworst stretch error {worst:.1e}; {time.perf_counter() - t0:.1f} s")
    assert worst < 1e-3
    assert rows[-1][2] > rows[-1][1]
