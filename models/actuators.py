"""Steering and brake actuators: a dead time, then a first-order lag.

A controller commands ``c = (delta_cmd [rad], Tb_cmd [N m])`` at the start of each control
step; the actuator passes it on after ``dead_time`` [s] and follows it through a first-order
lag, ``tau_steer`` for the steering and ``tau_brake`` for the brake torque [s]:

    a(t) = c(t - dead_time) + (a(t0) - c(t - dead_time)) exp(-(t - t0) / tau)

on each stretch where the delayed command is constant (exact: no integration). A time
constant of 0 passes the delayed command straight through. :class:`ActuatorSettings`
``ActuatorSettings.none()`` is no actuator at all (the command acts at once), today's ideal
runs.

The same lag, written once, serves the controllers' prediction (:func:`lag_rates`: the
continuous form for an RK4 step).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from vehstab.core.settings import check_keys

__all__ = ["ActuatorSettings", "Actuators", "lag_rates"]


@dataclass(frozen=True)
class ActuatorSettings:
    """The actuators' dynamics.

    Attributes
    ----------
    dead_time : float
        Transport delay of both commands [s], in [0, 0.5] (default 0.02).
    tau_steer : float
        Time constant of the steering's first-order lag [s], in [0, 1] (default 0.05).
    tau_brake : float
        Time constant of the brake torque's first-order lag [s], in [0, 1] (default 0.08).
    """

    dead_time: float = 0.02
    tau_steer: float = 0.05
    tau_brake: float = 0.08

    def __post_init__(self) -> None:
        for name, hi in (("dead_time", 0.5), ("tau_steer", 1.0), ("tau_brake", 1.0)):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or \
                    not (math.isfinite(v) and 0.0 <= v <= hi):
                raise ValueError(f"ActuatorSettings.{name} = {v!r} s is outside the allowed "
                                 f"range [0, {hi:g}]")
            object.__setattr__(self, name, float(v))

    @classmethod
    def none(cls) -> ActuatorSettings:
        """No actuator dynamics: the command acts at once (ideal runs)."""
        return cls(0.0, 0.0, 0.0)

    @property
    def ideal(self) -> bool:
        return self.dead_time == 0.0 and self.tau_steer == 0.0 and self.tau_brake == 0.0

    @property
    def taus(self) -> np.ndarray:
        return np.array([self.tau_steer, self.tau_brake])

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> ActuatorSettings:
        return cls(**check_keys(cls, d, "actuator"))


def lag_rates(a: Any, c: Any, settings: ActuatorSettings) -> Any:
    """``da/dt = (c - a) / tau`` per channel (steering, brake) [rad/s, N m/s]: the lag's
    continuous form, for the controllers' prediction (numpy or CasADi). Channels with
    ``tau = 0`` are not states (the caller passes their command through)."""
    out = []
    for k, tau in enumerate((settings.tau_steer, settings.tau_brake)):
        out.append((c[k] - a[k]) / tau if tau > 0 else 0.0 * a[k])
    try:
        import casadi as ca

        if isinstance(a, (ca.SX, ca.MX)) or isinstance(c, (ca.SX, ca.MX)):
            return ca.vertcat(*out)
    except ImportError:  # pragma: no cover
        pass
    return np.array(out, float)


class Actuators:
    """The actuators of a closed loop: commands in, the applied input ``u(t)`` out.

    ``command(t, c)`` records the command issued at ``t``; ``input_function(t0, t1)``
    gives ``u(t)`` on ``[t0, t1]`` (exact, from the delayed commands and the lag state at
    ``t0``); ``advance(t1)`` moves the lag state to ``t1``.
    """

    def __init__(self, settings: ActuatorSettings, a0: Any) -> None:
        self.settings = settings
        self.a = np.asarray(a0, float).copy()
        self.t = 0.0
        self._cmds: list[tuple[float, np.ndarray]] = [(-math.inf, self.a.copy())]

    def command(self, t: float, c: Any) -> None:
        self._cmds.append((float(t), np.asarray(c, float).copy()))
        # commands older than the delay before the current time are no longer needed
        keep = self.t - self.settings.dead_time
        while len(self._cmds) > 2 and self._cmds[1][0] <= keep:
            self._cmds.pop(0)

    def _delayed(self, t: float) -> np.ndarray:
        """The command in force at the actuator's input at time ``t``."""
        td = t - self.settings.dead_time
        c = self._cmds[0][1]
        for tc, cc in self._cmds:
            if tc <= td + 1e-12:
                c = cc
            else:
                break
        return c

    def _switches(self, t0: float, t1: float) -> list[float]:
        d = self.settings.dead_time
        return [tc + d for tc, _ in self._cmds if t0 + 1e-12 < tc + d < t1 - 1e-12]

    def _value(self, t: float, t0: float, a0: np.ndarray) -> np.ndarray:
        a = a0.copy()
        knots = [t0, *self._switches(t0, t), t]
        for s0, s1 in zip(knots[:-1], knots[1:], strict=True):
            c = self._delayed(0.5 * (s0 + s1)) if s1 > s0 else self._delayed(s0)
            for k, tau in enumerate(self.settings.taus):
                a[k] = c[k] if tau == 0 else c[k] + (a[k] - c[k]) * math.exp(-(s1 - s0) / tau)
        return a

    def piecewise(self, t0: float, t1: float) -> bool:
        """Is the applied input constant over ``[t0, t1]`` (no lag, no switch inside)?"""
        return bool(np.all(self.settings.taus == 0)) and not self._switches(t0, t1)

    def input_function(self, t0: float, t1: float) -> Callable[[float], np.ndarray]:
        """``u(t)`` for ``t`` in ``[t0, t1]``, from the lag state at ``t0``."""
        a0 = self.a.copy()
        return lambda t: self._value(float(min(max(t, t0), t1)), t0, a0)

    def value_at(self, t0: float, t: float) -> np.ndarray:
        return self._value(t, t0, self.a.copy())

    def advance(self, t1: float) -> np.ndarray:
        """Move the lag state from its time to ``t1``; returns the applied input there."""
        self.a = self._value(t1, self.t, self.a)
        self.t = float(t1)
        return self.a.copy()
