"""What every ``vehstab`` command shares: the user-error type, the vehicle options
(``--params``, ``--set``) and small argument converters."""

from __future__ import annotations

import argparse
from collections.abc import Callable
from typing import Any

__all__ = ["UserError", "vehicle_from_args", "add_vehicle_args", "agg", "positive",
           "process_pool", "stop_executor", "validity_warnings"]


class UserError(Exception):
    """An error in what the user asked for (exit status 2, one line, no traceback)."""


# --------------------------------------------------------------------------- helpers
def vehicle_from_args(args: argparse.Namespace, attr: str = "set") -> Any:
    """The vehicle of ``--params`` and the ``--set`` (or another repeatable option)
    overrides."""
    from vehstab.models import load_vehicle, paper_vehicle

    v = load_vehicle(args.params) if args.params else paper_vehicle()
    changes: dict[str, float] = {}
    for item in getattr(args, attr, None) or []:
        if "=" not in item:
            raise UserError(f"--{attr.replace('_', '-')} expects NAME=VALUE, got {item!r}")
        name, value = item.split("=", 1)
        name = name.strip()
        try:
            changes[name] = float(value)
        except ValueError:
            opt = attr.replace("_", "-")
            raise UserError(f"--{opt} {name}: {value!r} is not a number") from None
    return v.with_values(changes) if changes else v


def add_vehicle_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--params", metavar="FILE", help="vehicle parameters (TOML or JSON)")
    p.add_argument("--set", metavar="NAME=VALUE", action="append",
                   help="override one vehicle parameter, e.g. --set mu=0.8 --set front.Dy=2500")


def agg() -> None:
    """Matplotlib without a display (the CLI only writes files)."""
    import matplotlib

    matplotlib.use("Agg")


def positive(name: str) -> Callable[[str], float]:
    def conv(s: str) -> float:
        try:
            v = float(s)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{name} must be a number, got {s!r}") from None
        if not (v > 0 and v < float("inf")):
            raise argparse.ArgumentTypeError(f"{name} = {s} is outside the allowed range (0, inf)")
        return v

    return conv


def process_pool(workers: int, serial: bool = False) -> Any:
    """A process pool for ``--workers`` (spawned processes: no state inherited), or None
    to run here (``--serial`` or one worker). ``--workers`` outside [1, 64] is a user
    error."""
    if not 1 <= workers <= 64:
        raise UserError(f"--workers {workers} is outside the allowed range [1, 64]")
    if serial or workers == 1:
        return None
    import multiprocessing as mp
    from concurrent.futures import ProcessPoolExecutor

    return ProcessPoolExecutor(max_workers=workers, mp_context=mp.get_context("spawn"))


def stop_executor(ex: Any, interrupted: bool) -> None:
    """Shut a pool down: after normal work wait for it; on an error or Ctrl-C cancel what
    is queued and end the workers now (a pool's shutdown would otherwise finish every
    running task first). Dask clients are closed."""
    if ex is None:
        return
    if hasattr(ex, "close") and not hasattr(ex, "shutdown"):
        ex.close()
        return
    if not interrupted:
        ex.shutdown()
        return
    procs = list(getattr(ex, "_processes", {}).values())  # no public API before 3.14
    ex.shutdown(wait=False, cancel_futures=True)
    for pr in procs:
        if pr.is_alive():
            pr.terminate()
    for pr in procs:
        pr.join(timeout=2)


#: Steering angle [rad] far beyond the tyres' saturation (their lateral force peaks at a
#: slip angle of about 0.1 rad on the paper vehicle): the model still computes, but it is
#: no longer a description of a car.
DELTA_WARN = 0.35


def validity_warnings(vehicle: Any, delta: float | None = None, tb: float | None = None,
                      command: str = "") -> list[str]:
    """Warnings (printed on stderr, not errors) for inputs outside the model's validity:
    steering far beyond tyre saturation, braking beyond what either wheel can take."""
    import math
    import sys

    from vehstab.region.boundary import rolling_torque_limit

    out = []
    if (delta is not None and not abs(delta) < math.pi / 2) or (tb is not None and tb < 0):
        return out  # refused by the computation itself: no warning beside the error
    if delta is not None and abs(delta) > DELTA_WARN:
        out.append(f"|delta| = {abs(delta):g} rad is far beyond tyre saturation (lateral "
                   f"forces peak near 0.1 rad); results are outside the model's validity")
    if tb is not None:
        mu, re, b = vehicle.mu, vehicle.Re, vehicle.beta
        front = mu * vehicle.front.Dx * re / b if b > 0 else float("inf")
        rear = mu * vehicle.rear.Dx * re / (1 - b) if b < 1 else float("inf")
        if tb > max(front, rear):
            out.append(f"Tb = {tb:g} N m locks both wheels (front above {front:.0f}, rear "
                       f"above {rear:.0f} N m): a sliding car, not a braking one")
        elif tb > rolling_torque_limit(vehicle):
            out.append(f"Tb = {tb:g} N m is beyond what the "
                       f"{'front' if front < rear else 'rear'} wheel can take without "
                       f"locking ({min(front, rear):.0f} N m)")
    for w in out:
        print(f"vehstab {command}: warning: {w}", file=sys.stderr)
    return out
