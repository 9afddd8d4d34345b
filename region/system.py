"""The equivalent (frozen-speed) system as a function of its state and *all* its parameters.

``z = (vy, r, wf, wr)`` and ``theta = (vx, delta, Tb, *vehicle parameters)``, names in
:data:`THETA_NAMES`. Every continuation parameter (``Tb``, ``delta``, ``vx``, ``mu``,
``beta``, any vehicle parameter) is one entry of ``theta``, so one CasADi Function with its
exact derivatives serves them all. The equations come from
:func:`vehstab.models.build_model` (the one model), not from a copy.
"""

from __future__ import annotations

import math
from functools import lru_cache
from typing import Any

import casadi as ca
import numpy as np

from vehstab.models import Vehicle, build_model, param_names
from vehstab.models.fastcall import FastFunction

__all__ = [
    "front_wheel_speed",
    "polyline_distance",
    "THETA_NAMES",
    "Z_NAMES",
    "theta_vector",
    "theta_index",
    "system_functions",
    "FastSystem",
]

Z_NAMES = ("vy", "r", "wf", "wr")
THETA_NAMES: tuple[str, ...] = ("vx", "delta", "Tb") + param_names()


def front_wheel_speed(vy: Any, r: Any, theta: np.ndarray) -> Any:
    """Forward speed of the front wheel centre in its own frame [m/s] (as in
    :func:`vehstab.models.vehicle_equations`), for wheel-speed guesses:
    ``vx cos(delta) + (vy + lf r) sin(delta)``."""
    vx, delta = theta[0], theta[1]
    lf = theta[THETA_NAMES.index("lf")]
    return vx * np.cos(delta) + (np.asarray(vy) + lf * np.asarray(r)) * np.sin(delta)


def polyline_distance(P: np.ndarray, y: np.ndarray) -> float:
    """Distance from the point ``y`` to the polyline through the rows of ``P``."""
    P = np.atleast_2d(P)
    if P.shape[0] == 1:
        return float(np.linalg.norm(P[0] - y))
    a, d = P[:-1], np.diff(P, axis=0)
    t = np.clip(np.einsum("ij,ij->i", y - a, d) / np.maximum(np.einsum("ij,ij->i", d, d),
                                                             1e-300), 0, 1)
    return float(np.linalg.norm(a + t[:, None] * d - y, axis=1).min())


def theta_index(name: str) -> int:
    """Position of a parameter in ``theta``; ``ValueError`` naming the allowed names."""
    try:
        return THETA_NAMES.index(name)
    except ValueError:
        raise ValueError(f"unknown parameter {name!r}; allowed: {', '.join(THETA_NAMES)}") from None


def theta_vector(vx: float, delta: float, Tb: float, vehicle: Vehicle | None = None
                 ) -> np.ndarray:
    """``theta`` at frozen speed ``vx`` [m/s], steering ``delta`` [rad] and total braking
    torque ``Tb`` [N m] for ``vehicle`` (default the paper's); checks the ranges. The
    vehicle comes last, as ``p`` does everywhere (``theta_vector(vehicle, vx, delta, Tb)``,
    the old order, works for one release with a ``DeprecationWarning``)."""
    if isinstance(vx, Vehicle):  # the old argument order
        import warnings

        warnings.warn("theta_vector(vehicle, vx, delta, Tb) is deprecated: call "
                      "theta_vector(vx, delta, Tb, vehicle)", DeprecationWarning, stacklevel=2)
        vx, delta, Tb, vehicle = delta, Tb, vehicle, vx  # type: ignore[assignment]
    if vehicle is None:
        from vehstab.models import paper_vehicle

        vehicle = paper_vehicle()
    vx, delta, Tb = float(vx), float(delta), float(Tb)
    if not (0 < vx < math.inf and 0 <= Tb < math.inf and -_HALF_PI < delta < _HALF_PI):
        _check_operating_point(vx, delta, Tb)  # (NaN fails every comparison above)
    out = np.empty(len(THETA_NAMES))
    out[0] = vx
    out[1] = delta
    out[2] = Tb
    out[3:] = vehicle.to_vector()
    return out


_HALF_PI = math.pi / 2


def _check_operating_point(vx: float, delta: float, Tb: float) -> None:
    """Raise the ``ValueError`` that names the first of ``vx, delta, Tb`` out of range."""
    for name, val in (("vx", vx), ("delta", delta), ("Tb", Tb)):
        if not math.isfinite(val):
            raise ValueError(f"{name} = {val!r} must be finite")
    if vx <= 0:
        raise ValueError(f"vx = {vx!r} m/s is outside the allowed range (0, inf)")
    if Tb < 0:
        raise ValueError(f"Tb = {Tb!r} N m is outside the allowed range [0, inf)")
    if abs(delta) >= _HALF_PI:
        raise ValueError(f"delta = {delta!r} rad is outside the allowed range (-pi/2, pi/2)")


@lru_cache(maxsize=1)
def system_functions() -> dict[str, ca.Function]:
    """CasADi Functions of the equivalent system in ``(z, theta)``.

    ``F: (z, theta) -> f`` (4), ``FJ: (z, theta) -> (f, f_z, f_theta)`` (dense),
    ``Y: (z, theta) -> y`` (slips and forces, :data:`vehstab.models.OUTPUT_NAMES`).
    """
    model = build_model("equivalent")
    z = ca.SX.sym("z", 4)
    th = ca.SX.sym("theta", len(THETA_NAMES))
    u = th[1:3]
    p = ca.vertcat(th[3:], th[0])  # the equivalent form takes (vehicle..., vx)
    f = model.f(z, u, p)
    d = ca.densify
    F = ca.Function("F_eq", [z, th], [d(f)], ["z", "theta"], ["f"])
    FJ = ca.Function("FJ_eq", [z, th], [d(f), d(ca.jacobian(f, z)), d(ca.jacobian(f, th))],
                     ["z", "theta"], ["f", "f_z", "f_theta"])
    Y = ca.Function("Y_eq", [z, th], [d(model.outputs(z, u, p))], ["z", "theta"], ["y"])
    return {"F": F, "FJ": FJ, "Y": Y}


class FastSystem:
    """Numeric evaluation of the equivalent system with microsecond call overhead.

    Not thread-safe (owns its buffers); make one per thread or process.
    """

    def __init__(self) -> None:
        fns = system_functions()
        self._F = FastFunction(fns["F"])
        self._FJ = FastFunction(fns["FJ"])

    def f(self, z: Any, theta: Any) -> np.ndarray:
        """Right-hand side ``dz/dt`` (vy' [m/s^2], r' [rad/s^2], wf', wr' [rad/s^2])."""
        return self._F(z, theta)[0]

    def fj(self, z: Any, theta: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(f, df/dz (4x4), df/dtheta (4 x len(theta)))``."""
        return self._FJ(z, theta)
