"""Vehicle and tyre parameters: frozen, validated dataclasses.

The names are those of ``MODEL.md`` (``m``, ``Iz``, ``lf`` ... and ``front.Bx`` ...
``rear.Ey`` for the tyres). :meth:`Vehicle.to_vector` flattens a vehicle into the
parameter vector ``p`` that every CasADi Function of :mod:`vehstab.models` takes, in
the order of :func:`param_names`.
"""

from __future__ import annotations

import dataclasses
import json
import math
import sys
from collections.abc import Mapping
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any

import numpy as np

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover - exercised on Python 3.10 only
    import tomli as tomllib

__all__ = [
    "PARAMETER_RANGES",
    "parameter_ranges_markdown",
    "TyreAxle",
    "Vehicle",
    "paper_vehicle",
    "param_names",
    "load_vehicle",
    "save_vehicle",
]

#: Allowed physical range of every parameter: ``name -> (low, high, low inclusive, unit,
#: reason)`` (the high end is inclusive). Enforced by :class:`Vehicle` and
#: :class:`TyreAxle` (so by :meth:`Vehicle.with_values`, ``--set`` and parameter files),
#: and by continuation ranges. The bounds keep the model physical and its time scales
#: within what the integrators and solvers resolve: a wheel inertia of 1e-300 kg m^2, for
#: instance, makes the wheel mode 1e300 times faster than the body and hangs every solver.
PARAMETER_RANGES: dict[str, tuple[float, float, bool, str, str]] = {
    "m": (50.0, 1e5, True, "kg", "a light quadricycle to a heavy truck"),
    "Iz": (10.0, 1e6, True, "kg m^2", "yaw inertia of such vehicles"),
    "lf": (0.1, 10.0, True, "m", "axle distances of road vehicles"),
    "lr": (0.1, 10.0, True, "m", "axle distances of road vehicles"),
    "J": (1e-2, 100.0, True, "kg m^2", "wheel spin inertia; below 1e-2 the wheel mode is "
          "stiffer than the integrators resolve (a hang at 1e-300)"),
    "Re": (0.1, 2.0, True, "m", "rolling radius of road wheels"),
    "Cair_x": (0.0, 5.0, True, "-", "drag coefficients (0: no drag)"),
    "Cair_y": (0.0, 5.0, True, "-", "drag coefficients (0: no drag)"),
    "AL_x": (0.0, 50.0, True, "m^2", "frontal / side areas (0: no drag)"),
    "AL_y": (0.0, 100.0, True, "m^2", "frontal / side areas (0: no drag)"),
    "rho": (0.0, 5.0, True, "kg/m^3", "air density (0: vacuum)"),
    "beta": (0.0, 1.0, True, "-", "front share of the braking torque"),
    "mu": (0.05, 2.0, True, "-", "road adhesion: ice (about 0.05) to racing slicks"),
    "g": (1.0, 30.0, True, "m/s^2", "gravity (the model does not scale the tyre peaks with "
          "it; Earth 9.81)"),
    "rx1": (0.0, 1e3, True, "-", "combined-slip shape coefficients (MODEL.md: 35-40)"),
    "rx2": (0.0, 1e3, True, "-", "combined-slip shape coefficients"),
    "ry1": (0.0, 1e3, True, "-", "combined-slip shape coefficients"),
    "ry2": (0.0, 1e3, True, "-", "combined-slip shape coefficients"),
    "Bx": (0.1, 100.0, True, "-", "Magic Formula stiffness factor"),
    "By": (0.1, 100.0, True, "-", "Magic Formula stiffness factor"),
    "Cx": (0.1, 5.0, True, "-", "Magic Formula shape factor"),
    "Cy": (0.1, 5.0, True, "-", "Magic Formula shape factor"),
    "Dx": (1.0, 1e6, True, "N", "peak tyre force of one axle"),
    "Dy": (1.0, 1e6, True, "N", "peak tyre force of one axle"),
    "Ex": (-10.0, 1.0, True, "-", "Magic Formula curvature factor (E > 1: not a tyre curve)"),
    "Ey": (-10.0, 1.0, True, "-", "Magic Formula curvature factor (E > 1: not a tyre curve)"),
}


def _rng(name: str) -> tuple[float, float, bool]:
    lo, hi, incl, _unit, _why = PARAMETER_RANGES[name]
    return (lo, hi, incl)


