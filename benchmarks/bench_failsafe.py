"""The fail-safe controllers on slippery roads and under injected faults (issue 21).

Run by hand: ``python benchmarks/bench_failsafe.py [--t-final 8]``. Prints one row per run
of brake-in-turn and step-steer-brake at 30, 40 and 50 m/s on roads of mu 0.3, 0.5 and 0.7
(the controller told the true mu, ideal information), for the LTV-MPC and the NMPC, and
the same on the dry road with a solver fault over the whole run: stable (and its parts),
wheel-lock time, the longest slide, the time outside the plant's exact region, and the brake
shortfall split into protection and fault. The floors of the issue are checked at the end.
"""

from __future__ import annotations

import argparse
import os
import platform
import time

from vehstab.core.executor import process_pool, shut_down_after
from vehstab.models import paper_vehicle
from vehstab.models.actuators import ActuatorSettings
from vehstab.ocp import MPCSettings
from vehstab.ocp.closed_loop import RunSettings
from vehstab.ocp.suite import run_suite


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--t-final", type=float, default=8.0)
    ap.add_argument("--workers", type=int, default=2)
    args = ap.parse_args()
    car = paper_vehicle()
    print(f"machine: {platform.machine()}, {os.cpu_count()} cores, python "
          f"{platform.python_version()}; runs of {args.t_final:g} s")
    hdr = (f"{'road':>5} {'scenario':18s} {'ctrl':5s} {'vx':>4} {'stable':>6} {'lock s':>7} "
           f"{'slide s':>7} {'outside s':>9} {'short prot':>10} {'short fault':>11} "
           f"{'Tb max':>7}")
    print(hdr)
    print("-" * len(hdr))
    bad = []
    t0 = time.perf_counter()
    cases = [(mu, ()) for mu in (0.3, 0.5, 0.7)] + [(1.0, ("solver@0-60",))]
    with shut_down_after(process_pool(args.workers)) as ex:
        for mu, faults in cases:
            road = car.with_values({"mu": mu})
            # ideal information and actuators (issue 21's floors; issue 22's realistic
            # runs are in bench_realcar.py)
            st = MPCSettings(faults=faults, actuators=ActuatorSettings.none())
            res = run_suite(["brake-in-turn", "step-steer-brake"], ["ltv", "nmpc"],
                            [30.0, 40.0, 50.0], road, road, st, executor=ex,
                            t_final=args.t_final, run=RunSettings.ideal())
            for r in res:
                m = r.metrics
                lock = sum(m["wheel_lock_time_s"].values())
                slide = sum(m["wheel_slide_time_s"].values())
                print(f"{mu:5.1f} {r.scenario:18s} {r.controller:5s} {r.vx0:4.0f} "
                      f"{'yes' if m['stable'] else 'NO':>6} {lock:7.3f} {slide:7.3f} "
                      f"{m['time_outside_plant_region_s']:9.3f} "
                      f"{m['brake_shortfall_protection_Nms']:10.1f} "
                      f"{m['brake_shortfall_fault_Nms']:11.1f} {r.u[:, 1].max():7.1f}"
                      + ("  (solver fault all run)" if faults else ""), flush=True)
                if not faults and not (m["stable"] and lock <= 0.2 and
                                       m["time_outside_plant_region_s"] <= 0.2):
                    bad.append((mu, r.scenario, r.controller, r.vx0))
    print(f"\n{time.perf_counter() - t0:.0f} s in all; floors (stable, lock <= 0.2 s, outside "
          f"<= 0.2 s on mu 0.3/0.5/0.7): {'met' if not bad else f'missed by {bad}'}")


if __name__ == "__main__":
    main()
