"""What every ``vehstab`` command shares: the user-error type, the vehicle options
(``--params``, ``--set``) and small argument converters."""

from __future__ import annotations

import argparse
from collections.abc import Callable
from typing import Any

__all__ = ["UserError", "vehicle_from_args", "add_vehicle_args", "agg", "positive",
           "process_pool"]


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
