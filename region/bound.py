"""The region's bound ``delta_max(vx, Tb)`` as a validated table: the constraint set of the
controllers, the reference of the metrics and the plots.

The region connected to straight-line driving at speed ``vx`` is
``{(delta, Tb): |delta| < delta_max(vx, Tb)}`` (:mod:`vehstab.region.stability`). A
controller needs it at every speed a stop passes through and as a smooth function, so
:class:`RegionBound` holds ``delta_max`` on a grid of speeds (default 3 to 60 m/s) and
torques (default 0 to 1000 N m), built from :func:`~vehstab.region.first_loss` scans, the
region's own definition (each grid value is an exact located fold, Hopf or wheel-lock
point, so the bound never relies on interpolation across a change of boundary kind).

Axes are data. The grid is ``(mu, vx, Tb)``: one layer per road adhesion ``mu`` (by default
the single layer of the vehicle's own ``mu``), each layer computed, validated and cached
on its own, so a bound over several roads is the same type holding more layers, and a
vehicle model family is a field of the key (``model``).

From each layer's exact values:

* ``eroded`` values: at each grid point the smallest exact value over it and its
  neighbours in Tb, so that an interpolant between grid points does not reach over a
  sharp drop (wheel lock near 824 N m falls from 0.017 rad to 0 within 10 N m);
* a bilinear interpolant of the eroded values, shifted down by an **inner margin**: the
  largest amount by which the interpolant exceeds exact first-loss scans at held-out
  points (the midpoints of the grid cells in Tb, at every grid speed and at the midpoints
  between grid speeds), plus ``margin_pad``. ``delta_max(vx, Tb) = max(interpolant -
  margin, 0)`` is below every exact value checked; the margin and its check are stored;
* where nothing bounds the region up to the scan limit, the bound is ``delta_cap`` (the
  actuator limit by default): "unbounded" and "outside the grid" are told apart;
* a speed or a road outside the grid is refused (``ValueError`` naming the range), never
  clamped (the CasADi function alone clamps the speed, for predictions that run below the
  grid at the end of a stop).

Layers are cached on disk (plain JSON, never pickle) under ``tables/`` of the one cache
root (:func:`vehstab.core.cache.cache_root`), keyed by the vehicle's parameters, the model
and the settings, with a content hash; a layer that does not parse, does not match its key
or hash, or whose stored margin or spot-checked values (fresh first-loss scans on load)
disagree, is ignored with one warning, recomputed and replaced atomically.

A run builds or loads its bound once and hands the object itself to its workers (it
pickles as its arrays), never a path.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import warnings
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from vehstab.core.settings import check_keys, typed
from vehstab.models import Vehicle
from vehstab.models.family import vehicle_arg, vehicle_from_dict

__all__ = ["BoundSettings", "RegionBound", "region_bound", "half_planes", "clip_to_bound",
           "held_bound",
           "spot_check", "DEFAULT_SPEEDS", "DEFAULT_ROADS", "REGION_TOL", "SPOT_CHECKS",
           "SPOT_TOL", "MODEL"]

#: Speeds [m/s] of the default grid: dense where the region changes fastest (low speed),
#: from below the slowest a closed loop runs (it stops at a total speed of 1 m/s with
#: a sideslip of at most 0.5 rad, so vx >= 0.88 m/s) to the top speed the command line accepts.
DEFAULT_SPEEDS = (0.5, 1.0, 2.0, 3.0, 4.0, 5.0, 6.5, 8.0, 10.0, 12.5, 15.0, 17.5, 20.0, 23.0,
                  26.0, 30.0, 35.0, 40.0, 45.0, 50.0, 55.0, 60.0)

#: Roads [-] of the bound a controller that estimates the road uses (one layer each). On a
#: dry road the estimate's band is about (0.95, 1.0): the layer at 0.95 spares that band the
#: interpolation over 0.9-1.0, whose validated margin lowered the bound by about 1.5 % at
#: low torque (the yaw-rate error of the LTV-MPC against perfect information at 50 m/s
#: step-steer-brake: +4.6 % without it, +0.9 % with it).
DEFAULT_ROADS = (0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9, 0.95, 1.0)

#: Tolerance [rad] by which a controller keeps its steering inside the bound (constraints
#: are tightened by it, so applied inputs lie inside the region, not on it within the
#: solver's precision).
REGION_TOL = 1e-5

#: The vehicle model family of the paper (the default; the key records the family).
MODEL = "paper-single-track"

_SCHEMA = "vehstab.region_bound/1"
_EPS = 1e-4  # rad: the smoothing width of max(s, 0)


@dataclass(frozen=True)
class BoundSettings:
    """How a :class:`RegionBound` is computed.

    Attributes
    ----------
    speeds : tuple of float
        Grid speeds [m/s], increasing, at least 2.
    tb_max : float or None
        Largest braking torque [N m] of the grid (from 0); None (the default): the
        vehicle family's (:attr:`~vehstab.models.family.ModelFamily.bound_tb_grid`,
        1000 N m for the paper's car), filled in by :meth:`for_vehicle`.
    tb_step : float or None
        Grid step in Tb [N m]; None: the family's (10 N m for the paper's car).
    delta_scan : float
        Largest steering angle [rad] a first-loss scan goes to; beyond it the region counts
        as unbounded.
    delta_cap : float
        Bound [rad] used where the region is unbounded up to ``delta_scan`` (the actuator
        limit of the controllers by default).
    margin_pad : float
        Added to the validated margin [rad].
    interpolation : {"linear"}
        Bilinear between grid points: never above its data, continuous, piecewise smooth.
    """

    speeds: tuple[float, ...] = DEFAULT_SPEEDS
    tb_max: float | None = None
    tb_step: float | None = None
    delta_scan: float = 0.15
    delta_cap: float = 0.1
    margin_pad: float = 2e-4
    interpolation: str = "linear"

    def __post_init__(self) -> None:
        sp = tuple(float(v) for v in self.speeds)
        if len(sp) < 2 or any(not (np.isfinite(v) and v > 0) for v in sp) or \
                np.any(np.diff(sp) <= 0):
            raise ValueError(f"speeds = {self.speeds!r} must be >= 2 increasing positive "
                             "speeds [m/s]")
        object.__setattr__(self, "speeds", sp)
        if self.tb_max is not None and not (np.isfinite(self.tb_max) and self.tb_max > 0):
            raise ValueError(f"tb_max = {self.tb_max!r} N m is outside the allowed range (0, inf)")
        if self.tb_step is not None and self.tb_max is not None and not (
                np.isfinite(self.tb_step) and 0 < self.tb_step <= self.tb_max / 2):
            raise ValueError(f"tb_step = {self.tb_step!r} N m is outside the allowed range "
                             f"(0, tb_max/2]")
        if self.tb_step is not None and not (np.isfinite(self.tb_step) and self.tb_step > 0):
            raise ValueError(f"tb_step = {self.tb_step!r} N m is outside the allowed range "
                             f"(0, tb_max/2]")
        if not (0 < self.delta_scan < np.pi / 2):
            raise ValueError(f"delta_scan = {self.delta_scan!r} rad is outside (0, pi/2)")
        if not (0 < self.delta_cap <= self.delta_scan):
            raise ValueError(f"delta_cap = {self.delta_cap!r} rad is outside (0, delta_scan]")
        if self.interpolation != "linear":
            raise ValueError(f"interpolation = {self.interpolation!r} must be 'linear' (a "
                             "cubic rings at the region's steps: a 10-40x larger margin)")
        if not (0 <= self.margin_pad < 0.01):
            raise ValueError(f"margin_pad = {self.margin_pad!r} rad is outside [0, 0.01)")

    def for_vehicle(self, vehicle: Any) -> BoundSettings:
        """These settings with ``tb_max`` and ``tb_step`` filled in from ``vehicle``'s
        family where they are None."""
        if self.tb_max is not None and self.tb_step is not None:
            return self
        from vehstab.models.family import family

        hi, step = family(vehicle).bound_tb_grid(vehicle)
        return dataclasses.replace(self, tb_max=float(self.tb_max or hi),
                                   tb_step=float(self.tb_step or step))

    @property
    def tb_grid(self) -> np.ndarray:
        if self.tb_max is None or self.tb_step is None:
            raise ValueError("BoundSettings.tb_grid: tb_max and tb_step are not set; call "
                             "for_vehicle(vehicle) first")
        n = int(round(self.tb_max / self.tb_step))
        return np.linspace(0.0, n * self.tb_step, n + 1)

    def to_dict(self) -> dict[str, Any]:
        d = dataclasses.asdict(self)
        d["speeds"] = list(self.speeds)
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> BoundSettings:
        d = check_keys(cls, d, "region bound")
        if "speeds" in d:
            d["speeds"] = tuple(d["speeds"])
        return cls(**d)


# --------------------------------------------------------------------------- one layer
def _key(vehicle: Vehicle, settings: BoundSettings, model: str = MODEL) -> str:
    blob = json.dumps({"schema": _SCHEMA, "model": model, "vehicle": vehicle.to_dict(),
                       "settings": settings.to_dict()}, sort_keys=True)
    return hashlib.sha256(blob.encode()).hexdigest()[:24]


def _scan(job: tuple[dict[str, Any], float, tuple[float, ...], float]) -> list[float]:
    """First-loss ``delta`` [rad] at one speed for each Tb (NaN: unbounded to the scan)."""
    from .stability import RegionSettings, first_loss

    vdict, vx, tbs, dscan = job
    v = vehicle_from_dict(vdict)
    st = RegionSettings(tb_range=(0.0, max(max(tbs), 1.0)), delta_limit=dscan)
    return [float(first_loss(vx, float(tb), v, st)[0].delta) for tb in tbs]


def _capped(a: np.ndarray, cap: float) -> np.ndarray:
    return np.minimum(np.where(np.isnan(a), cap, a), cap)


def _erode(exact: np.ndarray, check: np.ndarray, cap: float) -> np.ndarray:
    """One layer's grid values after erosion along Tb (the smallest capped exact value over
    each point, its two neighbours in Tb and the held-out midpoints next to it) and, at
    each cell whose centre the bilinear interpolant puts above the exact value between two
    speeds, the cell's corners lowered by the excess [rad]."""
    e = _capped(exact, cap)
    nv, nt = e.shape
    mid = _capped(check[:nv], cap)  # (nv, nt-1) at the grid speeds
    pad = np.pad(e, ((0, 0), (1, 1)), mode="edge")
    out = np.minimum(np.minimum(pad[:, :-2], pad[:, 1:-1]), pad[:, 2:])
    out[:, 1:] = np.minimum(out[:, 1:], mid)
    out[:, :-1] = np.minimum(out[:, :-1], mid)
    between = _capped(check[nv:], cap)
    for _ in range(6):
        centre = 0.25 * (out[:-1, :-1] + out[:-1, 1:] + out[1:, :-1] + out[1:, 1:])
        over = np.maximum(centre - between, 0.0)
        if not np.any(over > 0):
            break
        for a, b in ((0, 0), (0, 1), (1, 0), (1, 1)):
            sl = (slice(a, nv - 1 + a), slice(b, nt - 1 + b))
            out[sl] = np.minimum(out[sl], out[sl] - over)
    return np.maximum(out, 0.0)


