"""The single-track model with braking torque, built symbolically in CasADi.

One set of equations (:func:`vehicle_equations`) serves three forms (:class:`ModelForm`):

``ORIGINAL``
    5 states ``x = (vx, vy, r, wf, wr)``, inputs ``u = (delta, Tb)``, parameters
    ``p`` = the vehicle vector (:func:`~vehstab.models.param_names`). ``FI = 0``.
``EQUIVALENT``
    The frozen-speed D'Alembert system: the inertia force cancels the whole ``vx``
    equation, so ``vx`` is a parameter. 4 states ``x = (vy, r, wf, wr)``, the same
    ``u``, ``p`` = vehicle vector followed by ``vx`` [m/s].
``PAPER``
    The paper's inertia force ``FI = Tb/Re + Fwx(vx0)``: 5 states, ``p`` = vehicle
    vector followed by ``vx0`` [m/s]. It leaves a small ``dvx/dt``.

Each form is a :class:`VehicleModel` holding named CasADi Functions
``f: (x, u, p) -> xdot``, their exact Jacobians, tyre outputs and the wheel-lock
margins. Slips divide by each wheel's own forward speed, guarded below
:data:`V_GUARD`.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass
from functools import cache
from typing import Any

import casadi as ca
import numpy as np

from .parameters import Vehicle, param_names
from .tyre import TYRE_COEFFS, combined_slip

__all__ = [
    "ModelForm",
    "VehicleModel",
    "build_model",
    "vehicle_equations",
    "V_GUARD",
    "OUTPUT_NAMES",
]

#: Forward wheel-centre speed below which the slip definitions use this value [m/s].
V_GUARD = 0.1

#: Names of the rows of :attr:`VehicleModel.outputs`.
OUTPUT_NAMES = (
    "kappa_f", "kappa_r", "alpha_f", "alpha_r",
    "Fxf", "Fyf", "Fxr", "Fyr", "Fwx", "Fwy",
)


class ModelForm(str, enum.Enum):
    """Which system: the original one, the frozen-speed equivalent one, the paper's one."""

    ORIGINAL = "original"
    EQUIVALENT = "equivalent"
    PAPER = "paper"


def _named(p: Any) -> dict[str, Any]:
    names = param_names()
    return {n: p[i] for i, n in enumerate(names)}


def vehicle_equations(vx: Any, vy: Any, r: Any, wf: Any, wr: Any, delta: Any, Tb: Any,
                      p: Any) -> dict[str, Any]:
    """Every term of MODEL.md's equations for one state and input (symbolic or numeric).

    Parameters
    ----------
    vx, vy : expression
        Longitudinal / lateral body velocity [m/s].
    r : expression
        Yaw rate [rad/s].
    wf, wr : expression
        Front / rear wheel spin [rad/s].
    delta : expression
        Front steering angle [rad].
    Tb : expression
        Total braking torque [N m].
    p : vector expression
        Vehicle parameter vector, order of :func:`param_names`.

    Returns
    -------
    dict
        Slips, tyre forces, drag forces and the right-hand sides ``dvx_noFI`` (the vx
        equation without the inertia force), ``dvy``, ``dr``, ``dwf``, ``dwr``, and the
        lock margins ``lock_f``, ``lock_r`` [N m] (spin-up torque of a locked wheel minus
        its brake torque).
    """
    P = _named(p)
    cd, sd = ca.cos(delta), ca.sin(delta)
    vyl = vy + P["lf"] * r
    vxf = vx * cd + vyl * sd
    vyf = -vx * sd + vyl * cd
    vxr = vx
    vyr = vy - P["lr"] * r
    gf = ca.fmax(vxf, V_GUARD)
    gr = ca.fmax(vxr, V_GUARD)
    alpha_f = -ca.atan(vyf / gf)
    alpha_r = -ca.atan(vyr / gr)
    kappa_f = (wf * P["Re"] - vxf) / gf
    kappa_r = (wr * P["Re"] - vxr) / gr
    comb = (P["rx1"], P["rx2"], P["ry1"], P["ry2"])
    cf = [P[f"front.{c}"] for c in TYRE_COEFFS]
    cr = [P[f"rear.{c}"] for c in TYRE_COEFFS]
    Fxf, Fyf = combined_slip(kappa_f, alpha_f, cf, *comb, P["mu"])
    Fxr, Fyr = combined_slip(kappa_r, alpha_r, cr, *comb, P["mu"])
    Fwx = 0.5 * P["rho"] * P["Cair_x"] * P["AL_x"] * vx**2
    Fwy = 0.5 * P["rho"] * P["Cair_y"] * P["AL_y"] * vy * ca.fabs(vy)
    Ff_lat = Fxf * sd + Fyf * cd
    m, beta = P["m"], P["beta"]
    Tbf, Tbr = beta * Tb, (1 - beta) * Tb
    # locked wheel: kappa = -1, same slip angle
    Fxf_lock, _ = combined_slip(-1.0, alpha_f, cf, *comb, P["mu"])
    Fxr_lock, _ = combined_slip(-1.0, alpha_r, cr, *comb, P["mu"])
    return {
        "vxf": vxf, "vyf": vyf, "vxr": vxr, "vyr": vyr,
        "kappa_f": kappa_f, "kappa_r": kappa_r, "alpha_f": alpha_f, "alpha_r": alpha_r,
        "Fxf": Fxf, "Fyf": Fyf, "Fxr": Fxr, "Fyr": Fyr, "Fwx": Fwx, "Fwy": Fwy,
        "dvx_noFI": (Fxf * cd - Fyf * sd + Fxr - Fwx) / m + vy * r,
        "dvy": (Ff_lat + Fyr - Fwy) / m - vx * r,
        "dr": (P["lf"] * Ff_lat - P["lr"] * Fyr) / P["Iz"],
        "dwf": (-P["Re"] * Fxf - Tbf) / P["J"],
        "dwr": (-P["Re"] * Fxr - Tbr) / P["J"],
        "lock_f": -P["Re"] * Fxf_lock - Tbf,
        "lock_r": -P["Re"] * Fxr_lock - Tbr,
    }


