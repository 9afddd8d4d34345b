"""Fault injection: make the failure paths run in closed loop and in tests.

A fault is written ``KIND@T0-T1`` (times in seconds, ``T0 <= T1``), as on the command line
(``vehstab mpc --fault solver@2-4``):

``solver``
    every solve that starts in ``[T0, T1]`` reports failure (``Status.FAULT``);
``stall``
    every solve that starts in ``[T0, T1]`` exceeds its budget (``Status.DEADLINE``): its
    result comes too late to be used.

Either way the controller applies its fallback: the previous plan as far as it reaches,
then the driver's request with the steering clipped to the region and both inputs
rate-limited (:func:`vehstab.ocp.safety.fallback_input`).
"""

from __future__ import annotations

import re
from collections.abc import Iterable
from dataclasses import dataclass

__all__ = ["Fault", "FAULT_KINDS", "parse_fault", "parse_faults", "active_fault"]

#: The kinds of fault a run can inject.
FAULT_KINDS = ("solver", "stall")

_PATTERN = re.compile(r"^\s*([a-z]+)\s*@\s*([0-9.eE+]+)\s*-\s*([0-9.eE+]+)\s*$")


@dataclass(frozen=True)
class Fault:
    """One injected fault: its kind and its time window ``[t0, t1]`` [s]."""

    kind: str
    t0: float
    t1: float

    def __post_init__(self) -> None:
        if self.kind not in FAULT_KINDS:
            raise ValueError(f"fault kind {self.kind!r} is not one of {', '.join(FAULT_KINDS)} "
                             "(a fault reads KIND@T0-T1)")
        if not (0 <= self.t0 <= self.t1 < float("inf")):
            raise ValueError(f"fault {self.kind}@{self.t0:g}-{self.t1:g}: the window must "
                             "satisfy 0 <= T0 <= T1 (seconds)")

    def active(self, t: float) -> bool:
        """Does this fault act on a solve that starts at ``t`` [s]?"""
        return self.t0 - 1e-12 <= t <= self.t1 + 1e-12

    def __str__(self) -> str:
        return f"{self.kind}@{self.t0:g}-{self.t1:g}"


def parse_fault(text: str) -> Fault:
    """``"solver@2-4"`` -> ``Fault("solver", 2.0, 4.0)`` (``ValueError`` saying the form)."""
    m = _PATTERN.match(str(text))
    if not m:
        raise ValueError(f"fault {text!r} must read KIND@T0-T1 with KIND one of "
                         f"{', '.join(FAULT_KINDS)} and times in seconds, e.g. solver@2-4")
    try:
        return Fault(m.group(1), float(m.group(2)), float(m.group(3)))
    except ValueError as e:
        raise ValueError(str(e)) from None


def parse_faults(items: Iterable[str | Fault]) -> tuple[Fault, ...]:
    """Faults from their written forms (or Faults), in the order given."""
    return tuple(f if isinstance(f, Fault) else parse_fault(f) for f in items)


def active_fault(faults: Iterable[Fault], t: float) -> Fault | None:
    """The first fault acting at ``t`` [s], or None."""
    for f in faults:
        if f.active(t):
            return f
    return None