def _bilinear(E: np.ndarray, speeds: np.ndarray, tb: np.ndarray, vx: np.ndarray,
              Tb: np.ndarray) -> np.ndarray:
    """The bilinear interpolant of the grid values ``E`` (nv, nt) at ``(vx, Tb)`` (inside
    the grid; Tb clipped to it)."""
    T = np.clip(Tb, tb[0], tb[-1])
    V = np.clip(vx, speeds[0], speeds[-1])
    i = np.clip(np.searchsorted(speeds, V, side="right") - 1, 0, speeds.size - 2)
    j = np.clip(np.searchsorted(tb, T, side="right") - 1, 0, tb.size - 2)
    wv = (V - speeds[i]) / (speeds[i + 1] - speeds[i])
    wt = (T - tb[j]) / (tb[j + 1] - tb[j])
    return ((1 - wv) * ((1 - wt) * E[i, j] + wt * E[i, j + 1])
            + wv * ((1 - wt) * E[i + 1, j] + wt * E[i + 1, j + 1]))


def _between(Ea: np.ndarray, Eb: np.ndarray, w: float, cap: float) -> np.ndarray:
    """Grid values a share ``w`` of the way from road a's ``Ea`` to road b's ``Eb``: linear
    where both roads have a boundary there (above 0 and below the cap ``cap`` [rad]), the
    smaller of the two elsewhere (past a road's wheel-lock drop, or where a road's region
    is unbounded to the scan: the cap is no boundary to interpolate)."""
    both = (Ea > 0) & (Eb > 0) & (Ea < cap - 1e-12) & (Eb < cap - 1e-12)
    return np.where(both, (1 - w) * Ea + w * Eb, np.minimum(Ea, Eb))


def _smooth_floor(s: Any, xp: Any) -> Any:
    """``max(s, 0)`` smoothed below ``s+`` (0 at ``s <= 0``): with ``xp`` numpy or casadi."""
    val = 0.5 * (s + xp.sqrt(s * s + _EPS * _EPS)) - 0.5 * _EPS
    return xp.fmax(val, 0.0) if xp is not np else np.maximum(val, 0.0)


def _check_rounding(rounding: Any) -> float:
    r = float(rounding)
    if not 0.0 <= r <= 1.0:
        raise ValueError(f"rounding = {rounding!r} is outside the allowed range [0, 1] (the "
                         "share of half a grid cell over which a kink is rounded)")
    return r


def _kinks(E: np.ndarray, tb: np.ndarray) -> np.ndarray:
    """The bilinear interpolant's slope changes along Tb [rad/(N m)] at each grid point
    (nv, nt; 0 at the first and last torque, where it has no kink): along a Tb line at a
    grid speed the interpolant is piecewise linear with these jumps at the grid torques,
    and between grid speeds they interpolate linearly (the interpolant is bilinear)."""
    Dt = np.zeros_like(E)
    st = np.diff(E, axis=1) / np.diff(tb)[None, :]
    Dt[:, 1:-1] = st[:, 1:] - st[:, :-1]
    return Dt


def _rounded_kink(x: Any, w: Any, D: Any, xp: Any) -> Any:
    """What to add to a piecewise-linear function with a slope change ``D`` at ``x = 0``
    to round that kink below it within ``|x| <= w``, continuously differentiable.

    ``D relu(x)`` is replaced by ``D g(x)`` with ``g <= relu`` for a convex kink (D > 0):
    ``g = x (x + w)^2 / w^2`` on ``[-w, 0]`` (the lowering is at most ``4 w / 27``, at
    ``x = -w/3``), and ``g >= relu`` for a concave one (D < 0): ``g = (x + w)^2 / (4 w)``
    on ``[-w, w]`` (at most ``w / 4``, at 0). Both join ``relu`` with its slope at the
    ends of their interval, so the sum is C1 and equals the function outside it."""
    fmin, fmax = (np.minimum, np.maximum) if xp is np else (xp.fmin, xp.fmax)
    xl = fmin(fmax(x, -w), 0.0)
    lo = xl * (xl + w) ** 2 / (w * w)
    xh = fmin(fmax(x, -w), w)
    hi = (xh + w) ** 2 / (4 * w) - fmax(xh, 0.0)
    return fmax(D, 0.0) * lo + fmin(D, 0.0) * hi


