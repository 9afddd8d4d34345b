"""Energy budget of the vehicle: kinetic energies and the powers that change them.

Kinetic energy, body translation split in the body frame, yaw and wheel spin:

    E_long = m vx^2 / 2,  E_lat = m vy^2 / 2,  E_yaw = Iz r^2 / 2,  E_wf, E_wr = J w^2 / 2

Its rate is the sum of these powers [W], each from the model's own forces
(:func:`~vehstab.models.vehicle_equations`, one place for the formulas):

``brake_f``, ``brake_r``
    ``-beta Tb wf``, ``-(1 - beta) Tb wr``: work of the braking torques (0 on a locked
    wheel, whose speed is 0).
``slip_long_f``, ``slip_long_r``
    ``Fx_i (vx_i - Re w_i)``: dissipation by longitudinal slip of tyre i (vx_i its
    wheel-centre speed in its own frame).
``slip_lat_f``, ``slip_lat_r``
    ``Fy_i vy_i``: dissipation by lateral slip.
``drag_x``, ``drag_y``
    ``-Fwx vx``, ``-Fwy vy``: air drag.
``inertia``
    ``FI vx``: work of the paper form's inertia force ``FI = Tb/Re + Fwx(vx0)`` (0 in the
    original system).
``exchange``
    ``m vx vy r``: moved from lateral to longitudinal kinetic energy by the body-frame
    term (it enters ``dE_long/dt`` with + and ``dE_lat/dt`` with -, so it sums to zero;
    without it a lateral-plus-yaw budget cannot close).

The sum of the first nine is ``dE/dt`` exactly: the tyre forces act on the body at the
wheel centres and on the wheels through ``-Re Fx``, and their total power is
``Fx (vx_i - Re w) + Fy vy_i`` per tyre. The simulation integrates these powers as extra
states in the same solve as the motion (``SimulationSettings(energy=True)``), so the
budget closes to the integrator's tolerance, through wheel lock and release.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cache
from typing import Any

import casadi as ca
import numpy as np

from .dynamics import ModelForm, build_model, vehicle_equations
from .parameters import param_names

__all__ = ["POWER_NAMES", "ENERGY_NAMES", "power_function", "kinetic_energies", "EnergyBudget"]

#: Rows of :func:`power_function`.
POWER_NAMES = ("brake_f", "brake_r", "slip_long_f", "slip_long_r", "slip_lat_f",
               "slip_lat_r", "drag_x", "drag_y", "inertia", "exchange")
#: Kinetic energies of :func:`kinetic_energies`.
ENERGY_NAMES = ("long", "lat", "yaw", "wheel_f", "wheel_r")


@cache
def power_function(form: ModelForm | str = ModelForm.ORIGINAL, fam: str = "paper"
                   ) -> ca.Function:
    """``(x, u, p) -> P``: the powers of :data:`POWER_NAMES` [W] for a 5-state form
    (``original`` or ``paper``) of the model family ``fam``. CommonRoad's car
    (``"commonroad-std"``): the same rows from its own forces, the brake torque after its
    acceleration limit and split ``T_sb``, no drag, no inertia force."""
    form = ModelForm(form)
    if form is ModelForm.EQUIVALENT:
        raise ValueError("form: the energy budget needs vx as a state (original or paper)")
    if fam != "paper":
        return _commonroad_powers(form)
    model = build_model(form)
    x = ca.SX.sym("x", 5)
    u = ca.SX.sym("u", 2)
    p = ca.SX.sym("p", model.n_p)
    nv = len(param_names())
    P = dict(zip(param_names(), [p[i] for i in range(nv)], strict=True))
    vx, vy, r, wf, wr = (x[i] for i in range(5))
    delta, Tb = u[0], u[1]
    e = vehicle_equations(vx, vy, r, wf, wr, delta, Tb, p[:nv])
    beta = P["beta"]
    if form is ModelForm.PAPER:
        vx0 = p[nv]
        FI = Tb / P["Re"] + 0.5 * P["rho"] * P["Cair_x"] * P["AL_x"] * vx0**2
    else:
        FI = 0.0
    rows = [
        -beta * Tb * wf,
        -(1 - beta) * Tb * wr,
        e["Fxf"] * (e["vxf"] - P["Re"] * wf),
        e["Fxr"] * (e["vxr"] - P["Re"] * wr),
        e["Fyf"] * e["vyf"],
        e["Fyr"] * e["vyr"],
        -e["Fwx"] * vx,
        -e["Fwy"] * vy,
        FI * vx,
        P["m"] * vx * vy * r,
    ]
    return ca.Function(f"power_{form.value}", [x, u, p], [ca.densify(ca.vertcat(*rows))],
                       ["x", "u", "p"], ["P"])


def _commonroad_powers(form: ModelForm) -> ca.Function:
    from .commonroad import build_commonroad_model, commonroad_equations

    model = build_commonroad_model(form)  # refuses the paper's inertia-force form
    x = ca.SX.sym("x", 5)
    u = ca.SX.sym("u", 2)
    p = ca.SX.sym("p", model.n_p)
    vx, vy, r, wf, wr = (x[i] for i in range(5))
    e = commonroad_equations(vx, vy, r, wf, wr, u[0], u[1], p)
    names = model.p_names
    m, Rw, share = (p[names.index(n)] for n in ("m", "R_w", "T_sb"))
    TB = m * Rw * e["acc"]  # < 0 braking: the torque CommonRoad lets through
    zero = 0.0 * vx
    # the wheel centres' forward speeds as the body moves them (CommonRoad's slip clips
    # them at 0; the power does not)
    lf = p[names.index("a")]
    uf = vx * ca.cos(u[0]) + (vy + lf * r) * ca.sin(u[0])
    rows = [share * TB * wf, (1 - share) * TB * wr,
            e["Fxf"] * (uf - Rw * wf), e["Fxr"] * (vx - Rw * wr),
            e["Fyf"] * e["vyf"], e["Fyr"] * e["vyr"], zero, zero, zero, m * vx * vy * r]
    return ca.Function(f"power_{form.value}_commonroad_std", [x, u, p],
                       [ca.densify(ca.vertcat(*rows))], ["x", "u", "p"], ["P"])


def kinetic_energies(x: np.ndarray, p: np.ndarray) -> np.ndarray:
    """Kinetic energies [J] of :data:`ENERGY_NAMES` for states ``x`` (N, 5), with the
    mass, yaw and wheel inertias of ``p`` (either family: read from its length)."""
    from .family import family_of_p

    p = np.asarray(p, float).ravel()
    try:
        fam = family_of_p(p)
    except ValueError:  # a form's p: the vehicle vector and the frozen / nominal speed
        fam = family_of_p(p[:-1])
    names = fam.param_names
    keys = ("m", "Iz", "J") if fam.name == "paper" else ("m", "I_z", "I_y_w")
    m, Iz, J = (float(p[names.index(n)]) for n in keys)
    x = np.atleast_2d(np.asarray(x, float))
    return np.column_stack([0.5 * m * x[:, 0] ** 2, 0.5 * m * x[:, 1] ** 2,
                            0.5 * Iz * x[:, 2] ** 2, 0.5 * J * x[:, 3] ** 2,
                            0.5 * J * x[:, 4] ** 2])


@dataclass(frozen=True)
class EnergyBudget:
    """Kinetic energies and accumulated work along a trajectory.

    Attributes
    ----------
    t : ndarray (N,)
        Time [s].
    kinetic : ndarray (N, 5)
        Kinetic energies [J], columns :data:`ENERGY_NAMES`.
    work : ndarray (N, 10)
        Accumulated work of each power of :data:`POWER_NAMES` since t = 0 [J].
    """

    t: np.ndarray
    kinetic: np.ndarray
    work: np.ndarray

    @property
    def total(self) -> np.ndarray:
        """Total kinetic energy [J], wheels included."""
        return self.kinetic.sum(axis=1)

    @property
    def lateral_yaw(self) -> np.ndarray:
        """Lateral plus yaw kinetic energy [J] (the paper's energy)."""
        return self.kinetic[:, 1] + self.kinetic[:, 2]

    def term(self, name: str) -> np.ndarray:
        """Accumulated work of one power [J]."""
        if name not in POWER_NAMES:
            raise KeyError(f"no term {name!r}; have {', '.join(POWER_NAMES)}")
        return self.work[:, POWER_NAMES.index(name)]

    @property
    def closure_error(self) -> np.ndarray:
        """``(E(t) - E(0)) - sum of the works`` [J] (the exchange term excluded: it sums
        to zero); zero up to the integrator's tolerance."""
        w = self.work[:, :9].sum(axis=1)
        return (self.total - self.total[0]) - w

    @property
    def max_relative_error(self) -> float:
        """Largest ``|closure_error|`` relative to the initial total kinetic energy."""
        return float(np.max(np.abs(self.closure_error)) / max(self.total[0], 1e-300))

    def to_dict(self) -> dict[str, Any]:
        return {"t": self.t.tolist(), "kinetic": {n: self.kinetic[:, i].tolist()
                                                  for i, n in enumerate(ENERGY_NAMES)},
                "work": {n: self.work[:, i].tolist() for i, n in enumerate(POWER_NAMES)},
                "max_relative_error": self.max_relative_error}
