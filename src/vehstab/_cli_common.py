"""What every ``vehstab`` command shares: the user-error type, the vehicle options
(``--params``, ``--set``) and small argument converters."""

from __future__ import annotations

import argparse
import math
from collections.abc import Callable
from typing import Any

from vehstab.core.executor import process_pool, shut_down_after, stop_executor

__all__ = ["UserError", "dask_client", "grid_of", "vehicle_from_args", "output_dir",
           "add_vehicle_args",
           "agg", "positive", "process_pool", "stop_executor", "shut_down_after",
           "validity_warnings", "angle", "torque", "add_steering_ratio", "resolve_units",
           "Quantity", "workers_from_args"]


class UserError(Exception):
    """An error in what the user asked for (exit status 2, one line, no traceback)."""


# --------------------------------------------------------------------------- helpers
def vehicle_from_args(args: argparse.Namespace, attr: str = "set") -> Any:
    """The vehicle of ``--params`` and the ``--set`` (or another repeatable option)
    overrides."""
    from vehstab.models import load_vehicle, paper_vehicle
    from vehstab.models.family import family_of

    name = getattr(args, "vehicle", None) or "paper"
    if name != "paper":
        from vehstab.models.commonroad import commonroad_vehicle

        if args.params:
            raise UserError(f"--params with --vehicle {name}: give one of them (a file of "
                            "the CommonRoad family starts from a built-in car with "
                            "base = \"commonroad-N\")")
        v = commonroad_vehicle(name)
    else:
        v = load_vehicle(args.params) if args.params else paper_vehicle()
    cmd = getattr(args, "command", "") or ""
    fam = family_of(v)
    if fam != "paper" and cmd not in FAMILY_COMMANDS:
        raise UserError(f"`vehstab {cmd}` takes the paper's car only so far, not the {fam} "
                        f"family; it runs in `vehstab {'|'.join(FAMILY_COMMANDS)}`")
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


def output_dir(args: argparse.Namespace) -> Any:
    """The run's :class:`~vehstab.core.io.fresh_output_dir` for ``--out``, checked now (before
    any computation) against the run's input files and folders (``--params``,
    ``--plant-params``, ``--cache``), which it must not hold."""
    from vehstab.core.io import fresh_output_dir

    inputs = [getattr(args, k, None) for k in ("params", "plant_params", "cache")]
    return fresh_output_dir(args.out, inputs=inputs, command=getattr(args, "command", ""))


#: Commands that take a vehicle of either family (``--vehicle commonroad-N``).
FAMILY_COMMANDS = ("params", "simulate", "equilibria", "bifurcation", "region", "sweep",
                   "phase", "basin", "mpc", "verify", "paper", "certify")
#: The built-in vehicles of ``--vehicle``.
VEHICLE_NAMES = ("paper", "commonroad-1", "commonroad-2", "commonroad-3")


def add_vehicle_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--vehicle", choices=VEHICLE_NAMES, default="paper",
                   help="built-in vehicle: the paper's car (default) or CommonRoad's passenger "
                        "cars 1-3 (single-track drift model with load transfer)")
    p.add_argument("--params", metavar="FILE", help="vehicle parameters (TOML or JSON)")
    p.add_argument("--set", metavar="NAME=VALUE", action="append",
                   help="override one vehicle parameter, e.g. --set mu=0.8 --set front.Dy=2500")


def workers_from_args(args: argparse.Namespace) -> int:
    """``--workers``: 0 gives one per core, at most 4; outside [0, 64] a UserError."""
    import os

    if not 0 <= args.workers <= 64:
        raise UserError(f"--workers {args.workers} is outside the allowed range [0, 64] "
                        "(0: one per core, at most 4)")
    return args.workers or min(os.cpu_count() or 1, 4)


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

    out = []
    if (delta is not None and not abs(delta) < math.pi / 2) or (tb is not None and tb < 0):
        return out  # refused by the computation itself: no warning beside the error
    if delta is not None and abs(delta) > DELTA_WARN:
        out.append(f"|delta| = {abs(delta):g} rad is far beyond tyre saturation (lateral "
                   f"forces peak near 0.1 rad); results are outside the model's validity")
    if tb is not None and tb > getattr(vehicle, "tb_max", math.inf):
        out.append(f"Tb = {tb:g} N m is beyond CommonRoad's acceleration limit: the model "
                   f"holds the torque at {vehicle.tb_max:.0f} N m")
    if tb is not None:
        front, rear = vehicle.lock_torques
        if tb > max(front, rear):
            out.append(f"Tb = {tb:g} N m locks both wheels (front above {front:.0f}, rear "
                       f"above {rear:.0f} N m): a sliding car, not a braking one")
        elif tb > vehicle.rolling_torque_limit:
            out.append(f"Tb = {tb:g} N m is beyond what the "
                       f"{'front' if front < rear else 'rear'} wheel can take without "
                       f"locking ({min(front, rear):.0f} N m)")
    for w in out:
        print(f"vehstab {command}: warning: {w}", file=sys.stderr)
    return out


