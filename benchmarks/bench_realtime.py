"""Real time, the sine with dwell and the baselines (issue 23).

Run by hand: ``python benchmarks/bench_realtime.py [--part all] [--workers 2]``. Parts:

``suite``
    The whole suite (every scenario, 30/40/50 m/s) with every controller, the realistic run
    (EKF, actuators), the default deadlines, as ``vehstab mpc --scenario all`` runs it (2
    processes): the table controller by controller, and the floors: NMPC deadline misses
    <= 0.5 % of its steps on every run and its whole step <= deadline + 2 ms; the LTV-MPC's
    max step <= 2x its median on every run.
``gap``
    The LTV-MPC and the deadline-bound NMPC against the converged NMPC (no deadline, Ipopt to
    ``nlp_tol = 1e-6``, 500 iterations) on every suite run: the stage cost's and the
    yaw-rate error's relative gap, and the largest sideslip's difference.
``rounding``
    The NMPC alone on the 18 suite runs (run serially: ``--workers 1``), the region's bound
    bilinear (``region_rounding = 0``) and rounded (1, the default): deadline misses, the
    whole step's p50/p99/max per run and overall, and the steps that took the fallback (a
    solve not converged whose iterate failed its check, or a plan below the region rows it
    was given).
``solves``
    The NMPC's 400 NLPs of the sine with dwell at 30 m/s (the suite's hardest run), taken
    from a closed-loop run and solved again one by one from the same warm starts, twice
    each, in alternation: the stagewise compiled NLP (the default) against the expanded SX
    graph (``nlp_functions="expanded"``, the baseline): each solve's time, its
    iterations, the solves past 12 ms (the deadline less its reserve) and the median of
    the one-iteration solves. The same problems for both, so the ratio is the NLP's.
``swd``
    The sine with dwell at 35 m/s, the standard's amplitude series 1.5 A .. 6.5 A, with and
    without braking, every controller: stable, the yaw-rate ratios at 1.0 s and 1.75 s after
    the end of steer (FMVSS 126: <= 0.35 and <= 0.20), the lateral displacement at 1.07 s.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import platform
import time
from typing import Any

import numpy as np

from vehstab.core.executor import parallel_map, process_pool
from vehstab.models import paper_vehicle
from vehstab.ocp import MPCSettings, run_closed_loop, scenario
from vehstab.ocp.closed_loop import RunSettings
from vehstab.ocp.scenarios import SCENARIOS, SWD_STEPS, swd_reference_steer
from vehstab.ocp.suite import (
    controller_bound,
    controller_markdown,
    make_controller,
    run_suite,
    summary_rows,
)
from vehstab.region import region_bound
from vehstab.region.bound import BoundSettings

SPEEDS = (30.0, 40.0, 50.0)
CONTROLLERS = ("driver", "ltv-noregion", "ltv", "nmpc", "envelope", "esc")
CONVERGED = MPCSettings(deadline_ms=float("inf"), nlp_acceptable_tol=None, nlp_tol=1e-6,
                        nlp_max_iter=500)


def _suite(executor: Any, controllers: tuple[str, ...] = CONTROLLERS,
           settings: MPCSettings | None = None) -> list[dict[str, Any]]:
    t0 = time.perf_counter()
    res = run_suite(list(SCENARIOS), controllers, SPEEDS, executor=executor,
                    settings=settings)
    print(f"  ({len(res)} runs in {time.perf_counter() - t0:.0f} s)")
    return summary_rows(res)


def part_suite(executor: Any) -> list[dict[str, Any]]:
    rows = _suite(executor)
    print("\nThe suite, controller by controller (realistic run, default deadlines)\n")
    print(controller_markdown(rows))
    dl = 1e3 * MPCSettings().deadline_s
    print(f"\nFloors per run (deadline {dl:g} ms)")
    print(f"{'scenario':24s} {'vx':>4s} {'controller':12s} {'misses':>7s} {'share %':>8s} "
          f"{'median':>7s} {'max':>7s}  floor")
    for r in rows:
        if r["controller"] not in ("nmpc", "ltv", "envelope"):
            continue
        share = 100 * (r["deadline_miss_share"] or 0.0)
        med, mx = r["solve_time_ms_median"], r["solve_time_ms_max"]
        if r["controller"] == "ltv":
            ok = mx <= 2 * med
        else:
            ok = share <= 0.5 and mx <= dl + 2.0
        print(f"{r['scenario']:24s} {r['vx']:4.0f} {r['controller']:12s} "
              f"{r['deadline_misses']:7d} {share:8.2f} {med:7.2f} {mx:7.2f}  "
              f"{'ok' if ok else 'MISSED'}")
    return rows


def part_gap(executor: Any, rows: list[dict[str, Any]] | None = None) -> None:
    if rows is None:
        rows = _suite(executor, ("ltv", "nmpc"))
    conv = _suite(executor, ("nmpc",), CONVERGED)
    ref = {(r["scenario"], r["vx"]): r for r in conv}
    print("\nGap to the converged NMPC (deadline none, nlp_tol 1e-6): relative stage cost "
          "and yaw-rate rms error, max sideslip difference [rad]\n")
    print(f"{'scenario':24s} {'vx':>4s} {'controller':10s} {'cost %':>8s} {'yaw %':>8s} "
          f"{'d beta':>9s}")
    worst: dict[str, list[float]] = {}
    for r in rows:
        if r["controller"] not in ("ltv", "nmpc"):
            continue
        c = ref[(r["scenario"], r["vx"])]
        dc = 100 * (r["stage_cost"] / c["stage_cost"] - 1)
        dy = 100 * (r["yaw_rate_rms_error"] / c["yaw_rate_rms_error"] - 1)
        db = r["max_sideslip_rad"] - c["max_sideslip_rad"]
        worst.setdefault(r["controller"], []).append(abs(dc))
        print(f"{r['scenario']:24s} {r['vx']:4.0f} {r['controller']:10s} {dc:8.2f} {dy:8.2f} "
              f"{db:9.5f}")
    for k, v in worst.items():
        print(f"  {k}: |cost gap| median {np.median(v):.2f} %, max {np.max(v):.2f} %")


def part_rounding(executor: Any) -> None:
    dl = 1e3 * MPCSettings().deadline_s
    for r in (0.0, 1.0):
        t0 = time.perf_counter()
        res = run_suite(list(SCENARIOS), ("nmpc",), SPEEDS, executor=executor,
                        settings=MPCSettings(region_rounding=r))
        rows = summary_rows(res)
        print(f"\nNMPC, region_rounding = {r:g}, deadline {dl:g} ms ({len(rows)} runs in "
              f"{time.perf_counter() - t0:.0f} s)")
        print(f"{'scenario':24s} {'vx':>4s} {'misses':>7s} {'p50':>6s} {'p99':>6s} {'max':>6s} "
              f"{'fallback':>8s}")
        miss = steps = 0
        for x in rows:
            miss += x["deadline_misses"]
            steps += x["control_steps"]
            print(f"{x['scenario']:24s} {x['vx']:4.0f} {x['deadline_misses']:7d} "
                  f"{x['solve_time_ms_median']:6.2f} {x['solve_time_ms_p99']:6.2f} "
                  f"{x['solve_time_ms_max']:6.2f} "
                  f"{x['nonconverged_solves'] - x['iterate_steps']:8d}")
        print(f"  overall: {miss}/{steps} misses ({100 * miss / steps:.2f} %), max step "
              f"{max(x['solve_time_ms_max'] for x in rows):.2f} ms, runs meeting 0.5 %: "
              f"{sum(x['deadline_misses'] <= 0.005 * x['control_steps'] for x in rows)}/"
              f"{len(rows)}")


def part_solves() -> None:
    car = paper_vehicle()
    b = controller_bound(car, BoundSettings(), RunSettings())
    sc = scenario("sine-with-dwell", 30.0, car, 8.0, road=car)
    c = make_controller("nmpc", car, b, MPCSettings())
    calls: list[dict[str, np.ndarray]] = []
    build = c.build

    class Recorder:
        """The NLP, its calls' arguments kept."""

        def __init__(self, nlp: Any) -> None:
            self.nlp = nlp

        def __call__(self, **kw: Any) -> Any:
            calls.append({k: np.asarray(v, float).copy() for k, v in kw.items()})
            return self.nlp(**kw)

        def stats(self) -> Any:
            return self.nlp.stats()

    def recording(n_sub: int) -> Any:
        s = build(n_sub)
        if not isinstance(s.nlp, Recorder):
            s.nlp = Recorder(s.nlp)
        return s

    c.build = recording
    run_closed_loop(sc, c, car, bound=b, plant_bound=region_bound(car), run=RunSettings())
    n_sub = next(iter(c._solvers))
    nlps = {name: make_controller("nmpc", car, b, MPCSettings(nlp_functions=f)).build(n_sub).nlp
            for name, f in (("stagewise (default)", "auto"), ("expanded [baseline]",
                                                               "expanded"))}
    out: dict[str, tuple[list[float], list[int]]] = {k: ([], []) for k in nlps}
    for _ in range(2):
        for kw in calls:
            for name, nlp in nlps.items():  # alternated: the VM's drift hits both alike
                t0 = time.perf_counter()
                nlp(**kw)
                out[name][0].append(1e3 * (time.perf_counter() - t0))
                out[name][1].append(int(nlp.stats()["iter_count"]))
    dl = 1e3 * (MPCSettings().deadline_s - 0.003)
    print(f"\nThe NMPC's {len(calls)} NLPs of the sine with dwell at 30 m/s, solved again "
          "from the same warm starts (2 rounds)\n")
    print(f"{'NLP':22s} {'mean':>6s} {'p50':>6s} {'p99':>6s} {'max':>6s} {'> ' + f'{dl:g}':>6s} "
          f"{'1-it':>6s} {'iters':>6s} {'ratio':>6s}")
    base = float(np.mean(out["expanded [baseline]"][0]))
    for name, (ts, its) in out.items():
        t, i = np.array(ts), np.array(its)
        one = np.median(t[i == 1]) if np.any(i == 1) else float("nan")
        print(f"{name:22s} {t.mean():6.2f} {np.median(t):6.2f} {np.percentile(t, 99):6.2f} "
              f"{t.max():6.2f} {np.sum(t > dl) / 2:6.1f} {one:6.2f} {i.mean():6.2f} "
              f"{base / t.mean():5.2f}x")


