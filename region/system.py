"""The equivalent (frozen-speed) system as a function of its state and *all* its parameters.

``z = (vy, r, wf, wr)`` and ``theta = (vx, delta, Tb, *vehicle parameters)``, names in
:data:`THETA_NAMES`. Every continuation parameter (``Tb``, ``delta``, ``vx``, ``mu``,
``beta``, any vehicle parameter) is one entry of ``theta``, so one CasADi Function with its
exact derivatives serves them all. The equations come from the vehicle's model family
(:func:`vehstab.models.family.family`), not from a copy: the paper's car by default,
CommonRoad's single-track drift car for a
:class:`~vehstab.models.commonroad.CommonRoadVehicle`.

The family of a numeric ``theta`` is read from its length (:func:`theta_family`): the
vehicle vector's layout is the family's, the families' lengths differ (checked), so a
``theta`` can never be evaluated with another family's equations.
"""

from __future__ import annotations

import math
from functools import cache
from typing import Any

import casadi as ca
import numpy as np

from vehstab.models.family import (
    ModelFamily,
    family,
    family_of_p,
    function_suffix,
    is_vehicle,
    vehicle_arg,
)
from vehstab.models.fastcall import FastFunction

__all__ = [
    "front_wheel_speed",
    "polyline_distance",
    "THETA_NAMES",
    "Z_NAMES",
    "theta_names",
    "theta_family",
    "p_family",
    "wheel_radius",
    "theta_vector",
    "theta_index",
    "system_functions",
    "FastSystem",
]

Z_NAMES = ("vy", "r", "wf", "wr")


def theta_names(which: Any = "paper") -> tuple[str, ...]:
    """``("vx", "delta", "Tb")`` and the parameter names of the family ``which`` (a name
    or a vehicle)."""
    return ("vx", "delta", "Tb") + family(which).param_names


#: ``theta``'s names for the paper's car (:func:`theta_names` for any family).
THETA_NAMES: tuple[str, ...] = theta_names("paper")

def theta_family(theta: Any) -> ModelFamily:
    """The model family of ``theta`` (a vector, or columns of one), from its length
    (:func:`vehstab.models.family.family_of_p`)."""
    n = int(np.shape(theta)[0])
    if n < 3:
        raise ValueError(f"theta has {n} entries: (vx, delta, Tb) and a vehicle's vector")
    return family_of_p(range(n - 3))


def p_family(p: Any) -> ModelFamily:
    """The model family of a vehicle vector ``p`` (``theta[3:]``), from its length."""
    return family_of_p(range(int(np.shape(p)[0])))


def _at(theta: Any, name: str) -> Any:
    return theta[3 + theta_family(theta).param_names.index(name)]


def wheel_radius(theta: Any) -> Any:
    """The wheel radius [m] in ``theta``, whatever its family."""
    return _at(theta, theta_family(theta).wheel_radius)


def front_wheel_speed(vy: Any, r: Any, theta: np.ndarray) -> Any:
    """Forward speed of the front wheel centre in its own frame [m/s] (as in every
    family's equations), for wheel-speed guesses:
    ``vx cos(delta) + (vy + lf r) sin(delta)``."""
    vx, delta = theta[0], theta[1]
    lf = _at(theta, theta_family(theta).front_distance)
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


def theta_index(name: str, which: Any = "paper") -> int:
    """Position of a parameter in ``theta`` of the family ``which`` (a name or a vehicle);
    ``ValueError`` naming the allowed names."""
    names = theta_names(which)
    try:
        return names.index(name)
    except ValueError:
        raise ValueError(f"unknown parameter {name!r}; allowed: {', '.join(names)}") from None


def theta_vector(vx: float, delta: float, Tb: float, vehicle: Any = None) -> np.ndarray:
    """``theta`` at frozen speed ``vx`` [m/s], steering ``delta`` [rad] and total braking
    torque ``Tb`` [N m] for ``vehicle`` of any family (default the paper's); checks the
    ranges. The
    vehicle comes last, as ``p`` does everywhere (``theta_vector(vehicle, vx, delta, Tb)``,
    the old order, works for one release with a ``DeprecationWarning``)."""
    if is_vehicle(vx):  # the old argument order
        import warnings

        warnings.warn("theta_vector(vehicle, vx, delta, Tb) is deprecated: call "
                      "theta_vector(vx, delta, Tb, vehicle)", DeprecationWarning, stacklevel=2)
        vx, delta, Tb, vehicle = delta, Tb, vehicle, vx  # type: ignore[assignment]
    vehicle = vehicle_arg(vehicle)
    vx, delta, Tb = float(vx), float(delta), float(Tb)
    if not (0 < vx < math.inf and 0 <= Tb < math.inf and -_HALF_PI < delta < _HALF_PI):
        _check_operating_point(vx, delta, Tb)  # (NaN fails every comparison above)
    p = vehicle.to_vector()
    out = np.empty(3 + p.size)
    out[0] = vx
    out[1] = delta
    out[2] = Tb
    out[3:] = p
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


def system_functions(which: Any = "paper") -> dict[str, ca.Function]:
    """CasADi Functions of the equivalent system of the family ``which`` (a name or a
    vehicle; default the paper's) in ``(z, theta)``.

    ``F: (z, theta) -> f`` (4), ``FJ: (z, theta) -> (f, f_z, f_theta)`` (dense),
    ``Y: (z, theta) -> y`` (slips and forces, :data:`vehstab.models.OUTPUT_NAMES`).
    """
    return _system_functions(family(which).name)


@cache
def _system_functions(name: str) -> dict[str, ca.Function]:
    fam = family(name)
    model = fam.model("equivalent")
    z = ca.SX.sym("z", 4)
    th = ca.SX.sym("theta", 3 + fam.n_p)
    u = th[1:3]
    p = ca.vertcat(th[3:], th[0])  # the equivalent form takes (vehicle..., vx)
    f = model.f(z, u, p)
    d = ca.densify
    tag = function_suffix(name)
    F = ca.Function("F_eq" + tag, [z, th], [d(f)], ["z", "theta"], ["f"])
    FJ = ca.Function("FJ_eq" + tag, [z, th], [d(f), d(ca.jacobian(f, z)), d(ca.jacobian(f, th))],
                     ["z", "theta"], ["f", "f_z", "f_theta"])
    Y = ca.Function("Y_eq" + tag, [z, th], [d(model.outputs(z, u, p))], ["z", "theta"], ["y"])
    return {"F": F, "FJ": FJ, "Y": Y}


class FastSystem:
    """Numeric evaluation of the equivalent system with microsecond call overhead.

    Not thread-safe (owns its buffers); make one per thread or process.

    Parameters
    ----------
    which : str or vehicle, optional
        The model family (default the paper's).
    """

    def __init__(self, which: Any = "paper") -> None:
        self.family = family(which).name
        fns = system_functions(self.family)
        self._F = FastFunction(fns["F"])
        self._FJ = FastFunction(fns["FJ"])

    def f(self, z: Any, theta: Any) -> np.ndarray:
        """Right-hand side ``dz/dt`` (vy' [m/s^2], r' [rad/s^2], wf', wr' [rad/s^2])."""
        return self._F(z, theta)[0]

    def fj(self, z: Any, theta: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(f, df/dz (4x4), df/dtheta (4 x len(theta)))``."""
        return self._FJ(z, theta)
