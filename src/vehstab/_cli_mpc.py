"""``vehstab mpc``: closed-loop runs of the region-constrained controllers."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

from vehstab._cli_common import (
    UserError,
    add_vehicle_args,
    agg,
    output_dir,
    positive,
    positive_of,
    process_pool,
    shut_down_after,
    torque,
    vehicle_from_args,
)
from vehstab.core.io import dumps as _dumps

__all__ = ["COMMANDS"]

_EPILOG = """examples:
  vehstab mpc --list
  vehstab mpc --scenario brake-in-turn --vx 40 --controller ltv --out out/mpc
  vehstab mpc --scenario brake-in-turn --vx 40 --controller nmpc --set mu=1.0 \\
      --plant-set mu=0.8 --out out/mismatch_run
  vehstab mpc --scenario all --out out/suite          (36 runs: 3 x 4 controllers x 3 speeds)
  vehstab mpc --mismatch --scenario brake-in-turn --vx 40 --out out/mismatch
"""


def _write_run(folder: Path, res: Any, bound: Any, sc: Any, meta: dict[str, Any],
               plot: bool) -> list[str]:
    from vehstab.core.io import atomic_write_text, save_figure, write_json

    folder.mkdir(parents=True, exist_ok=True)
    atomic_write_text(folder / "run.csv", res.to_csv_text())
    write_json(folder / "metrics.json", {"metadata": meta, "scenario": res.scenario,
                                         "controller": res.controller, "vx": res.vx0,
                                         "metrics": res.metrics, "message": res.message,
                                         "events": list(res.events)})
    files = ["run.csv", "metrics.json"]
    if plot:
        from vehstab.ocp.plots import plot_ground_path, plot_region_path, plot_run

        save_figure(plot_run(res, bound), folder / "timeseries.png")
        save_figure(plot_region_path(res, bound), folder / "region_path.png")
        save_figure(plot_ground_path(res, sc.course), folder / "ground_path.png")
        files += ["timeseries.png", "region_path.png", "ground_path.png"]
    return files


def _cmd_mpc(args: argparse.Namespace) -> int:
    from vehstab.ocp.scenarios import SCENARIOS
    from vehstab.ocp.task import CONTROLLERS

    if args.list:
        width = max(map(len, [*SCENARIOS, *CONTROLLERS]))
        print("scenarios:")
        for k, v in SCENARIOS.items():
            print(f"  {k:{width}s} {v}")
        print("controllers:")
        for k, v in CONTROLLERS.items():
            print(f"  {k:{width}s} {v}")
        return 0
    from vehstab.core.io import result_metadata, write_json
    from vehstab.ocp import MPCSettings, scenario
    from vehstab.ocp.suite import (
        controller_bound,
        controller_markdown,
        mismatch_study,
        run_suite,
        summary_csv,
        summary_markdown,
        summary_rows,
    )
    from vehstab.region.bound import BoundSettings, region_bound

    if not 1 <= args.workers <= 64:
        raise UserError(f"--workers {args.workers} is outside the allowed range [1, 64]")
    if not 1 <= args.horizon <= 500:
        raise UserError(f"--horizon {args.horizon} is outside the allowed range [1, 500]")
    if args.plot:
        agg()
    vehicle = vehicle_from_args(args)
    plant_args = argparse.Namespace(params=args.plant_params or args.params,
                                    set=[*(args.set or []), *(args.plant_set or [])],
                                    vehicle=None if args.plant_params else args.vehicle,
                                    command=args.command)
    plant = vehicle_from_args(plant_args)
    scen = list(SCENARIOS) if args.scenario == "all" else [args.scenario]
    ctrls = args.controller or (list(CONTROLLERS) if args.scenario == "all" else ["ltv"])
    if "all" in ctrls:
        ctrls = list(CONTROLLERS)
    speeds = args.vx or ([30.0, 40.0, 50.0] if args.scenario == "all" else [40.0])
    if len(set(speeds)) != len(speeds):
        raise UserError(f"--vx: repeated speed in {speeds}")
    for v in speeds:
        if not 3.0 <= v <= 60.0:
            raise UserError(f"--vx {v:g} is outside the allowed range [3, 60] m/s")
    from vehstab.ocp.closed_loop import MAX_STEPS
    from vehstab.ocp.scenarios import T_FINAL_RANGE
    from vehstab.ocp.task import DT_RANGE

    if not DT_RANGE[0] <= args.dt <= DT_RANGE[1]:
        raise UserError(f"--dt {args.dt:g} s is outside the allowed range [{DT_RANGE[0]:g}, "
                        f"{DT_RANGE[1]:g}] s (20 to 200 Hz)")
    if not T_FINAL_RANGE[0] <= args.t_final <= T_FINAL_RANGE[1]:
        raise UserError(f"--t-final {args.t_final:g} s is outside the allowed range "
                        f"[{T_FINAL_RANGE[0]:g}, {T_FINAL_RANGE[1]:g}] s")
    if args.t_final < args.dt or round(args.t_final / args.dt) > MAX_STEPS:
        raise UserError(f"--t-final {args.t_final:g} s with --dt {args.dt:g} s gives "
                        f"{round(args.t_final / args.dt)} control steps; the allowed range is "
                        f"[1, {MAX_STEPS}]")
    import math

    from vehstab.models.actuators import ActuatorSettings
    from vehstab.models.sensors import SensorSettings
    from vehstab.ocp.closed_loop import RunSettings

    if args.seed < 0 or args.seed > 2**32 - 1:
        raise UserError(f"--seed {args.seed} is outside the allowed range [0, 4294967295]")
    for flag, val, hi in (("--dead-time", args.dead_time, 0.5),
                          ("--tau-steer", args.tau_steer, 1.0),
                          ("--tau-brake", args.tau_brake, 1.0)):
        if val is not None and not (math.isfinite(val) and 0.0 <= val <= hi):
            raise UserError(f"{flag} {val:g} s is outside the allowed range [0, {hi:g}] s")
    nominal = ActuatorSettings() if args.actuators == "default" else ActuatorSettings.none()
    plant_act = nominal
    if args.actuators == "default" and any(v is not None for v in (
            args.dead_time, args.tau_steer, args.tau_brake)):
        plant_act = ActuatorSettings(
            nominal.dead_time if args.dead_time is None else args.dead_time,
            nominal.tau_steer if args.tau_steer is None else args.tau_steer,
            nominal.tau_brake if args.tau_brake is None else args.tau_brake)
    elif args.actuators == "none" and any(v is not None for v in (
            args.dead_time, args.tau_steer, args.tau_brake)):
        raise UserError("--dead-time, --tau-steer and --tau-brake set the default "
                        "actuators: they do not go with --actuators none")
    sensors = SensorSettings(seed=args.seed) if args.sensor_noise == "default" else \
        SensorSettings.none(seed=args.seed)
    run = RunSettings(args.estimator, sensors, plant_act)
    from dataclasses import replace

    from vehstab.models.family import family_of

    if family_of(plant) != family_of(vehicle):
        raise UserError(f"the plant ({family_of(plant)}) and the controller's model "
                        f"({family_of(vehicle)}) must be of one model family")
    st = replace(MPCSettings.default_for(vehicle), horizon=args.horizon, dt=args.dt,
                 qp=args.qp, nlp=args.nlp, faults=tuple(args.fault or ()), actuators=nominal)
    ts = BoundSettings(**({"speeds": tuple(args.table_speeds)} if args.table_speeds else {}),
                       tb_step=args.table_tb_step).for_vehicle(vehicle)
    cache: Any = args.cache if args.cache else True
    settings_meta = {"mpc": st.to_dict(), "bound": ts.to_dict(), "run": run.to_dict(),
                     "scenarios": scen,
                     "controllers": ctrls, "speeds": speeds, "t_final": args.t_final}
    meta = result_metadata(vehicle, command="mpc", **settings_meta)
    meta["plant_vehicle"] = plant.to_dict()
    out = output_dir(args)  # checks --out before any computation
    pool = process_pool(args.workers, args.serial)
    with shut_down_after(pool) as executor:  # computed first: nothing on disk until done
        if args.mismatch:
            rows = mismatch_study(scen[0], speeds[0], [c for c in ctrls if c != "driver"]
                                  or ["ltv"], args.plant_mu, vehicle, st, ts, cache=cache,
                                  executor=executor, progress=not args.json, run=run)
        else:
            # the bounds built or loaded once, here, and handed to every run and figure
            bound = controller_bound(vehicle, ts, run, cache=cache, executor=executor,
                                     progress=not args.json)
            plant_bound = region_bound(plant, ts, cache=cache, executor=executor,
                                       progress=not args.json)
            results = run_suite(scen, ctrls, speeds, vehicle, plant, st, ts, bound=bound,
                                plant_bound=plant_bound, executor=executor,
                                progress=not args.json, t_final=args.t_final, run=run)
    if args.mismatch:
        with out as tmp:
            write_json(tmp / "mismatch.json", {"metadata": meta, "runs": rows})
            (tmp / "mismatch.csv").write_text(summary_csv(rows))
            (tmp / "mismatch.md").write_text(summary_markdown(
                rows, ("controller", "belief", "belief_mu", "plant_mu", "stable",
                       "max_sideslip_rad", "time_outside_controller_bound_s",
                       "time_outside_plant_region_s")))
            if args.plot:
                from vehstab.core.io import save_figure
                from vehstab.ocp.plots import plot_mismatch

                save_figure(plot_mismatch(rows), tmp / "mismatch.png")
        if args.json:
            print(_dumps({"runs": rows}))
        else:
            sys.stdout.write(summary_markdown(
                rows, ("controller", "belief", "plant_mu", "stable",
                       "max_sideslip_rad", "time_outside_controller_bound_s",
                       "time_outside_plant_region_s")))
            print(f"wrote {args.out}/mismatch.csv, .md, .json"
                  + (", .png" if args.plot else ""))
        return 0
    single = len(results) == 1
    failed = []
    rows = summary_rows(results)
    with out as tmp:
        for r in results:
            sc = scenario(r.scenario, r.vx0, vehicle, args.t_final, road=plant)
            folder = tmp if single else tmp / r.scenario / f"{r.controller}_vx{r.vx0:g}"
            # the figures draw the plant's true region (the road the run starts on)
            _write_run(folder, r, plant_bound, sc, meta, args.plot)
            if r.stopped_by == "failed":
                failed.append(f"{r.scenario} {r.controller} {r.vx0:g} m/s: {r.message}")
        write_json(tmp / "summary.json", {"metadata": meta, "runs": rows})
        (tmp / "summary.csv").write_text(summary_csv(rows))
        md = summary_markdown(rows)
        if not single:  # one table, controller by controller, over the runs
            md += "\n" + controller_markdown(rows)
        (tmp / "summary.md").write_text(md)
    if args.json:
        print(_dumps({"runs": rows} if not single else
                         {"runs": rows, "metrics": results[0].metrics}))
    else:
        sys.stdout.write(summary_markdown(rows))
        if not single:
            sys.stdout.write("\n" + controller_markdown(rows))
        print(f"wrote {args.out}/summary.csv, summary.md, summary.json and "
              f"{'run.csv, metrics.json' if single else 'one folder per run'}"
              + (" with figures" if args.plot else ""))
    if failed:
        print(f"vehstab mpc: {len(failed)} run(s) failed: {failed[0]}", file=sys.stderr)
        return 1
    return 0


def _register(sub: Any) -> None:
    from vehstab.ocp.scenarios import SCENARIOS
    from vehstab.ocp.task import CONTROLLERS

    p = sub.add_parser(
        "mpc", help="closed-loop runs of the region-constrained MPC",
        description="Run scenario(s) in closed loop on the nonlinear plant (speed falling, "
                    "wheel lock) and write run.csv, metrics.json and figures; several runs "
                    "go to one folder each, with summary.csv/.md/.json.",
        epilog=_EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--list", action="store_true", help="list the scenarios and controllers")
    p.add_argument("--scenario", default="brake-in-turn", choices=[*SCENARIOS, "all"],
                   help="scenario, or all of them (default brake-in-turn)")
    p.add_argument("--vx", type=positive("--vx"), nargs="+",
                   help="initial speed(s) [m/s], 3 to 60 (default 40; 30 40 50 with --scenario "
                        "all)")
    p.add_argument("--controller", nargs="+", choices=[*CONTROLLERS, "all"],
                   help="controller(s) (default ltv; all four with --scenario all)")
    p.add_argument("--qp", default="osqp", choices=("osqp", "piqp"),
                   help="QP back-end of the LTV-MPC (default osqp)")
    p.add_argument("--nlp", default="ipopt", choices=("ipopt", "sqp"),
                   help="NLP solver of the NMPC (default ipopt)")
    p.add_argument("--horizon", type=int, default=30, help="MPC horizon [steps] (default 30)")
    p.add_argument("--dt", type=positive("--dt"), default=0.02,
                   help="control step [s], 0.005 to 0.05 (default 0.02, 50 Hz)")
    p.add_argument("--t-final", type=positive("--t-final"), default=8.0,
                   help="end time [s] unless the car stops first, 0.05 to 60 (default 8)")
    p.add_argument("--plant-set", metavar="NAME=VALUE", action="append",
                   help="plant (road) parameter where it differs from the controller's model, "
                        "e.g. --plant-set mu=0.8")
    p.add_argument("--plant-params", metavar="FILE",
                   help="plant parameters file (default: the controller's --params)")
    p.add_argument("--estimator", default="ekf", choices=("ekf", "none"),
                   help="what the controller knows: ekf (default: an EKF on the sensors "
                        "estimates the state, the gyro bias and the road's mu) or none "
                        "(perfect information, the road its own model's)")
    p.add_argument("--sensor-noise", default="default", choices=("default", "none"),
                   help="sensor noise: default (gyro 0.005 rad/s and a bias up to 0.01, "
                        "accelerometers 0.1 m/s^2, wheel speeds 0.3 rad/s, steering 1e-3 rad, "
                        "brake torque 5 N m) or none")
    p.add_argument("--seed", type=int, default=0,
                   help="seed of the sensor noise (the same seed gives the same run; "
                        "default 0)")
    p.add_argument("--actuators", default="default", choices=("default", "none"),
                   help="steering and brake actuators: default (a 20 ms dead time, 50 ms "
                        "and 80 ms first-order lags; the controllers predict through them) "
                        "or none (commands act at once)")
    p.add_argument("--dead-time", type=float, metavar="S",
                   help="the plant's actuator dead time [s], 0 to 0.5 (the controllers keep "
                        "their nominal 0.02)")
    p.add_argument("--tau-steer", type=float, metavar="S",
                   help="the plant's steering lag [s], 0 to 1 (nominal 0.05)")
    p.add_argument("--tau-brake", type=float, metavar="S",
                   help="the plant's brake lag [s], 0 to 1 (nominal 0.08)")
    p.add_argument("--fault", metavar="KIND@T0-T1", action="append",
                   help="inject a fault into every solve that starts in [T0, T1] s: "
                        "solver (it reports failure) or stall (it exceeds its budget); "
                        "repeatable, e.g. --fault solver@2-4")
    p.add_argument("--mismatch", action="store_true",
                   help="road-mismatch study: plant at each --plant-mu, controller at its own "
                        "mu and at the plant's")
    p.add_argument("--plant-mu", type=positive("--plant-mu"), nargs="+",
                   default=[0.9, 0.8, 0.7], help="road mu values of --mismatch "
                                                  "(default 0.9 0.8 0.7)")
    p.add_argument("--workers", type=int, default=2,
                   help="worker processes for several runs (default 2)")
    p.add_argument("--serial", action="store_true", help="run here, one after another")
    p.add_argument("--table-speeds", type=positive("--table-speeds"), nargs="+",
                   help="speeds [m/s] of the region bound's grid (default 0.5 ... 60 m/s, "
                        "22 speeds)")
    p.add_argument("--table-tb-step", type=positive_of(torque, "--table-tb-step"), default=None,
                   help="Tb step [N m] of the region bound's grid (default 10 for the paper's "
                        "car, 25 for a CommonRoad car)")
    p.add_argument("--cache", metavar="DIR",
                   help="region-bound cache folder (default tables/ under $VEHSTAB_CACHE or "
                        "~/.cache/vehstab)")
    p.add_argument("--no-plot", dest="plot", action="store_false", help="write no figures")
    p.add_argument("--out", default="out", metavar="DIR",
                   help="output folder, replaced whole by this run's files (default out)")
    p.add_argument("--json", action="store_true", help="print the summary as JSON")
    add_vehicle_args(p)
    p.set_defaults(func=_cmd_mpc)


COMMANDS = [_register]