# --------------------------------------------------------------------------- units
class Quantity(float):
    """A number read with a unit that needs the vehicle or the steering ratio to become SI
    (``30hw``: handwheel degrees; ``0.2g``: a deceleration request). Resolved right after
    parsing by :func:`resolve_units`; it is a float so argparse's checks still work."""

    unit: str = ""

    def __new__(cls, value: float, unit: str) -> Quantity:
        obj = super().__new__(cls, value)
        obj.unit = unit
        return obj


_ANGLE_UNITS = {"rad": 1.0, "mrad": 1e-3, "deg": math.pi / 180.0}
_TORQUE_UNITS = {"nm": 1.0, "knm": 1e3}


def _split_unit(s: str) -> tuple[float, str]:
    import re

    m = re.fullmatch(r"\s*([-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?)\s*([A-Za-z]*)\s*", s)
    if not m:
        raise argparse.ArgumentTypeError(f"{s!r} is not a number with an optional unit")
    return float(m.group(1)), m.group(2)


def _with_unit(s: str, scales: dict[str, float], deferred: str, what: str) -> float:
    """``s`` as a number times the scale of its (case-insensitive) unit; the unit
    ``deferred`` becomes a :class:`Quantity` resolved after parsing."""
    v, unit = _split_unit(s)
    u = unit.lower()
    if u in ("", *scales):
        return v * scales.get(u, 1.0)
    if u == deferred:
        return Quantity(v, deferred)
    raise argparse.ArgumentTypeError(
        f"{s!r}: unknown {what} unit {unit!r} ({', '.join([*scales, deferred])})")


def angle(s: str) -> float:
    """A steering angle: ``0.02`` or ``0.02rad`` [rad], ``1.5deg``, ``20mrad``, or ``30hw``
    (handwheel degrees, divided by ``--steering-ratio``)."""
    return _with_unit(s, _ANGLE_UNITS, "hw", "angle")


def torque(s: str) -> float:
    """A braking torque: ``300`` or ``300Nm`` [N m], ``0.3kNm``, or ``0.2g`` (a deceleration
    request: the total torque ``m a Re`` that brakes the vehicle at ``a``, drag left out)."""
    return _with_unit(s, _TORQUE_UNITS, "g", "torque")


def add_steering_ratio(p: argparse.ArgumentParser) -> None:
    p.add_argument("--steering-ratio", type=positive("--steering-ratio"), default=16.0,
                   help="handwheel to road-wheel angle ratio, for angles given as NNhw "
                        "(default 16)")


def resolve_units(args: argparse.Namespace) -> None:
    """Turn every :class:`Quantity` in ``args`` into SI: ``hw`` by the steering ratio,
    ``g`` by the vehicle's mass, radius and gravity (``Tb = m a g Re``)."""
    vehicle = None

    def conv(v: Any, name: str) -> Any:
        nonlocal vehicle
        if isinstance(v, (list, tuple)):
            return type(v)(conv(x, name) for x in v)
        if not isinstance(v, Quantity):
            return v
        if v.unit == "hw":
            ratio = getattr(args, "steering_ratio", None)
            if ratio is None:
                raise UserError(f"--{name.replace('_', '-')}: a handwheel angle needs "
                                "--steering-ratio")
            return float(v) * math.pi / 180.0 / ratio
        if vehicle is None:
            vehicle = vehicle_from_args(args) if hasattr(args, "params") else None
        if vehicle is None:
            raise UserError(f"--{name.replace('_', '-')}: a deceleration needs the vehicle")
        if float(v) < 0:
            raise UserError(f"--{name.replace('_', '-')} {float(v):g}g: a deceleration "
                            "request must be >= 0")
        return float(v) * vehicle.g * vehicle.m * vehicle.Re

    for name, value in vars(args).items():
        setattr(args, name, conv(value, name))


def grid_of(high: int, example: str = "30x30") -> Callable[[str], tuple[int, int]]:
    """The ``--grid NDxNT`` parser: two sizes, each in ``[2, high]``."""

    def parse(s: str) -> tuple[int, int]:
        try:
            a, b = (int(v) for v in s.lower().split("x"))
        except ValueError:
            raise argparse.ArgumentTypeError(f"--grid expects NDxNT, e.g. {example}, got "
                                             f"{s!r}") from None
        if not (2 <= a <= high and 2 <= b <= high):
            raise argparse.ArgumentTypeError(f"--grid {s}: each size must be in [2, {high}]")
        return a, b

    return parse


def positive_of(conv: Callable[[str], float], name: str) -> Callable[[str], float]:
    """``conv`` (angle, torque) that also requires a value > 0."""

    def f(s: str) -> float:
        v = conv(s)
        if not isinstance(v, Quantity) and not (0 < v < float("inf")):
            raise argparse.ArgumentTypeError(f"{name} = {s} is outside the allowed range "
                                             "(0, inf)")
        return v

    return f


def dask_client(address: str) -> Any:
    """A Dask ``Client`` of the scheduler at ``address`` (``--scheduler``), or a
    :class:`UserError` that says why not (no dask extra, no connection)."""
    try:
        from dask.distributed import Client
    except ImportError:
        raise UserError("--scheduler needs the dask extra: pip install 'vehstab[dask]'") \
            from None
    try:
        return Client(address, timeout=10)
    except OSError as exc:
        raise UserError(f"--scheduler {address}: cannot connect ({exc})") from None
