"""The controllers on a real car: sensors, the EKF, an unknown road and actuators (issue 22).

Run by hand: ``python benchmarks/bench_realcar.py [--part all] [--workers 2]``. Parts:

``ekf``
    One EKF step (prediction and update, compiled and interpreted) on the measurements of a
    brake-in-turn run at 40 m/s: median, p99 and max [ms]. Floor: 0.2 ms compiled.
``speed``
    A whole closed-loop run (brake-in-turn, 40 m/s, 8 s) of the LTV-MPC and the NMPC with
    the realistic run (sensors, EKF, actuators, the bound over the roads) against the
    ideal run (perfect information, no actuators: the run before issue 22), alternated,
    in this one process. Floor: at most 1.5x.
``mu1``
    The suite at mu 1 (every scenario, ltv and nmpc, 30/40/50 m/s): the realistic run
    against the same run with perfect information (same actuators): braking distance
    (stopping distance where the car stops) and yaw-rate error within 5 %; the sideslip
    estimate's error rms <= 0.005 rad and max <= 0.015 rad on every run.
``lowmu``
    Roads 0.3, 0.5 and 0.7 (controller's mu estimate starting at 1) and ``mu-step``:
    brake-in-turn, step-steer-brake (and mu-step) stable for ltv and nmpc, wheel lock
    <= 0.2 s in total, <= 0.3 s outside the plant's true region; the lane change is judged
    on stability only.
``deadtime``
    The whole suite with a 60 ms dead time and an 80 ms brake lag in the plant (the
    controllers keep their nominal 20 ms): every controlled run stable.
"""

from __future__ import annotations

import argparse
import os
import platform
import time

import numpy as np

from vehstab.core.executor import process_pool
from vehstab.models import paper_vehicle
from vehstab.models.actuators import ActuatorSettings
from vehstab.models.sensors import Sensors, SensorSettings
from vehstab.ocp import LTVMPC, NMPC, MPCSettings, run_closed_loop, scenario
from vehstab.ocp.closed_loop import RunSettings
from vehstab.ocp.estimator import EKF, EKFSettings
from vehstab.ocp.suite import controller_bound, run_suite
from vehstab.region import region_bound
from vehstab.region.bound import BoundSettings

SPEEDS = (30.0, 40.0, 50.0)
CONTROLLED = ("ltv", "nmpc")


def part_ekf() -> None:
    car = paper_vehicle()
    b = region_bound(car)
    r = run_closed_loop(scenario("brake-in-turn", 40.0), LTVMPC(car, b), car, bound=b,
                        run=RunSettings(estimator="none"))
    print("EKF step [ms] on the 400 measurements of a brake-in-turn run at 40 m/s")
    print(f"{'mode':12s} {'median':>8s} {'p99':>8s} {'max':>8s}")
    for mode in ("compiled", "interpreted"):
        sens = Sensors(SensorSettings(seed=1))
        ekf = EKF(car, 0.02, EKFSettings(compiled=mode))
        ys = [sens.measure(r.x[k], r.u[k], car.to_vector()) for k in range(len(r.t))]
        ekf.start(ys[0])
        for y in ys[1:20]:  # warm up (compilation, first calls)
            ekf.step(y)
        ekf.start(ys[0])
        ts = []
        for _ in range(3):
            ekf.start(ys[0])
            for y in ys[1:]:
                t0 = time.perf_counter()
                ekf.step(y)
                ts.append(time.perf_counter() - t0)
        ts = 1e3 * np.array(ts)
        print(f"{mode:12s} {np.median(ts):8.3f} {np.percentile(ts, 99):8.3f} "
              f"{np.max(ts):8.3f}", flush=True)


