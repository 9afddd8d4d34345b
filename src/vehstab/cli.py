"""The ``vehstab`` command line.

Every command that uses the vehicle takes ``--params FILE`` (TOML or JSON) and
repeatable ``--set NAME=VALUE``. User errors print one line on stderr and exit 2.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

__all__ = ["main"]


class UserError(Exception):
    """An error in what the user asked for (exit status 2, one line, no traceback)."""


# --------------------------------------------------------------------------- helpers
def _vehicle(args: argparse.Namespace) -> Any:
    from vehstab.models import load_vehicle, paper_vehicle

    v = load_vehicle(args.params) if args.params else paper_vehicle()
    changes: dict[str, float] = {}
    for item in args.set or []:
        if "=" not in item:
            raise UserError(f"--set expects NAME=VALUE, got {item!r}")
        name, value = item.split("=", 1)
        name = name.strip()
        try:
            changes[name] = float(value)
        except ValueError:
            raise UserError(f"--set {name}: {value!r} is not a number") from None
    return v.with_values(changes) if changes else v


def _add_vehicle_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--params", metavar="FILE", help="vehicle parameters (TOML or JSON)")
    p.add_argument("--set", metavar="NAME=VALUE", action="append",
                   help="override one vehicle parameter, e.g. --set mu=0.8 --set front.Dy=2500")


def _agg() -> None:
    """Matplotlib without a display (the CLI only writes files)."""
    import matplotlib

    matplotlib.use("Agg")


def _positive(name: str) -> Callable[[str], float]:
    def conv(s: str) -> float:
        try:
            v = float(s)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{name} must be a number, got {s!r}") from None
        if not (v > 0 and v < float("inf")):
            raise argparse.ArgumentTypeError(f"{name} = {s} is outside the allowed range (0, inf)")
        return v

    return conv


# --------------------------------------------------------------------------- commands
def _cmd_params(args: argparse.Namespace) -> int:
    from vehstab.models.parameters import vehicle_toml

    sys.stdout.write(vehicle_toml(_vehicle(args)))
    return 0


def _cmd_simulate(args: argparse.Namespace) -> int:
    _agg()
    from vehstab._io import result_metadata, save_figure, write_json
    from vehstab.models import paper_case, simulate

    vehicle = _vehicle(args)
    out = Path(args.out)
    runs: list[tuple[str, Any, Any]] = []
    if args.case:
        if any(v is not None for v in (args.vx, args.vy, args.r, args.delta, args.tb)):
            raise UserError("give either --case or --vx/--vy/--r/--delta/--tb, not both")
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
    results = []
    for label, x0, u in runs:
        traj = simulate(x0, u, args.t_final, vehicle, dt=args.dt)
        folder = out if len(runs) == 1 else out / label
        traj.to_csv(folder / "trajectory.csv")
        fig = traj.plot()
        save_figure(fig, folder / "trajectory.png")
        meta = result_metadata(vehicle, command="simulate", run=label, x0=list(map(float, x0)),
                               u=list(map(float, u)), t_final=args.t_final, dt=args.dt)
        meta.update(x0=list(map(float, x0)), u=list(map(float, u)))
        meta.update(status=traj.status.value, message=traj.message,
                    events=[e.to_dict() for e in traj.events])
        write_json(folder / "trajectory.meta.json", meta)
        results.append({"run": label, "folder": str(folder), "status": traj.status.value,
                        "message": traj.message, "final_state": traj.x[-1].tolist(),
                        "events": [e.to_dict() for e in traj.events]})
        if not args.json:
            print(f"{label}: {traj.message}; wrote {folder / 'trajectory.csv'} and .png")
    if args.json:
        print(json.dumps({"runs": results}, indent=2))
    return 0 if all(r["status"] in ("success", "event_stop") for r in results) else 1


# --------------------------------------------------------------------------- parser
def build_parser() -> argparse.ArgumentParser:
    from vehstab import __version__

    parser = argparse.ArgumentParser(
        prog="vehstab",
        description="Stability of a vehicle that steers and brakes at once (Wang et al. 2023).")
    parser.add_argument("--version", action="version", version=f"vehstab {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")

    p = sub.add_parser("params", help="print the vehicle parameters as TOML")
    _add_vehicle_args(p)
    p.set_defaults(func=_cmd_params)

    p = sub.add_parser("simulate", help="simulate the original system with wheel lock",
                       description="Simulate the original system; writes trajectory.csv, "
                                   "trajectory.png and trajectory.meta.json into --out.")
    p.add_argument("--case", type=int, nargs="+", choices=(1, 2, 3),
                   help="the paper's case(s); several cases go to subfolders caseN/")
    p.add_argument("--vx", type=_positive("--vx"), help="initial forward speed [m/s]")
    p.add_argument("--vy", type=float, help="initial lateral speed [m/s] (default 0)")
    p.add_argument("--r", type=float, help="initial yaw rate [rad/s] (default 0)")
    p.add_argument("--delta", type=float, help="steering angle [rad]")
    p.add_argument("--tb", type=float, help="total braking torque [N m]")
    p.add_argument("--wf", type=float, help="initial front wheel speed [rad/s] (default vx/Re)")
    p.add_argument("--wr", type=float, help="initial rear wheel speed [rad/s] (default vx/Re)")
    p.add_argument("--t-final", type=_positive("--t-final"), default=5.0, help="end time [s]")
    p.add_argument("--dt", type=_positive("--dt"), default=0.01, help="output step [s]")
    p.add_argument("--out", default="out", metavar="DIR", help="output folder (default out)")
    p.add_argument("--json", action="store_true", help="print a JSON summary")
    _add_vehicle_args(p)
    p.set_defaults(func=_cmd_simulate)

    for register in _extra_commands():
        register(sub)
    return parser


def _extra_commands() -> list[Callable[[Any], None]]:
    """Subcommands defined in other modules (equilibria, bifurcation, phase ...)."""
    from vehstab import _cli_region

    return list(_cli_region.COMMANDS)


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``vehstab`` command; returns the exit status."""
    parser = build_parser()
    args = parser.parse_args(argv)  # argparse itself exits 2 with one usage line on error
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    try:
        return int(args.func(args))
    except (UserError, ValueError) as exc:
        msg = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        print(f"vehstab {args.command}: error: {msg}", file=sys.stderr)
        return 2
    except OSError as exc:
        print(f"vehstab {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except RuntimeError as exc:  # a solver that did not converge: not the user's fault
        msg = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        print(f"vehstab {args.command}: solver failed: {msg}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print("vehstab: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
