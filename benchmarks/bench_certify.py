"""Certified region: how fast the boundary and the inside are proven (issue 26).

Prints, per speed: the region's trace time (the baseline, same process), the boundary
certificate's time and proven count, the inner cover's certified fraction over time (its
progress marks, summed over workers) with the times to 80/90/95 % as ratios to the trace,
where the cover's time went, and the re-check's time. Then the interval evaluator's cost
against CasADi's float evaluation of the same Function.

    python benchmarks/bench_certify.py [--vx 30 40 50] [--budget 120] [--workers 2]
"""

from __future__ import annotations

import argparse
import platform
import time

import numpy as np


def _area_at(progress: list[list[tuple[float, float]]], mark: float) -> float:
    """The workers' summed certified area [rad N m] at ``mark`` [s] (each worker's last
    progress mark by then)."""
    return sum(([a for t, a in p if t <= mark + 1e-9] or [0.0])[-1] for p in progress)


def _time_to(progress: list[list[tuple[float, float]]], traced: float, frac: float) -> float:
    """First progress mark [s] at which the workers' summed area reaches ``frac``."""
    for t in sorted({t for p in progress for t, _ in p}):
        if _area_at(progress, t) >= frac * traced:
            return t
    return float("nan")


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--vx", type=float, nargs="+", default=[30.0, 40.0, 50.0])
    ap.add_argument("--budget", type=float, default=120.0)
    ap.add_argument("--workers", type=int, default=2)
    args = ap.parse_args()

    import casadi as ca
    import flint

    from vehstab.core.executor import process_pool, shut_down_after
    from vehstab.region import find_equilibria, stability_region, theta_vector
    from vehstab.region.certify import _manifold_fns, certify_boundary, check_certificate
    from vehstab.region.inner import InnerSettings, certify_inner
    from vehstab.region.interval import ball

    print(f"machine: {platform.machine()}, {platform.processor() or 'cpu'}, "
          f"python {platform.python_version()}, casadi {ca.__version__}, python-flint "
          f"{flint.__version__}, {time.strftime('%Y-%m-%d')}")
    print(f"inner cover: budget {args.budget:g} s per worker, {args.workers} workers\n")
    print("vx   | trace s | boundary s (proven/all) | inner % at 30/60/90/120 s | "
          "to 80/90/95 % [s] (x trace) | boxes | tests | t newton/screen/test [s] | "
          "check s")
    with shut_down_after(process_pool(args.workers)) as ex:
        for vx in args.vx:
            t = time.perf_counter()
            r = stability_region(vx)
            t_trace = time.perf_counter() - t
            t = time.perf_counter()
            cert = certify_boundary(r)
            t_bound = time.perf_counter() - t
            cov = certify_inner(r, settings=InnerSettings(time_budget=args.budget),
                                executor=ex, workers=args.workers)
            pr = cov.stats["progress"]
            at = [100 * _area_at(pr, mark) / cov.traced_area for mark in (30.0, 60.0, 90.0,
                                                                          120.0)]
            to = [_time_to(pr, cov.traced_area, f) for f in (0.8, 0.9, 0.95)]
            cert["inner"] = cov.to_dict()
            t = time.perf_counter()
            ok = check_certificate(cert, executor=ex, workers=args.workers)["ok"]
            t_check = time.perf_counter() - t
            st = cov.stats
            print(f"{vx:4.0f} | {t_trace:7.2f} | {t_bound:6.1f} ({cert['proven']}/"
                  f"{cert['proven'] + cert['failed']}) | "
                  + "/".join(f"{a:.1f}" for a in at) + " | "
                  + "/".join(f"{x:.0f}" for x in to) + " ("
                  + "/".join(f"{x / t_trace:.0f}" for x in to) + f") | {len(cov.boxes)} | "
                  f"{st['tests']} | {st['t_newton_s']:.0f}/{st['t_screen_s']:.0f}/"
                  f"{st['t_test_s']:.0f} | {t_check:.0f}{'' if ok else ' FAILED'}")

    # the interval evaluator against CasADi's float evaluation of the same Function
    MI, _ = _manifold_fns("paper")
    th = theta_vector(30.0, 0.01, 300.0)
    z = next(e for e in find_equilibria(30.0, 0.01, 300.0) if e.stable).z
    S = np.zeros((4, 2))
    args_f = (np.zeros(2), np.zeros(4), z, S, th)
    args_b = ([ball(-1e-4, 1e-4), ball(-1.0, 1.0)], [ball(-1e-6, 1e-6)] * 4, z,
              S.ravel(order="F"), th)
    n = 200
    t = time.perf_counter()
    for _ in range(n):
        MI.fn(*args_f)
    t_float = (time.perf_counter() - t) / n
    t = time.perf_counter()
    for _ in range(n):
        MI.evaluate(*args_b)
    t_ball = (time.perf_counter() - t) / n
    print(f"\ninterval evaluation of the tangent-plane Function ({MI.fn.n_instructions()} "
          f"instructions): {1e3 * t_ball:.2f} ms in balls, {1e3 * t_float:.3f} ms in "
          f"floats (CasADi's virtual machine): {t_ball / t_float:.0f}x")


if __name__ == "__main__":
    main()
