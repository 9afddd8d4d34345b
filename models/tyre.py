"""The Magic Formula tyre, pure and combined slip, written once.

Every function here takes CasADi expressions (``SX`` or ``MX``) or plain numbers and
returns the same kind; it is the only place the tyre formula stands. For numbers in
arrays use :func:`tyre_forces`, which evaluates the same expressions through a
CasADi Function, vectorised over the inputs.

Sign conventions (MODEL.md): a positive slip angle ``alpha`` [rad] gives a positive
lateral force; the longitudinal slip ``kappa`` [-] is negative while braking, -1 for a
locked wheel.
"""

from __future__ import annotations

from collections.abc import Sequence
from functools import lru_cache
from typing import Any

import casadi as ca
import numpy as np

__all__ = ["magic_formula", "combined_slip", "tyre_forces", "TYRE_COEFFS"]

#: Order of the 8 per-axle coefficients taken by :func:`combined_slip`.
TYRE_COEFFS = ("Bx", "Cx", "Dx", "Ex", "By", "Cy", "Dy", "Ey")


def magic_formula(s: Any, B: Any, C: Any, D: Any, E: Any, mu: Any = 1.0) -> Any:
    """Pure-slip force ``mu D sin(C atan(B s - E (B s - atan(B s))))`` [N].

    Parameters
    ----------
    s : scalar or CasADi expression
        Slip: ``kappa`` [-] for the longitudinal force, ``alpha`` [rad] for the lateral one.
    B, C, D, E : scalar or CasADi expression
        Stiffness [-], shape [-], peak [N], curvature [-] factors.
    mu : scalar or CasADi expression
        Road adhesion scale [-], multiplies ``D``.
    """
    bs = B * s
    return mu * D * ca.sin(C * ca.atan(bs - E * (bs - ca.atan(bs))))


def combined_slip(
    kappa: Any,
    alpha: Any,
    coeffs: Sequence[Any],
    rx1: Any,
    rx2: Any,
    ry1: Any,
    ry2: Any,
    mu: Any = 1.0,
) -> tuple[Any, Any]:
    """Longitudinal and lateral tyre force with combined slip (cosine weights) [N].

    ``Gx = cos(atan(rx1 cos(atan(rx2 kappa)) alpha))``,
    ``Gy = cos(atan(ry1 cos(atan(ry2 alpha)) kappa))``, ``Fx = Gx Fx0``, ``Fy = Gy Fy0``.

    Parameters
    ----------
    kappa : scalar or CasADi expression
        Longitudinal slip [-].
    alpha : scalar or CasADi expression
        Slip angle [rad].
    coeffs : sequence of 8
        ``Bx, Cx, Dx, Ex, By, Cy, Dy, Ey`` of the axle (see :data:`TYRE_COEFFS`).
    rx1, rx2, ry1, ry2 : scalar or CasADi expression
        Combined-slip coefficients [-].
    mu : scalar or CasADi expression
        Road adhesion scale [-].

    Returns
    -------
    Fx, Fy
        Longitudinal and lateral force [N].
    """
    Bx, Cx, Dx, Ex, By, Cy, Dy, Ey = coeffs
    fx0 = magic_formula(kappa, Bx, Cx, Dx, Ex, mu)
    fy0 = magic_formula(alpha, By, Cy, Dy, Ey, mu)
    # cos(atan(u)) = 1 / sqrt(1 + u^2), exactly: the weights without four atan/cos pairs
    bxa = rx1 / ca.sqrt(1 + (rx2 * kappa) ** 2)
    byk = ry1 / ca.sqrt(1 + (ry2 * alpha) ** 2)
    gx = 1 / ca.sqrt(1 + (bxa * alpha) ** 2)
    gy = 1 / ca.sqrt(1 + (byk * kappa) ** 2)
    return gx * fx0, gy * fy0


@lru_cache(maxsize=1)
def _tyre_function() -> ca.Function:
    k = ca.SX.sym("kappa")
    a = ca.SX.sym("alpha")
    c = ca.SX.sym("c", 8)
    r = ca.SX.sym("r", 4)
    mu = ca.SX.sym("mu")
    fx, fy = combined_slip(k, a, [c[i] for i in range(8)], r[0], r[1], r[2], r[3], mu)
    return ca.Function("tyre", [k, a, c, r, mu], [fx, fy],
                       ["kappa", "alpha", "coeffs", "combined", "mu"], ["Fx", "Fy"])


def tyre_forces(kappa: Any, alpha: Any, vehicle: Any, axle: str = "front",
                pure: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """Numeric tyre forces of a vehicle's axle, broadcast over arrays [N].

    Parameters
    ----------
    kappa, alpha : array_like
        Longitudinal slip [-] and slip angle [rad]; broadcast against each other.
    vehicle : Vehicle
        Supplies the axle's coefficients, the combined-slip coefficients and ``mu``.
    axle : {"front", "rear"}
    pure : bool
        If true, drop the combined-slip weights (``rx* = ry* = 0`` gives ``G = 1``).
    """
    if axle not in ("front", "rear"):
        raise ValueError(f"axle must be 'front' or 'rear', got {axle!r}")
    k, a = np.broadcast_arrays(np.asarray(kappa, float), np.asarray(alpha, float))
    t = getattr(vehicle, axle)
    coeffs = [getattr(t, n) for n in TYRE_COEFFS]
    comb = [0.0] * 4 if pure else [vehicle.rx1, vehicle.rx2, vehicle.ry1, vehicle.ry2]
    if k.size == 0:
        return np.zeros(k.shape), np.zeros(k.shape)
    fx, fy = _tyre_function()(k.reshape(1, -1), a.reshape(1, -1), coeffs, comb, vehicle.mu)
    return np.asarray(fx).reshape(k.shape), np.asarray(fy).reshape(k.shape)