def _overshoot(f: Any, exact: np.ndarray, check: np.ndarray, speeds: np.ndarray,
               tb: np.ndarray, cap: float) -> float:
    """Largest ``f(vx, Tb) - exact`` over the grid and the held-out points [rad]."""
    nv = speeds.size
    tb_mid = 0.5 * (tb[:-1] + tb[1:])
    V, T = np.meshgrid(speeds, tb, indexing="ij")
    worst = float(np.max(f(V, T) - _capped(exact, cap)))
    V2, T2 = np.meshgrid(speeds, tb_mid, indexing="ij")
    worst = max(worst, float(np.max(f(V2, T2) - _capped(check[:nv], cap))))
    sm = 0.5 * (speeds[:-1] + speeds[1:])
    V3, T3 = np.meshgrid(sm, tb_mid, indexing="ij")
    return max(worst, float(np.max(f(V3, T3) - _capped(check[nv:], cap))))


@dataclass(frozen=True)
class _Layer:
    """One road's values: exact grid and held-out values, margin, its key."""

    mu: float
    exact: np.ndarray        # (nv, nt)
    check_exact: np.ndarray  # (2 nv - 1, nt - 1)
    margin: float
    max_violation: float
    vehicle: dict[str, Any]
    key: str


def _layer_from_values(exact: np.ndarray, check: np.ndarray, st: BoundSettings,
                       vehicle: Vehicle, model: str) -> _Layer:
    sp, tb, cap = np.asarray(st.speeds), st.tb_grid, st.delta_cap
    E = _erode(exact, check, cap)
    raw = _overshoot(lambda V, T: _bilinear(E, sp, tb, V, T), exact, check, sp, tb, cap)
    margin = max(raw, 0.0) + st.margin_pad

    def inner(V: np.ndarray, T: np.ndarray) -> np.ndarray:
        return np.minimum(_smooth_floor(_bilinear(E, sp, tb, V, T) - margin, np), cap)

    viol = _overshoot(inner, exact, check, sp, tb, cap)
    return _Layer(float(vehicle.mu), exact, check, float(margin), float(viol),
                  vehicle.to_dict(), _key(vehicle, st, model))


def _compute_layer(vehicle: Vehicle, st: BoundSettings, model: str, executor: Any,
                   progress: bool) -> _Layer:
    from vehstab.core.executor import parallel_map

    tb = st.tb_grid
    tb_mid = 0.5 * (tb[:-1] + tb[1:])
    sp = np.array(st.speeds)
    sp_mid = 0.5 * (sp[:-1] + sp[1:])
    vd = vehicle.to_dict()
    jobs = ([(vd, float(v), tuple(tb), st.delta_scan) for v in sp]
            + [(vd, float(v), tuple(tb_mid), st.delta_scan) for v in sp]
            + [(vd, float(v), tuple(tb_mid), st.delta_scan) for v in sp_mid])
    res = parallel_map(_scan, jobs, executor, progress,
                       desc=f"region bound (mu {vehicle.mu:g})")
    nv = sp.size
    return _layer_from_values(np.array(res[:nv], float), np.array(res[nv:], float), st,
                              vehicle, model)


def _content_hash(d: dict[str, Any]) -> str:
    """SHA-256 over the canonical JSON of a layer's data (its fields but the hash and the
    file's metadata)."""
    blob = json.dumps({k: d.get(k) for k in _HASHED}, sort_keys=True, allow_nan=False,
                      separators=(",", ":"))
    return hashlib.sha256(blob.encode()).hexdigest()


def _stack_hash(layers: list[dict[str, Any]], mu_margin: Any) -> str:
    blob = json.dumps({"layers": [x.get("content_sha256") for x in layers],
                       "mu_margin": [] if mu_margin is None else list(mu_margin)},
                      sort_keys=True)
    return hashlib.sha256(blob.encode()).hexdigest()


_HASHED = ("schema", "model", "key", "mu", "speeds", "tb", "exact", "check_exact", "margin",
           "max_violation", "settings", "vehicle")


def _enc(a: np.ndarray) -> list[Any]:
    return [[None if np.isnan(x) else float(x) for x in row] for row in a]


def _dec(a: Any) -> np.ndarray:
    return np.array([[np.nan if x is None else x for x in row] for row in a], float)


def _layer_dict(layer: _Layer, st: BoundSettings, model: str) -> dict[str, Any]:
    d = {"schema": _SCHEMA, "model": model, "key": layer.key, "mu": layer.mu,
         "speeds": list(st.speeds), "tb": st.tb_grid.tolist(), "exact": _enc(layer.exact),
         "check_exact": _enc(layer.check_exact), "margin": layer.margin,
         "max_violation": layer.max_violation, "settings": st.to_dict(),
         "vehicle": layer.vehicle,
         "null_means": "unbounded up to settings.delta_scan (the bound is delta_cap)"}
    d["content_sha256"] = _content_hash(d)
    return d


def _layer_from_dict(d: Any) -> tuple[_Layer, BoundSettings, str]:
    """A layer from its JSON data, after every check (``ValueError`` saying which failed):
    the schema, the content hash, the shapes and grid, and the derived numbers (margin and
    largest violation computed again from the values)."""
    if not isinstance(d, dict):
        raise ValueError(f"a region bound must be a JSON object, got {type(d).__name__}")
    if d.get("schema") != _SCHEMA:
        raise ValueError(f"not a region bound (schema {d.get('schema')!r})")
    missing = sorted({*_HASHED, "content_sha256"} - set(d))
    if missing:
        raise ValueError(f"region bound: missing field(s) {missing}")
    if d["content_sha256"] != _content_hash(d):
        raise ValueError("region bound: its content does not match its content hash "
                         "(edited, truncated or written by other code)")
    try:
        st = BoundSettings.from_dict(d["settings"])
        exact, check = _dec(d["exact"]), _dec(d["check_exact"])
        layer = _Layer(float(d["mu"]), exact, check, float(d["margin"]),
                       float(d["max_violation"]), dict(d["vehicle"]), str(d["key"]))
        model = str(d["model"])
    except (TypeError, KeyError) as e:
        raise ValueError(f"region bound: malformed field ({e})") from None
    nv, nt = len(st.speeds), st.tb_grid.size
    if not (np.array_equal(np.asarray(d["speeds"], float), np.asarray(st.speeds)) and
            np.array_equal(np.asarray(d["tb"], float), st.tb_grid)):
        raise ValueError("region bound: its grid is not the grid of its settings")
    if exact.shape != (nv, nt) or check.shape != (2 * nv - 1, nt - 1):
        raise ValueError("region bound arrays have the wrong shapes")
    if not (np.isfinite(layer.margin) and layer.margin >= 0 and layer.max_violation <= 1e-12):
        raise ValueError("region bound margin check failed")
    again = _layer_from_values(exact, check, st, vehicle_from_dict(layer.vehicle), model)
    if abs(again.margin - layer.margin) > 1e-12 or \
            abs(again.max_violation - layer.max_violation) > 1e-12:
        raise ValueError("region bound: its stored margin is not the one its values give")
    return layer, st, model


