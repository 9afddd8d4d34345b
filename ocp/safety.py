"""What every MPC controller does the same way: argument checks, rate limits, and the
fallback input when its solver does not converge."""

from __future__ import annotations

import warnings
from typing import Any

import numpy as np

from vehstab.core.settings import typed
from vehstab.models import Vehicle, paper_vehicle
from vehstab.region.bound import RegionBound, clip_to_bound

from .task import DriverRequest, Fallback, Limits, MPCSettings

__all__ = ["controller_arguments", "rate_limit", "safe_input", "fallback_input", "as_state",
           "step_inputs", "SAFE_SHARE"]

#: Share of the region's bound a safe input's steering may use (a margin for the speed and
#: torque changing within the step).
SAFE_SHARE = 0.9


def as_bound(bound: Any, name: str = "bound") -> RegionBound | None:
    """``bound`` checked to be a RegionBound (a deprecated ``RegionTable`` is unwrapped)."""
    if bound is None:
        return None
    inner = getattr(bound, "bound", None)
    if isinstance(inner, RegionBound):  # the deprecated RegionTable wrapper
        return inner
    if not isinstance(bound, RegionBound):
        raise TypeError(f"{name} must be a RegionBound, got {type(bound).__name__}")
    return bound


def controller_arguments(vehicle: Vehicle | None, bound: RegionBound | None,
                         settings: MPCSettings | None, what: str, table: Any = None
                         ) -> tuple[Vehicle, RegionBound | None, MPCSettings]:
    """Checked ``(vehicle, bound, settings)`` of a controller's constructor (``table=`` is
    the deprecated name of ``bound=``)."""
    if table is not None:
        warnings.warn(f"{what}(table=...) is deprecated: pass bound=... (a RegionBound); the "
                      "old name goes in the next release", DeprecationWarning, stacklevel=3)
        if bound is not None:
            raise TypeError("give bound= or the deprecated table=, not both")
        bound = table
    vehicle = typed(vehicle, Vehicle, "vehicle", paper_vehicle)
    settings = typed(settings, MPCSettings, "settings")
    bound = as_bound(bound)
    if settings.region and bound is None:
        raise ValueError(f"bound: the region-constrained {what} needs a RegionBound "
                         "(or settings.region = False)")
    return vehicle, bound, settings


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
               settings: MPCSettings, bound: RegionBound | None) -> np.ndarray:
    """A safe input inside the region: the driver's torque (rate-limited), and the driver's
    steering clipped to :data:`SAFE_SHARE` of the region's bound at that torque and the
    current speed."""
    u = rate_limit(np.array([request.delta, request.Tb]), u_prev, settings.limits, settings.dt)
    if settings.region and bound is not None:
        u[0] = float(clip_to_bound(bound, u[0], x[0], u[1], SAFE_SHARE))
    return u


def fallback_input(plan_u: np.ndarray | None, x: np.ndarray, request: DriverRequest,
                   u_prev: np.ndarray, settings: MPCSettings, bound: RegionBound | None
                   ) -> tuple[np.ndarray, np.ndarray, Fallback]:
    """The input when a solve failed: the shifted previous plan's first input, else a safe
    input; rate-limited and, with the region, clipped to its bound. Returns ``(u, new plan,
    kind)``."""
    N = settings.horizon
    if plan_u is not None:
        kind = Fallback.SHIFTED_PLAN
        u = plan_u[min(1, N - 1)].copy()
        plan = np.vstack([plan_u[1:], plan_u[-1:]])
    else:
        kind = Fallback.SAFE_INPUT
        u = safe_input(x, request, u_prev, settings, bound)
        plan = np.tile(u, (N, 1))
    u = rate_limit(u, u_prev, settings.limits, settings.dt)
    if settings.region and bound is not None:
        u[0] = float(clip_to_bound(bound, u[0], x[0], u[1]))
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
