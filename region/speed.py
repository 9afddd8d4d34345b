"""The stability region over speed: regions at many speeds, a closed-form fit, an inner
approximation for control, export.

:func:`region_over_speed` computes :func:`~vehstab.region.stability_region` at each speed,
serially, on a local process pool, or on a Dask client (see :mod:`vehstab.region.sweep`),
with a progress bar. :class:`RegionFit` is a least-squares polynomial
``delta_max(vx, Tb) = sum c_ij P_i(vx) P_j(Tb)`` (Legendre, on normalised variables) of the
part of the boundary bounded by the fold curve (from the lowest Tb to the first change of
boundary kind at any speed), with its fit error; ``inner(vx, Tb) = fit - margin`` with the
margin the largest overshoot of the fit over every exact boundary point, checked again on
speeds not used in the fit.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.polynomial import legendre

from vehstab.core.executor import parallel_map
from vehstab.core.settings import typed
from vehstab.core.status import Status
from vehstab.models import Vehicle
from vehstab.models.family import vehicle_arg, vehicle_from_dict

from .stability import RegionSettings, StabilityRegion, stability_region

__all__ = ["RegionFit", "Region3D", "region_over_speed", "fit_region"]


def __getattr__(name: str) -> Any:
    if name == "parallel_map":  # moved to the ground floor
        import warnings

        warnings.warn("vehstab.region.speed.parallel_map moved to "
                      "vehstab.core.executor.parallel_map; the old name goes in the next "
                      "release", DeprecationWarning, stacklevel=2)
        from vehstab.core.executor import parallel_map

        return parallel_map
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


@dataclass(frozen=True)
class RegionFit:
    """Closed-form fit of ``delta_max(vx, Tb)`` [rad] on ``vx_domain x tb_domain``.

    Attributes
    ----------
    coef : ndarray (deg_vx + 1, deg_tb + 1)
        Legendre coefficients on ``vx, Tb`` mapped to [-1, 1].
    vx_domain, tb_domain : (float, float)
        [m/s], [N m].
    rms, max_error : float
        Fit error over the exact boundary points used [rad].
    margin : float
        Shift of the inner approximation [rad] (largest overshoot, plus 1e-5).
    validation_max_violation : float
        Largest ``inner - true`` [rad] on the validation speeds (<= 0: inside).
    n_points : int
    """

    coef: np.ndarray
    vx_domain: tuple[float, float]
    tb_domain: tuple[float, float]
    rms: float
    max_error: float
    margin: float
    validation_max_violation: float = float("nan")
    validation_speeds: tuple[float, ...] = ()
    n_points: int = 0

    def _map(self, vx: Any, Tb: Any) -> tuple[np.ndarray, np.ndarray]:
        a0, a1 = self.vx_domain
        b0, b1 = self.tb_domain
        u = (2 * np.asarray(vx, float) - a0 - a1) / max(a1 - a0, 1e-12)
        v = (2 * np.asarray(Tb, float) - b0 - b1) / (b1 - b0)
        return u, v

    def __call__(self, vx: Any, Tb: Any) -> np.ndarray:
        """The fitted ``delta_max`` [rad] (NaN outside the domain)."""
        u, v = np.broadcast_arrays(*self._map(vx, Tb))
        val = legendre.legval2d(u, v, self.coef)
        inside = (np.abs(u) <= 1 + 1e-9) & (np.abs(v) <= 1 + 1e-9)
        return np.where(inside, val, np.nan)

    def inner(self, vx: Any, Tb: Any) -> np.ndarray:
        """Inner approximation ``max(fit - margin, 0)`` [rad]: ``|delta| < inner`` lies in the
        region at every exact boundary point and validation speed."""
        return np.maximum(self(vx, Tb) - self.margin, 0.0)

    def to_dict(self) -> dict[str, Any]:
        d = dataclasses.asdict(self)
        d["coef"] = self.coef.tolist()
        d["basis"] = "legendre2d on vx, Tb mapped to [-1, 1]"
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> RegionFit:
        d = {k: v for k, v in d.items() if k != "basis"}
        d["coef"] = np.asarray(d["coef"], float)
        d["vx_domain"] = tuple(d["vx_domain"])
        d["tb_domain"] = tuple(d["tb_domain"])
        d["validation_speeds"] = tuple(d.get("validation_speeds", ()))
        return cls(**d)


def _fold_part(r: StabilityRegion) -> tuple[np.ndarray, np.ndarray, float, float]:
    """Exact boundary points of the first fold-bounded stretch, where it starts and where
    it ends [N m]. The stretch starts at the first fold point (a leading stretch without a
    bound up to the delta limit, as CommonRoad's car has at Tb near 0, is left out)."""
    tb, dl, kd = r.boundary_tb, r.boundary_delta, np.array(r.boundary_kind)
    fold = (kd == "fold") & ~np.isnan(dl)
    if not fold.any():
        return tb[:0], dl[:0], float(tb[0]), float(tb[0])
    i0 = int(np.argmax(fold))
    stop = np.flatnonzero(~fold[i0:]) + i0
    end = tb[stop[0]] if stop.size else tb[-1]
    m = (tb < end) & fold & (tb >= tb[i0])
    if stop.size and stop[0] > i0:
        end = tb[stop[0] - 1]
    return tb[m], dl[m], float(tb[i0]), float(end)


def fit_region(regions: Sequence[StabilityRegion], deg_vx: int = 3, deg_tb: int = 6,
               validation: Sequence[StabilityRegion] = ()) -> RegionFit:
    """Least-squares fit of the fold-bounded boundary over speed (see the module doc)."""
    if not regions:
        raise ValueError("fit_region needs at least one region")
    parts = [_fold_part(r) for r in regions]
    tb_hi = min(p[3] for p in parts)
    tb_lo = max(max(float(r.settings.tb_range[0]), p[2]) for r, p in zip(regions, parts,
                                                                           strict=True))
    if not tb_hi > tb_lo:
        raise ValueError("no common fold-bounded Tb interval to fit")
    V, T, D = [], [], []
    for r, (tb, dl, _, _) in zip(regions, parts, strict=True):
        m = (tb <= tb_hi) & (tb >= tb_lo)
        V.append(np.full(m.sum(), r.vx))
        T.append(tb[m])
        D.append(dl[m])
    V, T, D = np.concatenate(V), np.concatenate(T), np.concatenate(D)
    vxs = sorted({r.vx for r in regions})
    dvx = min(deg_vx, len(vxs) - 1)
    vx_dom = (vxs[0], vxs[-1]) if len(vxs) > 1 else (vxs[0] - 1.0, vxs[0] + 1.0)
    probe = RegionFit(np.zeros((dvx + 1, deg_tb + 1)), vx_dom, (tb_lo, tb_hi), 0, 0, 0)
    u, v = probe._map(V, T)
    A = legendre.legvander2d(u, v, [dvx, deg_tb])
    coef, *_ = np.linalg.lstsq(A, D, rcond=None)
    coef = coef.reshape(dvx + 1, deg_tb + 1)
    err = A @ coef.ravel() - D
    margin = float(max(err.max(), 0.0) + 1e-5)
    fit = RegionFit(coef, vx_dom, (tb_lo, tb_hi), float(np.sqrt(np.mean(err**2))),
                    float(np.abs(err).max()), margin, n_points=int(D.size))
    if validation:
        viol = []
        for r in validation:
            tb, dl, _, _ = _fold_part(r)
            m = (tb >= tb_lo) & (tb <= tb_hi)
            if m.any():
                viol.append(float(np.max(fit.inner(r.vx, tb[m]) - dl[m])))
        worst = max(viol) if viol else float("nan")
        if np.isfinite(worst) and worst > 0:  # widen the margin so validation holds too
            margin += worst + 1e-5
            worst = -1e-5
        fit = dataclasses.replace(fit, margin=margin, validation_max_violation=worst,
                                  validation_speeds=tuple(float(r.vx) for r in validation))
    return fit


@dataclass(frozen=True)
class Region3D:
    """Stability regions over speed, with their fit.

    Attributes
    ----------
    regions : tuple of StabilityRegion
        One per speed, sorted by speed.
    fit : RegionFit or None
    validation : tuple of StabilityRegion
        Regions at speeds not used in the fit (checks of the inner approximation).
    settings : RegionSettings
    vehicle : dict
    """

    regions: tuple[StabilityRegion, ...]
    fit: RegionFit | None
    validation: tuple[StabilityRegion, ...] = ()
    settings: RegionSettings = field(default_factory=RegionSettings)
    vehicle: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if self.settings.tb_range is None:
            from .stability import _vehicle_of

            object.__setattr__(self, "settings", self.settings.for_vehicle(_vehicle_of(
                self.vehicle)))

    @property
    def speeds(self) -> np.ndarray:
        return np.array([r.vx for r in self.regions])

    @property
    def status(self) -> Status:
        return (Status.SUCCESS if all(r.status.ok for r in self.regions)
                else Status.PARTIAL)

    def delta_max(self, vx: Any, Tb: Any) -> np.ndarray:
        """Linear interpolation in speed between the computed regions [rad]."""
        vx, Tb = np.broadcast_arrays(np.asarray(vx, float), np.asarray(Tb, float))
        sp = self.speeds
        out = np.full(vx.shape, np.nan)
        lim = self.settings.delta_limit
        for idx in np.ndindex(vx.shape):
            v = vx[idx]
            if v < sp[0] - 1e-9 or v > sp[-1] + 1e-9:
                continue
            j = int(np.clip(np.searchsorted(sp, v), 1, len(sp) - 1)) if len(sp) > 1 else 0
            if len(sp) == 1:
                out[idx] = self.regions[0].delta_max(Tb[idx])
                continue
            a, b = self.regions[j - 1], self.regions[j]
            da = np.nan_to_num(a.delta_max(Tb[idx]), nan=lim)
            db = np.nan_to_num(b.delta_max(Tb[idx]), nan=lim)
            w = (v - a.vx) / (b.vx - a.vx)
            out[idx] = (1 - w) * da + w * db
        return out

    def region(self, vx: float) -> StabilityRegion:
        """The computed region at speed ``vx`` (must be one of :attr:`speeds`)."""
        for r in self.regions:
            if abs(r.vx - vx) < 1e-9:
                return r
        raise ValueError(f"vx = {vx!r} is not a computed speed; have {self.speeds.tolist()}")

    def to_dict(self) -> dict[str, Any]:
        return {"speeds": self.speeds.tolist(), "regions": [r.to_dict() for r in self.regions],
                "fit": None if self.fit is None else self.fit.to_dict(),
                "validation": [r.to_dict() for r in self.validation],
                "settings": self.settings.to_dict(), "vehicle": self.vehicle}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> Region3D:
        return cls(tuple(StabilityRegion.from_dict(r) for r in d["regions"]),
                   None if d.get("fit") is None else RegionFit.from_dict(d["fit"]),
                   tuple(StabilityRegion.from_dict(r) for r in d.get("validation", ())),
                   RegionSettings.from_dict(d["settings"]), d.get("vehicle", {}))

    def save(self, path: str | Path, **metadata: Any) -> Path:
        """Write JSON (atomically) with package versions, the vehicle and the settings."""
        from vehstab.core.io import result_metadata, write_json

        meta = result_metadata(vehicle_from_dict(self.vehicle) if self.vehicle else None,
                               **{"region_settings": self.settings.to_dict(), **metadata})
        return write_json(path, {"metadata": meta, "region": self.to_dict()})

    @classmethod
    def load(cls, path: str | Path) -> Region3D:
        import json

        data = json.loads(Path(path).read_text(encoding="utf-8"))
        return cls.from_dict(data["region"] if "region" in data else data)

    def plot(self, kind: str = "2d", ax: Any = None, speeds: Sequence[float] | None = None
             ) -> Any:
        """``"2d"``: the regions of several speeds on one figure (default: at most six,
        evenly spread); ``"3d"``: the surface ``delta_max(vx, Tb)`` with the inner
        approximation."""
        from .plots import plot_region, plot_region_3d

        if kind == "2d":
            if speeds is None:
                idx = np.unique(np.linspace(0, len(self.regions) - 1,
                                            min(6, len(self.regions))).round().astype(int))
                regs = [self.regions[i] for i in idx]
            else:
                regs = [self.region(v) for v in speeds]
            return plot_region(regs, ax=ax, computed=len(self.regions))
        if kind == "3d":
            return plot_region_3d(self)
        raise ValueError(f"kind must be '2d' or '3d', got {kind!r}")


def region_task(args: tuple[float, dict[str, Any], dict[str, Any]]) -> dict[str, Any]:
    """One region as a picklable task for a process pool or Dask: ``(vx, vehicle dict,
    settings dict) -> StabilityRegion.to_dict()``."""
    vx, vdict, sdict = args
    return stability_region(vx, vehicle_from_dict(vdict), RegionSettings.from_dict(sdict)).to_dict()


def region_over_speed(
    speeds: Sequence[float] = tuple(np.arange(30.0, 50.0 + 1e-9, 1.0)),
    vehicle: Vehicle | None = None,
    settings: RegionSettings | None = None,
    *,
    executor: Any = None,
    progress: bool = False,
    fit: bool = True,
    validation_speeds: Sequence[float] | None = None,
    deg_vx: int = 3,
    deg_tb: int = 6,
) -> Region3D:
    """Stability regions at every speed [m/s], their fit and its validation.

    Parameters
    ----------
    speeds : sequence of float
        Default 30 to 50 m/s, step 1 (21 speeds).
    executor : None, concurrent.futures executor or dask Client
        Where the speeds are computed (default: here, serially).
    progress : bool
        Show a progress bar (tqdm).
    validation_speeds : sequence, optional
        Speeds not used in the fit at which the inner approximation is checked
        (default: three midpoints between fitted speeds).
    """
    if isinstance(speeds, (str, bytes)) or not hasattr(speeds, "__iter__"):
        raise TypeError(f"speeds must be a sequence of speeds [m/s], got {speeds!r}")
    vehicle = vehicle_arg(vehicle)
    st = typed(settings, RegionSettings, "settings").for_vehicle(vehicle)
    sp = sorted(float(v) for v in speeds)
    if not sp or any(not (np.isfinite(v) and v > 0) for v in sp):
        raise ValueError(f"speeds must be positive and finite [m/s], got {list(speeds)!r}")
    if validation_speeds is None:
        mids = [0.5 * (a + b) for a, b in zip(sp[:-1], sp[1:], strict=True)]
        pick = np.linspace(0, len(mids) - 1, min(3, len(mids))).round().astype(int) if mids \
            else []
        validation_speeds = [mids[i] for i in sorted(set(pick))] if fit else []
    jobs = [(v, vehicle.to_dict(), st.to_dict()) for v in [*sp, *validation_speeds]]
    res = parallel_map(region_task, jobs, executor, progress, desc="stability regions")
    regs = [StabilityRegion.from_dict(d) for d in res]
    main, val = regs[:len(sp)], regs[len(sp):]
    f = fit_region(main, deg_vx, deg_tb, val) if fit and len(main) >= 1 else None
    return Region3D(tuple(main), f, tuple(val), st, vehicle.to_dict())