def parameter_ranges_markdown() -> str:
    """The table of :data:`PARAMETER_RANGES` as Markdown (docs/PARAMETERS.md)."""
    lines = ["| parameter | allowed range | unit | why |", "|---|---|---|---|"]
    for name, (lo, hi, incl, unit, why) in PARAMETER_RANGES.items():
        shown = f"front.{name}, rear.{name}" if name in _TYRE_RANGE_NAMES else name
        lines.append(f"| {shown} | {'[' if incl else '('}{lo:g}, {hi:g}] | {unit} | {why} |")
    return "\n".join(lines) + "\n"


_TYRE_RANGE_NAMES = ("Bx", "By", "Cx", "Cy", "Dx", "Dy", "Ex", "Ey")


def _check(owner: str, name: str, value: Any, rng: tuple[float, float, bool]) -> float:
    lo, hi, lo_incl = rng
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, float, np.integer,
                                                                     np.floating)):
        raise ValueError(f"{owner}{name} must be a real number, got {value!r}")
    v = float(value)
    ok = math.isfinite(v) and (v >= lo if lo_incl else v > lo) and v <= hi
    if not ok:
        left = "[" if lo_incl else "("
        right = ")" if math.isinf(hi) else "]"
        why = ""
        if name in PARAMETER_RANGES:
            _l, _h, _i, unit, reason = PARAMETER_RANGES[name]
            why = f" {unit} ({reason})" if unit != "-" else f" ({reason})"
        raise ValueError(
            f"{owner}{name} = {value!r} is outside the allowed range "
            f"{left}{lo:g}, {hi:g}{right}{why}")
    return v


@dataclass(frozen=True)
class TyreAxle:
    """Magic Formula coefficients of one axle's tyre (single-track: one tyre per axle).

    Attributes
    ----------
    Bx, Cx, Dx, Ex : float
        Longitudinal stiffness factor [-], shape factor [-], peak force [N],
        curvature factor [-] (``Ex <= 1``).
    By, Cy, Dy, Ey : float
        The same for the lateral force (slip angle in rad).
    """

    Bx: float
    Cx: float
    Dx: float
    Ex: float
    By: float
    Cy: float
    Dy: float
    Ey: float

    _RANGES = {
        k: _rng(k) for k in ("Bx", "Cx", "Dx", "Ex", "By", "Cy", "Dy", "Ey")
    }

    def __post_init__(self) -> None:
        for f in fields(self):
            object.__setattr__(self, f.name, _check("tyre.", f.name, getattr(self, f.name),
                                                    self._RANGES[f.name]))

    @property
    def cornering_stiffness(self) -> float:
        """Initial slope of the pure lateral force, ``By Cy Dy`` [N/rad] (at mu = 1)."""
        return self.By * self.Cy * self.Dy

    @property
    def longitudinal_stiffness(self) -> float:
        """Initial slope of the pure longitudinal force, ``Bx Cx Dx`` [N] (at mu = 1)."""
        return self.Bx * self.Cx * self.Dx


_TYRE_FIELDS = ("Bx", "Cx", "Dx", "Ex", "By", "Cy", "Dy", "Ey")


def _replace_axle(tyre: TyreAxle, axle: str, changes: Mapping[str, Any]) -> TyreAxle:
    """``tyre`` with ``changes``; a bad value's message names the axle (``front.Bx``)."""
    try:
        return dataclasses.replace(tyre, **changes)
    except ValueError as e:
        msg = str(e)
        raise ValueError(msg.replace("tyre.", f"{axle}.", 1)) from None

_VEHICLE_RANGES: dict[str, tuple[float, float, bool]] = {
    k: _rng(k) for k in ("m", "Iz", "lf", "lr", "J", "Re", "Cair_x", "Cair_y", "AL_x", "AL_y",
                         "rho", "beta", "mu", "g", "rx1", "rx2", "ry1", "ry2")}


