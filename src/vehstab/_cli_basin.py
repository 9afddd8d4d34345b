"""``vehstab basin``: the basin of attraction of a stable turn, or a margin map."""

from __future__ import annotations

import argparse
import sys
from typing import Any

from vehstab._cli_common import (
    UserError,
    add_steering_ratio,
    add_vehicle_args,
    agg,
    angle,
    dask_client,
    grid_of,
    output_dir,
    positive,
    positive_of,
    process_pool,
    shut_down_after,
    torque,
    validity_warnings,
    vehicle_from_args,
)
from vehstab.core.io import dumps as _dumps

__all__ = ["COMMANDS"]


_grid = grid_of(200, "30x30")


def _settings(args: argparse.Namespace) -> Any:
    from vehstab.region.basin import BasinSettings

    try:
        return BasinSettings(n_rays=args.rays, t_final=args.t_final)
    except ValueError as e:
        raise UserError(str(e).replace("basin settings: n_rays", "--rays")
                        .replace("basin settings: t_final", "--t-final")) from None


def _cmd_basin(args: argparse.Namespace) -> int:
    import numpy as np

    from vehstab.core.io import atomic_write_text, result_metadata, save_figure, write_json
    from vehstab.region.basin import (
        NoStableEquilibrium,
        basin,
        basin_grid,
        margin_map,
        sample_trajectories,
    )

    vehicle = vehicle_from_args(args)
    st = _settings(args)
    if args.grid is None and (args.delta is None or args.tb is None):
        raise UserError("give --delta and --tb (one basin) or --grid NDxNT (a margin map)")
    if args.grid is not None and (args.delta is not None or args.tb is not None):
        raise UserError("--grid makes a margin map over --delta-max and --tb-max: give it "
                        "without --delta and --tb")
    if args.plot:
        agg()
    out = output_dir(args)
    if args.grid is None:
        validity_warnings(vehicle, args.delta, args.tb, "basin")
        try:
            b = basin(args.vx, args.delta, args.tb, vehicle, st)
        except NoStableEquilibrium as e:
            print(f"vehstab basin: {e}", file=sys.stderr)
            return 1
        g = basin_grid(b, 41, vehicle)
        inside = b.contains(g.vy, g.r).reshape(g.vy.shape)
        check = float(np.mean(inside == g.returned))
        traj = sample_trajectories(b, vehicle) if args.plot else []
        meta = result_metadata(vehicle, command="basin", vx=args.vx, delta=args.delta,
                               Tb=args.tb, basin=st.to_dict())
        summary = {
            "equilibrium": b.equilibrium.z.tolist(),
            "equilibrium_type": b.equilibrium.type.value,
            "boundary": b.boundary.tolist(),
            "open_rays": b.open_rays,
            "margin": b.margin,
            "margin_direction": b.margin_direction.tolist(),
            "area": b.area,
            "scale": {"sideslip_rad": b.scale[0], "yaw_rate_rad_s": b.scale[1]},
            "lyapunov_level": b.lyapunov.level,
            "grid_check_agreement": check,
            "status": b.status.value,
            "message": b.message,
        }
        with out as tmp:
            write_json(tmp / "basin.json", {"metadata": meta, **summary, "settings": st.to_dict(),
                                            "basin": b.to_dict(), "grid": g.to_dict()})
            if args.plot:
                save_figure(b.plot(trajectories=traj, grid=g), tmp / "basin.png")
        if args.json:
            print(_dumps({k: summary[k] for k in ("equilibrium", "open_rays", "margin", "area",
                                                  "grid_check_agreement", "status")}))
        else:
            print(f"basin at vx = {args.vx:g} m/s, delta = {args.delta:g} rad, Tb = "
                  f"{args.tb:g} N m: {b.equilibrium.type.value}, margin {b.margin:.4g} "
                  f"(scaled: sideslip / {b.scale[0]:g} rad, r / {b.scale[1]:.4g} rad/s), area "
                  f"{b.area:.4g} rad^2/s, {len(b.open_rays)} open rays of {b.angles.size}; "
                  f"a {g.s1.size}x{g.s2.size} grid of starts agrees on {check:.1%}")
            print(f"wrote {args.out}/basin.json" + (", basin.png" if args.plot else ""))
        return 0
    nd, nt = args.grid
    delta = np.linspace(0.0, args.delta_max, nd)
    if args.tb_max is None:  # the paper car's 800 N m, scaled to the car
        from vehstab.models.family import family

        args.tb_max = 800.0 * family(vehicle).torque_scale(vehicle)
    tb = np.linspace(0.0, args.tb_max, nt)
    pool = dask_client(args.scheduler) if args.scheduler else process_pool(args.workers)
    with shut_down_after(pool) as ex:  # a Dask client is closed, our work cancelled
        mm = margin_map(args.vx, delta, tb, vehicle, st, executor=ex, progress=not args.json)
    region = None
    if args.plot:
        from vehstab.region import RegionSettings, stability_region

        region = stability_region(args.vx, vehicle,
                                  RegionSettings(tb_range=(0.0, max(float(args.tb_max), 1.0))))
    with out as tmp:
        meta = result_metadata(vehicle, command="basin", vx=args.vx, grid=[nd, nt],
                               delta_max=args.delta_max, tb_max=args.tb_max, basin=st.to_dict())
        write_json(tmp / "margin_map.json", {"metadata": meta, **mm.to_dict()})
        atomic_write_text(tmp / "margin_map.csv", mm.to_csv_text())
        if args.plot:
            save_figure(mm.plot(region=region), tmp / f"margin_vx{args.vx:g}.png")
    inside = mm.margin > 0
    if args.json:
        print(_dumps({"vx": args.vx, "cells": int(mm.margin.size),
                      "stable_cells": int(inside.sum()),
                      "margin_max": float(mm.margin.max()),
                      "margin_median_inside": float(np.median(mm.margin[inside]))
                      if inside.any() else 0.0}))
    else:
        med = float(np.median(mm.margin[inside])) if inside.any() else 0.0
        print(f"margin map at vx = {args.vx:g} m/s, {nd} x {nt} grid: {int(inside.sum())} "
              f"cells with a stable turn, margin median {med:.3g}, max "
              f"{float(mm.margin.max()):.3g}")
        print(f"wrote {args.out}/margin_map.csv, margin_map.json"
              + (f", margin_vx{args.vx:g}.png" if args.plot else ""))
    failed = int(np.isnan(mm.margin).sum())
    if failed:
        print(f"vehstab basin: the equilibrium solve failed in {failed} of {mm.margin.size} "
              "cells (margin empty in margin_map.csv); the map is partial", file=sys.stderr)
        return 1
    return 0