# --------------------------------------------------------------------------- the bound
@dataclass(frozen=True)
class RegionBound:
    """``delta_max(vx, Tb)`` on a grid of roads, speeds and torques, with a validated inner
    approximation (module docstring). Arguments are always ``(vx, Tb)``, in that order.

    Attributes
    ----------
    mu : ndarray (n_mu,)
        Road adhesion of each layer [-], increasing (one layer: the vehicle's own).
    speeds : ndarray (nv,)
        [m/s].
    tb : ndarray (nt,)
        [N m].
    exact : ndarray (n_mu, nv, nt)
        First-loss ``delta`` [rad] at each grid point (NaN: unbounded to ``delta_scan``; 0:
        straight running itself is unstable).
    check_exact : ndarray (n_mu, 2 nv - 1, nt - 1)
        Exact values at the held-out points (cell midpoints in Tb at every grid speed,
        then at the midpoints between grid speeds), for the margin.
    margin : ndarray (n_mu,)
        Inner margin of each layer [rad] (validated overshoot plus ``margin_pad``).
    max_violation : ndarray (n_mu,)
        Largest ``delta_max - exact`` over all held-out and grid points [rad] (<= 0:
        inside everywhere it was checked).
    settings : BoundSettings
    vehicle : dict
        The vehicle of the first layer (each layer: this vehicle at that layer's mu).
    keys : tuple of str
        The cache key of each layer.
    model : str
        The vehicle model family.
    mu_margin : ndarray (n_mu - 1, nv, nt)
        Between two neighbouring roads, per grid point [rad]: how far the values between
        them (linear in mu where both roads have a boundary, the smaller elsewhere) lie
        above exact first-loss scans at the road halfway between them (held-out points:
        every grid speed, every fifth torque; spread to the nodes around each). A share
        ``w`` of the way between the roads the values are lowered by ``4 w (1 - w)`` of it
        (the larger margin of the two layers, ``margin_pad`` included, applies as well).

    Notes
    -----
    The region is **not monotone in mu**: at 40 m/s and 300 N m its exact ``delta_max`` is
    0.0137 rad on mu 1 and 0.0222 rad on mu 0.6 (a slippery road holds a saturated front
    axle at larger steering). So a bound for an uncertain road is the smallest bound over
    the roads the uncertainty covers, ``delta_max(vx, Tb, mu=(lo, hi))``, never the bound
    of its lowest road alone. Between two layers the exact bound is close to linear in mu
    (40 m/s, 300 N m: 0.0146, 0.0141 and 0.0137 rad at mu 0.9, 0.95 and 1), so a band is
    not widened to the layers around it: the values are interpolated in mu and validated
    halfway between the layers (``mu_margin``).
    """

    mu: np.ndarray
    speeds: np.ndarray
    tb: np.ndarray
    exact: np.ndarray
    check_exact: np.ndarray
    margin: np.ndarray
    max_violation: np.ndarray
    settings: BoundSettings
    vehicle: dict[str, Any]
    keys: tuple[str, ...]
    model: str = MODEL
    mu_margin: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros((0, 0, 0)))

    # ----------------------------------------------------------------- construction
    @classmethod
    def compute(cls, vehicle: Vehicle | None = None, settings: BoundSettings | None = None,
                *, mus: Sequence[float] | None = None, executor: Any = None,
                progress: bool = False, model: str | None = None) -> RegionBound:
        """Scan the grid and the held-out points of every layer, fit, validate (no
        cache)."""
        from vehstab.models.family import family

        vehicle = vehicle_arg(vehicle)
        model = model or family(vehicle).cache_name
        st = typed(settings, BoundSettings, "settings").for_vehicle(vehicle)
        layers = [_compute_layer(v, st, model, executor, progress)
                  for v in _layer_vehicles(vehicle, mus)]
        bound = cls._from_layers(layers, st, model)
        if len(layers) > 1:
            bound = dataclasses.replace(bound, mu_margin=_mu_margins(
                bound, vehicle, None, executor, progress))
        return bound

    @classmethod
    def _from_layers(cls, layers: Sequence[_Layer], st: BoundSettings, model: str,
                     mu_margin: Any = None) -> RegionBound:
        shape = (max(len(layers) - 1, 0), len(st.speeds), st.tb_grid.size)
        mm = np.zeros(shape) if mu_margin is None else np.asarray(mu_margin, float)
        if mm.shape != shape or not np.all(np.isfinite(mm)) or np.any(mm < 0):
            raise ValueError(f"region bound: mu_margin must be {shape} finite values >= 0, "
                             f"got shape {mm.shape}")
        return cls(np.array([ly.mu for ly in layers]), np.asarray(st.speeds, float),
                   st.tb_grid, np.stack([ly.exact for ly in layers]),
                   np.stack([ly.check_exact for ly in layers]),
                   np.array([ly.margin for ly in layers]),
                   np.array([ly.max_violation for ly in layers]), st, layers[0].vehicle,
                   tuple(ly.key for ly in layers), model, mm)

    # ----------------------------------------------------------------- pickling
    def __getstate__(self) -> dict[str, Any]:
        """The fields only (the cached CasADi Functions are rebuilt where needed)."""
        return {f.name: getattr(self, f.name) for f in dataclasses.fields(self)}

    def __setstate__(self, state: dict[str, Any]) -> None:
        for k, v in state.items():
            object.__setattr__(self, k, v)

    # ----------------------------------------------------------------- checks
    @property
    def vx_range(self) -> tuple[float, float]:
        """Speeds [m/s] the bound covers."""
        return float(self.speeds[0]), float(self.speeds[-1])

    @property
    def mu_range(self) -> tuple[float, float]:
        """Roads [-] the bound covers."""
        return float(self.mu[0]), float(self.mu[-1])

    def _band(self, mu: Any) -> tuple[float, float]:
        """``(lo, hi)`` of the road(s) ``mu``: None (the only layer), a number, or a range
        ``(lo, hi)``, checked against the roads the bound holds."""
        if mu is None:
            if self.mu.size != 1:
                raise ValueError(f"mu: this bound holds {self.mu.size} roads "
                                 f"({', '.join(f'{m:g}' for m in self.mu)}); say which")
            return float(self.mu[0]), float(self.mu[0])
        lo, hi = (mu, mu) if np.ndim(mu) == 0 else tuple(mu)
        lo, hi = float(lo), float(hi)
        a, b = self.mu_range
        if not (np.isfinite(lo) and np.isfinite(hi) and lo <= hi):
            raise ValueError(f"mu = {mu!r} must be a road adhesion or a range (lo <= hi)")
        if lo < a - 1e-12 or hi > b + 1e-12:
            raise ValueError(f"mu = {mu!r} is outside the roads of this bound [{a:g}, {b:g}]")
        return min(max(lo, a), b), min(max(hi, a), b)

    def _layers(self, mu: Any) -> tuple[int, ...]:
        """The layers whose values make up the bound on the road(s) ``mu``: those the band
        reaches into (the layers inside it and the two around each of its ends)."""
        lo, hi = self._band(mu)
        i = int(np.searchsorted(self.mu, lo + 1e-12, side="right") - 1)
        j = int(np.searchsorted(self.mu, hi - 1e-12, side="left"))
        return tuple(range(max(i, 0), min(j, self.mu.size - 1) + 1))

    def _at(self, m: float) -> tuple[np.ndarray, float]:
        """Grid values and margin on the road ``m`` (inside the bound's roads): a layer's
        own on its road; between the roads ``mu_k < m < mu_k+1``, the values linear in mu
        where both layers have a boundary and the smaller of the two elsewhere
        (:func:`_between`) less ``4 w (1 - w)`` of the between-road margin field
        ``mu_margin[k]`` (validated halfway between them, ``w = 1/2``), with the larger
        margin of the two (each with its ``margin_pad``)."""
        k = int(np.clip(np.searchsorted(self.mu, m, side="right") - 1, 0, self.mu.size - 1))
        if abs(m - float(self.mu[k])) <= 1e-12 or k == self.mu.size - 1:
            return self.eroded_layer(k), float(self.margin[k])
        w = (m - float(self.mu[k])) / float(self.mu[k + 1] - self.mu[k])
        E = _between(self.eroded_layer(k), self.eroded_layer(k + 1), w,
                     self.settings.delta_cap)
        E = np.maximum(E - 4 * w * (1 - w) * self.mu_margin[k], 0.0)
        return E, float(max(self.margin[k], self.margin[k + 1]))

    def values(self, mu: Any = None) -> tuple[np.ndarray, float]:
        """``(E, margin)``: the grid values (nv, nt) [rad] and the margin [rad] of the bound
        on the road(s) ``mu`` (see :meth:`delta_max`). On one road, :meth:`_at`. On a range
        ``(lo, hi)``: the elementwise smallest of the values at ``lo``, at ``hi`` and at
        every layer between them (between two layers the values are linear in mu, so these
        are their smallest over the whole range), with the largest of their margins.
        ``delta_max = min(max(bilinear(E) - margin, 0), delta_cap)``, smoothed at 0: the
        numbers a parametric CasADi interpolant takes (:meth:`parametric_function`)."""
        lo, hi = self._band(mu)
        key = (round(lo, 9), round(hi, 9))
        cache = self.__dict__.setdefault("_values", {})
        if key not in cache:
            pts = [lo, *(float(m) for m in self.mu if lo + 1e-12 < m < hi - 1e-12)]
            if hi > lo + 1e-12:
                pts.append(hi)
            parts = [self._at(m) for m in pts]
            E = parts[0][0] if len(parts) == 1 else np.min(np.stack([e for e, _ in parts]),
                                                             axis=0)
            if len(cache) > 512:  # bands change at every step of an estimating controller
                cache.clear()
            cache[key] = (E, max(m for _, m in parts))
        return cache[key]

    def _check_vx(self, vx: np.ndarray) -> None:
        lo, hi = self.vx_range
        bad = ~((vx >= lo - 1e-9) & (vx <= hi + 1e-9))
        if np.any(bad):
            v = float(np.asarray(vx)[bad].ravel()[0])
            raise ValueError(f"vx = {v:g} m/s is outside the speeds of the region bound "
                             f"[{lo:g}, {hi:g}] m/s")

    # ----------------------------------------------------------------- values
    def eroded_layer(self, k: int) -> np.ndarray:
        """Layer ``k``'s grid values after erosion [rad] (nv, nt)."""
        cache = self.__dict__.setdefault("_eroded", {})
        if k not in cache:
            cache[k] = _erode(self.exact[k], self.check_exact[k], self.settings.delta_cap)
        return cache[k]

    def eroded(self, mu: Any = None) -> np.ndarray:
        """The grid values of the road(s) ``mu`` after erosion [rad] (nv, nt)."""
        return self.values(mu)[0]

    def delta_max(self, vx: Any, Tb: Any, mu: Any = None) -> np.ndarray:
        """The inner bound ``delta_max`` [rad] at speed ``vx`` [m/s] and braking torque
        ``Tb`` [N m] (broadcast) on the road ``mu``: None (the bound's only road), a road
        adhesion, or a range ``(lo, hi)`` of roads (then the smallest bound over every road
        it covers: the region is not monotone in mu). The same formula as
        :meth:`function`, in numpy. Tb beyond the grid holds the grid's end (the last
        torque's bound); a speed outside the grid is a ``ValueError`` naming the range,
        never clamped."""
        vx, Tb = np.broadcast_arrays(np.asarray(vx, float), np.asarray(Tb, float))
        self._check_vx(vx)
        E, margin = self.values(mu)
        s = _bilinear(E, self.speeds, self.tb, vx, Tb) - margin
        return np.minimum(_smooth_floor(s, np), self.settings.delta_cap)

    def __call__(self, vx: Any, Tb: Any, mu: Any = None) -> np.ndarray:
        """:meth:`delta_max`."""
        return self.delta_max(vx, Tb, mu)

    def parametric_function(self, rounding: float = 0.0, rows: int | None = None) -> Any:
        """``(vx [m/s], Tb [N m], E, margin) -> delta_max [rad]`` as a CasADi Function (MX)
        whose grid numbers ``E`` (:meth:`flat_values` with the same ``rows``) and margin
        are inputs: one Function serves every road, a controller hands
        it the numbers of the roads it believes in at each step.

        ``rows``: how many consecutive grid speeds the numbers cover (default all); a
        controller whose horizon spans a few metres per second hands it the rows around its
        speed (:meth:`window`), thousands of parameters fewer at every stage. Tb is clipped
        to the grid and vx to the rows' speeds (a prediction may run below the lowest speed
        at the end of a stop). ``rounding`` > 0: the bound with its kinks rounded below it
        (:meth:`function`)."""
        import casadi as ca

        rounding = _check_rounding(rounding)
        K = self._rows(rows)
        cache = self.__dict__.setdefault("_pfun", {})
        fn = cache.get((rounding, K))
        if fn is not None:
            return fn
        vx, tb = ca.MX.sym("vx"), ca.MX.sym("Tb")
        E = ca.MX.sym("E", self._n_numbers(K, rounding))
        m = ca.MX.sym("margin")
        fn = ca.Function("delta_max_parametric", [vx, tb, E, m],
                         [self._expression(vx, tb, E, m, rounding, K)],
                         ["vx", "Tb", "E", "margin"], ["delta_max"])
        cache[(rounding, K)] = fn
        return fn

    def _rows(self, rows: int | None) -> int:
        nv = self.speeds.size
        if rows is None:
            return nv
        if isinstance(rows, bool) or not isinstance(rows, (int, np.integer)) or \
                not 2 <= rows <= nv:
            raise ValueError(f"rows = {rows!r} is outside the allowed range [2, {nv}] (the "
                             "bound's grid speeds)")
        return int(rows)

    def _n_numbers(self, rows: int, rounding: float = 0.0) -> int:
        """How many numbers :meth:`flat_values` gives for ``rows`` speeds."""
        return rows * (1 + self.tb.size * (2 if rounding > 0 else 1))

    def window(self, vx_lo: float, vx_hi: float) -> tuple[int, int]:
        """``(first, count)``: the fewest consecutive grid speeds whose span covers
        ``[vx_lo, vx_hi]`` [m/s] (clipped to the grid): the rows a horizon over those
        speeds needs."""
        sp = self.speeds
        lo, hi = np.clip([vx_lo, vx_hi], sp[0], sp[-1])
        i = int(np.clip(np.searchsorted(sp, lo, side="right") - 1, 0, sp.size - 2))
        j = int(np.clip(np.searchsorted(sp, hi, side="left"), i + 1, sp.size - 1))
        return i, j - i + 1

    def flat_values(self, mu: Any = None, rows: tuple[int, int] | None = None,
                    rounding: float = 0.0) -> tuple[np.ndarray, float]:
        """The numbers :meth:`parametric_function` takes for the road(s) ``mu``, and the
        margin [rad]: over the grid speeds ``rows = (first, count)`` (default all), the
        speeds [m/s], the grid values (:meth:`values`, Tb fastest) [rad] and, with
        ``rounding`` > 0, the kinks' slope changes along Tb (:func:`_kinks`). Precomputed
        here, not in the stage: each further interpolant lookup costs more than the
        numbers it would save."""
        rounding = _check_rounding(rounding)
        nv = self.speeds.size
        i0, K = (0, nv) if rows is None else (int(rows[0]), self._rows(int(rows[1])))
        if not 0 <= i0 <= nv - K:
            raise ValueError(f"rows = {rows!r}: the bound has {nv} grid speeds")
        key = (*self._band(mu), i0, K, rounding > 0)
        cache = self.__dict__.setdefault("_flat", {})
        if key not in cache:
            E, m = self.values(mu)
            sl = slice(i0, i0 + K)
            parts = [E[sl]]
            if rounding > 0:
                parts.append(_kinks(E, self.tb)[sl])
            if len(cache) > 512:
                cache.clear()
            cache[key] = (np.concatenate([self.speeds[sl]]
                                         + [a.T.ravel(order="F") for a in parts]), m)
        return cache[key]

    def function(self, mu: Any = None, rounding: float = 0.0) -> Any:
        """``(vx [m/s], Tb [N m]) -> delta_max [rad]`` on the road(s) ``mu`` as a CasADi
        Function (MX): the bilinear interpolant of the grid values less the margin, floored
        smoothly at 0 and capped at ``delta_cap``, with Tb clipped to the grid and vx to
        the grid's speeds (a controller's prediction may pass below the lowest grid speed
        at the end of a stop; a query outside is refused by :meth:`delta_max`).

        ``rounding`` in [0, 1]: 0 is the bilinear bound itself (piecewise linear, kinks at
        the grid lines); above 0, each kink along Tb is rounded **below** the bound by a C1
        cubic within ``rounding`` of half the Tb step around its grid line
        (:func:`_rounded_kink`), so the function is continuously differentiable in Tb,
        never above :meth:`delta_max` and equal to it away from the Tb grid lines: what a
        Newton-type solver needs, at no cost to the region's guarantee (an NLP's iterates
        otherwise cycle over the kinks the solution sits on; with the rounding's curvature
        in the Hessian, rounding along Tb ends the cycling, along vx alone it does not, so
        the kinks at the grid speeds are kept). The largest lowering is ``4 w / 27`` of a
        convex kink's slope change and ``w / 4`` of a concave one's, ``w`` the half
        width."""
        import casadi as ca

        rounding = _check_rounding(rounding)
        key = (*self._band(mu), rounding)
        cache = self.__dict__.setdefault("_fun", {})
        if key in cache:
            return cache[key]
        vals, margin = self.flat_values(mu, None, rounding)
        vx, tb = ca.MX.sym("vx"), ca.MX.sym("Tb")
        fn = ca.Function("delta_max", [vx, tb],
                         [self._expression(vx, tb, ca.DM(vals), float(margin), rounding,
                                           self.speeds.size)],
                         ["vx", "Tb"], ["delta_max"])
        if len(cache) > 64:
            cache.clear()
        cache[key] = fn
        return fn

    def _expression(self, vx: Any, tb: Any, nums: Any, m: Any, rounding: float,
                    K: int) -> Any:
        """The CasADi expression of the bound at ``(vx, Tb)`` from the numbers of ``K``
        grid speeds (symbols or constants, :meth:`flat_values`' layout) and the margin: the
        one formula of :meth:`function` and :meth:`parametric_function`."""
        import casadi as ca

        tg = self.tb
        nt = tg.size
        sw = nums[:K]
        E = [nums[K + a * K * nt: K + (a + 1) * K * nt] for a in range(2 if rounding > 0 else 1)]
        grid = ca.vertcat(ca.DM(tg), sw)
        lookup = ca.interpolant("delta_max_grid", "linear", [nt, K], 1)
        tbc = ca.fmin(ca.fmax(tb, float(tg[0])), float(tg[-1]))
        vxc = ca.fmin(ca.fmax(vx, sw[0]), sw[K - 1])
        s = lookup(ca.vertcat(tbc, vxc), grid, E[0])
        if rounding > 0:
            h = float(tg[1] - tg[0])  # the Tb grid is uniform
            k = ca.floor((tbc - float(tg[0])) / h + 0.5)  # the nearest Tb grid line
            tk = float(tg[0]) + k * h
            # along Tb at a grid line the interpolant is linear in vx: so is its kink
            s += _rounded_kink(tbc - tk, 0.5 * rounding * h,
                               lookup(ca.vertcat(tk, vxc), grid, E[1]), ca)
        return ca.fmin(_smooth_floor(s - m, ca), self.settings.delta_cap)

    def rounded(self, vx: Any, Tb: Any, mu: Any = None, rounding: float = 1.0) -> np.ndarray:
        """The rounded bound [rad] (:meth:`function` with ``rounding``) at ``(vx [m/s],
        Tb [N m])`` (broadcast; a speed outside the grid is refused as by
        :meth:`delta_max`): what the NMPC constrains its steering to."""
        vx, Tb = np.broadcast_arrays(np.asarray(vx, float), np.asarray(Tb, float))
        self._check_vx(vx)
        if vx.size == 0:
            return np.zeros(vx.shape)
        f = self.function(mu, rounding).map(vx.size)
        return np.asarray(f(vx.ravel()[None, :], Tb.ravel()[None, :])).reshape(vx.shape)

    def slope(self, vx: Any, Tb: Any, mu: Any = None) -> np.ndarray:
        """``d delta_max / d Tb`` [rad/(N m)] of the inner bound (broadcast)."""
        import casadi as ca

        vx, Tb = np.broadcast_arrays(np.asarray(vx, float), np.asarray(Tb, float))
        key = self._band(mu)
        cache = self.__dict__.setdefault("_dfun", {})
        d = cache.get(key)
        if d is None:
            f = self.function(mu)
            v, t = ca.MX.sym("vx"), ca.MX.sym("Tb")
            d = ca.Function("ddelta_max_dTb", [v, t], [ca.jacobian(f(v, t), t)])
            if len(cache) > 64:
                cache.clear()
            cache[key] = d
        return np.array([float(d(a, b)) for a, b in zip(vx.ravel(), Tb.ravel(), strict=True)]
                        ).reshape(vx.shape)

    def clip(self, delta: Any, vx: Any, Tb: Any, share: float = 1.0,
             mu: float | None = None) -> np.ndarray:
        """:func:`clip_to_bound` with this bound."""
        return clip_to_bound(self, delta, vx, Tb, share, mu)

    # ----------------------------------------------------------------- I/O
    def layer_dicts(self) -> list[dict[str, Any]]:
        """One JSON-able dict per layer (each with its own content hash), as cached."""
        return [_layer_dict(_Layer(float(self.mu[k]), self.exact[k], self.check_exact[k],
                                   float(self.margin[k]), float(self.max_violation[k]),
                                   self._layer_vehicle(k).to_dict(), self.keys[k]),
                            self.settings, self.model) for k in range(self.mu.size)]

    def _layer_vehicle(self, k: int) -> Vehicle:
        return vehicle_from_dict(self.vehicle).with_values({"mu": float(self.mu[k])})

    def to_dict(self) -> dict[str, Any]:
        layers = self.layer_dicts()
        mm = self.mu_margin.tolist()
        return {"schema": _SCHEMA, "layers": layers, "mu_margin": mm,
                "content_sha256": _stack_hash(layers, mm)}

    @classmethod
    def from_dict(cls, d: Any) -> RegionBound:
        """Inverse of :meth:`to_dict` (or of one layer's dict); every layer is checked
        (content hash, shapes, margin)."""
        mm = None
        if isinstance(d, dict) and "layers" in d:
            parts = [_layer_from_dict(x) for x in d["layers"]]
            mm = d.get("mu_margin")
            if d.get("content_sha256") != _stack_hash(d["layers"], mm):
                raise ValueError("region bound: its content does not match its content hash")
            if len(parts) == 1 and mm in (None, []):
                mm = None
        else:
            parts = [_layer_from_dict(d)]
        if not parts:
            raise ValueError("region bound: no layers")
        st, model = parts[0][1], parts[0][2]
        if any(p[1] != st or p[2] != model for p in parts):
            raise ValueError("region bound: its layers differ in settings or model")
        layers = sorted((p[0] for p in parts), key=lambda ly: ly.mu)
        return cls._from_layers(layers, st, model, mm)

    def save(self, path: str | Path) -> Path:
        from vehstab.core.io import result_metadata, write_json

        return write_json(path, {"metadata": result_metadata(), **self.to_dict()})


