"""Cost of an energy map: vehstab's batched runs against SciPy's solve_ivp one by one.

Run by hand: ``python benchmarks/bench_verify.py [--n 12]``. Both integrate the same
equations (the model plus the energy budget's ten work accumulators) over the same cells
(delta 0..0.05 rad x Tb 0..800 N m at 30 m/s, 5 s, from the paper's initial state) at the
same tolerances. The baseline is the plain way: ``solve_ivp(LSODA)`` on a plain CasADi
``Function`` call, Jacobian by finite differences, a spin event, serial. vehstab runs its
energy map (buffer calls, the exact Jacobian, the hybrid wheel-lock modes and the spin stop),
serially and on 2 processes. Printed: seconds per run and the ratios.
"""

from __future__ import annotations

import argparse
import os
import platform
import time

import numpy as np
from scipy.integrate import solve_ivp

from vehstab.models import build_model, paper_vehicle
from vehstab.models.plant import _augmented
from vehstab.region import energy_map


def baseline(vx: float, D: np.ndarray, T: np.ndarray, rtol: float) -> float:
    car = paper_vehicle()
    model = build_model("original")
    fa, _ = _augmented(model.form, False, True)
    p = car.to_vector()
    w = vx / car.Re
    t0 = time.perf_counter()
    for d in D:
        for tb in T:
            u = np.array([d, tb])

            def rhs(t, x, _u=u):
                return np.asarray(fa(x, _u, p)).ravel()

            def spin(t, x):
                return 0.5 - abs(np.arctan2(x[1], x[0]))

            spin.terminal, spin.direction = True, -1.0
            solve_ivp(rhs, (0, 5.0), np.r_[vx, 0.1, 0.1, w, w, np.zeros(10)], method="LSODA",
                      rtol=rtol, atol=rtol * 0.1, events=[spin], t_eval=np.arange(0, 5.0001,
                                                                                 0.05))
    return (time.perf_counter() - t0) / (D.size * T.size)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=12, help="cells per side of the grid")
    args = ap.parse_args()
    D = np.linspace(0, 0.05, args.n)
    T = np.linspace(0, 800, args.n)
    rtol = 1e-7
    b = baseline(30.0, D, T, rtol)
    t0 = time.perf_counter()
    energy_map(30.0, D, T, rtol=rtol)
    s = (time.perf_counter() - t0) / (D.size * T.size)
    import multiprocessing as mp
    from concurrent.futures import ProcessPoolExecutor

    with ProcessPoolExecutor(2, mp_context=mp.get_context("fork")) as ex:
        energy_map(30.0, D[:2], T, executor=ex)  # start the workers
        t0 = time.perf_counter()
        energy_map(30.0, D, T, rtol=rtol, executor=ex)
        par = (time.perf_counter() - t0) / (D.size * T.size)
    print(f"machine: {platform.machine()}, {os.cpu_count()} cores, python "
          f"{platform.python_version()}; {args.n} x {args.n} cells at 30 m/s, 5 s each, "
          f"rtol {rtol:g}")
    print(f"{'what':58s} {'per run':>10s} {'speed-up':>9s}")
    print(f"{'scipy solve_ivp LSODA, plain CasADi call, FD Jacobian (base)':58s} "
          f"{b * 1e3:8.2f}ms {1.0:8.2f}x")
    print(f"{'vehstab energy_map, serial':58s} {s * 1e3:8.2f}ms {b / s:8.2f}x")
    print(f"{'vehstab energy_map, 2 processes':58s} {par * 1e3:8.2f}ms {b / par:8.2f}x")
    print(f"50 x 50 map on 2 processes: about {2500 * par:.1f} s (floor 30 s)")


if __name__ == "__main__":
    main()
