"""What every MPC controller does the same way: argument checks, rate limits, and the
fallback input when its solver does not converge."""

from __future__ import annotations

import warnings
from typing import Any

import numpy as np

from vehstab.core.settings import typed
from vehstab.models import Vehicle
from vehstab.models.family import vehicle_arg
from vehstab.region.bound import RegionBound, clip_to_bound

from .task import DriverRequest, Fallback, Limits, MPCSettings

__all__ = ["controller_arguments", "rate_limit", "safe_input", "fallback_input", "as_state",
           "step_inputs", "SAFE_SHARE", "brake_cap", "wheel_slips", "KAPPA_LOCK",
           "injected_outcome", "belief_of", "band_for", "cap_road", "usable_iterate",
           "ITERATE_TOL"]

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
    vehicle = vehicle_arg(vehicle)
    settings = typed(settings, MPCSettings, "settings", lambda: MPCSettings.default_for(vehicle))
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


#: Tolerance of :func:`usable_iterate`'s checks: [rad] on the steering, and the same
#: relative share of the torque limits [N m].
ITERATE_TOL = 1e-6


def usable_iterate(u: Any, u_prev: np.ndarray, x: np.ndarray, settings: MPCSettings,
                   bound: RegionBound | None, tb_cap: float, mu: Any = None) -> bool:
    """May the first input ``u = (delta [rad], Tb [N m])`` of an iterate the deadline
    stopped be applied? Yes when it is finite and meets the actuator limits, the lock cap
    ``tb_cap`` [N m], one control step's rates from ``u_prev`` and, with the region, the
    region's bound at its torque and the speed ``x[0]`` on the roads ``mu`` (each within
    :data:`ITERATE_TOL`); otherwise the controller applies its fallback."""
    u = np.asarray(u, float).ravel()
    if u.size != 2 or not np.all(np.isfinite(u)):
        return False
    lim, dt = settings.limits, settings.dt
    tol_d, tol_t = ITERATE_TOL, ITERATE_TOL * lim.tb_max
    ok = (abs(u[0]) <= lim.delta + tol_d and -tol_t <= u[1] <= min(lim.tb_max, tb_cap) + tol_t
          and abs(u[0] - u_prev[0]) <= lim.delta_rate * dt + tol_d
          and abs(u[1] - u_prev[1]) <= lim.tb_rate * dt + tol_t)
    if ok and settings.region and bound is not None:
        d = float(clip_to_bound(bound, u[0], x[0], max(u[1], 0.0), 1.0, mu))
        ok = abs(d - u[0]) <= tol_d
    return bool(ok)


def safe_input(x: np.ndarray, request: DriverRequest, u_prev: np.ndarray,
               settings: MPCSettings, bound: RegionBound | None,
               tb_cap: float | None = None, mu: Any = None) -> np.ndarray:
    """A safe input inside the region: the driver's request rate-limited (the torque also
    within ``tb_cap`` [N m], the lock protection), the steering clipped to
    :data:`SAFE_SHARE` of the region's bound at that torque and the current speed."""
    u = rate_limit(np.array([request.delta, request.Tb]), u_prev, settings.limits, settings.dt)
    if tb_cap is not None:
        u[1] = min(u[1], tb_cap)
    if settings.region and bound is not None:
        u[0] = float(clip_to_bound(bound, u[0], x[0], u[1], SAFE_SHARE, mu))
    return u


def fallback_input(plan_u: np.ndarray | None, x: np.ndarray, request: DriverRequest,
                   u_prev: np.ndarray, settings: MPCSettings, bound: RegionBound | None,
                   plan_age: int = 0, tb_cap: float | None = None, mu: Any = None
                   ) -> tuple[np.ndarray, np.ndarray, Fallback]:
    """The input when a solve failed.

    The previous plan is used only as far as it reaches: ``plan_u`` is the plan as
    shifted to this step, ``plan_age`` the steps since it was solved; while ``plan_age <
    horizon - 1`` its next input is applied. After that, and without a plan, the input is
    the driver's request (:func:`safe_input`): never an old input held for ever. Either way
    the input is rate-limited, its torque kept within ``tb_cap`` [N m] and, with the region,
    its steering clipped to the bound at that torque. Returns ``(u, the plan shifted by one
    step, kind)``."""
    N = settings.horizon
    if plan_u is not None and plan_age < N - 1:
        kind = Fallback.SHIFTED_PLAN
        u = plan_u[min(1, N - 1)].copy()
        plan = np.vstack([plan_u[1:], plan_u[-1:]])
    else:
        kind = Fallback.SAFE_INPUT
        u = safe_input(x, request, u_prev, settings, bound, tb_cap, mu)
        plan = np.tile(u, (N, 1))
    u = rate_limit(u, u_prev, settings.limits, settings.dt)
    if tb_cap is not None:
        u[1] = min(u[1], tb_cap)
    if settings.region and bound is not None:
        u[0] = float(clip_to_bound(bound, u[0], x[0], u[1], 1.0, mu))
    return u, plan, kind


#: Longitudinal slip [-] below which a wheel counts as locking (well past the tyre's peak
#: near -0.14 on the paper car: on the falling side of its curve the wheel runs down to 0).
KAPPA_LOCK = -0.3


