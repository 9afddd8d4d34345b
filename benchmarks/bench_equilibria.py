"""Equilibria: vehstab's exact solvers against the paper's method (GA + SQP).

Run by hand: ``python benchmarks/bench_equilibria.py [--quick]``. Prints a table; the
figures go to BENCHMARKS.md. The baseline re-implements the paper's search: a genetic
algorithm (SciPy's differential_evolution, population 52 ~ 50, 200 generations, seeded)
minimising the sum of absolute derivatives of the equivalent system over a box around the
branch, then SLSQP from its best point. Both methods' residuals are measured the same way:
the 2-norm of the equivalent system's right-hand side.
"""

from __future__ import annotations

import argparse
import platform
import time

import numpy as np
from scipy.optimize import differential_evolution, minimize

from vehstab.models import paper_vehicle
from vehstab.region import (
    EquilibriumSettings,
    NotConvergedError,
    bifurcation_diagram,
    continue_branch,
    find_equilibria,
    solve_equilibria,
    solve_equilibrium,
    vehicle_problem,
)
from vehstab.region.system import FastSystem, theta_vector

TB = np.r_[np.arange(1, 9) * 60.48, 272.16 + 50.4 * np.arange(5)]
BOX = [(0.0, 4.0), (-0.2, 0.0), (100.0, 140.0), (100.0, 140.0)]  # around the branch