def _layer_vehicles(vehicle: Vehicle, mus: Sequence[float] | None) -> list[Vehicle]:
    if mus is None:
        return [vehicle]
    ms = sorted({float(m) for m in mus})
    if not ms:
        raise ValueError("mus: give at least one road adhesion")
    return [vehicle.with_values({"mu": m}) for m in ms]


# --------------------------------------------------------------------------- cache
#: Values of a cached layer re-computed by fresh first-loss scans when it is loaded.
SPOT_CHECKS = 4
#: Largest difference [rad] between a stored value and a fresh scan (the scans locate their
#: points to about 1e-9 rad).
SPOT_TOL = 1e-6


def spot_check(bound: RegionBound, n: int = SPOT_CHECKS, layer: int = 0) -> list[str]:
    """Re-compute ``n`` exact values of one layer by fresh first-loss scans (points drawn
    from the grid and the held-out points, seeded by the layer's key, so the same layer is
    always checked at the same points); one line per mismatch (empty: all agree to
    :data:`SPOT_TOL`; NaN, unbounded, must match NaN)."""
    key = bound.keys[layer]
    rng = np.random.default_rng(int(key[:12] or "0", 16))
    nv, nt = bound.exact.shape[1:]
    tb_mid = 0.5 * (bound.tb[:-1] + bound.tb[1:])
    sp_all = np.r_[bound.speeds, 0.5 * (bound.speeds[:-1] + bound.speeds[1:])]
    vd = bound._layer_vehicle(layer).to_dict()
    bad = []
    for k in range(n):
        if k % 2 == 0:
            i, j = int(rng.integers(nv)), int(rng.integers(nt))
            vx, tb, stored = float(bound.speeds[i]), float(bound.tb[j]), bound.exact[layer, i, j]
        else:
            i, j = int(rng.integers(2 * nv - 1)), int(rng.integers(nt - 1))
            vx, tb, stored = float(sp_all[i]), float(tb_mid[j]), \
                bound.check_exact[layer, i, j]
        fresh = _scan((vd, vx, (tb,), bound.settings.delta_scan))[0]
        same = (np.isnan(fresh) and np.isnan(stored)) or abs(fresh - stored) <= SPOT_TOL
        if not same:
            bad.append(f"vx = {vx:g} m/s, Tb = {tb:g} N m: stored {stored:.9g}, fresh scan "
                       f"{fresh:.9g} rad")
    return bad


