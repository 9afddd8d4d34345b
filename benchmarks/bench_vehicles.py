"""The paper's car against CommonRoad's cars 1-3: regions at 30, 40 and 50 m/s, their
times (ratios against the paper car's in the same process), the region bound of a new
vehicle on 2 processes, and the figure of docs/VEHICLES.md.

Run by hand: ``python benchmarks/bench_vehicles.py [--figure docs/img/vehicles_regions.png]``.
Each region is computed ``--repeat`` times after one warm-up (its compiled functions and
caches), in rounds of every car at a speed; the median is reported.
"""

from __future__ import annotations

import argparse
import statistics
import time
from concurrent.futures import ProcessPoolExecutor

import numpy as np

from vehstab.models import paper_vehicle
from vehstab.models.commonroad import commonroad_vehicle
from vehstab.models.family import family
from vehstab.region import region_bound, stability_region

SPEEDS = (30.0, 40.0, 50.0)
CARS = ("paper", "commonroad-1", "commonroad-2", "commonroad-3")


def car(name: str):
    return paper_vehicle() if name == "paper" else commonroad_vehicle(name)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeat", type=int, default=7)
    ap.add_argument("--figure", default=None)
    ap.add_argument("--no-bound", action="store_true")
    args = ap.parse_args()
    regions: dict[tuple[str, float], object] = {}
    times: dict[tuple[str, float], float] = {}
    cars = {name: car(name) for name in CARS}
    # in rounds, every car once a round: the VM's speed drifts (up to 2x within minutes),
    # so each car's median is taken over the same stretch of time as the paper car's
    samples: dict[tuple[str, float], list[float]] = {}
    for vx in SPEEDS:
        for name in CARS:
            regions[name, vx] = stability_region(vx, cars[name])  # warm-up
        for _ in range(args.repeat):
            for name in CARS:
                t0 = time.perf_counter()
                regions[name, vx] = stability_region(vx, cars[name])
                samples.setdefault((name, vx), []).append(time.perf_counter() - t0)
    times = {k: statistics.median(v) for k, v in samples.items()}
    print("| car | vx [m/s] | region [s] | ratio to the paper car | area [rad N m] | "
          "kinds | delta_max at 0, 1/4, 1/2 of the lock torque [rad] |")
    print("|---|---|---|---|---|---|---|")
    for name in CARS:
        v = car(name)
        lock = v.rolling_torque_limit
        for vx in SPEEDS:
            r = regions[name, vx]
            kinds = sorted({k for _, a, b in r.switches() for k in (a, b)}) or [r.kind_at(0.0)]
            dm = [float(r.delta_max(t)) for t in (0.0, 0.25 * lock, 0.5 * lock)]
            print(f"| {name} | {vx:g} | {times[name, vx]:.3f} | "
                  f"{times[name, vx] / times['paper', vx]:.2f} | {r.area:.2f} | "
                  f"{', '.join(kinds)} | {', '.join(f'{d:.4f}' for d in dm)} |")
    if not args.no_bound:
        print("\n| car | bound layer, 2 processes, cold [s] | grid | margin [rad] |")
        print("|---|---|---|---|")
        for name in CARS:
            v = car(name)
            t0 = time.perf_counter()
            with ProcessPoolExecutor(2) as ex:
                b = region_bound(v, cache=False, executor=ex)
            dt = time.perf_counter() - t0
            st = b.settings
            print(f"| {name} | {dt:.1f} | {len(st.speeds)} x {st.tb_grid.size} "
                  f"(Tb to {st.tb_max:g} N m by {st.tb_step:g}) | {float(b.margin[0]):.2e} |")
    if args.figure:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        from vehstab.core.io import save_figure

        fig, axes = plt.subplots(1, len(SPEEDS), figsize=(15, 4.8), layout="constrained")
        for ax, vx in zip(axes, SPEEDS, strict=True):
            for name, c in zip(CARS, ("k", "tab:blue", "tab:orange", "tab:green"),
                               strict=True):
                v = car(name)
                r = regions[name, vx]
                lock = v.rolling_torque_limit
                # torque as a share of the car's own lock torque: the cars' brakes differ 4x
                tb = np.linspace(*r.settings.tb_range, 3000)
                d = np.asarray(r.delta_max(tb), float)
                share = tb / lock
                d = np.where(d > 0, d, np.nan)  # straight running unstable: no region
                ax.fill_betweenx(share, -d, d, color=c, alpha=0.12 if name == "paper" else
                                 0.22, lw=0)
                ax.plot(d, share, color=c, lw=1.2, label=f"{name} (lock {lock:.0f} N m)")
                ax.plot(-d, share, color=c, lw=1.2)
            ax.set_title(f"vx = {vx:g} m/s")
            ax.set_xlabel("steering angle delta [rad]")
            ax.set_xlim(-0.045, 0.045)  # (CommonRoad's cars reach 0.2 rad below ~3 N m)
            ax.set_ylim(0, 1.15)
            ax.grid(alpha=0.3)
        axes[0].set_ylabel("braking torque / the car's rolling-torque limit [-]")
        axes[0].legend(fontsize=8, loc="upper left")
        fig.suptitle("Stability regions: the paper's car (no load transfer) against "
                     "CommonRoad's cars 1-3 (static load transfer)")
        save_figure(fig, args.figure)
        print(f"wrote {args.figure}")
    fam = family(commonroad_vehicle())
    print(f"\n(CommonRoad torque scale of car 2: {fam.torque_scale(commonroad_vehicle()):.3f})")


if __name__ == "__main__":
    main()
