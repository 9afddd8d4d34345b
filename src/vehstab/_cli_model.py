"""Subcommands on the model: ``params``, ``simulate``."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

from vehstab._cli_common import (
    UserError,
    add_steering_ratio,
    add_vehicle_args,
    agg,
    angle,
    output_dir,
    positive,
    torque,
    validity_warnings,
    vehicle_from_args,
)
from vehstab.core.io import dumps as _dumps

__all__ = ["COMMANDS"]


def _cmd_params(args: argparse.Namespace) -> int:
    from vehstab.models.parameters import vehicle_toml

    sys.stdout.write(vehicle_toml(vehicle_from_args(args)))
    return 0


def _cmd_simulate(args: argparse.Namespace) -> int:
    agg()
    from vehstab.core.io import result_metadata, save_figure, write_json
    from vehstab.models import Vehicle, paper_case, simulate

    vehicle = vehicle_from_args(args)
    dest = output_dir(args)  # --out checked before any computation
    out = Path(args.out)
    runs: list[tuple[str, Any, Any]] = []
    if args.case:
        if any(v is not None for v in (args.vx, args.vy, args.r, args.delta, args.tb,
                                       args.wf, args.wr)):
            raise UserError("give either --case or --vx/--vy/--r/--delta/--tb/--wf/--wr, "
                            "not both")
        if not isinstance(vehicle, Vehicle):
            raise UserError(f"--case: the paper's cases are for the paper's car; give "
                            f"--vx, --delta and --tb for {getattr(vehicle, 'name', '')}")
        for c in args.case:
            x0, u = paper_case(c, vehicle)
            runs.append((f"case{c}", x0, u))
    else:
        missing = [n for n, v in (("--vx", args.vx), ("--delta", args.delta), ("--tb", args.tb))
                   if v is None]
        if missing:
            raise UserError(f"simulate needs --case or {', '.join(missing)}")
        w0 = args.vx / vehicle.Re
        wf = w0 if args.wf is None else args.wf
        wr = w0 if args.wr is None else args.wr
        x0 = [args.vx, args.vy or 0.0, args.r or 0.0, wf, wr]
        runs.append(("custom", x0, [args.delta, args.tb]))
        validity_warnings(vehicle, args.delta, args.tb, "simulate")
    trajs = [(label, x0, u, simulate(x0, u, args.t_final, vehicle, dt=args.dt))
             for label, x0, u in runs]
    results = []
    with dest as tmp:
        for label, x0, u, traj in trajs:
            folder = tmp if len(runs) == 1 else tmp / label
            traj.to_csv(folder / "trajectory.csv")
            fig = traj.plot(title=label.replace("case", "the paper's case ")
                            if label.startswith("case") else None)
            save_figure(fig, folder / "trajectory.png")
            meta = result_metadata(vehicle, command="simulate", run=label,
                                   x0=list(map(float, x0)), u=list(map(float, u)),
                                   t_final=args.t_final, dt=args.dt)
            meta.update(x0=list(map(float, x0)), u=list(map(float, u)))
            meta.update(status=traj.status.value, message=traj.message,
                        events=[e.to_dict() for e in traj.events])
            write_json(folder / "trajectory.meta.json", meta)
    for label, _x0, _u, traj in trajs:
        folder = out if len(runs) == 1 else out / label
        ok = traj.status.value in ("success", "event_stop")
        results.append({"run": label, "folder": str(folder), "status": traj.status.value,
                        "message": traj.message, "final_state": traj.x[-1].tolist(),
                        "events": [e.to_dict() for e in traj.events]})
        if not ok:  # a failed simulation says so on stderr, whatever --json asks
            print(f"vehstab simulate: {label}: {traj.status.value}: {traj.message}",
                  file=sys.stderr)
        if not args.json:
            print(f"{label}: {traj.message}; wrote {folder / 'trajectory.csv'} and .png")
            for e in traj.events:
                what = f"{e.wheel} wheel {e.kind}" if e.wheel else e.kind.replace("_", " ")
                print(f"  t = {e.t:.4f} s  {what}")
    if args.json:
        print(_dumps({"runs": results}))
    return 0 if all(r["status"] in ("success", "event_stop") for r in results) else 1



def _register(sub: Any) -> None:
    p = sub.add_parser("params", help="print the vehicle parameters as TOML",
                       description="Print the current parameter set (the paper vehicle, "
                                   "--params and --set applied) as TOML.")
    add_vehicle_args(p)
    p.set_defaults(func=_cmd_params)

    p = sub.add_parser("simulate", help="simulate the original system with wheel lock",
                       description="Simulate the original system; writes trajectory.csv, "
                                   "trajectory.png and trajectory.meta.json into --out.")
    p.add_argument("--case", type=int, nargs="+", choices=(1, 2, 3),
                   help="the paper's case(s); several cases go to subfolders caseN/")
    p.add_argument("--vx", type=positive("--vx"), help="initial forward speed [m/s]")
    p.add_argument("--vy", type=float, help="initial lateral speed [m/s] (default 0)")
    p.add_argument("--r", type=float, help="initial yaw rate [rad/s] (default 0)")
    p.add_argument("--delta", type=angle, help="steering angle [rad] (or 1.5deg, 30hw)")
    p.add_argument("--tb", type=torque, help="total braking torque [N m] (or 0.2g)")
    p.add_argument("--wf", type=float, help="initial front wheel speed [rad/s] (default vx/Re)")
    p.add_argument("--wr", type=float, help="initial rear wheel speed [rad/s] (default vx/Re)")
    p.add_argument("--t-final", type=positive("--t-final"), default=5.0,
                   help="end time [s] (default 5)")
    p.add_argument("--dt", type=positive("--dt"), default=0.01,
                   help="output step [s] (default 0.01)")
    p.add_argument("--out", default="out", metavar="DIR", help="output folder (default out)")
    p.add_argument("--json", action="store_true", help="print a JSON summary")
    add_vehicle_args(p)
    add_steering_ratio(p)
    p.set_defaults(func=_cmd_simulate)


COMMANDS = [_register]