def _load_layer(path: Path, vehicle: Vehicle, st: BoundSettings, model: str) -> _Layer | None:
    """The cached layer at ``path`` if it proves itself, else None (with one warning)."""
    if not path.exists():
        return None
    try:
        layer, lst, lmodel = _layer_from_dict(json.loads(path.read_text(encoding="utf-8")))
        if layer.key != _key(vehicle, st, model) or layer.vehicle != vehicle.to_dict() or \
                lst != st or lmodel != model:
            raise ValueError("its key does not match this vehicle and these settings")
        b = RegionBound._from_layers([layer], st, model)
        bad = spot_check(b)
        if bad:
            raise ValueError(f"{len(bad)} of {SPOT_CHECKS} values differ from fresh "
                             f"first-loss scans (first: {bad[0]})")
        return layer
    except (ValueError, KeyError, TypeError, AttributeError, OSError,
            json.JSONDecodeError, UnicodeDecodeError) as e:
        warnings.warn(f"ignoring the cached region bound {path} ({e}); recomputing",
                      RuntimeWarning, stacklevel=3)
        return None


#: Stride in Tb of the held-out points between two roads (every grid speed, every fifth
#: torque node, halfway between the two roads).
PAIR_STRIDE = 5


def _pair_points(st: BoundSettings) -> list[tuple[float, float]]:
    tb = st.tb_grid[::PAIR_STRIDE]
    return [(float(v), float(t)) for v in st.speeds for t in tb]