@dataclass(frozen=True)
class Vehicle:
    """Parameters of the single-track vehicle with braking (MODEL.md).

    Attributes
    ----------
    m : float
        Mass [kg].
    Iz : float
        Yaw moment of inertia [kg m^2].
    lf, lr : float
        Distance from the centre of gravity to the front / rear axle [m].
    J : float
        Spin inertia of one (axle's) wheel [kg m^2].
    Re : float
        Rolling radius [m].
    Cair_x, Cair_y : float
        Longitudinal / lateral air-drag coefficient [-] (0 switches drag off).
    AL_x, AL_y : float
        Longitudinal / lateral windward area [m^2].
    rho : float
        Air density [kg/m^3].
    beta : float
        Front share of the total braking torque [-], in [0, 1] (not the sideslip angle).
    mu : float
        Road adhesion scale [-]: multiplies every Magic Formula peak ``D``.
    g : float
        Gravity [m/s^2] (not used by the paper's equations; kept for load models).
    rx1, rx2, ry1, ry2 : float
        Combined-slip coefficients [-] (both axles).
    front, rear : TyreAxle
        Magic Formula coefficients of the front and the rear axle.
    """

    m: float = 1500.0
    Iz: float = 3000.0
    lf: float = 1.2
    lr: float = 1.3
    J: float = 2.0
    Re: float = 0.224
    Cair_x: float = 0.3
    Cair_y: float = 0.4
    AL_x: float = 1.7
    AL_y: float = 3.5
    rho: float = 1.2258
    beta: float = 0.7
    mu: float = 1.0
    g: float = 9.81
    rx1: float = 35.0
    rx2: float = 40.0
    ry1: float = 40.0
    ry2: float = 35.0
    front: TyreAxle = dataclasses.field(
        default_factory=lambda: TyreAxle(11.275, 1.56, 2574.8, 0.4109, 11.275, 1.56, 2574.7, -1.999)
    )
    rear: TyreAxle = dataclasses.field(
        default_factory=lambda: TyreAxle(
            18.631, 1.56, 1749.6, 0.4108, 18.631, 1.56, 1749.7, -1.7908
        )
    )

    def __post_init__(self) -> None:
        for name, rng in _VEHICLE_RANGES.items():
            object.__setattr__(self, name, _check("", name, getattr(self, name), rng))
        for axle in ("front", "rear"):
            t = getattr(self, axle)
            if not isinstance(t, TyreAxle):
                raise ValueError(f"{axle} must be a TyreAxle, got {type(t).__name__}")

    # ------------------------------------------------------------------ derived
    @property
    def L(self) -> float:
        """Wheelbase ``lf + lr`` [m]."""
        return self.lf + self.lr

    @property
    def lock_torques(self) -> tuple[float, float]:
        """Total braking torques [N m] above which the front / rear wheel cannot roll in
        steady state: its share (``beta Tb``, ``(1 - beta) Tb``) exceeds ``mu Dx Re`` (the
        tyre's peak longitudinal force; with lateral slip it is lower still, so the true
        limits lie below). ``inf`` for a wheel without brake share."""
        b, inf = self.beta, float("inf")
        front = self.mu * self.front.Dx * self.Re / b if b > 0 else inf
        rear = self.mu * self.rear.Dx * self.Re / (1 - b) if b < 1 else inf
        return float(front), float(rear)

    @property
    def rolling_torque_limit(self) -> float:
        """Total braking torque [N m] above which some wheel cannot roll in steady state:
        the smaller of :attr:`lock_torques`."""
        return min(self.lock_torques)

    def rolling_torque_limit_on(self, mu: float) -> float:
        """:attr:`rolling_torque_limit` [N m] on the road ``mu`` (proportional to it on
        this car)."""
        return self.rolling_torque_limit * (float(mu) / self.mu)

    @property
    def max_lateral_acceleration(self) -> float:
        """``a_max = mu (Dy_front + Dy_rear) / m`` [m/s^2]: the lateral acceleration at both
        tyres' peak forces (about 0.29 g for the paper car), the one formula of the
        envelope's yaw-rate bound, the sine with dwell's scale and the basin's yaw scale."""
        return self.mu * (self.front.Dy + self.rear.Dy) / self.m

    @property
    def front_brake_share(self) -> float:
        """Front share of the braking torque [-] (``beta``)."""
        return self.beta

    @property
    def peak_forces(self) -> tuple[float, float, float, float]:
        """The tyres' peak forces on a road of ``mu = 1`` ``(Dx_f, Dx_r, Dy_f, Dy_r)`` [N]
        (independent of the axle load on this car)."""
        return (self.front.Dx, self.rear.Dx, self.front.Dy, self.rear.Dy)

    @property
    def rear_lateral_shape(self) -> tuple[float, float, float]:
        """``(B, C, E)`` of the rear tyre's pure lateral Magic Formula on this road (where
        its peak lies: ``D`` and ``mu`` scale the force only)."""
        return (self.rear.By, self.rear.Cy, self.rear.Ey)

    @property
    def cornering_stiffnesses(self) -> tuple[float, float]:
        """Front and rear cornering stiffness on this road ``C = B C D mu`` [N/rad]."""
        return (self.front.cornering_stiffness * self.mu,
                self.rear.cornering_stiffness * self.mu)

    @property
    def understeer_gradient(self) -> float:
        """Linear stability factor ``K = m (lr/Cf - lf/Cr) / L^2`` [s^2/m^2], ``C = B C D mu``."""
        cf, cr = self.cornering_stiffnesses
        return self.m * (self.lr / cf - self.lf / cr) / self.L**2

    # ------------------------------------------------------------------ flat access
    def get(self, name: str) -> float:
        """Value of a parameter by its flat name (``"m"``, ``"front.Bx"``, ...)."""
        _check_name(name)
        if "." in name:
            axle, coef = name.split(".")
            return getattr(getattr(self, axle), coef)
        return getattr(self, name)

    def replace(self, **changes: Any) -> Vehicle:
        """A copy with some fields changed; tyres may be given as ``TyreAxle`` or a mapping.

        Flat names with a dot cannot be keywords: use :meth:`with_values` for those.
        """
        for k in ("front", "rear"):
            if k in changes and isinstance(changes[k], Mapping):
                changes[k] = dataclasses.replace(getattr(self, k), **changes[k])
        unknown = set(changes) - {f.name for f in fields(self)}
        if unknown:
            raise ValueError(f"unknown vehicle parameter(s) {sorted(unknown)}; "
                             f"allowed: {', '.join(param_names())}")
        return dataclasses.replace(self, **changes)

    def with_values(self, values: Mapping[str, float]) -> Vehicle:
        """A copy with parameters changed by flat name, e.g. ``{"mu": 0.8, "front.Dy": 2500}``;
        every value is checked against :data:`PARAMETER_RANGES`.

        Examples
        --------
        >>> from vehstab.models import paper_vehicle
        >>> paper_vehicle().with_values({"mu": 0.8, "front.Dy": 2600.0}).front.Dy
        2600.0
        >>> paper_vehicle().with_values({"J": 1e-300})
        Traceback (most recent call last):
        ...
        ValueError: J = 1e-300 is outside the allowed range [0.01, 100] kg m^2 (wheel spin ...
        """
        if not isinstance(values, Mapping):
            raise TypeError(f"values must be a mapping of parameter names to numbers, got "
                            f"{type(values).__name__}")
        top: dict[str, Any] = {}
        tyres: dict[str, dict[str, float]] = {"front": {}, "rear": {}}
        for name, value in values.items():
            _check_name(name)
            if "." in name:
                axle, coef = name.split(".")
                tyres[axle][coef] = value
            else:
                top[name] = value
        for axle, ch in tyres.items():
            if ch:
                top[axle] = _replace_axle(getattr(self, axle), axle, ch)
        return dataclasses.replace(self, **top)

    def to_vector(self) -> np.ndarray:
        """The parameter vector ``p`` in the order of :func:`param_names` (a new array)."""
        vec = self.__dict__.get("_vector")
        if vec is None:
            vec = np.array([self.get(n) for n in param_names()], dtype=float)
            object.__setattr__(self, "_vector", vec)  # cache: the instance is frozen
        return vec.copy()

    @classmethod
    def from_vector(cls, p: Any) -> Vehicle:
        """Inverse of :meth:`to_vector` (validates every value)."""
        p = np.asarray(p, dtype=float).ravel()
        names = param_names()
        if p.size != len(names):
            raise ValueError(f"p must have {len(names)} entries ({', '.join(names)}), got {p.size}")
        return cls().with_values(dict(zip(names, p.tolist(), strict=True)))

    def to_dict(self) -> dict[str, Any]:
        """Nested plain dict (tyres as sub-dicts), as written to TOML/JSON."""
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> Vehicle:
        """Build from a (possibly partial) nested dict; missing keys take the paper values.
        A ``family`` key, if present, must be ``"paper"``."""
        d = dict(d)
        fam = d.pop("family", "paper")
        if fam != "paper":
            raise ValueError(f"family = {fam!r}: a Vehicle is of the 'paper' family")
        unknown = set(d) - {f.name for f in fields(cls)}
        if unknown:
            raise ValueError(f"unknown vehicle parameter(s) {sorted(unknown)}; "
                             f"allowed: {', '.join(param_names())}")
        base = cls()
        for axle in ("front", "rear"):
            if axle in d:
                sub = d[axle]
                if not isinstance(sub, Mapping):
                    raise ValueError(f"{axle} must be a table of {', '.join(_TYRE_FIELDS)}")
                bad = set(sub) - set(_TYRE_FIELDS)
                if bad:
                    names = sorted(f"{axle}.{b}" for b in bad)
                    raise ValueError(f"unknown tyre parameter(s) {names}; "
                                     f"allowed: {', '.join(_TYRE_FIELDS)}")
                d[axle] = _replace_axle(getattr(base, axle), axle, sub)
        return dataclasses.replace(base, **d)


