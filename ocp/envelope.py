"""The envelope MPC baseline (after Beal & Gerdes, IEEE TCST 2013): state bounds instead of
the region.

Beal and Gerdes keep a car in its handling envelope with two bounds on the state, not on
the inputs:

* the **yaw rate**, ``|r| <= a_max / vx``: the steady turn's ``r = a_y / vx`` at the
  largest lateral acceleration the tyres give, here this car's own ``a_max = mu (Dy_f +
  Dy_r) / m`` (0.294 g on the dry road; their ``mu g / vx`` would allow 3.4x this car's
  grip), on the road the controller believes in;
* the **rear slip angle**, ``|atan((vy - lr r) / vx)| <= alpha_r,peak``: the rear tyre
  kept below the slip angle of its peak lateral force (the sideslip bound
  ``|beta - lr r / vx| <= alpha_peak`` of the small-angle form), the rear tyre's Magic
  Formula peak, which the road's mu does not move.

Both are :class:`~vehstab.ocp.transcription.StateConstraint` rows on every predicted state
(path), relaxed by one slack per stage at the exact-penalty weight the region uses, on the
same NMPC and solver (:class:`~vehstab.ocp.nmpc.NMPC` with ``region=False``). The task, the
cost, the lock cap and the fallback are the region NMPC's: only the constraint set differs.
"""

from __future__ import annotations

from functools import lru_cache
from typing import Any

import casadi as ca
import numpy as np

from vehstab.models import Vehicle

from .transcription import StateConstraint

__all__ = ["envelope_constraints", "rear_peak_slip_angle"]



@lru_cache(maxsize=32)
def _peak_angle(By: float, Cy: float, Ey: float) -> float:
    from scipy.optimize import minimize_scalar

    def neg(a: float) -> float:  # the pure lateral Magic Formula over D (mu and D drop out)
        bs = By * a
        return -float(np.sin(Cy * np.arctan(bs - Ey * (bs - np.arctan(bs)))))

    res = minimize_scalar(neg, bounds=(1e-6, 1.5), method="bounded", options={"xatol": 1e-10})
    if not res.success or -res.fun < 0.999:  # the peak of sin(.) is 1
        raise RuntimeError(f"the rear tyre's peak slip angle was not found (B = {By:g}, "
                           f"C = {Cy:g}, E = {Ey:g}: {res.message})")
    return float(res.x)


def rear_peak_slip_angle(vehicle: Vehicle) -> float:
    """Slip angle [rad] of the rear tyre's peak pure lateral force (Magic Formula: ``D`` and
    the road's mu scale the force, not where its peak lies)."""
    B, C, E = vehicle.rear_lateral_shape
    return _peak_angle(float(B), float(C), float(E))


def envelope_constraints(vehicle: Vehicle, alpha_peak: float | None = None
                         ) -> tuple[StateConstraint, StateConstraint]:
    """The envelope's two state constraints (module docstring) for ``vehicle``: the yaw-rate
    bound with ``a_max`` on the road the controller's model believes in (its ``mu``
    parameter), and the rear slip-angle bound at ``alpha_peak`` [rad] (default the rear
    tyre's peak, :func:`rear_peak_slip_angle`)."""
    a_peak = rear_peak_slip_angle(vehicle) if alpha_peak is None else float(alpha_peak)
    if not 0 < a_peak < np.pi / 2:
        raise ValueError(f"alpha_peak = {a_peak!r} rad is outside the allowed range (0, pi/2)")
    grip = vehicle.max_lateral_acceleration / vehicle.mu  # a_max / mu [m/s^2]
    lr = vehicle.lr
    from vehstab.models.family import family

    i_mu = family(vehicle).mu_index
    tan_peak = float(np.tan(a_peak))

    def yaw(x: Any, u: Any, p: Any) -> Any:
        r_max = p[i_mu] * grip / ca.fmax(x[0], 1.0)
        return ca.vertcat(x[2] - r_max, -x[2] - r_max)

    def rear_slip(x: Any, u: Any, p: Any) -> Any:
        t = (x[1] - lr * x[2]) / ca.fmax(x[0], 1.0)  # tan(alpha_r), small-angle free
        return ca.vertcat(t - tan_peak, -t - tan_peak)

    return (StateConstraint(yaw, "path", "yaw_rate"),
            StateConstraint(rear_slip, "path", "rear_slip_angle"))
