"""What a car measures: a yaw-rate gyro, two accelerometers, two wheel-speed sensors, the
steering angle and the brake torque, sampled at the control rate, with seeded noise.

The measurement vector ``y`` (:data:`SENSOR_NAMES`):

``r_gyro``   yaw rate [rad/s] plus the gyro's constant bias, white noise 0.005 rad/s
``ax, ay``   specific force along the body x and y axes [m/s^2] (what an accelerometer
             feels: the tyre and drag forces over the mass), white noise 0.1 m/s^2
``wf, wr``   wheel speeds [rad/s], white noise 0.3 rad/s
``delta``    the actual (actuator) steering angle [rad], white noise 1e-3 rad
``Tb``       the actual brake torque [N m], white noise 5 N m

The lateral velocity and the road's adhesion are never measured. The gyro's bias is drawn
once per run, uniformly in ``[-bias_max, bias_max]``; every draw comes from one NumPy
generator seeded by ``seed``, so the same seed gives the same measurements.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from vehstab.core.settings import check_keys

__all__ = ["SensorSettings", "Sensors", "SENSOR_NAMES", "specific_forces"]

SENSOR_NAMES = ("r_gyro", "ax", "ay", "wf", "wr", "delta", "Tb")


@dataclass(frozen=True)
class SensorSettings:
    """Noise of the sensors (standard deviations, SI units; 0 switches a noise off).

    Attributes
    ----------
    gyro : float
        Yaw-rate white noise [rad/s] (default 0.005).
    gyro_bias_max : float
        Largest constant gyro bias [rad/s] (default 0.01; drawn uniformly per run).
    accel : float
        Accelerometer white noise [m/s^2] (default 0.1).
    wheel : float
        Wheel-speed white noise [rad/s] (default 0.3).
    steer : float
        Steering-angle white noise [rad] (default 1e-3).
    brake : float
        Brake-torque white noise [N m] (default 5).
    seed : int
        Seed of the noise generator (default 0).
    """

    gyro: float = 0.005
    gyro_bias_max: float = 0.01
    accel: float = 0.1
    wheel: float = 0.3
    steer: float = 1e-3
    brake: float = 5.0
    seed: int = 0

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if f.name == "seed":
                if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < 0:
                    raise ValueError(f"SensorSettings.seed = {v!r} must be an integer >= 0")
                continue
            if isinstance(v, bool) or not isinstance(v, (int, float)) or \
                    not (math.isfinite(v) and 0.0 <= v <= 1e3):
                raise ValueError(f"SensorSettings.{f.name} = {v!r} is outside the allowed "
                                 "range [0, 1000]")

    @classmethod
    def none(cls, seed: int = 0) -> SensorSettings:
        """Exact measurements (no noise, no bias)."""
        return cls(0.0, 0.0, 0.0, 0.0, 0.0, 0.0, seed)

    @property
    def std(self) -> np.ndarray:
        """White-noise standard deviations in :data:`SENSOR_NAMES` order."""
        return np.array([self.gyro, self.accel, self.accel, self.wheel, self.wheel,
                         self.steer, self.brake])

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> SensorSettings:
        return cls(**check_keys(cls, d, "sensor"))


def specific_forces(x: Any, u: Any, p: Any) -> tuple[Any, Any]:
    """``(ax, ay)`` [m/s^2]: the specific force along the body axes at state ``x``, input
    ``u``, parameters ``p`` (numpy or CasADi): ``ax = dvx/dt - vy r``, ``ay = dvy/dt +
    vx r``, the force over the mass, from the model's own right-hand side (one formula;
    the model family is ``p``'s)."""
    from .family import family_of_p

    f = family_of_p(p).model("original").f(x, u, p)
    return f[0] - x[1] * x[2], f[1] + x[0] * x[2]


class Sensors:
    """The sensors of one run (their noise and bias drawn from ``settings.seed``)."""

    def __init__(self, settings: SensorSettings | None = None) -> None:
        self.settings = settings or SensorSettings()
        self.rng = np.random.default_rng(self.settings.seed)
        b = self.settings.gyro_bias_max
        self.gyro_bias = float(self.rng.uniform(-b, b)) if b > 0 else 0.0
        self._f = None

    def _forces(self, x: np.ndarray, a: np.ndarray, p: np.ndarray) -> np.ndarray:
        if self._f is None:
            import casadi as ca

            from .fastcall import FastFunction

            xs, us, ps = ca.SX.sym("x", 5), ca.SX.sym("u", 2), ca.SX.sym("p", p.size)
            self._f = FastFunction(ca.Function("specific_forces", [xs, us, ps],
                                               [ca.vertcat(*specific_forces(xs, us, ps))]))
        return np.asarray(self._f(x, a, p)[0], float).ravel()

    def measure(self, x: Any, a: Any, p: Any) -> np.ndarray:
        """The measurements :data:`SENSOR_NAMES` of the plant state ``x`` (vx, vy, r, wf,
        wr) under the applied input ``a`` (actual steering [rad], brake torque [N m]) with
        the plant's parameters ``p``."""
        x = np.asarray(x, float)[:5]
        a = np.asarray(a, float)
        p = np.asarray(p, float)
        ax, ay = self._forces(x, a, p)
        clean = np.array([x[2] + self.gyro_bias, ax, ay, x[3], x[4], a[0], a[1]])
        return clean + self.settings.std * self.rng.standard_normal(clean.size)
