"""The stability region as a constraint set: a validated ``delta_max(Tb, vx)`` table.

The region connected to straight-line driving at speed ``vx`` is
``{(delta, Tb): |delta| < delta_max(Tb, vx)}`` (:mod:`vehstab.region.stability`). A
controller needs it at every speed a stop passes through and as a smooth function, so
:class:`RegionTable` holds ``delta_max`` on a grid of speeds (default 3 to 50 m/s) and
torques (default 0 to 1000 N m), built from :func:`vehstab.region.first_loss` scans, the
region's own definition (each grid value is an exact located fold, Hopf or wheel-lock point,
so the table never relies on interpolation across a change of boundary kind).

From the table:

* ``eroded`` values: at each grid point the smallest exact value over it and its
  neighbours in Tb, so that an interpolant between grid points does not reach over
  a sharp drop (wheel lock near 825 N m falls from 0.017 rad to 0 within 10 N m);
* an interpolant (CasADi, bilinear by default) of the eroded values, shifted down by
  an **inner margin**: the largest amount by which the interpolant exceeds exact first-loss
  scans at held-out points (the midpoints of the grid cells in Tb, at every grid speed and
  at the midpoints between grid speeds), plus ``margin_pad``. ``inner(Tb, vx) =
  max(spline - margin, 0)`` is below every exact value checked; the margin and its check
  are stored with the table;
* where nothing bounds the region up to the scan limit, the bound is ``delta_cap`` (the
  actuator limit by default): "unbounded" and "outside the table" are told apart.

Tables are cached on disk (plain JSON, never pickle) in the user's cache folder
(``$VEHSTAB_CACHE`` or ``$XDG_CACHE_HOME/vehstab`` or ``~/.cache/vehstab``), keyed by the
vehicle's parameters and the table settings; a file that does not parse, does not match
its key or fails its checks is ignored with a warning and recomputed. Writes go through a
temporary file and an atomic rename, so two processes writing at once are safe.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
import warnings
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path
from typing import Any

import casadi as ca
import numpy as np

from vehstab._settings import check_keys, typed
from vehstab.models import Vehicle, paper_vehicle

__all__ = ["TableSettings", "RegionTable", "region_table", "cache_dir", "DEFAULT_SPEEDS",
           "half_planes", "spot_check", "SPOT_CHECKS", "SPOT_TOL"]

#: Speeds [m/s] of the default table: dense where the region changes fastest (low speed).
DEFAULT_SPEEDS = (3.0, 4.0, 5.0, 6.5, 8.0, 10.0, 12.5, 15.0, 17.5, 20.0, 23.0, 26.0, 30.0,
                  35.0, 40.0, 45.0, 50.0)

_SCHEMA = "vehstab.region_table/2"  # 2: with its content hash


@dataclass(frozen=True)
class TableSettings:
    """How a :class:`RegionTable` is computed.

    Attributes
    ----------
    speeds : tuple of float
        Grid speeds [m/s], increasing, at least 2.
    tb_max : float
        Largest braking torque [N m] of the grid (from 0).
    tb_step : float
        Grid step in Tb [N m].
    delta_scan : float
        Largest steering angle [rad] a first-loss scan goes to; beyond it the region counts
        as unbounded.
    delta_cap : float
        Bound [rad] used where the region is unbounded up to ``delta_scan`` (the actuator
        limit of the controllers by default).
    margin_pad : float
        Added to the validated margin [rad].
    interpolation : {"linear", "bspline"}
        CasADi interpolant between grid points: ``linear`` (bilinear: never above its data,
        continuous, piecewise-smooth) or ``bspline`` (cubic, smooth, but it rings at the
        region's sharp steps: a margin 10-40x larger).
    """

    speeds: tuple[float, ...] = DEFAULT_SPEEDS
    tb_max: float = 1000.0
    tb_step: float = 10.0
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
        if not (np.isfinite(self.tb_max) and self.tb_max > 0):
            raise ValueError(f"tb_max = {self.tb_max!r} N m is outside the allowed range (0, inf)")
        if not (np.isfinite(self.tb_step) and 0 < self.tb_step <= self.tb_max / 2):
            raise ValueError(f"tb_step = {self.tb_step!r} N m is outside the allowed range "
                             f"(0, tb_max/2]")
        if not (0 < self.delta_scan < np.pi / 2):
            raise ValueError(f"delta_scan = {self.delta_scan!r} rad is outside (0, pi/2)")
        if not (0 < self.delta_cap <= self.delta_scan):
            raise ValueError(f"delta_cap = {self.delta_cap!r} rad is outside (0, delta_scan]")
        if self.interpolation not in ("linear", "bspline"):
            raise ValueError(f"interpolation = {self.interpolation!r} must be 'linear' or "
                             "'bspline'")
        if not (0 <= self.margin_pad < 0.01):
            raise ValueError(f"margin_pad = {self.margin_pad!r} rad is outside [0, 0.01)")

    @property
    def tb_grid(self) -> np.ndarray:
        n = int(round(self.tb_max / self.tb_step))
        return np.linspace(0.0, n * self.tb_step, n + 1)

    def to_dict(self) -> dict[str, Any]:
        d = dataclasses.asdict(self)
        d["speeds"] = list(self.speeds)
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> TableSettings:
        d = check_keys(cls, d, "region table")
        if "speeds" in d:
            d["speeds"] = tuple(d["speeds"])
        return cls(**d)


def cache_dir() -> Path:
    """The folder of cached tables: ``$VEHSTAB_CACHE``, else ``$XDG_CACHE_HOME/vehstab``,
    else ``~/.cache/vehstab``."""
    env = os.environ.get("VEHSTAB_CACHE")
    if env:
        return Path(env)
    xdg = os.environ.get("XDG_CACHE_HOME")
    return (Path(xdg) if xdg else Path.home() / ".cache") / "vehstab"


def _key(vehicle: Vehicle, settings: TableSettings) -> str:
    blob = json.dumps({"schema": _SCHEMA, "vehicle": vehicle.to_dict(),
                       "settings": settings.to_dict()}, sort_keys=True)
    return hashlib.sha256(blob.encode()).hexdigest()[:24]


def _content_hash(d: dict[str, Any]) -> str:
    """SHA-256 over the canonical JSON of a table's data (its fields but the hash and the
    file's metadata)."""
    blob = json.dumps({k: d.get(k) for k in _HASHED}, sort_keys=True, allow_nan=False,
                      separators=(",", ":"))
    return hashlib.sha256(blob.encode()).hexdigest()


_HASHED = ("schema", "key", "speeds", "tb", "exact", "check_exact", "margin", "max_violation",
           "settings", "vehicle")

#: Values of a cached table re-computed by fresh first-loss scans when it is loaded.
SPOT_CHECKS = 4
#: Largest difference [rad] between a stored value and a fresh scan (the scans locate their
#: points to about 1e-9 rad).
SPOT_TOL = 1e-6


def spot_check(table: RegionTable, vehicle: Vehicle, n: int = SPOT_CHECKS) -> list[str]:
    """Re-compute ``n`` of the table's exact values by fresh first-loss scans (points drawn
    from the grid and the held-out points, seeded by the table's key, so the same table is
    always checked at the same points) and return one line per mismatch (empty: all agree
    to :data:`SPOT_TOL`; NaN, unbounded, must match NaN)."""
    rng = np.random.default_rng(int(table.key[:12] or "0", 16))
    nv, nt = table.exact.shape
    tb_mid = 0.5 * (table.tb[:-1] + table.tb[1:])
    sp_all = np.r_[table.speeds, 0.5 * (table.speeds[:-1] + table.speeds[1:])]
    bad = []
    for k in range(n):
        if k % 2 == 0:
            i, j = int(rng.integers(nv)), int(rng.integers(nt))
            vx, tb, stored = float(table.speeds[i]), float(table.tb[j]), table.exact[i, j]
        else:
            i, j = int(rng.integers(2 * nv - 1)), int(rng.integers(nt - 1))
            vx, tb, stored = float(sp_all[i]), float(tb_mid[j]), table.check_exact[i, j]
        fresh = _scan((vehicle.to_dict(), vx, (tb,), table.settings.delta_scan))[0]
        same = (np.isnan(fresh) and np.isnan(stored)) or abs(fresh - stored) <= SPOT_TOL
        if not same:
            bad.append(f"vx = {vx:g} m/s, Tb = {tb:g} N m: stored {stored:.9g}, fresh scan "
                       f"{fresh:.9g} rad")
    return bad


def _scan(job: tuple[dict[str, Any], float, tuple[float, ...], float]) -> list[float]:
    """First-loss ``delta`` [rad] at one speed for each Tb (NaN: unbounded to the scan)."""
    from vehstab.region import RegionSettings, first_loss

    vdict, vx, tbs, dscan = job
    v = Vehicle.from_dict(vdict)
    st = RegionSettings(tb_range=(0.0, max(max(tbs), 1.0)), delta_limit=dscan)
    out = []
    for tb in tbs:
        fl, _ = first_loss(vx, float(tb), v, st)
        out.append(float(fl.delta))
    return out


@dataclass(frozen=True)
class RegionTable:
    """``delta_max(Tb, vx)`` on a grid, with a smooth validated inner approximation.

    Attributes
    ----------
    speeds : ndarray (nv,)
        [m/s].
    tb : ndarray (nt,)
        [N m].
    exact : ndarray (nv, nt)
        First-loss ``delta`` [rad] at each grid point (NaN: unbounded to ``delta_scan``;
        0: straight running itself is unstable).
    check_exact : ndarray (nv2, nt - 1)
        Exact values at the held-out points (cell midpoints in Tb at every grid speed,
        then at the midpoints between grid speeds), for the margin.
    margin : float
        Inner margin [rad] (validated overshoot plus ``margin_pad``).
    max_violation : float
        Largest ``inner - exact`` over all held-out and grid points [rad] (<= 0: the inner
        approximation is inside everywhere it was checked).
    settings : TableSettings
    vehicle : dict
    key : str
    """

    speeds: np.ndarray
    tb: np.ndarray
    exact: np.ndarray
    check_exact: np.ndarray
    margin: float
    max_violation: float
    settings: TableSettings = field(default_factory=TableSettings)
    vehicle: dict[str, Any] = field(default_factory=dict)
    key: str = ""

    # ----------------------------------------------------------------- construction
    @classmethod
    def compute(cls, vehicle: Vehicle | None = None, settings: TableSettings | None = None,
                *, executor: Any = None, progress: bool = False) -> RegionTable:
        """Scan the grid and the held-out points, fit, validate (no cache)."""
        from vehstab.region.speed import parallel_map

        vehicle = typed(vehicle, Vehicle, "vehicle", paper_vehicle)
        if not isinstance(vehicle, Vehicle):
            raise TypeError(f"vehicle must be a Vehicle, got {type(vehicle).__name__}")
        st = typed(settings, TableSettings, "settings")
        tb = st.tb_grid
        tb_mid = 0.5 * (tb[:-1] + tb[1:])
        sp = np.array(st.speeds)
        sp_mid = 0.5 * (sp[:-1] + sp[1:])
        vd = vehicle.to_dict()
        jobs = ([(vd, float(v), tuple(tb), st.delta_scan) for v in sp]
                + [(vd, float(v), tuple(tb_mid), st.delta_scan) for v in sp]
                + [(vd, float(v), tuple(tb_mid), st.delta_scan) for v in sp_mid])
        res = parallel_map(_scan, jobs, executor, progress, desc="region table")
        nv = sp.size
        exact = np.array(res[:nv], float)
        check = np.array(res[nv:], float)
        base = cls(sp, tb, exact, check, 0.0, float("nan"), st, vd, _key(vehicle, st))
        over = base._overshoot()
        margin = max(over, 0.0) + st.margin_pad
        tab = dataclasses.replace(base, margin=float(margin))
        return dataclasses.replace(tab, max_violation=float(tab._overshoot(inner=True)))

    # ----------------------------------------------------------------- values
    def _capped(self, a: np.ndarray) -> np.ndarray:
        return np.minimum(np.where(np.isnan(a), self.settings.delta_cap, a),
                          self.settings.delta_cap)

    @cached_property
    def eroded(self) -> np.ndarray:
        """Grid values after erosion along Tb: the smallest capped exact value over each
        point, its two neighbours in Tb and the held-out midpoints next to it [rad]
        and, at each cell whose centre the bilinear interpolant puts above the exact value
        between two speeds, the cell's corners lowered by the excess."""
        e = self._capped(self.exact)
        nv, nt = e.shape
        mid = self._capped(self.check_exact[:nv])  # (nv, nt-1) at the grid speeds
        pad = np.pad(e, ((0, 0), (1, 1)), mode="edge")
        out = np.minimum(np.minimum(pad[:, :-2], pad[:, 1:-1]), pad[:, 2:])
        out[:, 1:] = np.minimum(out[:, 1:], mid)
        out[:, :-1] = np.minimum(out[:, :-1], mid)
        if self.check_exact.shape[0] > nv:
            # between speeds: lower the four corners of every cell whose centre the
            # bilinear interpolant puts above the exact value there
            between = self._capped(self.check_exact[nv:])
            for _ in range(6):
                centre = 0.25 * (out[:-1, :-1] + out[:-1, 1:] + out[1:, :-1] + out[1:, 1:])
                over = np.maximum(centre - between, 0.0)
                if not np.any(over > 0):
                    break
                for a, b in ((0, 0), (0, 1), (1, 0), (1, 1)):
                    sl = (slice(a, nv - 1 + a), slice(b, nt - 1 + b))
                    out[sl] = np.minimum(out[sl], out[sl] - over)
            out = np.maximum(out, 0.0)
        return out

    @cached_property
    def interpolant(self) -> ca.Function:
        """CasADi interpolant ``(Tb [N m], vx [m/s]) -> delta [rad]`` of the eroded values
        (no margin; see :meth:`function`)."""
        vals = self.eroded.T.ravel(order="F")  # first grid dimension (Tb) fastest
        return ca.interpolant("delta_max_table", self.settings.interpolation,
                              [self.tb.tolist(),
                               self.speeds.tolist()], vals.tolist())

    def function(self) -> ca.Function:
        """``(Tb, vx) -> delta_max`` [rad] of the inner approximation as a CasADi Function
        (MX): ``max(spline - margin, 0)`` smoothed at 0, with Tb clipped to the grid
        and vx to the table's speeds (below the lowest speed the lowest speed's bound
        holds)."""
        cached = self.__dict__.get("_fun")
        if cached is not None:
            return cached
        tb = ca.MX.sym("Tb")
        vx = ca.MX.sym("vx")
        tbc = ca.fmin(ca.fmax(tb, float(self.tb[0])), float(self.tb[-1]))
        vxc = ca.fmin(ca.fmax(vx, float(self.speeds[0])), float(self.speeds[-1]))
        s = self.interpolant(ca.vertcat(tbc, vxc)) - self.margin
        eps = 1e-4
        # smooth max(s, 0) below s+ (0 at s = 0); without the fmax it would dip to
        # -eps/2 where s < 0, a negative bound that no |delta| can meet
        val = ca.fmax(0.5 * (s + ca.sqrt(s * s + eps * eps)) - 0.5 * eps, 0.0)
        fn = ca.Function("delta_max_inner", [tb, vx], [ca.fmin(val, self.settings.delta_cap)],
                         ["Tb", "vx"], ["delta_max"])
        object.__setattr__(self, "_fun", fn)
        return fn

    def __call__(self, Tb: Any, vx: Any) -> np.ndarray:
        """Inner bound ``delta_max`` [rad] at ``Tb`` [N m] and ``vx`` [m/s] (broadcast; the
        numpy evaluation of :meth:`function`)."""
        return self.evaluate(Tb, vx)

    def evaluate(self, Tb: Any, vx: Any) -> np.ndarray:
        """The inner bound [rad] in numpy: the same bilinear formula as :meth:`function`
        (tested equal to it), without a CasADi call."""
        Tb, vx = np.broadcast_arrays(np.asarray(Tb, float), np.asarray(vx, float))
        tb, sp_ = self.tb, self.speeds
        T = np.clip(Tb, tb[0], tb[-1])
        V = np.clip(vx, sp_[0], sp_[-1])
        i = np.clip(np.searchsorted(sp_, V, side="right") - 1, 0, sp_.size - 2)
        j = np.clip(np.searchsorted(tb, T, side="right") - 1, 0, tb.size - 2)
        wv = (V - sp_[i]) / (sp_[i + 1] - sp_[i])
        wt = (T - tb[j]) / (tb[j + 1] - tb[j])
        E = self.eroded
        val = ((1 - wv) * ((1 - wt) * E[i, j] + wt * E[i, j + 1])
               + wv * ((1 - wt) * E[i + 1, j] + wt * E[i + 1, j + 1]))
        s = val - self.margin
        eps = 1e-4
        out = np.maximum(0.5 * (s + np.sqrt(s * s + eps * eps)) - 0.5 * eps, 0.0)
        return np.minimum(out, self.settings.delta_cap)

    def slope(self, Tb: Any, vx: Any) -> np.ndarray:
        """``d delta_max / d Tb`` [rad/(N m)] of the inner bound (broadcast)."""
        Tb, vx = np.broadcast_arrays(np.asarray(Tb, float), np.asarray(vx, float))
        d = self.__dict__.get("_dfun")
        if d is None:
            f = self.function()
            tb, v = ca.MX.sym("Tb"), ca.MX.sym("vx")
            d = ca.Function("ddelta_max_dTb", [tb, v], [ca.jacobian(f(tb, v), tb)])
            object.__setattr__(self, "_dfun", d)
        out = [float(d(a, b)) for a, b in zip(Tb.ravel(), vx.ravel(), strict=True)]
        return np.array(out).reshape(Tb.shape)

    def _overshoot(self, inner: bool = False) -> float:
        """Largest ``approximation - exact`` over grid and held-out points [rad]."""
        f = self if inner else (lambda T, V: np.asarray(
            self.interpolant(np.vstack([np.ravel(T), np.ravel(V)]))).ravel().reshape(np.shape(T)))
        nv = self.speeds.size
        tb_mid = 0.5 * (self.tb[:-1] + self.tb[1:])
        T, V = np.meshgrid(self.tb, self.speeds)
        worst = float(np.max(f(T, V) - self._capped(self.exact)))
        T2, V2 = np.meshgrid(tb_mid, self.speeds)
        worst = max(worst, float(np.max(f(T2, V2) - self._capped(self.check_exact[:nv]))))
        if self.check_exact.shape[0] > nv:
            sm = 0.5 * (self.speeds[:-1] + self.speeds[1:])
            T3, V3 = np.meshgrid(tb_mid, sm)
            worst = max(worst, float(np.max(f(T3, V3) - self._capped(self.check_exact[nv:]))))
        return worst

    # ----------------------------------------------------------------- I/O
    def to_dict(self) -> dict[str, Any]:
        """Plain JSON-able data with a content hash (``content_sha256``) over every value,
        the key, the settings and the vehicle: :meth:`from_dict` refuses a file whose
        content does not match it (edited, truncated, stale)."""
        def enc(a: np.ndarray) -> list[Any]:
            return [[None if np.isnan(x) else float(x) for x in row] for row in a]

        d = {"schema": _SCHEMA, "key": self.key, "speeds": self.speeds.tolist(),
             "tb": self.tb.tolist(), "exact": enc(self.exact),
             "check_exact": enc(self.check_exact), "margin": self.margin,
             "max_violation": self.max_violation, "settings": self.settings.to_dict(),
             "vehicle": self.vehicle,
             "null_means": "unbounded up to settings.delta_scan (the bound is delta_cap)"}
        d["content_sha256"] = _content_hash(d)
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> RegionTable:
        """Inverse of :meth:`to_dict`. Checks, before trusting anything: the schema, the
        content hash, the shapes, and the derived numbers (the margin and the largest
        violation are computed again from the values and must equal the stored ones).
        ``ValueError`` saying which check failed."""
        if not isinstance(d, dict):
            raise ValueError(f"a region table must be a JSON object, got {type(d).__name__}")
        if d.get("schema") != _SCHEMA:
            raise ValueError(f"not a region table (schema {d.get('schema')!r})")
        missing = sorted({"key", "speeds", "tb", "exact", "check_exact", "margin",
                          "max_violation", "settings", "vehicle", "content_sha256"} - set(d))
        if missing:
            raise ValueError(f"region table: missing field(s) {missing}")
        if d["content_sha256"] != _content_hash(d):
            raise ValueError("region table: its content does not match its content hash "
                             "(edited, truncated or written by other code)")

        def dec(a: Any) -> np.ndarray:
            return np.array([[np.nan if x is None else x for x in row] for row in a], float)

        try:
            t = cls(np.asarray(d["speeds"], float), np.asarray(d["tb"], float),
                    dec(d["exact"]), dec(d["check_exact"]), float(d["margin"]),
                    float(d["max_violation"]), TableSettings.from_dict(d["settings"]),
                    dict(d["vehicle"]), str(d["key"]))
        except (TypeError, KeyError) as e:
            raise ValueError(f"region table: malformed field ({e})") from None
        nv, nt = t.speeds.size, t.tb.size
        if t.exact.shape != (nv, nt) or t.check_exact.shape != (2 * nv - 1, nt - 1):
            raise ValueError("region table arrays have the wrong shapes")
        if not (np.array_equal(t.speeds, np.asarray(t.settings.speeds)) and
                np.array_equal(t.tb, t.settings.tb_grid)):
            raise ValueError("region table: its grid is not the grid of its settings")
        if not (np.isfinite(t.margin) and t.margin >= 0 and t.max_violation <= 1e-12):
            raise ValueError("region table margin check failed")
        margin = max(t._overshoot(), 0.0) + t.settings.margin_pad
        if abs(margin - t.margin) > 1e-12 or \
                abs(t._overshoot(inner=True) - t.max_violation) > 1e-12:
            raise ValueError("region table: its stored margin is not the one its values give")
        return t

    def save(self, path: str | Path) -> Path:
        from vehstab._io import result_metadata, write_json

        return write_json(path, {"metadata": result_metadata(), **self.to_dict()})


def region_table(vehicle: Vehicle | None = None, settings: TableSettings | None = None, *,
                 cache: bool | str | Path = True, executor: Any = None,
                 progress: bool = False) -> RegionTable:
    """The region table of ``vehicle``, from the disk cache when it holds a valid one.

    Parameters
    ----------
    vehicle : Vehicle, optional
    settings : TableSettings, optional
    cache : bool or path
        ``True``: :func:`cache_dir`; a path: that folder; ``False``: always compute.
    executor : None, concurrent.futures executor or dask Client
        Where the scans run when the table is computed.
    progress : bool
        Progress bar while computing.
    """
    vehicle = typed(vehicle, Vehicle, "vehicle", paper_vehicle)
    if not isinstance(vehicle, Vehicle):
        raise TypeError(f"vehicle must be a Vehicle, got {type(vehicle).__name__}")
    st = typed(settings, TableSettings, "settings")
    if cache is False:
        return RegionTable.compute(vehicle, st, executor=executor, progress=progress)
    folder = cache_dir() if cache is True else Path(cache)
    key = _key(vehicle, st)
    path = folder / f"region_table_{key}.json"
    if path.exists():
        try:
            d = json.loads(path.read_text(encoding="utf-8"))
            t = RegionTable.from_dict(d)
            if t.key != key or t.vehicle != vehicle.to_dict() or t.settings != st:
                raise ValueError("its key does not match this vehicle and these settings")
            bad = spot_check(t, vehicle)
            if bad:
                raise ValueError(f"{len(bad)} of {SPOT_CHECKS} values differ from fresh "
                                 f"first-loss scans (first: {bad[0]})")
            return t
        except (ValueError, KeyError, TypeError, AttributeError, OSError,
                json.JSONDecodeError, UnicodeDecodeError) as e:
            warnings.warn(f"ignoring the cached region table {path} ({e}); recomputing",
                          RuntimeWarning, stacklevel=2)
    t = RegionTable.compute(vehicle, st, executor=executor, progress=progress)
    try:
        t.save(path)
    except OSError as e:  # a read-only cache is not an error
        warnings.warn(f"could not write the region table cache {path} ({e})", RuntimeWarning,
                      stacklevel=2)
    return t


def half_planes(table: RegionTable, Tb_bar: np.ndarray, vx_bar: np.ndarray, window: float
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per-stage half-planes ``|delta| <= c + a (Tb - Tb_bar)`` valid on the Tb window.

    The line is the best supporting line of the inner bound at the planned ``Tb_bar``
    [N m] (speed ``vx_bar`` [m/s]) over ``[Tb_bar - window, Tb_bar + window]`` (clipped to
    the table). Along Tb the bound is piecewise linear with kinks only at the table's Tb
    nodes, so it is enough to look at the window's ends, the nodes inside it and
    ``Tb_bar``: ``c`` is the lower convex envelope of those points at ``Tb_bar`` (the
    smallest chord value over pairs bracketing it), ``a`` a slope in the interval of
    supporting slopes there (its middle). Where the bound is convex in Tb (the
    fold-bounded part) this is the tangent; across a drop (a change of boundary kind, wheel
    lock) it is the chord under it. The line lies below the bound on the whole window.
    Returns ``(c [rad], a [rad/(N m)], area [rad N m])``, ``area`` the area between bound
    and line over the window (what the stage gives up).
    """
    Tb_bar = np.asarray(Tb_bar, float).ravel()
    vx_bar = np.asarray(vx_bar, float).ravel()
    tb = table.tb
    lo = np.clip(Tb_bar - window, tb[0], tb[-1])
    hi = np.clip(Tb_bar + window, tb[0], tb[-1])
    tbar = np.clip(Tb_bar, tb[0], tb[-1])
    # the nodes strictly inside each window (a fixed count per stage; extra slots repeat
    # the planned Tb)
    k = int(np.ceil(2 * window / float(np.min(np.diff(tb))))) + 2
    j0 = np.searchsorted(tb, lo, side="right")
    idx = np.clip(j0[:, None] + np.arange(k)[None, :], 0, tb.size - 1)
    cand = tb[idx]
    nodes = np.where((cand > lo[:, None]) & (cand < hi[:, None]), cand, tbar[:, None])
    T = np.sort(np.c_[lo, nodes, tbar, hi], axis=1)           # (N, M)
    D = table.evaluate(T, np.broadcast_to(vx_bar[:, None], T.shape))
    t0 = tbar[:, None]
    d0 = table.evaluate(tbar, vx_bar)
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
    a = np.where(np.isfinite(sl_left) & np.isfinite(sl_right), 0.5 * (sl_left + sl_right),
                 np.where(np.isfinite(sl_left), sl_left,
                          np.where(np.isfinite(sl_right), sl_right, 0.0)))
    line = c[:, None] + a[:, None] * (T - t0)
    c = c - np.maximum(np.max(line - D, axis=1), 0.0)  # round-off: below every point
    c = c + a * (Tb_bar - tbar)  # written about the (unclipped) planned Tb_bar
    gap = D - (c[:, None] + a[:, None] * (T - Tb_bar[:, None]))
    area = np.trapezoid(gap, T, axis=1)
    return c, a, area
