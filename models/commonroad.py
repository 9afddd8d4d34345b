"""CommonRoad's single-track drift model (STD) as a second vehicle family, in CasADi.

The equations are those of ``vehicle_dynamics_std`` in CommonRoad's vehicle models
(``commonroad-vehicle-models`` 3.0.2, Althoff and Wuersching, *CommonRoad: Vehicle Models*,
2020; BSD licence), written once symbolically so every Jacobian is exact:

- static longitudinal **load transfer**: ``F_zf = m (-a h_s + g b) / (a + b)``,
  ``F_zr = m (a h_s + g a) / (a + b)`` from the longitudinal acceleration input ``a``
  [m/s^2] (after CommonRoad's acceleration limit ``|a| <= a_max``) and the centre-of-mass
  height ``h_s``, with CommonRoad's ``g = 9.81 m/s^2``;
- CommonRoad's Magic Formula tyre code (``utils/tire_model.py``, turn slip neglected, all
  scaling factors 1, camber 0): pure slip with forces scaled by the axle load
  (``D = p_dx1 F_z``, ``K = p_kx1 F_z``, ``B = K / (C D)``), combined slip by the cosine
  weighting functions, one tyre set for both axles;
- longitudinal slip ``s = 1 - R_w omega / max(u_w, 0.1)`` (positive when braking) with the
  wheel centre's forward speed ``u_w`` clipped at 0; slip angles
  ``alpha_f = atan((vy + a r) / vx) - delta``, ``alpha_r = atan((vy - b r) / vx)``;
- its brake split ``T_sb`` (front share of the brake torque) and wheel dynamics
  ``I_y_w d omega / dt = -R_w F_x + T_sb T_B`` (front), ``(1 - T_sb) T_B`` (rear), with
  ``T_B = m R_w a``.

What vehstab adds on top, and says so:

- **states** ``x = (vx, vy, r, wf, wr)`` in the body frame, as for the paper's car (the
  same equations: CommonRoad's ``(v, beta)`` are ``v = hypot(vx, vy)``,
  ``beta = atan2(vy, vx)``, and its ``d_v``, ``d_beta`` are the body-frame force balances
  projected on them); CommonRoad's steering is a state: here it is the input ``delta``
  (steering rate 0), and its acceleration input is ``a = -Tb / (m R_w)``: inputs stay
  ``u = (delta [rad], Tb [N m])``, ``Tb >= 0``;
- a **road friction factor** ``mu`` (CommonRoad has none): it scales the peak forces
  ``D`` (and the combined-slip shift ``D_vykappa``), not the slip stiffnesses ``K``, so
  ``B = K / (C mu D)``; at ``mu = 1`` the forces are CommonRoad's;
- the **wheel-lock modes** of the hybrid plant instead of CommonRoad's clamp of the wheel
  speed at 0: lock margins (the spin-up torque of a locked wheel, ``s = 1``, minus its
  brake torque) as for the paper's car;
- the **frozen-speed form** (``vx`` a parameter, its equation cancelled by the inertia
  force), the system the region is defined on;
- no kinematic blend: CommonRoad blends in a kinematic model below 0.2 m/s (weight
  ``tanh((v - 0.2) / 0.05)``, 1 to 1e-13 above 1 m/s); this family is for speeds where it
  is off.

Outputs follow the toolkit's conventions (:data:`vehstab.models.OUTPUT_NAMES`): the
longitudinal slip ``kappa = -s`` (-1 locked) and the slip angle with the sign that makes a
positive lateral force on the paper's tyre, ``-alpha_CommonRoad``; no aerodynamic drag
(``Fwx = Fwy = 0``).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from dataclasses import dataclass
from functools import cache
from typing import Any

import casadi as ca
import numpy as np

from .dynamics import OUTPUT_NAMES, V_GUARD, ModelForm, VehicleModel

__all__ = ["CommonRoadVehicle", "commonroad_vehicle", "commonroad_from_mapping",
           "COMMONROAD_VEHICLES", "TYRE_NAMES",
           "commonroad_param_names", "commonroad_equations", "build_commonroad_model",
           "G_COMMONROAD"]

#: CommonRoad's gravity constant [m/s^2] (``vehicle_dynamics_std``).
G_COMMONROAD = 9.81

#: The tyre coefficients CommonRoad's STD reads (``parameters_tire.yaml``), in vector order.
TYRE_NAMES = ("p_cx1", "p_dx1", "p_dx3", "p_ex1", "p_kx1", "p_hx1", "p_vx1",
              "r_bx1", "r_bx2", "r_cx1", "r_ex1", "r_hx1",
              "p_cy1", "p_dy1", "p_dy3", "p_ey1", "p_ky1", "p_hy1", "p_hy3", "p_vy1",
              "p_vy3", "r_by1", "r_by2", "r_by3", "r_cy1", "r_ey1", "r_hy1", "r_vy1",
              "r_vy3", "r_vy4", "r_vy5", "r_vy6")

#: ``parameters_tire.yaml`` of commonroad-vehicle-models 3.0.2 (the one tyre of vehicles 1-3).
_TYRE = {
    "p_cx1": 1.6411, "p_dx1": 1.1739, "p_dx3": 0.0, "p_ex1": 0.46403, "p_kx1": 22.303,
    "p_hx1": 0.0012297, "p_vx1": -8.8098e-06, "r_bx1": 13.276, "r_bx2": -13.778,
    "r_cx1": 1.2568, "r_ex1": 0.65225, "r_hx1": 0.0050722, "p_cy1": 1.3507,
    "p_dy1": 1.0489, "p_dy3": -2.8821, "p_ey1": -0.0074722, "p_ky1": -21.92,
    "p_hy1": 0.0026747, "p_hy3": 0.031415, "p_vy1": 0.037318, "p_vy3": -0.32931,
    "r_by1": 7.1433, "r_by2": 9.1916, "r_by3": -0.027856, "r_cy1": 1.0719,
    "r_ey1": -0.27572, "r_hy1": 5.7448e-06, "r_vy1": -0.027825, "r_vy3": -0.27568,
    "r_vy4": 12.12, "r_vy5": 1.9, "r_vy6": -10.704,
}

#: CommonRoad's passenger-car parameter sets 1 to 3 (``parameters_vehicle{1,2,3}.yaml`` of
#: commonroad-vehicle-models 3.0.2: the quantities the STD reads).
COMMONROAD_VEHICLES: dict[str, dict[str, Any]] = {
    "commonroad-1": {"name": "Ford Escort (CommonRoad vehicle 1)", "m": 1225.8878467253344,
                     "I_z": 1538.8533713561394, "a": 0.88392, "b": 1.50876, "h_s": 0.59436,
                     "R_w": 0.344, "I_y_w": 1.7, "T_sb": 0.76, "a_max": 11.5},
    "commonroad-2": {"name": "BMW 320i (CommonRoad vehicle 2)", "m": 1093.2952334674046,
                     "I_z": 1791.5995300122856, "a": 1.1561957064, "b": 1.4227170936,
                     "h_s": 0.61373004, "R_w": 0.344, "I_y_w": 1.7, "T_sb": 0.66,
                     "a_max": 11.5},
    "commonroad-3": {"name": "VW Vanagon (CommonRoad vehicle 3)", "m": 1478.8979637767998,
                     "I_z": 2473.1176915564442, "a": 1.1507916024, "b": 1.3211363976000001,
                     "h_s": 0.804490644, "R_w": 0.344, "I_y_w": 1.7, "T_sb": 0.64,
                     "a_max": 11.5},
}

#: Allowed ranges of the body parameters ``(low, high)``, both exclusive unless noted.
_RANGES = {"m": (50.0, 1e5), "I_z": (10.0, 1e6), "a": (0.05, 10.0), "b": (0.05, 10.0),
           "h_s": (0.0, 5.0), "R_w": (0.05, 2.0), "I_y_w": (0.01, 100.0),
           "T_sb": (0.0, 1.0), "a_max": (0.1, 100.0), "mu": (0.05, 2.0)}
_BODY = ("m", "I_z", "a", "b", "h_s", "R_w", "I_y_w", "T_sb", "a_max", "mu")


@dataclass(frozen=True)
class CommonRoadVehicle:
    """A vehicle of CommonRoad's single-track drift family, validated and frozen.

    Attributes
    ----------
    name : str
    m : float
        Mass [kg].
    I_z : float
        Yaw moment of inertia [kg m^2].
    a, b : float
        Centre of mass to the front / rear axle [m].
    h_s : float
        Centre-of-mass height [m] (the load transfer's lever).
    R_w : float
        Wheel radius [m].
    I_y_w : float
        Wheel spin inertia [kg m^2].
    T_sb : float
        Front share of the brake torque [-] (in [0, 1]).
    a_max : float
        CommonRoad's acceleration limit [m/s^2]: ``Tb <= m R_w a_max``.
    mu : float
        Road friction factor [-] (vehstab's addition; 1 is CommonRoad's tyre).
    tyre : dict
        The tyre coefficients of :data:`TYRE_NAMES`.
    """

    name: str
    m: float
    I_z: float
    a: float
    b: float
    h_s: float
    R_w: float
    I_y_w: float
    T_sb: float
    a_max: float
    mu: float = 1.0
    tyre: Mapping[str, float] = dataclasses.field(default_factory=lambda: dict(_TYRE))

    def __post_init__(self) -> None:
        for k in _BODY:
            v = getattr(self, k)
            lo, hi = _RANGES[k]
            closed = k in ("h_s", "T_sb")
            ok = (lo <= v <= hi) if closed else (lo < v < hi)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and ok):
                br = ("[", "]") if closed else ("(", ")")
                raise ValueError(f"{self.name}: {k} = {v!r} is outside the allowed range "
                                 f"{br[0]}{lo:g}, {hi:g}{br[1]}")
            object.__setattr__(self, k, float(v))
        t = dict(self.tyre)
        bad = sorted(set(t) ^ set(TYRE_NAMES))
        if bad:
            raise ValueError(f"{self.name}: tyre coefficients {bad} unknown or missing; "
                             f"expected {list(TYRE_NAMES)}")
        for k, v in t.items():
            if not math.isfinite(float(v)):
                raise ValueError(f"{self.name}: tyre.{k} = {v!r} must be finite")
        for k in ("p_cx1", "p_dx1", "p_kx1", "p_cy1", "p_dy1"):
            if t[k] <= 0:
                raise ValueError(f"{self.name}: tyre.{k} = {t[k]!r} must be > 0")
        object.__setattr__(self, "tyre", {k: float(t[k]) for k in TYRE_NAMES})

    @property
    def L(self) -> float:
        """Wheelbase ``a + b`` [m]."""
        return self.a + self.b

    @property
    def lf(self) -> float:
        """Centre of mass to front axle [m] under the toolkit's common name (``a``)."""
        return self.a

    @property
    def lr(self) -> float:
        """Centre of mass to rear axle [m] under the toolkit's common name (``b``)."""
        return self.b

    @property
    def front_brake_share(self) -> float:
        """Front share of the braking torque [-] (CommonRoad's ``T_sb``)."""
        return self.T_sb

    @property
    def peak_forces(self) -> tuple[float, float, float, float]:
        """Upper bounds of the tyres' peak forces on a road of ``mu = 1``
        ``(Dx_f, Dx_r, Dy_f, Dy_r)`` [N]: ``p_dx1 F_z`` and ``p_dy1 F_z`` at each axle's
        largest load (the front's under the hardest braking CommonRoad lets through, the
        rear's at rest); their sums exceed ``p_d m g`` by the load transfer."""
        fzf = self.m * (self.g * self.b + self.h_s * self.a_max) / self.L
        fzr = self.m * self.g * self.a / self.L
        t = self.tyre
        return (t["p_dx1"] * fzf, t["p_dx1"] * fzr, t["p_dy1"] * fzf, t["p_dy1"] * fzr)

    @property
    def rear_lateral_shape(self) -> tuple[float, float, float]:
        """``(B, C, E)`` of the pure lateral Magic Formula on this road: ``B = |p_ky1| /
        (p_cy1 mu p_dy1)`` (the load cancels; the road factor scales the peak, not the
        stiffness, so the peak lies at a larger slip angle on a slippery road)."""
        t = self.tyre
        return (abs(t["p_ky1"]) / (t["p_cy1"] * self.mu * t["p_dy1"]), t["p_cy1"], t["p_ey1"])

    @property
    def static_loads(self) -> tuple[float, float]:
        """Front and rear axle loads at rest ``m g b / L``, ``m g a / L`` [N]."""
        w = self.m * self.g / self.L
        return w * self.b, w * self.a

    @property
    def cornering_stiffnesses(self) -> tuple[float, float]:
        """Front and rear cornering stiffness at the static loads ``|p_ky1| F_z`` [N/rad]
        (CommonRoad's ``K_y``, whose sign follows its slip-angle convention; the road
        factor scales the peaks, not the stiffness)."""
        k = abs(self.tyre["p_ky1"])
        return tuple(k * fz for fz in self.static_loads)  # type: ignore[return-value]

    @property
    def understeer_gradient(self) -> float:
        """Linear stability factor ``K = m (lr/Cf - lf/Cr) / L^2`` [s^2/m^2] at the static
        loads: 0 for this family (stiffness proportional to the axle load makes the linear
        car neutral; load transfer and the tyres' saturation make the real car's gain)."""
        cf, cr = self.cornering_stiffnesses
        return self.m * (self.b / cf - self.a / cr) / self.L**2

    @property
    def max_lateral_acceleration(self) -> float:
        """``a_max = mu p_dy1 g`` [m/s^2]: both axles at their peak lateral force
        ``mu p_dy1 F_z`` (the loads sum to ``m g``). Not CommonRoad's ``a_max``, which
        limits the longitudinal acceleration."""
        return self.mu * self.tyre["p_dy1"] * self.g

    @property
    def Re(self) -> float:
        """The wheel radius [m] under the toolkit's common name (``R_w``)."""
        return self.R_w

    @property
    def g(self) -> float:
        """CommonRoad's gravity constant [m/s^2]."""
        return G_COMMONROAD

    @property
    def lock_torques(self) -> tuple[float, float]:
        """Total braking torques [N m] above which the front / rear wheel cannot roll in
        straight braking: its share of the torque exceeds ``R_w`` times its peak force
        ``mu p_dx1 F_z``, with the axle load ``F_z`` shifted by that braking (the front
        limit solves ``T_sb Tb = mu p_dx1 R_w m (Tb h_s / (m R_w) + g b) / L``, the rear
        ``(1 - T_sb) Tb = mu p_dx1 R_w m (g a - Tb h_s / (m R_w)) / L``); ``inf`` where the
        share never catches up with the load it brings (or is 0), or where the limit lies
        beyond :attr:`tb_max`, past which CommonRoad's acceleration limit holds the torque."""
        k = self.mu * self.tyre["p_dx1"]
        g, L, h, m, R = self.g, self.L, self.h_s, self.m, self.R_w
        inf = float("inf")
        den_f = L * self.T_sb - k * h
        front = k * R * m * g * self.b / den_f if den_f > 0 else inf
        den_r = L * (1 - self.T_sb) + k * h
        rear = k * R * m * g * self.a / den_r if self.T_sb < 1 else inf
        return tuple(float(v) if v <= self.tb_max else inf  # type: ignore[return-value]
                     for v in (front, rear))

    @property
    def rolling_torque_limit(self) -> float:
        """The smaller of :attr:`lock_torques` [N m]."""
        return min(self.lock_torques)

    def rolling_torque_limit_on(self, mu: float) -> float:
        """:attr:`rolling_torque_limit` [N m] on the road ``mu`` (not proportional to it:
        the load transfer grows with the torque)."""
        return self.with_values({"mu": float(mu)}).rolling_torque_limit

    @property
    def tb_max(self) -> float:
        """Largest braking torque [N m] CommonRoad's acceleration limit lets through:
        ``m R_w a_max``."""
        return self.m * self.R_w * self.a_max

    def with_values(self, values: Mapping[str, float]) -> CommonRoadVehicle:
        """A copy with body parameters or ``tyre.NAME`` coefficients changed (validated)."""
        body = {k: v for k, v in values.items() if not k.startswith("tyre.")}
        unknown = sorted(set(body) - set(_BODY))
        if unknown:
            raise ValueError(f"unknown parameter(s) {unknown}; allowed: {list(_BODY)} and "
                             "tyre.NAME")
        tyre = dict(self.tyre)
        for k, v in values.items():
            if k.startswith("tyre."):
                if k[5:] not in tyre:
                    raise ValueError(f"unknown tyre coefficient {k!r}")
                tyre[k[5:]] = float(v)
        return dataclasses.replace(self, **body, tyre=tyre)

    def to_vector(self) -> np.ndarray:
        """The parameter vector ``p`` in the order of :func:`commonroad_param_names`."""
        return np.array([getattr(self, k) for k in _BODY]
                        + [self.tyre[k] for k in TYRE_NAMES], float)

    @classmethod
    def from_vector(cls, p: Any, name: str = "commonroad") -> CommonRoadVehicle:
        p = np.asarray(p, float).ravel()
        n = len(_BODY)
        if p.size != n + len(TYRE_NAMES):
            raise ValueError(f"p must have {n + len(TYRE_NAMES)} entries, got {p.size}")
        return cls(name, *p[:n].tolist(), tyre=dict(zip(TYRE_NAMES, p[n:].tolist(),
                                                        strict=True)))

    def to_dict(self) -> dict[str, Any]:
        d = {k: getattr(self, k) for k in ("name",) + _BODY}
        d["tyre"] = dict(self.tyre)
        d["family"] = "commonroad-std"
        return d

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> CommonRoadVehicle:
        d = dict(d)
        fam = d.pop("family", "commonroad-std")
        if fam != "commonroad-std":
            raise ValueError(f"family = {fam!r}: a CommonRoadVehicle is 'commonroad-std'")
        known = {"name", "tyre", *_BODY}
        bad = sorted(set(d) - known)
        if bad:
            raise ValueError(f"unknown CommonRoad vehicle field(s) {bad}; allowed: "
                             f"{sorted(known)}")
        return cls(**d)


def commonroad_vehicle(name: str = "commonroad-2") -> CommonRoadVehicle:
    """CommonRoad's passenger car ``commonroad-1`` (Ford Escort), ``commonroad-2`` (BMW 320i)
    or ``commonroad-3`` (VW Vanagon), on a road of ``mu = 1``."""
    if name not in COMMONROAD_VEHICLES:
        raise ValueError(f"unknown CommonRoad vehicle {name!r}; allowed: "
                         f"{', '.join(COMMONROAD_VEHICLES)}")
    return CommonRoadVehicle(**COMMONROAD_VEHICLES[name])


def commonroad_from_mapping(d: Mapping[str, Any]) -> CommonRoadVehicle:
    """A CommonRoad car from a parameter file's mapping: ``family = "commonroad-std"``,
    optionally ``base = "commonroad-N"`` (the built-in car the other keys change; without
    it every body parameter must be given), body parameters, and a ``tyre`` table of the
    coefficients to change. Unknown or missing keys are a ``ValueError`` naming them."""
    d = dict(d)
    fam = d.pop("family", "commonroad-std")
    if fam != "commonroad-std":
        raise ValueError(f"family = {fam!r}: expected 'commonroad-std'")
    base = d.pop("base", None)
    if base is not None:
        start = commonroad_vehicle(str(base)).to_dict()
        start.pop("family")
    else:
        start = {"name": "commonroad", "tyre": dict(_TYRE)}
    tyre = d.pop("tyre", {})
    if not isinstance(tyre, Mapping):
        raise ValueError("tyre must be a table of CommonRoad tyre coefficients")
    bad = sorted(set(tyre) - set(TYRE_NAMES))
    if bad:
        raise ValueError(f"unknown tyre coefficient(s) {bad}; allowed: {list(TYRE_NAMES)}")
    known = {"name", *_BODY}
    bad = sorted(set(d) - known)
    if bad:
        raise ValueError(f"unknown CommonRoad vehicle field(s) {bad}; allowed: "
                         f"{sorted(known | {'family', 'base', 'tyre'})}")
    start.update(d)
    start["tyre"] = {**start["tyre"], **{k: float(v) for k, v in tyre.items()}}
    missing = [k for k in _BODY if k not in start and k != "mu"]
    if missing:
        raise ValueError(f"missing CommonRoad vehicle field(s) {missing} (or give "
                         f"base = one of {list(COMMONROAD_VEHICLES)})")
    return CommonRoadVehicle(**start)


def commonroad_param_names() -> tuple[str, ...]:
    """Names of the parameter vector's entries: the body parameters, then ``tyre.NAME``."""
    return _BODY + tuple(f"tyre.{k}" for k in TYRE_NAMES)


# ----------------------------------------------------------------------------- the tyre
def _mf(B: Any, C: Any, E: Any, x: Any) -> Any:
    """``C atan(B x - E (B x - atan(B x)))``: the Magic Formula's angle."""
    return C * ca.atan(B * x - E * (B * x - ca.atan(B * x)))


def _forces(s: Any, alpha: Any, Fz: Any, T: Mapping[str, Any], mu: Any) -> tuple[Any, Any]:
    """CommonRoad's combined-slip tyre forces ``(F_x, F_y)`` [N] at longitudinal slip
    ``s`` (positive braking), slip angle ``alpha`` [rad] (CommonRoad's sign) and axle load
    ``Fz`` [N], camber 0, with the road factor ``mu`` on the peaks."""
    # pure longitudinal (formula_longitudinal: kappa = -s)
    kx = -s + T["p_hx1"]
    Dx = mu * T["p_dx1"] * Fz  # (1 - p_dx3 gamma^2) with camber gamma = 0
    Bx = Fz * T["p_kx1"] / (T["p_cx1"] * Dx)
    F0x = Dx * ca.sin(_mf(Bx, T["p_cx1"], T["p_ex1"], kx) + Fz * T["p_vx1"])
    # pure lateral (formula_lateral; camber 0: S_hy = S_vy = 0)
    mu_y = mu * T["p_dy1"]  # (1 - p_dy3 gamma^2), gamma = 0
    Dy = mu_y * Fz
    By = Fz * T["p_ky1"] / (T["p_cy1"] * Dy)
    F0y = Dy * ca.sin(_mf(By, T["p_cy1"], T["p_ey1"], alpha))
    # combined longitudinal (formula_longitudinal_comb, kappa = s)
    Bxa = T["r_bx1"] * ca.cos(ca.atan(T["r_bx2"] * s))
    Sxa = T["r_hx1"]
    Dxa = F0x / ca.cos(_mf(Bxa, T["r_cx1"], T["r_ex1"], Sxa))
    Fx = Dxa * ca.cos(_mf(Bxa, T["r_cx1"], T["r_ex1"], alpha + Sxa))
    # combined lateral (formula_lateral_comb, kappa = s, camber 0)
    Byk = T["r_by1"] * ca.cos(ca.atan(T["r_by2"] * (alpha - T["r_by3"])))
    Syk = T["r_hy1"]
    Dyk = F0y / ca.cos(_mf(Byk, T["r_cy1"], T["r_ey1"], Syk))
    Dvyk = mu_y * Fz * T["r_vy1"] * ca.cos(ca.atan(T["r_vy4"] * alpha))  # + r_vy3 gamma
    Svyk = Dvyk * ca.sin(T["r_vy5"] * ca.atan(T["r_vy6"] * s))
    Fy = Dyk * ca.cos(_mf(Byk, T["r_cy1"], T["r_ey1"], s + Syk)) + Svyk
    return Fx, Fy


# ----------------------------------------------------------------------------- the car
def commonroad_equations(vx: Any, vy: Any, r: Any, wf: Any, wr: Any, delta: Any, Tb: Any,
                         p: Any) -> dict[str, Any]:
    """Every term of the STD for one state and input (CasADi expressions), with the keys
    of :func:`vehstab.models.vehicle_equations` (``dvx_noFI``, ``dvy``, ``dr``, ``dwf``,
    ``dwr``, ``lock_f``, ``lock_r``, the slips and forces) plus CommonRoad's own
    ``s_f``, ``s_r`` (positive braking), ``alpha_cr_f``, ``alpha_cr_r``, ``Fzf``, ``Fzr``
    and ``acc`` (its acceleration input [m/s^2]).

    ``p``: the parameter vector of :func:`commonroad_param_names`.
    """
    names = commonroad_param_names()
    P = {n: p[i] for i, n in enumerate(names)}
    T = {k: P[f"tyre.{k}"] for k in TYRE_NAMES}
    m, lf, lr, h, Rw = P["m"], P["a"], P["b"], P["h_s"], P["R_w"]
    g = G_COMMONROAD
    v = ca.sqrt(vx**2 + vy**2)
    v_min = V_GUARD  # CommonRoad's v_s / 2 = 0.1 m/s
    # the acceleration input and CommonRoad's limit (braking: a <= 0)
    acc = ca.fmax(-Tb / (m * Rw), -P["a_max"])
    # slip angles (CommonRoad: 0 below v_min)
    alpha_f = ca.if_else(v > v_min, ca.atan((vy + r * lf) / vx) - delta, 0.0)
    alpha_r = ca.if_else(v > v_min, ca.atan((vy - r * lr) / vx), 0.0)
    # static load transfer
    Fzf = m * (-acc * h + g * lr) / (lr + lf)
    Fzr = m * (acc * h + g * lf) / (lr + lf)
    # wheel centre speeds and longitudinal slips
    uwf = ca.fmax(0.0, vx * ca.cos(delta) + (vy + lf * r) * ca.sin(delta))
    uwr = ca.fmax(0.0, vx)
    s_f = 1 - Rw * wf / ca.fmax(uwf, v_min)
    s_r = 1 - Rw * wr / ca.fmax(uwr, v_min)
    mu = P["mu"]
    Fxf, Fyf = _forces(s_f, alpha_f, Fzf, T, mu)
    Fxr, Fyr = _forces(s_r, alpha_r, Fzr, T, mu)
    # the brake torque (T_B < 0 when braking) and its split
    TB = m * Rw * acc
    Tbf, Tbr = P["T_sb"] * TB, (1 - P["T_sb"]) * TB
    cd, sd = ca.cos(delta), ca.sin(delta)
    # body-frame force balances: CommonRoad's d_v and d_beta, projected on (vx, vy)
    Fx_body = Fxf * cd - Fyf * sd + Fxr
    Fy_body = Fxf * sd + Fyf * cd + Fyr
    # a locked wheel: s = 1, the same slip angle and load
    Fxf_lock, _ = _forces(1.0, alpha_f, Fzf, T, mu)
    Fxr_lock, _ = _forces(1.0, alpha_r, Fzr, T, mu)
    zero = 0.0 * vx
    return {
        "vxf": uwf, "vyf": -vx * sd + (vy + lf * r) * cd, "vxr": uwr, "vyr": vy - lr * r,
        "kappa_f": -s_f, "kappa_r": -s_r, "alpha_f": -alpha_f, "alpha_r": -alpha_r,
        "s_f": s_f, "s_r": s_r, "alpha_cr_f": alpha_f, "alpha_cr_r": alpha_r,
        "Fzf": Fzf, "Fzr": Fzr, "acc": acc,
        "Fxf": Fxf, "Fyf": Fyf, "Fxr": Fxr, "Fyr": Fyr, "Fwx": zero, "Fwy": zero,
        "dvx_noFI": Fx_body / m + vy * r,
        "dvy": Fy_body / m - vx * r,
        "dr": (Fyf * cd * lf - Fyr * lr + Fxf * sd * lf) / P["I_z"],
        "dwf": (-Rw * Fxf + Tbf) / P["I_y_w"],
        "dwr": (-Rw * Fxr + Tbr) / P["I_y_w"],
        "lock_f": -Rw * Fxf_lock + Tbf,
        "lock_r": -Rw * Fxr_lock + Tbr,
    }


@cache
def build_commonroad_model(form: ModelForm | str = ModelForm.ORIGINAL) -> VehicleModel:
    """The STD's CasADi Functions in one form (original: 5 states; equivalent: frozen
    speed, 4 states, ``p`` ends with ``vx``), as a :class:`~vehstab.models.VehicleModel`
    (``f``, its exact Jacobians, the outputs of :data:`~vehstab.models.OUTPUT_NAMES`, the
    lock margins). The paper's inertia-force form is the paper's construction and is not
    offered for this family."""
    form = ModelForm(form)
    if form is ModelForm.PAPER:
        raise ValueError("the paper's inertia-force form belongs to the paper's car; the "
                         "CommonRoad family offers 'original' and 'equivalent'")
    names = commonroad_param_names()
    nv = len(names)
    u = ca.SX.sym("u", 2)
    if form is ModelForm.EQUIVALENT:
        x = ca.SX.sym("x", 4)
        p = ca.SX.sym("p", nv + 1)
        vx = p[nv]
        vy, r, wf, wr = x[0], x[1], x[2], x[3]
        x_names, p_names, wheel_index = ("vy", "r", "wf", "wr"), names + ("vx",), (2, 3)
    else:
        x = ca.SX.sym("x", 5)
        p = ca.SX.sym("p", nv)
        vx, vy, r, wf, wr = x[0], x[1], x[2], x[3], x[4]
        x_names, p_names, wheel_index = ("vx", "vy", "r", "wf", "wr"), names, (3, 4)
    e = commonroad_equations(vx, vy, r, wf, wr, u[0], u[1], p[:nv])
    rest = [e["dvy"], e["dr"], e["dwf"], e["dwr"]]
    xdot = ca.vertcat(*rest) if form is ModelForm.EQUIVALENT else ca.vertcat(e["dvx_noFI"],
                                                                              *rest)
    ins, inn = [x, u, p], ["x", "u", "p"]
    tag = f"cr_{form.value}"
    d = ca.densify
    f = ca.Function(f"f_{tag}", ins, [d(xdot)], inn, ["xdot"])
    jac = ca.Function(f"jac_{tag}", ins, [d(ca.jacobian(xdot, x)), d(ca.jacobian(xdot, u))],
                      inn, ["A", "B"])
    outputs = ca.Function(f"y_{tag}", ins, [d(ca.vertcat(*[e[n] for n in OUTPUT_NAMES]))],
                          inn, ["y"])
    lock = ca.Function(f"lock_{tag}", ins, [d(ca.vertcat(e["lock_f"], e["lock_r"]))], inn,
                       ["m"])
    return VehicleModel(form, x_names, ("delta", "Tb"), p_names, f, jac, outputs, lock,
                        wheel_index)