def _register(sub: Any) -> None:
    p = sub.add_parser(
        "basin", help="basin of attraction of a stable turn, or a margin map",
        description="The basin of attraction of the stable turn at (--vx, --delta, --tb) in "
                    "the (sideslip, yaw-rate) slice of the frozen-speed system: basin.json "
                    "(equilibrium, boundary states, open rays, margin, area, settings, "
                    "parameters, versions) and basin.png. With --grid NDxNT: the margin over a "
                    "(delta, Tb) grid, margin_map.csv/.json and a figure.",
        epilog="examples:\n  vehstab basin --vx 30 --delta 0.012 --tb 250 --out out/basin\n"
               "  vehstab basin --vx 30 --grid 30x30 --out out/margins",
        formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--vx", type=positive("--vx"), default=30.0,
                   help="frozen speed [m/s] (default 30)")
    p.add_argument("--delta", type=angle, default=None, help="steering angle [rad]")
    p.add_argument("--tb", type=torque, default=None, help="total braking torque [N m]")
    p.add_argument("--grid", type=_grid, default=None,
                   help="a margin map over NDxNT cells in (delta, Tb), each 2..200")
    p.add_argument("--delta-max", type=positive_of(angle, "--delta-max"), default=0.04,
                   help="largest steering angle of the map [rad] (default 0.04)")
    p.add_argument("--tb-max", type=positive_of(torque, "--tb-max"), default=None,
                   help="largest braking torque of the map [N m] (default 800 for the paper's car, "
                        "scaled by the rolling-torque limit for another family's)")
    p.add_argument("--rays", type=int, default=64, help="rays per basin, 8..4096 (default 64)")
    p.add_argument("--t-final", type=positive("--t-final"), default=None,
                   help="longest integration of a start [s], at most 600 (default: 8 time "
                        "constants of the turn's slowest mode, within 8..60 s)")
    p.add_argument("--workers", type=int, default=2, help="worker processes, 1..64 (default 2)")
    p.add_argument("--scheduler", metavar="ADDRESS",
                   help="an existing Dask scheduler for the margin map (instead of --workers)")
    p.add_argument("--no-plot", dest="plot", action="store_false", help="write no figure")
    p.add_argument("--out", default="out", metavar="DIR",
                   help="output folder, replaced whole by this run's files (default out)")
    p.add_argument("--json", action="store_true", help="print a JSON summary")
    add_steering_ratio(p)
    add_vehicle_args(p)
    p.set_defaults(func=_cmd_basin)


COMMANDS = [_register]
