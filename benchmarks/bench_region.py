"""The stability region: vehstab's traced region against brute-force grids.

Run by hand: ``python benchmarks/bench_region.py``. Baselines, in the same process:

* a brute-force grid of the same Tb resolution (the 19 first-loss rows) and delta step
  1e-3 rad (201 columns on [0, 0.2]): at each grid point the equilibrium of the connected
  branch is solved by vehstab's Newton (warm-started along the row) and its stability
  checked; the row's boundary is the first unstable / lost point;
* the same grid with the paper's equilibrium method (GA + SQP, as in bench_equilibria):
  timed on a few grid points and extrapolated to the grid (running it in full would take
  minutes).

Accuracy: the boundary delta_max at 40 Tb values between the samples, compared with an
exact first-loss scan (located by test functions) at each.
"""

from __future__ import annotations

import multiprocessing as mp
import platform
import time
from concurrent.futures import ProcessPoolExecutor

import numpy as np
from bench_equilibria import ga_sqp  # noqa: E402  (same folder)

from vehstab.models import paper_vehicle
from vehstab.region import (
    EquilibriumSettings,
    NotConvergedError,
    RegionSettings,
    first_loss,
    region_over_speed,
    solve_equilibrium,
    stability_region,
)
from vehstab.region.system import FastSystem, theta_vector


def grid_row(vx: float, tb: float, deltas: np.ndarray, vehicle) -> float:
    w = vx / vehicle.Re
    z = np.array([0.0, 0.0, 0.97 * w, 0.97 * w])
    last = 0.0
    for d in deltas:
        try:
            e = solve_equilibrium(vx, d, tb, vehicle, guess=z,
                                  settings=EquilibriumSettings(method="newton"))
        except NotConvergedError:
            break
        if not e.stable or abs(e.vy - z[0]) > 0.5:
            break
        z, last = e.z, d
    return last


def main() -> None:
    vehicle = paper_vehicle()
    st = RegionSettings()
    vx = 30.0
    stability_region(vx, vehicle, st)  # build Functions once
    t0 = time.perf_counter()
    reg = stability_region(vx, vehicle, st)
    t_one = time.perf_counter() - t0

    deltas = np.linspace(0.0, 0.2, 201)
    tbs = np.linspace(*st.tb_range, st.n_tb)
    t0 = time.perf_counter()
    grid = np.array([grid_row(vx, tb, deltas, vehicle) for tb in tbs])
    t_grid = time.perf_counter() - t0
    n_grid = deltas.size * tbs.size

    fast = FastSystem()
    pts = [(0.005, 100.0), (0.01, 300.0), (0.02, 500.0)]
    t0 = time.perf_counter()
    for i, (d, tb) in enumerate(pts):
        ga_sqp(fast, theta_vector(vx, d, tb, vehicle), seed=i)
    t_ga_point = (time.perf_counter() - t0) / len(pts)
    t_ga_grid = t_ga_point * n_grid

    # accuracy against exact first-loss scans between the samples (fold-bounded part)
    probe = np.linspace(5.0, 575.0, 40)
    exact = np.array([first_loss(vx, tb, vehicle, st)[0].delta for tb in probe])
    err_traced = np.nanmax(np.abs(reg.delta_max(probe) - exact))
    grid_interp = np.interp(probe, tbs, grid)
    err_grid = np.nanmax(np.abs(grid_interp - exact))
    inner = probe <= 545.0  # both rows around it fold-bounded: the grid's fairest case
    err_traced_in = np.nanmax(np.abs(reg.delta_max(probe[inner]) - exact[inner]))
    err_grid_in = np.nanmax(np.abs(grid_interp[inner] - exact[inner]))

    t0 = time.perf_counter()
    stability_region(vx, vehicle, RegionSettings(components=True))
    t_comp = time.perf_counter() - t0

    with ProcessPoolExecutor(2, mp_context=mp.get_context("fork")) as ex:
        region_over_speed(vehicle=vehicle, settings=st, executor=ex, fit=False,
                          speeds=[30.0, 31.0])  # warm the workers
        t0 = time.perf_counter()
        r3 = region_over_speed(vehicle=vehicle, settings=st, executor=ex, fit=True)
        t_3d = time.perf_counter() - t0
    t0 = time.perf_counter()
    region_over_speed(vehicle=vehicle, settings=st, fit=False)
    t_3d_serial = time.perf_counter() - t0

    print(f"machine: {platform.machine()}, python {platform.python_version()}, 2 cores")
    print(f"{'what':66s} {'time':>10s} {'vs traced':>10s} {'max |error| [rad]':>18s}")
    rows = [
        ("traced region at 30 m/s (19 scans + fold/Hopf/lock curves)", t_one, 1.0, err_traced),
        (f"brute-force grid, vehstab Newton ({n_grid} points, d delta = 1e-3)", t_grid,
         t_grid / t_one, err_grid),
        ("brute-force grid, GA + SQP (extrapolated from 3 points)", t_ga_grid,
         t_ga_grid / t_one, float("nan")),
    ]
    for name, t, ratio, err in rows:
        print(f"{name:66s} {t:9.2f}s {ratio:9.1f}x {err:18.2e}")
    print(f"max |error| on Tb <= 545 N m only (no kind switch nearby): traced "
          f"{err_traced_in:.2e} rad, grid {err_grid_in:.2e} rad")
    print(f"other stable components at 30 m/s (extra search): {t_comp:.2f} s in all")
    print(f"3-D region, 21 speeds + 3 validation speeds + fit, 2 processes: {t_3d:.2f} s "
          f"(serial, 21 speeds, no fit: {t_3d_serial:.2f} s); fit rms {r3.fit.rms:.2e} rad, "
          f"max {r3.fit.max_error:.2e} rad")


if __name__ == "__main__":
    main()