def _pair_scan(job: tuple[dict[str, Any], list[tuple[float, float]], float]) -> list[float]:
    from .stability import RegionSettings, first_loss

    vdict, pts, dscan = job
    v = vehicle_from_dict(vdict)
    top = max(max(t for _, t in pts), 1.0)
    st = RegionSettings(tb_range=(0.0, top), delta_limit=dscan)
    return [float(first_loss(vx, tb, v, st)[0].delta) for vx, tb in pts]


def _pair_margin(bound: RegionBound, k: int, exact_mid: np.ndarray) -> np.ndarray:
    """The between-road margin field of roads ``k`` and ``k + 1`` (nv, nt) [rad]: at each
    held-out point halfway between the roads (a grid node: every grid speed, every
    :data:`PAIR_STRIDE`-th torque) the amount by which the interpolated values, less the
    two layers' margin, lie above the exact value there (0 if below); spread to the grid
    nodes between them as the largest over the held-out points of the neighbouring speeds
    and the neighbouring torque intervals (so an excess is never interpolated away)."""
    st = bound.settings
    nv = bound.speeds.size
    jt = np.arange(0, bound.tb.size, PAIR_STRIDE)
    E = _between(bound.eroded_layer(k), bound.eroded_layer(k + 1), 0.5, st.delta_cap)
    m = float(max(bound.margin[k], bound.margin[k + 1]))
    vals = np.minimum(_smooth_floor(E[:, jt] - m, np), st.delta_cap)
    ex = _capped(np.asarray(exact_mid, float).reshape(nv, jt.size), st.delta_cap)
    over = np.maximum(vals - ex, 0.0)  # (nv, n_pair)
    # dilate over the neighbouring speeds and pair torques
    pad = np.pad(over, 1, mode="edge")
    dil = np.max(np.stack([pad[a:a + nv, b:b + jt.size] for a in range(3) for b in range(3)]),
                 axis=0)
    # each grid torque takes the larger of the two held-out torques around it
    j = np.clip(np.searchsorted(jt, np.arange(bound.tb.size), side="right") - 1, 0,
                jt.size - 1)
    j2 = np.minimum(j + 1, jt.size - 1)
    return np.maximum(dil[:, j], dil[:, j2])


def _mu_margins(bound: RegionBound, vehicle: Vehicle, folder: Path | None, executor: Any,
                progress: bool) -> np.ndarray:
    """The between-road margins of a bound of several roads: exact scans halfway between
    each two neighbouring roads at the held-out points (cached like the layers)."""
    st = bound.settings
    pts = _pair_points(st)
    out = np.zeros((bound.mu.size - 1, bound.speeds.size, bound.tb.size))
    jobs, where = [], []
    for k in range(bound.mu.size - 1):
        mid = 0.5 * (float(bound.mu[k]) + float(bound.mu[k + 1]))
        key = hashlib.sha256(json.dumps({"pair": bound.keys[k:k + 2], "stride": PAIR_STRIDE,
                                         "mid": mid}).encode()).hexdigest()[:24]
        path = folder / f"region_bound_pair_{key}.json" if folder is not None else None
        cached = None
        if path is not None and path.exists():
            try:
                d = json.loads(path.read_text(encoding="utf-8"))
                if d.get("content_sha256") == hashlib.sha256(json.dumps(
                        d["exact_mid"]).encode()).hexdigest() and len(d["exact_mid"]) == len(pts):
                    cached = np.array([np.nan if x is None else x for x in d["exact_mid"]])
            except (ValueError, KeyError, TypeError, OSError):
                cached = None
        if cached is not None:
            out[k] = _pair_margin(bound, k, cached)
            continue
        jobs.append((vehicle.with_values({"mu": mid}).to_dict(), pts, st.delta_scan))
        where.append((k, path))
    if jobs:
        from vehstab.core.executor import parallel_map

        res = parallel_map(_pair_scan, jobs, executor, progress, desc="region bound (roads)")
        for (k, path), vals in zip(where, res, strict=True):
            exact_mid = np.array(vals, float)
            out[k] = _pair_margin(bound, k, exact_mid)
            if path is not None:
                from vehstab.core.io import write_json

                enc = [None if np.isnan(x) else float(x) for x in exact_mid]
                try:
                    write_json(path, {"exact_mid": enc, "content_sha256": hashlib.sha256(
                        json.dumps(enc).encode()).hexdigest()})
                except OSError:
                    pass
    return out


