"""An ESC-like baseline on this car's actuators: a yaw-rate PI law, no model, no region.

Production ESC compares the yaw rate with a reference from the driver's steering and, when
the error grows past a dead band, brakes single wheels to yaw the car back and cuts the
engine. **This model has one brake torque shared by the axles in a fixed ratio, and no
single-wheel braking**, so the ESC here acts with what the car has:

* the **reference** is the controllers' own (:func:`~vehstab.ocp.task.yaw_rate_reference`,
  the single-track steady state limited to ``0.85 a_max / vx`` on the believed road);
* past the dead band ``deadband + deadband_share |r_ref|`` [rad/s], a **PI law** on the
  error ``e = r - r_ref`` gives ``c = e_act + ki integral(e_act)`` [rad/s];
* the **steering** is corrected by ``-kp c`` times the steady-state steering per unit yaw
  rate ``L (1 + K vx^2) / vx`` [rad s/rad] when the car yaws more than asked (counter-steer,
  as active front steering does); when it yaws less, more steer would only overshoot (the
  yaw rate lags a steering step), so only the brake is released;
* past a sideslip threshold, a **sideslip term** steers into the slide, ``sideslip_gain
  (|beta| - threshold) sign(beta)`` (production ESC watches the sideslip rate as well);
* the **brake torque** is released as the error grows: ``Tb = Tb_driver (1 - |c| /
  brake_span)`` (braking takes the lateral grip the turn needs);
* an **ABS-like wheel-slip limit**: the same lock cap and release as the MPCs
  (:func:`~vehstab.ocp.safety.brake_cap`: at most 90 % of the road's rolling-torque limit,
  released at the actuator's rate while a braked wheel slips past -0.3);
* both inputs within the actuator limits and rates (:func:`~vehstab.ocp.safety.rate_limit`).
"""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from vehstab.core.settings import check_keys, typed
from vehstab.models import Vehicle
from vehstab.models.family import vehicle_arg

from .safety import belief_of, brake_cap, rate_limit, step_inputs
from .task import (
    Belief,
    DriverRequest,
    Fallback,
    MPCSettings,
    StepInfo,
    _positive,
    yaw_rate_reference,
)

__all__ = ["ESC", "ESCSettings"]


@dataclass(frozen=True)
class ESCSettings:
    """Gains of the ESC-like baseline. The defaults were chosen on a grid (kp 1-4, ki 2-5,
    dead band 0.01-0.02 rad/s, sideslip gain 0-3) as the gains that keep the car stable with
    the smallest sideslip on the sine with dwell at 35 m/s, brake-in-turn at 40 and 50 m/s,
    step-steer-brake at 30 m/s and the lane change at 40 m/s (EKF and actuators): without the
    sideslip term every gain spun on brake-in-turn and step-steer-brake.

    Attributes
    ----------
    kp : float
        Share [-] of the steady-state steering per unit yaw rate applied per unit of the PI
        output (default 4).
    ki : float
        Integral gain [1/s] (default 5).
    deadband : float
        Yaw-rate error [rad/s] left alone (default 0.02), ...
    deadband_share : float
        ... plus this share [-] of ``|r_ref|`` (default 0.1).
    brake_span : float
        PI output [rad/s] at which the brake torque is fully released (default 0.05).
    integral_limit : float
        Largest ``|integral of e_act|`` [rad] (anti-windup, default 0.1).
    sideslip_threshold : float
        Sideslip ``|beta|`` [rad] past which the sideslip term acts (default 0.02) ...
    sideslip_gain : float
        ... counter-steering by this many rad per rad of sideslip past it (default 1).
    """

    kp: float = 4.0
    ki: float = 5.0
    deadband: float = 0.02
    deadband_share: float = 0.1
    brake_span: float = 0.05
    integral_limit: float = 0.1
    sideslip_threshold: float = 0.02
    sideslip_gain: float = 1.0

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):  # the gains may be 0, the two scales may not
            _positive("ESCSettings", f.name, getattr(self, f.name),
                      allow_zero=f.name not in ("brake_span", "integral_limit"))

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> ESCSettings:
        return cls(**check_keys(cls, d, "ESC"))

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


