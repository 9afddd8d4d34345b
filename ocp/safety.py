"""What every MPC controller does the same way: argument checks, rate limits, and the
fallback input when its solver does not converge."""

from __future__ import annotations

from typing import Any

import numpy as np

from vehstab._settings import typed
from vehstab.models import Vehicle, paper_vehicle

from .region_table import RegionTable
from .task import DriverRequest, Limits, MPCSettings

__all__ = ["controller_arguments", "rate_limit", "safe_input", "fallback_input", "as_state",
           "step_inputs"]


def controller_arguments(vehicle: Vehicle | None, table: RegionTable | None,
                         settings: MPCSettings | None, what: str
                         ) -> tuple[Vehicle, RegionTable | None, MPCSettings]:
    """Checked ``(vehicle, table, settings)`` of a controller's constructor."""
    vehicle = typed(vehicle, Vehicle, "vehicle", paper_vehicle)
    if not isinstance(vehicle, Vehicle):
        raise TypeError(f"vehicle must be a Vehicle, got {type(vehicle).__name__}")
    settings = typed(settings, MPCSettings, "settings")
    if not isinstance(settings, MPCSettings):
        raise TypeError(f"settings must be MPCSettings, got {type(settings).__name__}")
    if settings.region and table is None:
        raise ValueError(f"table: the region-constrained {what} needs a RegionTable "
                         "(or settings.region = False)")
    if table is not None and not isinstance(table, RegionTable):
        raise TypeError(f"table must be a RegionTable, got {type(table).__name__}")
    return vehicle, table, settings


def rate_limit(u: np.ndarray, u_prev: np.ndarray, limits: Limits, dt: float) -> np.ndarray:
    """``u`` moved at most one control step's rate from ``u_prev`` and into the limits."""
    out = np.asarray(u, float).copy()
    out[0] = np.clip(out[0], u_prev[0] - limits.delta_rate * dt, u_prev[0] + limits.delta_rate
                     * dt)
    out[1] = np.clip(out[1], u_prev[1] - limits.tb_rate * dt, u_prev[1] + limits.tb_rate * dt)
    out[0] = np.clip(out[0], -limits.delta, limits.delta)
    out[1] = np.clip(out[1], 0.0, limits.tb_max)
    return out


def safe_input(x: np.ndarray, request: DriverRequest, u_prev: np.ndarray,
               settings: MPCSettings, table: RegionTable | None) -> np.ndarray:
    """A safe input inside the region: the driver's torque (rate-limited), and the driver's
    steering clipped to 90 % of the region's bound at that torque and the current speed."""
    u = rate_limit(np.array([request.delta, request.Tb]), u_prev, settings.limits, settings.dt)
    if settings.region and table is not None:
        b = 0.9 * float(table(u[1], x[0]))
        u[0] = float(np.clip(u[0], -b, b))
    return u


def fallback_input(plan_u: np.ndarray | None, x: np.ndarray, request: DriverRequest,
                   u_prev: np.ndarray, settings: MPCSettings, table: RegionTable | None
                   ) -> tuple[np.ndarray, np.ndarray, str]:
    """The input when a solve failed: the shifted previous plan's first input, else a safe
    input; rate-limited and, with the region, clipped to its bound. Returns ``(u, new plan,
    kind)`` with kind ``"shifted_plan"`` or ``"safe_input"``."""
    N = settings.horizon
    if plan_u is not None:
        kind = "shifted_plan"
        u = plan_u[min(1, N - 1)].copy()
        plan = np.vstack([plan_u[1:], plan_u[-1:]])
    else:
        kind = "safe_input"
        u = safe_input(x, request, u_prev, settings, table)
        plan = np.tile(u, (N, 1))
    u = rate_limit(u, u_prev, settings.limits, settings.dt)
    if settings.region and table is not None:
        b = float(table(u[1], x[0]))
        u[0] = float(np.clip(u[0], -b, b))
    return u, plan, kind


def step_inputs(x: Any, request: DriverRequest, u_prev: np.ndarray | None,
                settings: MPCSettings
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, float]:
    """What every controller's ``step`` starts from: the checked state, the driver's
    request over the horizon (delta [rad], Tb [N m]), the previous applied input (the
    request at the first step) and the lowest speed [m/s] the horizon can reach (braking
    at 2 m/s^2 at most, not below 1 m/s), which sets the RK4 sub-steps."""
    x = as_state(x)
    N = settings.horizon
    d_req, t_req = request.preview(N)
    up = np.array([request.delta, request.Tb]) if u_prev is None else u_prev
    vx_low = max(x[0] - 2.0 * N * settings.dt, 1.0)
    return x, d_req, t_req, up, vx_low


def as_state(x: Any) -> np.ndarray:
    """The 5-state vector, checked."""
    x = np.asarray(x, float).ravel()
    if x.size != 5 or not np.all(np.isfinite(x)):
        raise ValueError(f"x must be 5 finite numbers (vx, vy, r, wf, wr), got {x!r}")
    return x