@dataclass(frozen=True)
class VehicleModel:
    """One form of the vehicle model as CasADi Functions of ``(x, u, p)``.

    Attributes
    ----------
    form : ModelForm
    x_names, u_names, p_names : tuple of str
        State, input and parameter names, in vector order.
    f : casadi.Function
        ``(x, u, p) -> xdot``.
    jac : casadi.Function
        ``(x, u, p) -> (A, B)``, the exact Jacobians ``df/dx`` and ``df/du``.
    outputs : casadi.Function
        ``(x, u, p) -> y``, rows named by :data:`OUTPUT_NAMES`.
    lock : casadi.Function
        ``(x, u, p) -> m``: lock margins [N m] of the front and rear wheel (positive:
        a locked wheel spins up again).
    wheel_index : tuple of int
        Positions of ``wf`` and ``wr`` in ``x``.
    """

    form: ModelForm
    x_names: tuple[str, ...]
    u_names: tuple[str, ...]
    p_names: tuple[str, ...]
    f: ca.Function
    jac: ca.Function
    outputs: ca.Function
    lock: ca.Function
    wheel_index: tuple[int, int]

    @property
    def n_x(self) -> int:
        return len(self.x_names)

    @property
    def n_p(self) -> int:
        return len(self.p_names)

    def p(self, vehicle: Vehicle, vx: float | None = None, vx0: float | None = None) -> np.ndarray:
        """The parameter vector of this form: the vehicle's, plus ``vx`` or ``vx0`` [m/s]."""
        base = vehicle.to_vector()
        if self.form is ModelForm.EQUIVALENT:
            if vx is None:
                raise ValueError("the equivalent system needs its frozen speed vx [m/s]")
            _check_speed("vx", vx)
            return np.r_[base, float(vx)]
        if self.form is ModelForm.PAPER:
            if vx0 is None:
                raise ValueError("the paper form needs the initial speed vx0 [m/s]")
            _check_speed("vx0", vx0)
            return np.r_[base, float(vx0)]
        return base

    def rhs(self, x: Any, u: Any, p: Any) -> np.ndarray:
        """Numeric ``xdot`` (a 1-D array)."""
        return np.asarray(self.f(x, u, p)).ravel()


def _check_speed(name: str, v: float) -> None:
    if not np.isfinite(v) or v <= 0:
        raise ValueError(f"{name} = {v!r} m/s is outside the allowed range (0, inf)")


@cache
def build_model(form: ModelForm | str = ModelForm.ORIGINAL) -> VehicleModel:
    """Build (once, then cached) the CasADi Functions of one model form."""
    form = ModelForm(form)
    nv = len(param_names())
    u = ca.SX.sym("u", 2)
    delta, Tb = u[0], u[1]
    if form is ModelForm.EQUIVALENT:
        x = ca.SX.sym("x", 4)
        p = ca.SX.sym("p", nv + 1)
        vx = p[nv]
        vy, r, wf, wr = x[0], x[1], x[2], x[3]
        x_names = ("vy", "r", "wf", "wr")
        p_names = param_names() + ("vx",)
        wheel_index = (2, 3)
    else:
        x = ca.SX.sym("x", 5)
        extra = 1 if form is ModelForm.PAPER else 0
        p = ca.SX.sym("p", nv + extra)
        vx, vy, r, wf, wr = x[0], x[1], x[2], x[3], x[4]
        x_names = ("vx", "vy", "r", "wf", "wr")
        p_names = param_names() + (("vx0",) if extra else ())
        wheel_index = (3, 4)
    e = vehicle_equations(vx, vy, r, wf, wr, delta, Tb, p[:nv])
    rest = [e["dvy"], e["dr"], e["dwf"], e["dwr"]]
    if form is ModelForm.ORIGINAL:
        xdot = ca.vertcat(e["dvx_noFI"], *rest)
    elif form is ModelForm.PAPER:
        P = _named(p[:nv])
        vx0 = p[nv]
        fwx0 = 0.5 * P["rho"] * P["Cair_x"] * P["AL_x"] * vx0**2
        FI = Tb / P["Re"] + fwx0
        xdot = ca.vertcat(e["dvx_noFI"] + FI / P["m"], *rest)
    else:
        xdot = ca.vertcat(*rest)
    ins, inn = [x, u, p], ["x", "u", "p"]
    name = form.value
    d = ca.densify  # dense outputs: the same layout for every call path (see fastcall)
    f = ca.Function(f"f_{name}", ins, [d(xdot)], inn, ["xdot"])
    jac = ca.Function(f"jac_{name}", ins, [d(ca.jacobian(xdot, x)), d(ca.jacobian(xdot, u))],
                      inn, ["A", "B"])
    y = ca.vertcat(*[e[n] for n in OUTPUT_NAMES])
    outputs = ca.Function(f"y_{name}", ins, [d(y)], inn, ["y"])
    lock = ca.Function(f"lock_{name}", ins, [d(ca.vertcat(e["lock_f"], e["lock_r"]))], inn,
                       ["m"])
    return VehicleModel(form, x_names, ("delta", "Tb"), p_names, f, jac, outputs, lock,
                        wheel_index)
