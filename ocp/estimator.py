"""An extended Kalman filter on the CasADi model: the state a controller on a real car has.

Estimated: ``z = (vx, vy, r, wf, wr, b, mu)`` — the vehicle's five states, the gyro's bias
[rad/s] and the road's adhesion mu [-]. Measured (:mod:`vehstab.models.sensors`): the gyro
``r + b``, the specific forces ``ax, ay``, both wheel speeds, and the actual steering angle
and brake torque, which drive the prediction as its inputs. ``vy`` and ``mu`` are never
measured.

Prediction: the model's RK4 map over the control step (sub-steps for the stiff wheel modes,
as the controllers' own), ``b`` and ``mu`` held (random walks), with the exact Jacobian of
that map (CasADi) and the noise of the measured inputs carried through it. A wheel whose
predicted speed reaches 0 is in the plant's lock mode: its speed is held at 0 and decoupled,
as the hybrid plant does. Update: the measurement model's exact Jacobian, Joseph form. One
step (prediction and update) is one CasADi Function, compiled to C where a compiler is
present.

**When mu is not observable.** Mu scales every tyre force (the Magic Formula's ``mu D``),
so straight running at constant speed, with no tyre force, says nothing about it. In a
gentle steady turn the tyres are in their linear range, where mu enters only as a product
with the slip angles, and those hang on ``vy``, which is not measured: the measurements
tell mu from ``vy`` only through the car's understeer (the difference between the steering
angle and the kinematic steering ``L r / vx``), which is small there, so mu is weakly
observable (measured: in the brake-in-turn's first second, a steady turn at 0.7 of the
region's limit on mu 0.3 with the filter told 1.0, the estimate stays at 0.98-1.0). Near
a tyre's peak (braking, a turn close to the limit) the force saturates at ``mu D`` and
pins mu. Then the estimate holds and its variance grows
only by its random walk (``q_mu`` per second, from ``mu0_std``), so the band ``mu_hat +- 2
sigma`` the controllers use is not widened to every road: it is the prior's claim (a
dry road unless the tyres say otherwise), as a wide prior would cost every dry-road run
its steering. This is safe as far as the region goes because the region's boundary lies
where the tyres saturate: a car whose tyres are in their linear range is away from it,
and once they approach their peaks mu becomes observable (the estimate reaches a mu 0.3
road within 0.3-0.5 s of the brakes going on). The band is the filter's linearised two
sigma, not a guarantee: in that transition the true mu was up to 7 sigma from the
estimate (measured over mu 0.3-1.0 roads with noise). The band is clipped to the roads the
controllers' bound covers.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from functools import lru_cache
from typing import Any

import casadi as ca
import numpy as np

from vehstab.core.settings import check_keys, typed
from vehstab.models import Vehicle
from vehstab.models.family import family, function_suffix, vehicle_arg
from vehstab.models.sensors import SensorSettings, specific_forces

from .discretize import rk4_substeps, substeps

__all__ = ["EKFSettings", "EKF", "Estimate", "STATE_NAMES"]

STATE_NAMES = ("vx", "vy", "r", "wf", "wr", "gyro_bias", "mu")


@dataclass(frozen=True)
class EKFSettings:
    """Tuning of the EKF.

    Attributes
    ----------
    mu0, mu0_std : float
        Initial mu estimate and its standard deviation [-] (default 1.0 and 0.1).
    q_mu : float
        Random-walk intensity of mu [1/s] (variance added per second; default 0.01: the
        estimate follows a road that drops from 1.0 to 0.4 within about 0.2 s while the
        car brakes in a turn, with a noise of about 0.02 once it has).
    q_bias : float
        Random-walk intensity of the gyro bias [(rad/s)^2/s] (default 1e-8).
    q_states : tuple of float
        Model-error intensity of (vx, vy, r, wf, wr) per second, in their units squared
        (default small: the model is the plant's; the measured inputs' noise is carried
        separately).
    mu_range : (float, float)
        Bounds of the mu estimate [-] (default 0.05 to 1.5).
    sensors : SensorSettings
        The noise the filter assumes (default: the sensors' defaults).
    compiled : {"auto", "compiled", "interpreted"}
        How the step Function runs (``auto``: compiled where a C compiler is present).
    """

    mu0: float = 1.0
    mu0_std: float = 0.1
    q_mu: float = 0.01
    q_bias: float = 1e-8
    q_states: tuple[float, ...] = (1e-4, 1e-3, 1e-4, 1.0, 1.0)
    mu_range: tuple[float, float] = (0.05, 1.5)
    sensors: SensorSettings = dataclasses.field(default_factory=SensorSettings)
    compiled: str = "auto"

    def __post_init__(self) -> None:
        for name in ("mu0", "mu0_std", "q_mu", "q_bias"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or \
                    not (math.isfinite(v) and v >= 0):
                raise ValueError(f"EKFSettings.{name} = {v!r} is outside the allowed range "
                                 "[0, inf)")
        if len(self.q_states) != 5 or any(not (q >= 0) for q in self.q_states):
            raise ValueError("EKFSettings.q_states must be 5 numbers >= 0")
        lo, hi = self.mu_range
        if not (0 < lo < hi) or not (lo <= self.mu0 <= hi):
            raise ValueError(f"EKFSettings.mu_range = {self.mu_range!r} must hold mu0 and "
                             "satisfy 0 < lo < hi")
        if self.compiled not in ("auto", "compiled", "interpreted"):
            raise ValueError(f"EKFSettings.compiled = {self.compiled!r} must be 'auto', "
                             "'compiled' or 'interpreted'")
        object.__setattr__(self, "q_states", tuple(float(q) for q in self.q_states))
        object.__setattr__(self, "mu_range", (float(lo), float(hi)))

    def to_dict(self) -> dict[str, Any]:
        d = dataclasses.asdict(self)
        d["q_states"], d["mu_range"] = list(self.q_states), list(self.mu_range)
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> EKFSettings:
        d = check_keys(cls, d, "EKF")
        if isinstance(d.get("sensors"), dict):
            d["sensors"] = SensorSettings.from_dict(d["sensors"])
        for k in ("q_states", "mu_range"):
            if k in d:
                d[k] = tuple(d[k])
        return cls(**d)


@dataclass(frozen=True)
class Estimate:
    """What the estimator knows after a step.

    Attributes
    ----------
    x : ndarray (5,)
        ``(vx, vy, r, wf, wr)`` [m/s, m/s, rad/s, rad/s, rad/s].
    gyro_bias : float [rad/s]
    mu, mu_std : float
        Road adhesion [-] and its standard deviation.
    std : ndarray (7,)
        Standard deviations of every estimated state (:data:`STATE_NAMES`).
    """

    x: np.ndarray
    gyro_bias: float
    mu: float
    mu_std: float
    std: np.ndarray

    def mu_band(self, k: float = 2.0) -> tuple[float, float]:
        """``(mu - k sigma, mu + k sigma)``."""
        return self.mu - k * self.mu_std, self.mu + k * self.mu_std


@lru_cache(maxsize=16)
def _step_function(dt: float, n_sub: int, sensors: tuple[float, ...], q: tuple[float, ...],
                   mu_lo: float, mu_hi: float, fam: str = "paper") -> ca.Function:
    """``(z, P, u, u_now, y, p) -> (z+, P+, innovation)``: one prediction over the step
    under the input ``u`` and the update with the measurements ``y`` taken under
    ``u_now``, on the model family ``fam``."""
    model = family(fam).model("original")
    _MU = family(fam).mu_index
    z = ca.SX.sym("z", 7)
    P = ca.SX.sym("P", 7, 7)
    u = ca.SX.sym("u", 2)
    un = ca.SX.sym("u_now", 2)
    y = ca.SX.sym("y", 5)
    p = ca.SX.sym("p", model.n_p)
    x, b, mu = z[:5], z[5], z[6]
    pm = ca.vertcat(p[:_MU], mu, p[_MU + 1:])
    xk = rk4_substeps(lambda xx: model.f(xx, u, pm), x, dt, n_sub)
    zp = ca.vertcat(xk, b, mu)
    A = ca.jacobian(zp, z)
    Bu = ca.jacobian(zp, u)
    # the lock mode: a wheel whose predicted speed reaches 0 is held there, decoupled
    rows = []
    for i in range(7):
        row = A[i, :]
        if i in (3, 4):
            locked = zp[i] <= 0
            row = ca.if_else(locked, ca.DM.zeros(1, 7), row)
        rows.append(row)
    A = ca.vertcat(*rows)
    wf = ca.fmax(zp[3], 0.0)
    wr = ca.fmax(zp[4], 0.0)
    zp = ca.vertcat(zp[0], zp[1], zp[2], wf, wr, zp[5], ca.fmin(ca.fmax(zp[6], mu_lo), mu_hi))
    s = np.asarray(sensors, float)  # gyro, accel, wheel, steer, brake
    Ru = ca.diag(ca.DM([s[3] ** 2, s[4] ** 2]))
    Q = ca.diag(ca.DM(list(q))) * dt + Bu @ Ru @ Bu.T
    Pp = A @ P @ A.T + Q
    Pp = 0.5 * (Pp + Pp.T)
    # measurement: its model and exact Jacobian at the predicted state
    zs = ca.SX.sym("zs", 7)
    ps = ca.vertcat(p[:_MU], zs[6], p[_MU + 1:])
    ax, ay = specific_forces(zs[:5], un, ps)
    hs = ca.vertcat(zs[2] + zs[5], ax, ay, zs[3], zs[4])
    hfun = ca.Function("h", [zs, un, p], [hs, ca.jacobian(hs, zs)])
    hz, H = hfun(zp, un, p)
    R = ca.diag(ca.DM([max(s[0], 1e-4) ** 2, max(s[1], 1e-3) ** 2, max(s[1], 1e-3) ** 2,
                       max(s[2], 1e-3) ** 2, max(s[2], 1e-3) ** 2]))
    S = H @ Pp @ H.T + R
    K = ca.mtimes(Pp @ H.T, ca.inv(S))
    nu = y - hz
    zn = zp + K @ nu
    zn = ca.vertcat(zn[0], zn[1], zn[2], ca.fmax(zn[3], 0.0), ca.fmax(zn[4], 0.0), zn[5],
                    ca.fmin(ca.fmax(zn[6], mu_lo), mu_hi))
    IKH = ca.DM.eye(7) - K @ H
    Pn = IKH @ Pp @ IKH.T + K @ R @ K.T
    Pn = 0.5 * (Pn + Pn.T)
    return ca.Function(f"ekf_step_{n_sub}{function_suffix(fam)}", [z, P, u, un, y, p], [zn, Pn, nu],
                       ["z", "P", "u", "u_now", "y", "p"], ["z_next", "P_next", "innovation"])


class EKF:
    """The extended Kalman filter (module docstring) for ``vehicle`` at step ``dt`` [s].

    ``start(y)`` initialises it from the first measurements; ``step(y)`` takes one step's
    measurements (:data:`vehstab.models.sensors.SENSOR_NAMES`) and returns the
    :class:`Estimate`.
    """

    def __init__(self, vehicle: Vehicle | None = None, dt: float = 0.02,
                 settings: EKFSettings | None = None) -> None:
        self.vehicle = vehicle_arg(vehicle)
        self.settings = typed(settings, EKFSettings, "settings")
        if not (isinstance(dt, (int, float)) and 0 < dt <= 0.1):
            raise ValueError(f"dt = {dt!r} s is outside the allowed range (0, 0.1]")
        self.dt = float(dt)
        self.p = self.vehicle.to_vector()
        self.z: np.ndarray | None = None
        self.P: np.ndarray | None = None
        self._fns: dict[int, Any] = {}
        self.last_step_s = float("nan")

    def _fn(self, n_sub: int) -> Any:
        if n_sub not in self._fns:
            st = self.settings
            fn = _step_function(self.dt, n_sub, tuple(float(v) for v in np.r_[
                st.sensors.gyro, st.sensors.accel, st.sensors.wheel, st.sensors.steer,
                st.sensors.brake]), tuple([*st.q_states, st.q_bias, st.q_mu]),
                *st.mu_range, family(self.vehicle).name)
            from vehstab.models.codegen import compile_function, have_compiler
            from vehstab.models.fastcall import FastFunction

            if st.compiled == "compiled" or (st.compiled == "auto" and have_compiler()):
                fn = compile_function(fn, "-O2")
            self._fns[n_sub] = FastFunction(fn)
        return self._fns[n_sub]

    def start(self, y: Any, u: Any = None) -> Estimate:
        """Initial estimate from the first measurements: the speed from the rear wheel; the
        lateral velocity and yaw rate of the model's steady state at the measured steering
        and torque on the road ``mu0`` when one exists near the gyro's yaw rate (a car
        starts a run in a steady state or in straight running), else none and the gyro's;
        ``mu0`` with ``mu0_std``."""
        y = np.asarray(y, float)
        st = self.settings
        vx = max(float(y[4]) * self.vehicle.Re, 1.0)
        vy, r = 0.0, float(y[0])
        try:
            from vehstab.region import solve_equilibrium

            car = self.vehicle.with_values({"mu": st.mu0})
            e = solve_equilibrium(vx, float(y[5]), max(float(y[6]), 0.0), car,
                                  guess=[0.0, r, y[3], y[4]])
            if abs(e.r - r) <= 3 * max(st.sensors.gyro, 1e-3) + st.sensors.gyro_bias_max:
                vy, r = e.vy, e.r
        except (ValueError, RuntimeError):  # no steady state there: straight-running guess
            pass
        self.z = np.array([vx, vy, r, max(y[3], 0.0), max(y[4], 0.0), 0.0, st.mu0])
        self._u = np.array([y[5], max(float(y[6]), 0.0)])
        sd = np.array([0.5, 0.5, 0.02, 1.0, 1.0, max(st.sensors.gyro_bias_max, 1e-4),
                       st.mu0_std])
        self.P = np.diag(sd ** 2)
        return self.estimate()

    def step(self, y: Any) -> Estimate:
        """One prediction over the step and the update with its measurements ``y``. The
        prediction's input is the mean of the measured actual steering and brake torque at
        the step's two ends (the actuators move during it); the update's, the measured
        ones now."""
        import time

        if self.z is None:
            return self.start(y)
        t0 = time.perf_counter()
        y = np.asarray(y, float)
        u_now = np.array([y[5], max(float(y[6]), 0.0)])
        u = 0.5 * (self._u + u_now)
        self._u = u_now
        n_sub = substeps(self.dt, max(self.z[0], 1.0),
                         wheel_rate=family(self.vehicle).wheel_rate(self.vehicle))
        zn, Pn, _ = self._fn(n_sub)(self.z, self.P, u, u_now, y[:5], self.p)
        zn = np.asarray(zn, float).ravel()
        Pn = np.asarray(Pn, float).reshape(7, 7)
        if np.all(np.isfinite(zn)) and np.all(np.isfinite(Pn)):
            self.z, self.P = zn, Pn
        self.last_step_s = time.perf_counter() - t0
        return self.estimate()

    def estimate(self) -> Estimate:
        assert self.z is not None and self.P is not None
        sd = np.sqrt(np.maximum(np.diag(self.P), 0.0))
        return Estimate(self.z[:5].copy(), float(self.z[5]), float(self.z[6]), float(sd[6]),
                        sd)
