"""Cost of a basin of attraction: vehstab's batched, compiled integration against SciPy one
start at a time, and the margin map on 2 processes.

Run by hand: ``python benchmarks/bench_basin.py [--part one|map] [--rays 8]``.

``one``: :func:`vehstab.region.basin.basin` (64 rays) at a few operating points, timed over 3
runs after a warm-up; against a baseline in the same process that runs the *same*
algorithm (the same ladder of radii and the same bisection, the same return, spin and
stand-still tests every 0.1 s) with each start integrated by SciPy's ``solve_ivp(LSODA)``
on the CasADi right-hand side with its exact Jacobian, one start after another, on the
first ``--rays`` rays. Printed: the time of one basin, the time per ray both ways and their
ratio, and the baseline's boundary against ours on the rays both computed.

``map``: ``margin_map`` over a 30 x 30 (delta 0..0.04 rad, Tb 0..800 N m) grid at 30 m/s on
2 worker processes, and serially on a 6 x 6 grid for the per-cell cost.
"""

from __future__ import annotations

import argparse
import math
import os
import platform
import time

import numpy as np

from vehstab.region.basin import (
    BasinSettings,
    Outcome,
    _frame_for,
    _stable_connected,
    basin,
    margin_map,
)
from vehstab.region.system import FastSystem, theta_vector

POINTS = [(30.0, 0.012, 250.0), (30.0, 0.0, 0.0), (40.0, 0.01, 300.0), (50.0, 0.02, 500.0)]


def _scipy_outcome(frame, z0, st) -> int:
    """One start, the basin's own tests every 0.1 s, SciPy LSODA with the exact Jacobian
    (wheel speeds held at >= 0 by clipping between checks, as the compiled steps do)."""
    from scipy.integrate import solve_ivp

    fs = FastSystem()
    th = frame.theta

    def rhs(t, z):
        return fs.f(z, th)

    def jac(t, z):
        return fs.fj(z, th)[1]

    z = np.asarray(z0, float).copy()
    vy_spin = frame.vx * math.tan(st.spin_sideslip)
    for _ in range(int(math.ceil(frame.horizon / 0.1 - 1e-9))):
        sol = solve_ivp(rhs, (0.0, 0.1), z, method="LSODA", jac=jac, rtol=1e-6, atol=1e-8)
        zn = sol.y[:, -1].copy()
        zn[2:] = np.maximum(zn[2:], 0.0)
        if not np.all(np.isfinite(zn)) or np.max(np.abs(sol.y[0])) > vy_spin:
            return Outcome.SPUN
        y = frame.D * (zn - frame.z_eq)
        if y @ frame.P @ y <= frame.c_return:
            return Outcome.RETURNED
        if np.linalg.norm(frame.D * (zn - z)) < 1e-6:
            return Outcome.OTHER
        z = zn
    return Outcome.UNDECIDED


def baseline_rays(vx, delta, tb, rays, st):
    """The basin's ladder and bisection on ``rays`` of its rays, SciPy one start at a time."""
    from vehstab.models import paper_vehicle
    from vehstab.region.basin import _box_radius

    car = paper_vehicle()
    eq, _ = _stable_connected(vx, delta, tb, car, st)
    frame, _ = _frame_for(eq, theta_vector(vx, delta, tb, car), st)
    n = st.n_rays
    angles = 2 * np.pi * np.arange(n) / n
    pick = np.arange(0, n, n // rays)[:rays]
    rmax = _box_radius(frame, angles, st)
    out = {}
    t0 = time.perf_counter()
    for k in pick:
        u = np.array([math.cos(angles[k]), math.sin(angles[k])])
        lo, hi, is_open = 0.0, rmax[k], True
        for f in np.arange(1, st.n_bracket + 1) / st.n_bracket:
            r = rmax[k] * f
            if _scipy_outcome(frame, frame.states(u * r)[:, 0], st) == Outcome.RETURNED:
                lo = r
            else:
                hi, is_open = r, False
                break
        while not is_open and hi - lo > st.rtol * lo + st.atol:
            mid = 0.5 * (lo + hi)
            if _scipy_outcome(frame, frame.states(u * mid)[:, 0], st) == Outcome.RETURNED:
                lo = mid
            else:
                hi = mid
        out[int(k)] = rmax[k] if is_open else 0.5 * (lo + hi)
    return (time.perf_counter() - t0) / len(pick), out


def part_one(rays: int) -> None:
    st = BasinSettings()
    basin(*POINTS[0])  # compile / load the chunk Functions
    print(f"{'point (vx, delta, Tb)':<26} {'basin 64 rays [s]':>18} {'per ray [ms]':>13} "
          f"{'SciPy per ray [ms]':>19} {'ratio':>6} {'max |dr|/r':>10}")
    for pt in POINTS:
        ts = []
        for _ in range(3):
            t0 = time.perf_counter()
            b = basin(*pt, settings=st)
            ts.append(time.perf_counter() - t0)
        tb = float(np.median(ts))
        per_ray_base, rad = baseline_rays(*pt, rays, st)
        dev = max(abs(rad[k] - b.radius[k]) / b.radius[k] for k in rad)
        print(f"{str(pt):<26} {tb:>18.3f} {1e3 * tb / st.n_rays:>13.2f} "
              f"{1e3 * per_ray_base:>19.1f} {per_ray_base / (tb / st.n_rays):>6.0f} "
              f"{dev:>10.3f}")


def part_map() -> None:
    from vehstab.core.executor import process_pool, shut_down_after

    d, t = np.linspace(0, 0.04, 6), np.linspace(0, 800, 6)
    margin_map(30.0, d[:1], t[:1])
    t0 = time.perf_counter()
    margin_map(30.0, d, t)
    serial = time.perf_counter() - t0
    print(f"margin map 6 x 6 at 30 m/s, serial: {serial:.1f} s ({serial / 36:.3f} s per cell)")
    d, t = np.linspace(0, 0.04, 30), np.linspace(0, 800, 30)
    t0 = time.perf_counter()
    with shut_down_after(process_pool(2)) as ex:
        mm = margin_map(30.0, d, t, executor=ex)
    wall = time.perf_counter() - t0
    print(f"margin map 30 x 30 at 30 m/s, 2 processes: {wall:.1f} s wall "
          f"({int((mm.margin > 0).sum())} cells with a stable turn)")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--part", choices=("one", "map", "all"), default="all")
    ap.add_argument("--rays", type=int, default=8, help="rays of the SciPy baseline")
    args = ap.parse_args()
    print(f"# {platform.machine()}, {os.cpu_count()} CPUs, Python {platform.python_version()}")
    if args.part in ("one", "all"):
        part_one(args.rays)
    if args.part in ("map", "all"):
        part_map()


if __name__ == "__main__":
    main()