def param_names() -> tuple[str, ...]:
    """Flat parameter names, in the order of the parameter vector ``p``."""
    return _PARAM_NAMES


_PARAM_NAMES: tuple[str, ...] = tuple(_VEHICLE_RANGES) + tuple(
    f"{axle}.{c}" for axle in ("front", "rear") for c in _TYRE_FIELDS
)


def _check_name(name: str) -> None:
    if name not in _PARAM_NAMES:
        raise ValueError(f"unknown vehicle parameter {name!r}; allowed: {', '.join(_PARAM_NAMES)}")


def paper_vehicle() -> Vehicle:
    """The vehicle of Wang et al. (2023), values of MODEL.md (beta = 0.7, mu = 1)."""
    return Vehicle()


def load_vehicle(path: str | Path) -> Any:
    """Read a vehicle from a TOML or JSON file (by suffix); missing keys take paper values.

    The file may hold the parameters at its top level or under a ``[vehicle]`` table.
    ``family = "commonroad-std"`` makes it a CommonRoad car
    (:func:`vehstab.models.commonroad.commonroad_from_mapping`: its parameters, starting
    from the built-in car named by ``base``, or all of them given).
    """
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix not in (".toml", ".json"):
        raise ValueError(f"parameter file {str(path)!r} must end in .toml or .json")
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise ValueError(f"cannot read parameter file {str(path)!r}: {exc.strerror}") from None
    except UnicodeDecodeError as exc:
        raise ValueError(f"parameter file {str(path)!r} is not UTF-8 text (byte "
                         f"{exc.start})") from None
    try:
        if suffix == ".toml":
            data = tomllib.loads(text)
        else:
            data = json.loads(text)
    except (tomllib.TOMLDecodeError, json.JSONDecodeError) as exc:
        raise ValueError(f"cannot parse parameter file {str(path)!r}: {exc}") from None
    if not isinstance(data, Mapping):
        raise ValueError(f"parameter file {str(path)!r} must hold an object of parameter "
                         f"names, got {type(data).__name__}")
    if "vehicle" in data:
        others = sorted(k for k in data if k != "vehicle")
        if others:
            raise ValueError(f"parameter file {str(path)!r}: key(s) {others} beside its "
                             "[vehicle] table; put every parameter in one place (the top "
                             "level or the [vehicle] table)")
        if not isinstance(data["vehicle"], Mapping):
            raise ValueError(f"parameter file {str(path)!r}: 'vehicle' must be a table of "
                             "parameters")
        data = data["vehicle"]
    try:
        if data.get("family", "paper") != "paper":
            from .commonroad import commonroad_from_mapping

            return commonroad_from_mapping(data)
        return Vehicle.from_dict(data)
    except ValueError as exc:
        raise ValueError(f"parameter file {str(path)!r}: {exc}") from None


def vehicle_toml(vehicle: Any) -> str:
    """The vehicle as TOML text (scalars first, then ``[front]`` and ``[rear]``)."""
    import tomli_w

    return tomli_w.dumps(vehicle.to_dict())


def save_vehicle(vehicle: Any, path: str | Path) -> Path:
    """Write a vehicle to TOML or JSON (by suffix), atomically."""
    from vehstab.core.io import atomic_write_text

    path = Path(path)
    suffix = path.suffix.lower()
    if suffix == ".toml":
        text = vehicle_toml(vehicle)
    elif suffix == ".json":
        text = json.dumps(vehicle.to_dict(), indent=2)
    else:
        raise ValueError(f"parameter file {str(path)!r} must end in .toml or .json")
    return atomic_write_text(path, text)