def part_speed(repeats: int = 3) -> None:
    car = paper_vehicle()
    ideal_b = region_bound(car)
    real_b = controller_bound(car, BoundSettings(), RunSettings())
    sc = scenario("brake-in-turn", 40.0, car)
    print("whole closed-loop run [s], brake-in-turn at 40 m/s, 8 s (median of "
          f"{repeats}, alternated)")
    print(f"{'controller':10s} {'ideal':>8s} {'realistic':>9s} {'ratio':>6s} "
          f"{'step med ideal':>14s} {'step med real':>13s}")
    for name, C in (("ltv", LTVMPC), ("nmpc", NMPC)):
        tt = {"ideal": [], "real": []}
        med = {}
        for _ in range(repeats):
            for tag, b, run, st in (
                    ("ideal", ideal_b, RunSettings.ideal(),
                     MPCSettings(actuators=ActuatorSettings.none())),
                    ("real", real_b, RunSettings(), MPCSettings())):
                ctrl = C(car, b, st)
                t0 = time.perf_counter()
                r = run_closed_loop(sc, ctrl, car, bound=b, plant_bound=ideal_b, run=run)
                tt[tag].append(time.perf_counter() - t0)
                med[tag] = r.metrics["solve_time_ms"]["median"]
        a, e = np.median(tt["ideal"]), np.median(tt["real"])
        print(f"{name:10s} {a:8.2f} {e:9.2f} {e / a:6.2f} {med['ideal']:14.2f} "
              f"{med['real']:13.2f}", flush=True)


def _index(results):
    return {(r.scenario, r.controller, r.vx0): r.metrics for r in results}


def part_mu1(pool) -> None:
    car = paper_vehicle()
    scns = ["brake-in-turn", "step-steer-brake", "lane-change-brake", "mu-step"]
    real = _index(run_suite(scns, CONTROLLED, SPEEDS, car, car, executor=pool,
                            run=RunSettings()))
    perfect = _index(run_suite(scns, CONTROLLED, SPEEDS, car, car, executor=pool,
                               run=RunSettings(estimator="none")))
    print("mu 1: realistic run against perfect information (same actuators)")
    print(f"{'scenario':18s} {'ctrl':5s} {'vx':>4s} {'stable':>6s} {'dist perf':>9s} "
          f"{'dist real':>9s} {'d dist':>7s} {'yaw perf':>8s} {'yaw real':>8s} "
          f"{'d yaw':>7s} {'ss rms':>7s} {'ss max':>7s}")
    worst = {"dist": 0.0, "yaw": 0.0, "rms": 0.0, "max": 0.0}
    for key in sorted(real):
        m, p = real[key], perfect[key]
        if key[0] == "mu-step":  # the road changes: no perfect-information twin at mu 1
            continue
        dk = "stopping_distance_m" if m["stopping_distance_m"] is not None else \
            "braking_distance_m"
        dd = m[dk] / p[dk] - 1 if p[dk] else 0.0
        dy = m["yaw_rate_rms_error"] / p["yaw_rate_rms_error"] - 1
        worst["dist"] = max(worst["dist"], abs(dd))
        worst["yaw"] = max(worst["yaw"], abs(dy))
        worst["rms"] = max(worst["rms"], m["sideslip_estimate_error_rms_rad"])
        worst["max"] = max(worst["max"], m["sideslip_estimate_error_max_rad"])
        print(f"{key[0]:18s} {key[1]:5s} {key[2]:4.0f} {str(m['stable']):>6s} {p[dk]:9.2f} "
              f"{m[dk]:9.2f} {dd:+7.2%} {p['yaw_rate_rms_error']:8.5f} "
              f"{m['yaw_rate_rms_error']:8.5f} {dy:+7.2%} "
              f"{m['sideslip_estimate_error_rms_rad']:7.4f} "
              f"{m['sideslip_estimate_error_max_rad']:7.4f}", flush=True)
    print(f"worst: distance {worst['dist']:.2%} (floor 5 %), yaw-rate error "
          f"{worst['yaw']:.2%} (floor 5 %), sideslip error rms {worst['rms']:.4f} rad "
          f"(floor 0.005), max {worst['max']:.4f} rad (floor 0.015)")


