"""Discrete-time vehicle models for the OCPs: ``(x, u, p) -> x_next`` CasADi Functions.

``rk4``
    Explicit Runge-Kutta 4 with ``n_sub`` equal sub-steps. The wheel modes are stiff, with
    an eigenvalue near ``-1136 / vx`` 1/s (about -400 1/s at 3 m/s), and RK4 is stable on
    the negative real axis only up to ``h |lambda| = 2.78``, so :func:`substeps` scales the
    number of sub-steps with ``1 / vx``.
``collocation``
    CasADi's collocation integrator (Radau IIA, implicit, A-stable) over the step: the
    reference for the explicit scheme and the choice at very low speed.

Both serve every model form: ``"original"`` (5 states, vx falling) and ``"equivalent"``
(frozen speed, ``p`` ends with vx).
"""

from __future__ import annotations

import math
from functools import cache
from typing import Any

import casadi as ca

from vehstab.models import ModelForm
from vehstab.models.family import family
from vehstab.models.family import function_suffix as _tag

__all__ = ["substeps", "rk4_step", "rk4_substeps", "actuated_rk4_step", "collocation_step",
           "discrete_step",
           "WHEEL_RATE"]

#: Magnitude of the stiff wheel eigenvalue times speed, ``|lambda| vx`` [m/s^2], with a
#: margin over the -1136/vx of MODEL.md (slips off zero raise it a little).
WHEEL_RATE = 1400.0


def substeps(h: float, vx: float, safety: float = 2.0, wheel_rate: float = WHEEL_RATE
             ) -> int:
    """RK4 sub-steps over a step of ``h`` [s] at speed ``vx`` [m/s]: the smallest power of
    two with ``(h / n) * wheel_rate / vx <= safety`` (powers of two: few distinct graphs).
    ``wheel_rate`` [m/s^2]: the vehicle family's
    (:attr:`~vehstab.models.family.ModelFamily.wheel_rate`; default the paper car's)."""
    if not (h > 0 and math.isfinite(h)):
        raise ValueError(f"h = {h!r} s is outside the allowed range (0, inf)")
    v = max(float(vx), 0.5)
    need = h * float(wheel_rate) / (v * safety)
    n = 1
    while n < need:
        n *= 2
    return n


@cache
def rk4_step(form: ModelForm | str, h: float, n_sub: int, fam: str = "paper") -> ca.Function:
    """``F(x, u, p) -> x_next``: RK4 over ``h`` [s] in ``n_sub`` sub-steps (input held), of
    the model family ``fam``."""
    if not (isinstance(n_sub, int) and n_sub >= 1):
        raise ValueError(f"n_sub = {n_sub!r} must be an integer >= 1")
    model = family(fam).model(form)
    x = ca.SX.sym("x", model.n_x)
    u = ca.SX.sym("u", 2)
    p = ca.SX.sym("p", model.n_p)
    xk = rk4_substeps(lambda xx: model.f(xx, u, p), x, h, n_sub)
    return ca.Function(f"rk4_{model.form.value}_{n_sub}{_tag(fam)}", [x, u, p], [xk],
                       ["x", "u", "p"],
                       ["x_next"])


def rk4_substeps(f: Any, x: Any, h: float, n_sub: int) -> Any:
    """``n_sub`` classic RK4 steps of ``h / n_sub`` [s] of ``dx/dt = f(x)`` from ``x`` (CasADi
    expressions): the one RK4 formula of the controllers' and the estimator's models."""
    hs = h / n_sub
    xk = x
    for _ in range(n_sub):
        k1 = f(xk)
        k2 = f(xk + 0.5 * hs * k1)
        k3 = f(xk + 0.5 * hs * k2)
        k4 = f(xk + hs * k3)
        xk = xk + hs / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
    return xk


@cache
def actuated_rk4_step(h: float, n_sub: int, tau_steer: float, tau_brake: float,
                      fam: str = "paper") -> ca.Function:
    """``F(x, c, p) -> x_next`` of the car behind its actuators: ``x = (vx, vy, r, wf, wr,
    delta, Tb)`` holds the actual steering [rad] and brake torque [N m], which follow the
    commands ``c`` through first-order lags (:func:`vehstab.models.actuators.lag_rates`,
    the plant's own formula) and drive the vehicle model; RK4 over ``h`` [s] in ``n_sub``
    sub-steps (command held). The actuators' dead time is not in ``F``: a controller
    predicts through it with its own past commands."""
    from vehstab.models.actuators import ActuatorSettings, lag_rates

    if not (tau_steer > 0 and tau_brake > 0):
        raise ValueError("actuated_rk4_step: both lags must be > 0 s")
    act = ActuatorSettings(0.0, tau_steer, tau_brake)
    model = family(fam).model(ModelForm.ORIGINAL)
    x = ca.SX.sym("x", model.n_x + 2)
    c = ca.SX.sym("c", 2)
    p = ca.SX.sym("p", model.n_p)

    def f(xx: ca.SX) -> ca.SX:
        a = xx[model.n_x:]
        return ca.vertcat(model.f(xx[:model.n_x], a, p), lag_rates(a, c, act))

    xk = rk4_substeps(f, x, h, n_sub)
    return ca.Function(f"rk4_actuated_{n_sub}{_tag(fam)}", [x, c, p], [xk], ["x", "u", "p"],
                       ["x_next"])


@cache
def collocation_step(form: ModelForm | str, h: float, degree: int = 3,
                     n_intervals: int = 2, fam: str = "paper") -> ca.Function:
    """``F(x, u, p) -> x_next`` by CasADi's Radau collocation integrator over ``h`` [s]."""
    model = family(fam).model(form)
    x = ca.SX.sym("x", model.n_x)
    u = ca.SX.sym("u", 2)
    p = ca.SX.sym("p", model.n_p)
    up = ca.vertcat(u, p)
    dae = {"x": x, "p": up, "ode": model.f(x, u, p)}
    opts = {"interpolation_order": degree, "number_of_finite_elements": n_intervals,
            "collocation_scheme": "radau", "rootfinder": "newton"}
    integ = ca.integrator(f"coll_{model.form.value}{_tag(fam)}", "collocation", dae, 0.0, h,
                          opts)
    xs = ca.MX.sym("x", model.n_x)
    us = ca.MX.sym("u", 2)
    ps = ca.MX.sym("p", model.n_p)
    xn = integ(x0=xs, p=ca.vertcat(us, ps))["xf"]
    return ca.Function(f"coll_{model.form.value}{_tag(fam)}", [xs, us, ps], [xn],
                       ["x", "u", "p"],
                       ["x_next"])


def discrete_step(form: ModelForm | str, h: float, vx: float, method: str = "rk4",
                  vehicle: Any = None) -> ca.Function:
    """The discrete model of ``vehicle``'s family (default the paper's) for a step ``h``
    [s] at (lowest expected) speed ``vx`` [m/s]."""
    fam = family(vehicle) if vehicle is not None else family("paper")
    if method == "rk4":
        return rk4_step(ModelForm(form), float(h),
                        substeps(h, vx, wheel_rate=fam.wheel_rate(vehicle)), fam.name)
    if method == "collocation":
        return collocation_step(ModelForm(form), float(h), fam=fam.name)
    raise ValueError(f"method = {method!r} must be 'rk4' or 'collocation'")
