"""``vehstab verify``: the stability region checked by the energy method."""

from __future__ import annotations

import argparse
import sys
from typing import Any

from vehstab._cli_common import (
    UserError,
    add_vehicle_args,
    agg,
    angle,
    grid_of,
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

#: Allowed ``--t-final`` [s] of one cell: at least ten output samples, at most a minute.
T_FINAL_RANGE = (0.5, 60.0)


_grid = grid_of(400, "50x50")


def _cmd_verify(args: argparse.Namespace) -> int:
    import numpy as np

    from vehstab.core.io import atomic_write_text, result_metadata, write_json
    from vehstab.region import verify_region
    from vehstab.region.verify import DELTA_VALID, plot_verification

    if not args.delta_max <= DELTA_VALID:
        raise UserError(f"--delta-max {args.delta_max:g} rad is outside the allowed range "
                        f"(0, {DELTA_VALID:g}] rad (beyond it the front tyre is far past "
                        "saturation: the model no longer describes a car)")
    if not T_FINAL_RANGE[0] <= args.t_final <= T_FINAL_RANGE[1]:
        raise UserError(f"--t-final {args.t_final:g} s is outside the allowed range "
                        f"[{T_FINAL_RANGE[0]:g}, {T_FINAL_RANGE[1]:g}] s (each cell is sampled "
                        "every 0.05 s and its last fifth is judged)")
    if args.plot:
        agg()
    vehicle = vehicle_from_args(args)
    nd, nt = args.grid
    delta = np.linspace(0.0, args.delta_max, nd)
    if args.tb_max is None:  # the paper car's 800 N m, scaled to the car
        from vehstab.models.family import family

        args.tb_max = 800.0 * family(vehicle).torque_scale(vehicle)
    tb = np.linspace(0.0, args.tb_max, nt)
    out = output_dir(args)
    pool = process_pool(args.workers)
    with shut_down_after(pool) as ex:  # computed first: nothing on disk until done
        v = verify_region(args.vx, delta, tb, vehicle, t_final=args.t_final, executor=ex,
                          progress=not args.json)
    with out as tmp:
        meta = result_metadata(vehicle, command="verify", vx=args.vx, grid=[nd, nt],
                               delta_max=args.delta_max, tb_max=args.tb_max,
                               t_final=args.t_final)
        summary = {k: val for k, val in v.summary.items() if k != "basin_map"}
        basin_map = np.asarray(v.summary["basin_map"], bool)
        write_json(tmp / "summary.json", {"metadata": meta, **summary})
        write_json(tmp / "maps.json", {"metadata": meta,
                                       "maps": {k: m.to_dict() for k, m in v.maps.items()},
                                       "region_connected": v.region_connected.tolist(),
                                       "region_all": v.region_all.tolist(),
                                       "basin_map": basin_map.tolist()})
        lines = ["delta_rad,Tb_Nm,region,stable_original,stable_inertia,paper_original,"
                 "paper_inertia,spun_original,reason_original,reason_inertia,stable_frozen,"
                 "in_basin,reason_frozen,reason_basin"]
        mo, mp_, mf = v.maps["original"], v.maps.get("paper"), v.maps["frozen"]

        def inertia(a: Any, i: int, j: int) -> str:  # empty where the family has no form
            return "" if mp_ is None else str(int(getattr(mp_, a)[i, j]))

        for i, d in enumerate(delta):
            for j, t in enumerate(tb):
                lines.append(f"{d:.6g},{t:.6g},{int(v.region_connected[i, j])},"
                             f"{int(mo.stable[i, j])},{inertia('stable', i, j)},"
                             f"{int(mo.paper[i, j])},{inertia('paper', i, j)},"
                             f"{int(mo.spun[i, j])},{v.reasons['original'][i, j]},"
                             f"{'' if mp_ is None else v.reasons['paper'][i, j]},"
                             f"{int(mf.stable[i, j])},"
                             f"{int(basin_map[i, j])},{v.reasons['frozen'][i, j]},"
                             f"{v.reasons['basin'][i, j]}")
        atomic_write_text(tmp / "maps.csv", "\n".join(lines) + "\n")
        if args.plot:
            from vehstab.core.io import save_figure

            save_figure(plot_verification(v), tmp / f"verify_vx{args.vx:g}.png")
    s = {k: val for k, val in v.summary.items() if k != "basin_map"}
    if args.json:
        print(_dumps(s))
    else:
        inert = ("no inertia-force system in this family" if s["agreement_equivalent"] is None
                 else f"with the inertia force {s['agreement_equivalent']:.3f} "
                      f"(IoU {s['iou_equivalent']:.3f})")
        print(f"vx = {args.vx:g} m/s, {nd} x {nt} grid: agreement {s['agreement']:.3f} "
              f"(IoU {s['iou']:.3f}); {inert}; the paper's criterion "
              f"{s['paper_criterion_agreement']:.3f}; budget closure "
              f"{s['budget_max_rel_error']:.1e}")
        print(f"disagreements (original): {s['disagreement']}")
        if s["disagreement_equivalent"] is not None:
            print(f"disagreements (inertia force): {s['disagreement_equivalent']}")
        print(f"frozen speed: agreement with the region {s['agreement_frozen']:.3f} (IoU "
              f"{s['iou_frozen']:.3f}); with 'a stable turn exists and the start is in its "
              f"basin' {s['agreement_basin']:.3f} (IoU {s['iou_basin']:.3f}); disagreements "
              f"{s['disagreement_basin']}")
        print(f"wrote {args.out}/summary.json, maps.json, maps.csv"
              + (f", verify_vx{args.vx:g}.png" if args.plot else ""))
    if s["failed_runs"]:
        print(f"vehstab verify: {s['failed_runs']} of {s['n_runs']} simulations failed (counted "
              "unstable, reason failed_run in maps.csv); the result is partial",
              file=sys.stderr)
        return 1
    if s.get("basin_failed_cells"):
        print(f"vehstab verify: the equilibrium solve failed in {s['basin_failed_cells']} "
              "cells of the basin comparison (reason basin_failed in maps.csv); the result "
              "is partial", file=sys.stderr)
        return 1
    return 0


def _register(sub: Any) -> None:
    p = sub.add_parser(
        "verify", help="check the stability region by the energy method",
        description="Simulate every (delta, Tb) cell from (vx, 0.1, 0.1, vx/Re, vx/Re) in the "
                    "original and the inertia-force system with the energy budget and in the "
                    "frozen-speed system, classify each run by its energies, and compare with "
                    "the bifurcation region and (frozen speed) with 'a stable equilibrium "
                    "exists and the start lies in its basin': summary.json (agreement, iou, "
                    "agreement_equivalent, iou_equivalent, agreement_frozen, iou_frozen, "
                    "agreement_basin, iou_basin, budget_max_rel_error), maps.csv/.json and a "
                    "figure.",
        epilog="example:\n  vehstab verify --vx 30 --grid 50x50 --out out/verify",
        formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--vx", type=positive("--vx"), default=30.0,
                   help="initial speed [m/s] (default 30)")
    p.add_argument("--grid", type=_grid, default=(30, 30),
                   help="cells NDxNT in (delta, Tb), each 2..400 (default 30x30)")
    p.add_argument("--delta-max", type=positive_of(angle, "--delta-max"), default=0.05,
                   help="largest steering angle of the grid [rad], at most 0.35 (default 0.05)")
    p.add_argument("--tb-max", type=positive_of(torque, "--tb-max"), default=None,
                   help="largest braking torque of the grid [N m] (default 800 for the paper's "
                        "car, scaled by the rolling-torque limit for another family's)")
    p.add_argument("--t-final", type=positive("--t-final"), default=5.0,
                   help="simulated time per cell [s], 0.5 to 60 (default 5)")
    p.add_argument("--workers", type=int, default=2, help="worker processes, 1..64 (default 2)")
    p.add_argument("--no-plot", dest="plot", action="store_false", help="write no figure")
    p.add_argument("--out", default="out", metavar="DIR",
                   help="output folder, replaced whole by this run's files (default out)")
    p.add_argument("--json", action="store_true", help="print the summary as JSON")
    add_vehicle_args(p)
    p.set_defaults(func=_cmd_verify)


COMMANDS = [_register]
