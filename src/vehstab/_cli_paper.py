"""``vehstab paper``: the whole study on the built-in vehicle, as one report."""

from __future__ import annotations

import argparse
from typing import Any

from vehstab._cli_common import (
    add_vehicle_args,
    agg,
    process_pool,
    shut_down_after,
    vehicle_from_args,
)


def _cmd_paper(args: argparse.Namespace) -> int:
    from vehstab.report import PaperSettings, paper_report

    agg()
    vehicle = vehicle_from_args(args)
    pool = process_pool(args.workers)  # checks --workers first (the error names the option)
    st = PaperSettings(fast=args.fast, workers=args.workers)
    with shut_down_after(pool) as ex:
        rep = paper_report(args.out, st, vehicle, progress=not args.quiet, executor=ex,
                           inputs=[args.params] if args.params else [])
    print(f"wrote {args.out}/report.md, report.html, report.json, {len(rep.figures)} figures "
          f"and {len(rep.tables)} tables")
    return 0


def _register(sub: Any) -> None:
    p = sub.add_parser(
        "paper", help="reproduce the paper end to end as one report",
        description="Run every part of Wang et al. (2023) on the built-in vehicle (model and "
                    "its validation, equilibria beside the paper's table, bifurcation "
                    "diagram and phase portraits, regions at 30/40/50 m/s, the 3-D region, "
                    "energy verification, region-constrained MPC) and write report.md, "
                    "report.html (figures embedded), report.json, figures/*.png and "
                    "tables/*.csv. Results are cached and reused by a second run.",
        epilog="examples:\n  vehstab paper --out report\n  vehstab paper --fast --out report",
        formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--fast", action="store_true",
                   help="coarse grids and few closed-loop runs (about 30 s on 2 cores; "
                        "default: the full study, about 2 minutes from an empty cache)")
    p.add_argument("--workers", type=int, default=2,
                   help="worker processes, 1..64 (default 2)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.add_argument("--out", default="report", metavar="DIR",
                   help="output folder, replaced whole by this run's files (default report)")
    add_vehicle_args(p)
    p.set_defaults(func=_cmd_paper)


COMMANDS = [_register]