class ESC:
    """The ESC-like baseline (module docstring).

    Parameters
    ----------
    vehicle : Vehicle, optional
        Its reference model (the road as believed).
    bound : RegionBound, optional
        Unused (it knows no region); accepted so that every controller is built alike.
    settings : MPCSettings, optional
        The control step, the actuator limits and the lock margin (its MPC-only fields are
        ignored).
    esc : ESCSettings, optional
    """

    name = "esc"

    def __init__(self, vehicle: Vehicle | None = None, bound: Any = None,
                 settings: MPCSettings | None = None, esc: ESCSettings | None = None) -> None:
        self.vehicle = vehicle_arg(vehicle)
        self.settings = typed(settings, MPCSettings, "settings",
                              lambda: MPCSettings.default_for(self.vehicle))
        self.esc = typed(esc, ESCSettings, "esc")
        self.bound = None
        self.n_fallbacks = 0
        self.n_nonconverged = 0
        self._integral = 0.0
        self._u_prev: np.ndarray | None = None

    def reset(self) -> None:
        self._integral = 0.0
        self._u_prev = None

    def law(self, x: np.ndarray, request: DriverRequest, mu: float, dt: float
            ) -> tuple[np.ndarray, float, float]:
        """The PI law before the limits: ``(u = (delta [rad], Tb [N m]), r_ref [rad/s], c
        [rad/s])`` for state ``x``, advancing the integral by ``dt`` [s]."""
        g = self.esc
        v = self.vehicle
        vx = max(float(x[0]), 0.5)
        r_ref = float(yaw_rate_reference(request.delta, vx, v, mu=mu))
        e = float(x[2]) - r_ref
        db = g.deadband + g.deadband_share * abs(r_ref)
        e_act = float(np.sign(e)) * max(abs(e) - db, 0.0)
        if e_act == 0.0:
            self._integral *= 0.9  # out of the dead band the integral fades
        self._integral = float(np.clip(self._integral + e_act * dt, -g.integral_limit,
                                       g.integral_limit))
        c = e_act + g.ki * self._integral
        L = v.lf + v.lr
        s = mu / v.mu  # the cornering stiffnesses scale with the road
        per_r = L * (1.0 + v.understeer_gradient / s * vx**2) / vx  # steady steer per yaw rate
        # counter-steer when the car yaws more than asked (oversteer); when it yaws less
        # (understeer, or the yaw rate lagging a steering step) more steer would only
        # overshoot: the brake is released instead
        over = c * np.sign(r_ref) > 0 if r_ref != 0 else True
        delta = request.delta - (g.kp * per_r * c if over else 0.0)
        beta = float(np.arctan2(x[1], max(float(x[0]), 0.5)))
        past = abs(beta) - g.sideslip_threshold
        if past > 0:  # the rear sliding out: steer into the slide
            delta += g.sideslip_gain * float(np.sign(beta)) * past
        tb = max(request.Tb, 0.0) * float(np.clip(1.0 - abs(c) / g.brake_span, 0.0, 1.0))
        return np.array([delta, tb]), r_ref, c

    def step(self, t: float, x: Any, request: DriverRequest, belief: Belief | None = None
             ) -> tuple[np.ndarray, StepInfo]:
        """Command ``u = (delta [rad], Tb [N m])`` for state ``x`` at ``t`` [s]."""
        t0 = time.perf_counter()
        st = self.settings
        x, _, _, u_prev, _ = step_inputs(x, request, self._u_prev, st)
        mu, band, actual = belief_of(belief, self.vehicle, u_prev)
        u, r_ref, _ = self.law(x, request, mu, st.dt)
        _, cap_now = brake_cap(x, np.r_[actual[0], u_prev[1]], self.vehicle, st, band[0])
        u = rate_limit(u, u_prev, st.limits, st.dt)
        u[1] = min(u[1], cap_now)
        first = self._u_prev is None
        self._u_prev = u.copy()
        elapsed = time.perf_counter() - t0
        # the deadline holds for it too (a check around the step: it has no solver)
        info = StepInfo(None, Fallback.NONE, float("nan"), np.zeros(1), r_ref, np.zeros(1),
                        elapsed, u[None, :].copy(), not first and elapsed > st.deadline_s)
        return u, info
