"""What a vehicle model provides to the rest of the toolkit: one type, :class:`ModelFamily`.

Two families today: the paper's single-track car (:class:`~vehstab.models.Vehicle`, tyre
forces independent of the axle load) and CommonRoad's single-track drift model with static
load transfer (:class:`~vehstab.models.commonroad.CommonRoadVehicle`). ``region/``,
``ocp/``, the CLI and the caches take a model through this type (:func:`family`), never
from a family's own builder, and hold no special case of one family.

A family provides:

- its vehicle type (validated, frozen; ``to_vector``/``from_vector``/``to_dict``/
  ``from_dict``/``with_values``) and its parameter names, in vector order;
- the states ``x = (vx, vy, r, wf, wr)`` and inputs ``u = (delta, Tb)`` with units (the
  same for every family: the pipeline is written for them);
- its model in the original and frozen-speed forms (:class:`~vehstab.models.VehicleModel`:
  right-hand side, exact Jacobians, tyre outputs, wheel-lock margins);
- the names of two geometric parameters the solvers' guesses need (the centre of mass to
  front axle distance, the wheel radius);
- whether it has energy powers (the energy verification needs them).

Every vehicle type offers the derived quantities the pipeline reads: ``L``, ``lf``,
``lr``, ``Re``, ``m``, ``mu``, ``g``, ``lock_torques``, ``rolling_torque_limit``,
``max_lateral_acceleration``, ``understeer_gradient``, ``cornering_stiffnesses``; tested
for both families in ``tests/test_family.py``.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from .dynamics import ModelForm, VehicleModel, build_model
from .parameters import Vehicle, paper_vehicle, param_names

__all__ = ["ModelFamily", "family", "vehicle_model", "family_of", "is_vehicle", "FAMILIES",
           "vehicle_arg", "vehicle_from_dict", "family_of_p", "function_suffix",
           "X_NAMES", "X_UNITS", "U_NAMES", "U_UNITS", "VEHICLE_PROPERTIES"]

#: The states every family has, in vector order, and their units.
X_NAMES = ("vx", "vy", "r", "wf", "wr")
X_UNITS = ("m/s", "m/s", "rad/s", "rad/s", "rad/s")
#: The inputs every family has, and their units.
U_NAMES = ("delta", "Tb")
U_UNITS = ("rad", "N m")

#: The derived quantities every family's vehicle type offers (checked at registration).
VEHICLE_PROPERTIES = ("L", "lf", "lr", "Re", "m", "mu", "g", "lock_torques",
                      "rolling_torque_limit", "max_lateral_acceleration",
                      "understeer_gradient", "cornering_stiffnesses", "front_brake_share",
                      "peak_forces", "rear_lateral_shape", "rolling_torque_limit_on")


@dataclass(frozen=True)
class ModelFamily:
    """One vehicle model family, as the pipeline sees it.

    Attributes
    ----------
    name : str
        Stored with every result (``"paper"``, ``"commonroad-std"``).
    vehicle_type : type
        The family's vehicle class.
    param_names : tuple of str
        Names of the parameter vector ``p``'s entries, in order.
    build : callable
        ``build(form) -> VehicleModel`` for ``form`` in :attr:`forms`.
    default : callable
        ``default() -> vehicle``: the family's default vehicle.
    forms : tuple of ModelForm
        The forms the family offers.
    front_distance, wheel_radius : str
        Parameter names of the centre of mass to front axle distance [m] and the wheel
        radius [m] (the solvers' free-rolling guesses and wheel-centre speeds).
    energy : bool
        Whether the family has energy powers (:mod:`vehstab.models.energy`).
    rolling_slip : float
        Bound [-] on the longitudinal slip ``kappa`` of a wheel rolling free without
        torque: 0 for the paper's tyre (``F_x(0) = 0``); CommonRoad's tyre has shifts
        (``p_hx1``, ``p_vx1``) that put its free-rolling slip at about +0.0014, so 0.01.
        Search boxes count their ``slip_max`` from it.
    default_tb_range : callable
        ``default_tb_range(vehicle) -> (lo, hi)``: the braking torques [N m] a region
        covers by default (the paper's figures: 0 to 900 N m; CommonRoad's car: up to its
        acceleration limit ``m R_w a_max``, past which the torque is clamped).
    bound_tb_grid : callable
        ``bound_tb_grid(vehicle) -> (tb_max, tb_step)``: the torque axis [N m] of the
        region bound by default (the paper's car: 0 to 1000 N m by 10; CommonRoad's: to
        its acceleration limit, rounded up, by 25).
    cache_name : str
        The model's name in cache keys and result files (the paper's is
        ``"paper-single-track"``, as before there were families).
    wheel_rate : callable
        ``wheel_rate(vehicle) -> |lambda| vx`` [m/s^2]: a bound on the stiff wheel
        eigenvalue times the speed, which sets the explicit integrators' sub-steps. The
        paper's car: 1400 (MODEL.md's -1136 / vx with a margin). CommonRoad's:
        ``1.1 p_kx1 F_z,max R_w^2 / I_y_w`` with the largest axle load at CommonRoad's
        acceleration limit (14 000 to 23 000: its wheels are 10 to 15 times stiffer);
        the scan of ``tests/test_family.py`` checks the bound.
    torque_scale : callable
        ``torque_scale(vehicle) -> k`` [-]: the factor by which the controllers' default
        torques (limits, rates, cost scales, the scenarios' brake requests), tuned for the
        paper's car, are scaled for this car: 1 for the paper's family; for CommonRoad's,
        its rolling-torque limit on the dry road over the paper car's (824 N m), so a
        request of 300 N m on the paper's car (36 % of the way to wheel lock) is the same
        share of this car's.
    lock_margins : callable
        ``lock_margins(p, Tb) -> (front, rear)``: for the parameters ``p`` (a mapping from
        :attr:`param_names` to numbers or CasADi symbols) and the total braking torque
        ``Tb`` [N m], each wheel's straight-braking lock margin [N m]: the most its tyre
        can return, ``R_e`` times its peak longitudinal force, less its share of ``Tb``
        (negative: the wheel has no rolling steady state). Zero at :attr:`lock_torques`;
        written symbolically so the certificates can enclose it in intervals.
    """

    name: str
    vehicle_type: type
    param_names: tuple[str, ...]
    build: Callable[[ModelForm], VehicleModel]
    default: Callable[[], Any]
    forms: tuple[ModelForm, ...]
    front_distance: str
    wheel_radius: str
    energy: bool
    rolling_slip: float
    default_tb_range: Callable[[Any], tuple[float, float]]
    bound_tb_grid: Callable[[Any], tuple[float, float]]
    cache_name: str
    wheel_rate: Callable[[Any], float]
    torque_scale: Callable[[Any], float]
    lock_margins: Callable[[Any, Any], tuple[Any, Any]]

    x_names = X_NAMES
    x_units = X_UNITS
    u_names = U_NAMES
    u_units = U_UNITS

    def __post_init__(self) -> None:
        for n in (self.front_distance, self.wheel_radius):
            if n not in self.param_names:
                raise ValueError(f"family {self.name!r}: {n!r} is not one of its parameters")
        fields = getattr(self.vehicle_type, "__dataclass_fields__", {})
        missing = [k for k in VEHICLE_PROPERTIES
                   if not (hasattr(self.vehicle_type, k) or k in fields)]
        if missing:
            raise TypeError(f"family {self.name!r}: {self.vehicle_type.__name__} lacks "
                            f"{missing}")

    @property
    def n_p(self) -> int:
        """Length of the parameter vector."""
        return len(self.param_names)

    @property
    def mu_index(self) -> int:
        """Position of the road factor ``mu`` in the parameter vector."""
        return self.param_names.index("mu")

    def model(self, form: ModelForm | str = ModelForm.ORIGINAL) -> VehicleModel:
        """The family's CasADi Functions in ``form`` (``ValueError`` for a form it lacks)."""
        form = ModelForm(form)
        if form not in self.forms:
            self.build(form)  # the family's own refusal, which says why
            raise ValueError(f"the {self.name} family offers the forms "
                             f"{[f.value for f in self.forms]}, not {form.value!r}")
        return self.build(form)

    def from_vector(self, p: Any) -> Any:
        """The family's vehicle from its parameter vector."""
        return self.vehicle_type.from_vector(p)

    def from_dict(self, d: Any) -> Any:
        """The family's vehicle from its ``to_dict``."""
        return self.vehicle_type.from_dict(d)


def _paper() -> ModelFamily:
    return ModelFamily("paper", Vehicle, param_names(), build_model, paper_vehicle,
                       (ModelForm.ORIGINAL, ModelForm.EQUIVALENT, ModelForm.PAPER),
                       "lf", "Re", True, 0.0, lambda v: (0.0, 900.0),
                       lambda v: (1000.0, 10.0), "paper-single-track", lambda v: 1400.0,
                       lambda v: 1.0, _paper_lock_margins)


def _paper_lock_margins(p: Any, Tb: Any) -> tuple[Any, Any]:
    # the paper's tyre: |F_x| <= mu D_x (|sin| <= 1, the combined-slip weight <= 1)
    return (p["mu"] * p["front.Dx"] * p["Re"] - p["beta"] * Tb,
            p["mu"] * p["rear.Dx"] * p["Re"] - (1 - p["beta"]) * Tb)


def _commonroad_lock_margins(p: Any, Tb: Any) -> tuple[Any, Any]:
    # CommonRoad's tyre: |F_x| <= mu p_dx1 F_z, the axle loads shifted by the braking
    # deceleration Tb / (m R_w) (MODEL: F_zf = m (g b + a_x h_s) / L)
    from .commonroad import G_COMMONROAD

    k = p["mu"] * p["tyre.p_dx1"]
    ax = Tb / (p["m"] * p["R_w"])
    L = p["a"] + p["b"]
    fzf = p["m"] * (G_COMMONROAD * p["b"] + ax * p["h_s"]) / L
    fzr = p["m"] * (G_COMMONROAD * p["a"] - ax * p["h_s"]) / L
    return (k * fzf * p["R_w"] - p["T_sb"] * Tb, k * fzr * p["R_w"] - (1 - p["T_sb"]) * Tb)


def _commonroad() -> ModelFamily:
    from .commonroad import (
        CommonRoadVehicle,
        build_commonroad_model,
        commonroad_param_names,
        commonroad_vehicle,
    )

    return ModelFamily("commonroad-std", CommonRoadVehicle, commonroad_param_names(),
                       build_commonroad_model, commonroad_vehicle,
                       (ModelForm.ORIGINAL, ModelForm.EQUIVALENT), "a", "R_w", False, 0.01,
                       lambda v: (0.0, float(v.tb_max)),
                       lambda v: (25.0 * math.ceil(v.tb_max / 25.0), 25.0), "commonroad-std",
                       _commonroad_wheel_rate, _paper_torque_ratio, _commonroad_lock_margins)


def _paper_torque_ratio(v: Any) -> float:
    dry = v.with_values({"mu": 1.0}).rolling_torque_limit
    return float(dry / paper_vehicle().rolling_torque_limit)


def _commonroad_wheel_rate(v: Any) -> float:
    fz = max(v.m * (v.g * v.b + v.h_s * v.a_max) / v.L, v.m * v.g * v.a / v.L)
    return 1.1 * v.tyre["p_kx1"] * fz * v.R_w**2 / v.I_y_w


#: Family names, as stored with results.
FAMILIES = ("paper", "commonroad-std")
_REGISTRY: dict[str, ModelFamily] = {}


def family(which: Any = "paper") -> ModelFamily:
    """The :class:`ModelFamily` named ``which``, or of the vehicle ``which``
    (``ValueError`` for an unknown name, ``TypeError`` for anything else)."""
    name = which if isinstance(which, str) else family_of(which)
    if name not in FAMILIES:
        raise ValueError(f"unknown model family {name!r}; allowed: {', '.join(FAMILIES)}")
    if name not in _REGISTRY:
        _REGISTRY[name] = _paper() if name == "paper" else _commonroad()
    return _REGISTRY[name]


_BY_LENGTH: dict[int, str] = {}


def family_of_p(p: Any) -> ModelFamily:
    """The model family of a parameter vector ``p`` (numeric or CasADi), from its length:
    the families' vectors differ in length (checked), so a ``p`` can never be evaluated
    with another family's equations."""
    if not _BY_LENGTH:
        for name in FAMILIES:
            n = family(name).n_p
            if n in _BY_LENGTH:
                raise RuntimeError(f"families {_BY_LENGTH[n]!r} and {name!r} have "
                                   f"parameter vectors of the same length {n}")
            _BY_LENGTH[n] = name
    shape = getattr(p, "shape", None)
    n = int(shape[0]) if shape is not None and len(shape) else len(p)
    try:
        return family(_BY_LENGTH[n])
    except KeyError:
        raise ValueError(f"a parameter vector of {n} entries is of no model family (they "
                         f"have {' or '.join(str(k) for k in sorted(_BY_LENGTH))})") from None


def is_vehicle(obj: Any) -> bool:
    """Is ``obj`` a vehicle of a known family?"""
    from .commonroad import CommonRoadVehicle

    return isinstance(obj, (Vehicle, CommonRoadVehicle))


def family_of(vehicle: Any) -> str:
    """The family name of ``vehicle`` (``TypeError`` for anything else)."""
    from .commonroad import CommonRoadVehicle

    if isinstance(vehicle, Vehicle):
        return "paper"
    if isinstance(vehicle, CommonRoadVehicle):
        return "commonroad-std"
    raise TypeError(f"vehicle must be a Vehicle or a CommonRoadVehicle, got "
                    f"{type(vehicle).__name__}")


def vehicle_model(vehicle: Any, form: ModelForm | str = ModelForm.ORIGINAL) -> VehicleModel:
    """The CasADi Functions of ``vehicle``'s family in ``form``."""
    return family(vehicle).model(form)


def vehicle_from_dict(d: Any) -> Any:
    """A vehicle of either family from its ``to_dict`` (the ``family`` key, default
    ``"paper"``)."""
    return family(dict(d).get("family", "paper")).from_dict(d)


def function_suffix(fam: str) -> str:
    """The suffix of a family's CasADi Function names: empty for the paper's car (its
    names as they were), ``"_commonroad_std"`` for CommonRoad's (CasADi names allow
    ``[A-Za-z0-9_]`` only)."""
    return "" if fam == "paper" else "_" + fam.replace("-", "_")


def vehicle_arg(vehicle: Any, name: str = "vehicle") -> Any:
    """``vehicle`` checked to be a vehicle of a known family; ``None`` gives the paper's
    car. Anything else is a ``TypeError`` naming the argument (a mapping: build it with
    :func:`vehicle_from_dict`)."""
    if vehicle is None:
        return paper_vehicle()
    if not is_vehicle(vehicle):
        hint = " (build it with vehicle_from_dict)" if isinstance(vehicle, dict) else ""
        raise TypeError(f"{name} must be a Vehicle, a CommonRoadVehicle or None, got "
                        f"{type(vehicle).__name__}{hint}")
    return vehicle