def ga_sqp(fast: FastSystem, theta: np.ndarray, seed: int) -> tuple[np.ndarray, float]:
    def obj(z: np.ndarray) -> float:
        return float(np.sum(np.abs(fast.f(z, theta))))

    de = differential_evolution(obj, BOX, popsize=13, maxiter=200, seed=seed, tol=0,
                                polish=False, updating="deferred")
    sq = minimize(obj, de.x, method="SLSQP", bounds=BOX, options={"maxiter": 200})
    z = sq.x if sq.fun < de.fun else de.x
    return z, float(np.linalg.norm(fast.f(z, theta)))


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true", help="GA on 3 Tb values only")
    args = ap.parse_args()
    vehicle = paper_vehicle()
    fast = FastSystem()
    tbs = TB[:3] if args.quick else TB
    centre = np.array([np.mean(b) for b in BOX])

    ga_t, ga_r = [], []
    for i, tb in enumerate(tbs):
        th = theta_vector(30.0, 0.015, tb, vehicle)
        t0 = time.perf_counter()
        _, r = ga_sqp(fast, th, seed=i)
        ga_t.append(time.perf_counter() - t0)
        ga_r.append(r)
    t_ga = float(np.mean(ga_t))

    # single cold solves: from the centre of the same box, no warm start
    one_t, one_r = [], []
    for tb in TB:
        solve_equilibrium(30.0, 0.015, tb, vehicle, guess=centre)  # build/caches once
        reps = 20
        t0 = time.perf_counter()
        for _ in range(reps):
            e = solve_equilibrium(30.0, 0.015, tb, vehicle, guess=centre)
        one_t.append((time.perf_counter() - t0) / reps)
        one_r.append(e.residual)
    t_one = float(np.mean(one_t))
    interp = EquilibriumSettings(compiled=False)
    one_i = []
    for tb in TB:
        solve_equilibrium(30.0, 0.015, tb, vehicle, guess=centre, settings=interp)
        t0 = time.perf_counter()
        for _ in range(20):
            solve_equilibrium(30.0, 0.015, tb, vehicle, guess=centre, settings=interp)
        one_i.append((time.perf_counter() - t0) / 20)
    t_one_i = float(np.mean(one_i))

    # all equilibria in the box: the search as it was before issue 11 (21 x 21 x 4 starts,
    # every start run to 60 iterations, interpreted) against today's default
    before = EquilibriumSettings(n_vy=21, n_r=21, prune_after=None, compiled=False)
    search = {}
    for name, st in (("before", before), ("default", EquilibriumSettings()),
                     ("interpreted", interp)):
        times, counts = [], []
        for tb in (100.0, 300.0, 400.0, 600.0, 700.0):
            find_equilibria(30.0, 0.015, tb, vehicle, settings=st)
            t0 = time.perf_counter()
            counts.append(len(find_equilibria(30.0, 0.015, tb, vehicle, settings=st)))
            times.append(time.perf_counter() - t0)
        search[name] = (float(np.mean(times)), counts)

    # many together: the whole table grid, and a fine grid of 2000 Tb values
    solve_equilibria(30.0, 0.015, TB, vehicle, guess=centre)
    t_tab = np.inf
    for _ in range(3):
        t0 = time.perf_counter()
        g = solve_equilibria(30.0, 0.015, TB, vehicle, guess=centre)
        t_tab = min(t_tab, (time.perf_counter() - t0) / TB.size)
    fine = np.linspace(0.0, 500.0, 2000)
    solve_equilibria(30.0, 0.015, fine, vehicle, guess=centre)  # builds the mapped Functions
    t_fine = np.inf
    for _ in range(3):  # steady-state throughput: best of 3
        t0 = time.perf_counter()
        gf = solve_equilibria(30.0, 0.015, fine, vehicle, guess=centre)
        t_fine = min(t_fine, (time.perf_counter() - t0) / fine.size)
    assert g.converged.all()
    comp = interp  # the default is compiled where a compiler exists: time the other one
    solve_equilibria(30.0, 0.015, fine, vehicle, guess=centre, settings=comp)
    t_comp = np.inf
    for _ in range(3):
        t0 = time.perf_counter()
        gc = solve_equilibria(30.0, 0.015, fine, vehicle, guess=centre, settings=comp)
        t_comp = min(t_comp, (time.perf_counter() - t0) / fine.size)
    assert gc.converged.all()

    # continuation through the fold: from the stable equilibrium at Tb = 400 downwards; it
    # turns at the fold (~267 N m) onto the saddle branch. A naive loop of Newton solves on
    # decreasing Tb (each warm-started from the last) cannot pass the fold.
    th0 = theta_vector(30.0, 0.015, 400.0, vehicle)
    e0 = [e for e in find_equilibria(30.0, 0.015, 400.0, vehicle) if e.stable][0]
    prob = vehicle_problem(th0, "Tb")
    continue_branch(prob, e0.z, 400.0, (0.0, 800.0), -1.0)
    t0 = time.perf_counter()
    b = continue_branch(prob, e0.z, 400.0, (0.0, 800.0), -1.0)
    t_branch = time.perf_counter() - t0
    fold = [sp for sp in b.special_points if sp.kind == "fold"][0]
    t0 = time.perf_counter()
    z = e0.z
    n_naive, tb_last = 0, 400.0
    for tb in np.linspace(400.0, 0.0, b.n_points):
        try:
            z = solve_equilibrium(30.0, 0.015, tb, vehicle, guess=z,
                                  settings=EquilibriumSettings(method="newton")).z
            n_naive, tb_last = n_naive + 1, tb
        except NotConvergedError:
            break
    t_naive = time.perf_counter() - t0
    t0 = time.perf_counter()
    bifurcation_diagram(30.0, 0.015, 0.0, "Tb", (0.0, 800.0), vehicle)
    t_diag = time.perf_counter() - t0

    print(f"machine: {platform.machine()}, python {platform.python_version()}; "
          f"GA on {len(tbs)} Tb values, vehstab on {TB.size}")
    print(f"{'method':58s} {'time/eq':>12s} {'speed-up':>10s} {'max residual':>13s}")
    rows = [
        ("GA (DE pop 52 x 200 gen) + SLSQP  [baseline]", t_ga, max(ga_r)),
        ("vehstab solve_equilibrium, single cold solve", t_one, max(one_r)),
        ("  the same, compiled=False (CasADi's virtual machine)", t_one_i, max(one_r)),
        ("vehstab solve_equilibria, the 13 table values together", t_tab, g.residual.max()),
        (f"vehstab solve_equilibria, 2000 Tb values together ({gf.converged.sum()} conv.)",
         t_fine, gf.residual[gf.converged].max()),
        ("  the same, compiled=False (CasADi's virtual machine)", t_comp,
         gc.residual.max()),
    ]
    for name, t, r in rows:
        print(f"{name:58s} {t * 1e6:10.1f}us {t_ga / t:9.0f}x {r:13.2e}")
    print()
    print("find_equilibria, all equilibria in the box (vx 30, delta 0.015, 5 Tb values):")
    t_before = search["before"][0]
    for name, (t, counts) in search.items():
        print(f"  {name:12s} {t * 1e3:8.1f} ms/point  {t_before / t:6.1f}x  "
              f"equilibria found {counts}")
    print()
    print(f"continuation from the stable point at Tb = 400 downwards: {b.n_points} points in "
          f"{t_branch * 1e3:.1f} ms ({t_branch / b.n_points * 1e6:.0f} us/point incl. "
          f"eigenvalues and test functions), fold located at Tb = {fold.value:.9f}, "
          f"stop: {b.stop_reason}")
    print(f"naive loop of Newton solves on {b.n_points} decreasing Tb values: "
          f"{t_naive * 1e3:.1f} ms for {n_naive} points, lost at Tb = {tb_last:.1f} "
          f"(cannot pass the fold); time ratio naive/continuation {t_naive / t_branch:.2f}")
    print(f"whole bifurcation diagram (all branches, 5 seeds, 0..800 N m): {t_diag:.2f} s")


if __name__ == "__main__":
    main()