def _swd_one(job: dict[str, Any]) -> dict[str, Any]:
    car = paper_vehicle()
    b, pb = job["bound"], job["plant_bound"]
    sc = scenario(job["scenario"], 35.0, car, t_final=5.0, amplitude=job["k"])
    c = make_controller(job["controller"], car, b, MPCSettings())
    m = run_closed_loop(sc, c, car, bound=b, plant_bound=pb, run=RunSettings()).metrics
    return {"k": job["k"], "scenario": job["scenario"], "controller": job["controller"],
            "stable": m["stable"], "yrr1": m["yaw_rate_ratio_1s"],
            "yrr175": m["yaw_rate_ratio_175s"], "disp": m["lateral_displacement_m"],
            "misses": m["deadline_misses"]}


def _f(v: float | None) -> str:
    return "  -  " if v is None else f"{v:5.2f}"


def part_swd(executor: Any) -> None:
    car = paper_vehicle()
    b = controller_bound(car, BoundSettings(), RunSettings())
    pb = region_bound(car)
    jobs = [{"k": k, "scenario": s, "controller": c, "bound": b, "plant_bound": pb}
            for s in ("sine-with-dwell", "sine-with-dwell-brake") for c in CONTROLLERS
            for k in SWD_STEPS]
    t0 = time.perf_counter()
    out = parallel_map(_swd_one, jobs, executor)
    A = swd_reference_steer(car, 35.0)
    print(f"\nSine with dwell at 35 m/s, amplitude k A (A = {A:.5f} rad), {len(out)} runs "
          f"in {time.perf_counter() - t0:.0f} s")
    print("stable | yaw-rate ratio 1.0 s | 1.75 s | lateral displacement [m] at 1.07 s; "
          "FMVSS 126 limits 0.35 and 0.20\n")
    for s in ("sine-with-dwell", "sine-with-dwell-brake"):
        print(f"{s}")
        print(f"{'controller':13s} " + " ".join(f"{k:>17g}" for k in SWD_STEPS[::2]))
        for c in CONTROLLERS:
            cells = []
            for k in SWD_STEPS[::2]:
                o = next(o for o in out if o["k"] == k and o["scenario"] == s and
                         o["controller"] == c)
                cells.append(f"{'S' if o['stable'] else 'x'} {_f(o['yrr1'])} {_f(o['yrr175'])} "
                             f"{_f(o['disp'])}")
            print(f"{c:13s} " + " ".join(f"{x:>17s}" for x in cells))
        fails = {c: [k for k in SWD_STEPS if not next(
            o for o in out if o["k"] == k and o["scenario"] == s and
            o["controller"] == c)["stable"]] for c in CONTROLLERS}
        print("  unstable at k = " + "; ".join(f"{c}: {v or 'none'}" for c, v in fails.items()))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--part", default="all", choices=["all", "suite", "gap", "swd",
                                                           "rounding", "solves"])
    ap.add_argument("--workers", type=int, default=2)
    args = ap.parse_args()
    print(f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
          f"python {platform.python_version()}, {time.strftime('%Y-%m-%d')}")
    pool = process_pool(args.workers)  # None: one worker, run here
    with pool if pool is not None else contextlib.nullcontext() as ex:
        rows = None
        if args.part in ("all", "suite"):
            rows = part_suite(ex)
        if args.part in ("all", "gap"):
            part_gap(ex, rows)
        if args.part in ("all", "swd"):
            part_swd(ex)
        if args.part in ("all", "rounding"):
            part_rounding(ex)
        if args.part in ("all", "solves"):
            part_solves()


if __name__ == "__main__":
    main()