def wheel_slips(x: Any, delta: Any, vehicle: Vehicle) -> np.ndarray:
    """Longitudinal slips ``(kappa_f, kappa_r)`` [-] of states ``x = (vx, vy, r, wf, wr)``
    (one row, or one per row) at steering ``delta`` [rad]: the model's own outputs (one
    formula, :func:`vehstab.models.family.vehicle_model`), negative braking, -1 a locked wheel.
    Returns shape ``(2,)`` or ``(n, 2)``."""
    from vehstab.models.family import vehicle_model

    X = np.atleast_2d(np.asarray(x, float))
    d = np.broadcast_to(np.asarray(delta, float), (X.shape[0],))
    U = np.vstack([d, np.zeros(X.shape[0])])
    model = vehicle_model(vehicle, "original")
    y = np.asarray(model.outputs(X.T, U, vehicle.to_vector()), float)  # (n_outputs, n)
    k = y.reshape(-1, X.shape[0])[:2].T
    return k[0] if np.ndim(x) == 1 else k


def brake_cap(x: np.ndarray, u_prev: np.ndarray, vehicle: Vehicle, settings: MPCSettings,
              mu: float | None = None) -> tuple[float, float]:
    """The lock protection: ``(cap over the horizon, cap of this step)`` [N m].

    The cap over the horizon is ``(1 - lock_margin)`` times the rolling-torque limit of the
    road the controller assumes (``vehicle``, or the road ``mu``: the limit scales with
    it), within the actuator's ``tb_max``. While a
    braked wheel is locking (slip below :data:`KAPPA_LOCK`, or stopped), the cap of this
    step releases it as an ABS would: the torque comes down at the actuator's rate until
    the wheel rolls again."""
    lim = settings.limits
    limit = vehicle.rolling_torque_limit if mu is None else vehicle.rolling_torque_limit_on(mu)
    cap = min((1.0 - settings.lock_margin) * limit, lim.tb_max)
    now = cap
    kf, kr = (float(v) for v in wheel_slips(x, float(u_prev[0]), vehicle))
    share = vehicle.front_brake_share
    front_braked, rear_braked = share > 0, share < 1
    if (front_braked and kf < KAPPA_LOCK) or (rear_braked and kr < KAPPA_LOCK):
        now = min(cap, max(float(u_prev[1]) - lim.tb_rate * settings.dt, 0.0))
    return float(cap), float(now)


def step_inputs(x: Any, request: DriverRequest, u_prev: np.ndarray | None,
                settings: MPCSettings, delay: int = 0
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, float]:
    """What every controller's ``step`` starts from: the checked state, the driver's
    request over the horizon (delta [rad], Tb [N m]) from ``delay`` steps on (when the
    command issued now acts), the previous command (the request at the first step) and the
    lowest speed [m/s] the horizon can reach (braking at 2 m/s^2 at most, not below 1 m/s),
    which sets the RK4 sub-steps."""
    x = as_state(x)
    N = settings.horizon
    d_req, t_req = request.preview(N + delay)
    d_req, t_req = d_req[delay:], t_req[delay:]
    up = np.array([request.delta, request.Tb]) if u_prev is None else u_prev
    vx_low = max(x[0] - 2.0 * (N + delay) * settings.dt, 1.0)
    return x, d_req, t_req, up, vx_low


def as_state(x: Any) -> np.ndarray:
    """The 5-state vector, checked."""
    x = np.asarray(x, float).ravel()
    if x.size != 5 or not np.all(np.isfinite(x)):
        raise ValueError(f"x must be 5 finite numbers (vx, vy, r, wf, wr), got {x!r}")
    return x


def injected_outcome(settings: MPCSettings, t: float) -> Any:
    """The outcome an injected fault gives the solve that starts at ``t`` [s] (None: no
    fault acts then)."""
    if not settings.faults:
        return None
    from vehstab.core.outcome import injected_fault

    from .faults import active_fault

    f = active_fault(settings.fault_list, t)
    return None if f is None else injected_fault(f.kind)


def mu_index(vehicle: Any) -> int:
    """Position of the road factor in ``vehicle``'s parameter vector."""
    from vehstab.models.family import family

    return family(vehicle).mu_index


def belief_of(belief: Any, vehicle: Vehicle, u_prev: np.ndarray
              ) -> tuple[float, tuple[float, float], np.ndarray]:
    """``(mu for the model, (lo, hi) band of roads, actual steering and torque)`` from a
    :class:`~vehstab.ocp.task.Belief`, or, without one, the controller's own road and its
    last command."""
    if belief is None:
        return float(vehicle.mu), (float(vehicle.mu), float(vehicle.mu)), \
            np.asarray(u_prev, float).copy()
    lo, hi = belief.mu_band
    actual = np.asarray(u_prev if belief.actuators is None else belief.actuators, float)
    return float(belief.mu), (float(min(lo, belief.mu)), float(max(hi, belief.mu))), \
        actual.copy()


def band_for(bound: RegionBound | None, band: tuple[float, float]) -> Any:
    """The ``mu`` argument of ``bound`` for the band of roads: None for a bound of one road
    (it is the road it was built for), else the band clipped to the roads it holds."""
    if bound is None or bound.mu.size == 1:
        return None
    a, b = bound.mu_range
    lo, hi = min(max(band[0], a), b), max(min(band[1], b), a)
    return (lo, max(hi, lo))


def cap_road(bound: RegionBound | None, lo: float) -> float:
    """The road the brake cap is set for when the controller believes in roads from
    ``lo`` up: the lowest road of the bound that the band reaches down to (the region
    of a road drops to 0 past that road's lock torque, so the cap must lie below the
    lowest road whose bound the controller uses), or ``lo`` for a bound of one road."""
    if bound is None or bound.mu.size == 1:
        return float(lo)
    k = int(np.searchsorted(bound.mu, float(lo) + 1e-12, side="right") - 1)
    return float(bound.mu[max(k, 0)])