def part_lowmu(pool) -> None:
    car = paper_vehicle()
    print("low mu: realistic run, the controller's mu estimate starting at 1")
    print(f"{'road':>5s} {'scenario':18s} {'ctrl':5s} {'vx':>4s} {'stable':>6s} "
          f"{'lock s':>6s} {'outside s':>9s} {'mu err end':>10s} {'mu found s':>10s} "
          f"{'ss rms':>7s} {'floors':>6s}")
    cases = [(mu, ["brake-in-turn", "step-steer-brake", "lane-change-brake"])
             for mu in (0.3, 0.5, 0.7)] + [(1.0, ["mu-step"])]
    bad = 0
    for mu, scns in cases:
        road = car.with_values({"mu": mu})
        res = run_suite(scns, CONTROLLED, SPEEDS, car, road, executor=pool,
                        run=RunSettings())
        for r in res:
            m = r.metrics
            lock = sum(m["wheel_lock_time_s"].values())
            out = m["time_outside_plant_region_s"]
            ok = m["stable"] and (r.scenario == "lane-change-brake" or
                                  (lock <= 0.2 and out <= 0.3))
            bad += not ok
            found = m.get("mu_found_after_s")
            found = f"{found[0]:.2f}" if found and found[0] is not None else "-"
            print(f"{mu:5.1f} {r.scenario:18s} {r.controller:5s} {r.vx0:4.0f} "
                  f"{str(m['stable']):>6s} {lock:6.2f} {out:9.2f} "
                  f"{m['mu_estimate_error_end']:+10.3f} {found:>10s} "
                  f"{m['sideslip_estimate_error_rms_rad']:7.4f} {'ok' if ok else 'FAIL':>6s}",
                  flush=True)
    print(f"runs below a floor: {bad}")


def part_deadtime(pool) -> None:
    car = paper_vehicle()
    run = RunSettings(actuators=ActuatorSettings(dead_time=0.06, tau_brake=0.08))
    scns = ["brake-in-turn", "step-steer-brake", "lane-change-brake", "mu-step"]
    res = run_suite(scns, ["ltv-noregion", *CONTROLLED], SPEEDS, car, car, executor=pool,
                    run=run)
    print("60 ms dead time, 80 ms brake lag in the plant (controllers nominal 20 ms)")
    print(f"{'scenario':18s} {'ctrl':13s} {'vx':>4s} {'stable':>6s} {'max beta':>8s} "
          f"{'outside s':>9s} {'lock s':>6s}")
    for r in res:
        m = r.metrics
        print(f"{r.scenario:18s} {r.controller:13s} {r.vx0:4.0f} {str(m['stable']):>6s} "
              f"{m['max_sideslip_rad']:8.4f} {m['time_outside_plant_region_s']:9.2f} "
              f"{sum(m['wheel_lock_time_s'].values()):6.2f}")
    print(f"unstable controlled runs: {sum(not r.metrics['stable'] for r in res)} of "
          f"{len(res)}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--part", nargs="+", default=["all"],
                    choices=["all", "ekf", "speed", "mu1", "lowmu", "deadtime"])
    ap.add_argument("--workers", type=int, default=2)
    args = ap.parse_args()
    parts = ["ekf", "speed", "mu1", "lowmu", "deadtime"] if "all" in args.part else args.part
    print(f"machine: {platform.machine()}, {os.cpu_count()} cores, python "
          f"{platform.python_version()}; {time.strftime('%Y-%m-%d')}")
    pool_parts = {"mu1", "lowmu", "deadtime"} & set(parts)
    with process_pool(args.workers) if pool_parts else _null() as pool:
        for part in parts:
            t0 = time.perf_counter()
            print()
            if part == "ekf":
                part_ekf()
            elif part == "speed":
                part_speed()
            else:
                {"mu1": part_mu1, "lowmu": part_lowmu, "deadtime": part_deadtime}[part](pool)
            print(f"({part}: {time.perf_counter() - t0:.0f} s)", flush=True)


class _null:
    def __enter__(self):
        return None

    def __exit__(self, *a):
        return False


if __name__ == "__main__":
    main()