def region_bound(vehicle: Vehicle | None = None, settings: BoundSettings | None = None, *,
                 mus: Sequence[float] | None = None, cache: bool | str | Path = True,
                 executor: Any = None, progress: bool = False,
                 model: str | None = None) -> RegionBound:
    """The region bound of ``vehicle``, each layer from the disk cache when it holds a
    valid one.

    Parameters
    ----------
    vehicle : Vehicle, optional
    settings : BoundSettings, optional
    mus : sequence of float, optional
        Roads [-] to hold a layer for (default: the vehicle's own mu only).
    cache : bool or path
        ``True``: ``tables/`` under the cache root; a path: that folder; ``False``: always
        compute.
    executor : None, concurrent.futures executor or dask Client
        Where the scans run when a layer is computed.
    progress : bool
        Progress bar while computing.
    model : str, optional
        The vehicle model's name in the key; default (and the only value allowed) the
        family's :attr:`~vehstab.models.family.ModelFamily.cache_name`
        (``"paper-single-track"`` for the paper's car).
    """
    from vehstab.core.cache import cache_dir
    from vehstab.models.family import family

    vehicle = vehicle_arg(vehicle)
    own = family(vehicle).cache_name
    if model is None:
        model = own
    elif model != own:
        raise ValueError(f"model = {model!r}: the vehicle is of the model {own!r}")
    st = typed(settings, BoundSettings, "settings").for_vehicle(vehicle)
    if isinstance(cache, bool) or cache is None:
        folder = cache_dir("tables") if cache else None
    else:
        folder = Path(cache)
    layers = []
    for v in _layer_vehicles(vehicle, mus):
        key = _key(v, st, model)
        path = folder / f"region_bound_{key}.json" if folder is not None else None
        layer = _load_layer(path, v, st, model) if path is not None else None
        if layer is None:
            layer = _compute_layer(v, st, model, executor, progress)
            if path is not None:
                from vehstab.core.io import result_metadata, write_json

                try:
                    write_json(path, {"metadata": result_metadata(),
                                      **_layer_dict(layer, st, model)})
                except OSError as e:  # a read-only cache is not an error
                    warnings.warn(f"could not write the region bound cache {path} ({e})",
                                  RuntimeWarning, stacklevel=2)
        layers.append(layer)
    bound = RegionBound._from_layers(layers, st, model)
    if len(layers) > 1:
        bound = dataclasses.replace(bound, mu_margin=_mu_margins(
            bound, vehicle, folder, executor, progress))
    return bound


# --------------------------------------------------------------------------- consumers
def held_bound(bound: RegionBound, vx: Any, Tb: Any, mu: Any = None) -> np.ndarray:
    """``bound.delta_max`` [rad] with the speed held to the bound's grid, as
    :meth:`RegionBound.function` does: what a controller asks at its estimated speed (an
    estimate may stray a little past the grid's end; the run refuses a start outside it).
    """
    return bound.delta_max(np.clip(np.asarray(vx, float), *bound.vx_range), Tb, mu)


def clip_to_bound(bound: RegionBound, delta: Any, vx: Any, Tb: Any, share: float = 1.0,
                  mu: float | None = None) -> np.ndarray:
    """The steering angle ``delta`` [rad] clipped to ``share`` of the bound at speed ``vx``
    [m/s] (held to the grid, :func:`held_bound`) and the torque ``Tb`` [N m] that goes with
    it (broadcast): the one helper every fallback and safe input uses."""
    if not 0 < share <= 1:
        raise ValueError(f"share = {share!r} is outside the allowed range (0, 1]")
    b = share * held_bound(bound, vx, Tb, mu)
    return np.clip(np.asarray(delta, float), -b, b)


def half_planes(bound: RegionBound, vx_bar: np.ndarray, Tb_bar: np.ndarray, window: float,
                mu: float | None = None, tb_max: Any = None
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per-stage half-planes ``|delta| <= offset + slope (Tb - Tb_bar)`` valid on the Tb
    window.

    The line is the best supporting line of ``delta_max`` at the planned ``Tb_bar`` [N m]
    (speed ``vx_bar`` [m/s]) over ``[Tb_bar - window, Tb_bar + window]`` (clipped to the
    grid). Along Tb the bound is piecewise linear with kinks only at the grid's Tb nodes, so
    it is enough to look at the window's ends, the nodes inside it and ``Tb_bar``:
    ``offset`` is the lower convex envelope of those points at ``Tb_bar`` (the smallest
    chord value over pairs bracketing it), ``slope`` a slope in the interval of supporting
    slopes there (its middle). Where the bound is convex in Tb (the fold-bounded part) this
    is the tangent; across a drop (a change of boundary kind, wheel lock) it is the chord
    under it. The line lies below the bound on the whole window. ``tb_max`` [N m] (per
    stage or one number) ends the window where the torque cannot go anyway (a brake cap):
    the bound beyond it is never asked for. Returns ``(offset [rad],
    slope [rad/(N m)], area [rad N m])``, ``area`` the area between bound and line over the
    window (what the stage gives up).
    """
    Tb_bar = np.asarray(Tb_bar, float).ravel()
    vx_bar = np.asarray(vx_bar, float).ravel()
    vx_bar = np.clip(vx_bar, *bound.vx_range)  # the plan's end of a stop: the lowest speed
    tb = bound.tb
    top = tb[-1] if tb_max is None else np.minimum(np.asarray(tb_max, float), tb[-1])
    lo = np.clip(Tb_bar - window, tb[0], top)
    hi = np.clip(Tb_bar + window, tb[0], top)
    tbar = np.clip(Tb_bar, tb[0], top)
    # the nodes strictly inside each window (a fixed count per stage; extra slots repeat
    # the planned Tb)
    k = int(np.ceil(2 * window / float(np.min(np.diff(tb))))) + 2
    j0 = np.searchsorted(tb, lo, side="right")
    idx = np.clip(j0[:, None] + np.arange(k)[None, :], 0, tb.size - 1)
    cand = tb[idx]
    nodes = np.where((cand > lo[:, None]) & (cand < hi[:, None]), cand, tbar[:, None])
    T = np.sort(np.c_[lo, nodes, tbar, hi], axis=1)           # (N, M)
    D = bound.delta_max(np.broadcast_to(vx_bar[:, None], T.shape), T, mu)
    t0 = tbar[:, None]
    d0 = bound.delta_max(vx_bar, tbar, mu)
    left = T < t0 - 1e-9
    right = T > t0 + 1e-9
    # smallest chord value at tbar over (left, right) pairs
    Ti, Tj = T[:, :, None], T[:, None, :]
    Di, Dj = D[:, :, None], D[:, None, :]
    with np.errstate(invalid="ignore", divide="ignore"):
        chord = Di + (Dj - Di) * (t0[:, :, None] - Ti) / (Tj - Ti)
    ok = left[:, :, None] & right[:, None, :]
    c = np.minimum(d0, np.min(np.where(ok, chord, np.inf), axis=(1, 2)))
    # supporting slopes at (tbar, c): between the steepest from the left and the flattest
    # to the right
    with np.errstate(invalid="ignore", divide="ignore"):
        sl_left = np.where(left, (c[:, None] - D) / (t0 - T), -np.inf).max(axis=1)
        sl_right = np.where(right, (D - c[:, None]) / (T - t0), np.inf).min(axis=1)
    with np.errstate(invalid="ignore"):  # -inf + inf in the branch np.where drops
        a = np.where(np.isfinite(sl_left) & np.isfinite(sl_right), 0.5 * (sl_left + sl_right),
                     np.where(np.isfinite(sl_left), sl_left,
                              np.where(np.isfinite(sl_right), sl_right, 0.0)))
    line = c[:, None] + a[:, None] * (T - t0)
    c = c - np.maximum(np.max(line - D, axis=1), 0.0)  # round-off: below every point
    c = c + a * (Tb_bar - tbar)  # written about the (unclipped) planned Tb_bar
    gap = D - (c[:, None] + a[:, None] * (T - Tb_bar[:, None]))
    area = np.trapezoid(gap, T, axis=1)
    return c, a, area
