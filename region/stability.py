"""The stability region in (steering angle, braking torque) at one speed.

vehstab's primary region at a speed ``vx`` is the set of ``(delta, Tb)`` for which the
equivalent system has a **stable equilibrium on the branch connected to straight-line
driving**: at each braking torque, steer from ``delta = 0`` along that branch until it first
loses stability. The region is symmetric in delta, so it is
``{(delta, Tb): |delta| < delta_max(Tb)}``.

How it is computed:

1. *First-loss scans* at sampled ``Tb``: the straight-running equilibrium at ``delta = 0``
   is continued in delta (pseudo-arclength) to ``delta_limit``; the first fold, Hopf point
   or wheel lock met is located exactly in delta (test functions, secant). Stable
   stretches of the same branch beyond a Hopf gap are recorded too.
2. *Exact boundary curves*: each run of samples bounded by the same kind of point seeds a
   two-parameter continuation of that fold or Hopf curve (:mod:`vehstab.region.curves`);
   the curve's piece through the samples is the boundary between them, with its
   codimension-2 points (cusp, Bogdanov-Takens).
3. ``kind`` of a boundary point: ``fold``; ``hopf``; ``wheel_lock`` (a fold whose null
   vector is almost all front-wheel speed, or a wheel reaching zero speed); ``none``
   (stable up to ``delta_limit``).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from vehstab.core.settings import check_keys, typed
from vehstab.core.status import Status
from vehstab.models import Vehicle
from vehstab.models.family import family, vehicle_arg

from .bifurcation import Z_SCALE, merge_halves, vehicle_problem
from .boundary import (
    MATCH_TOL,
    PROBE_SPACING,
    SWITCH_TOL,
    BoundarySegment,
    curve_pieces,
    piece_problem,
    refine_nodes,
    spacing_grid,
)
from .continuation import (
    Branch,
    ContinuationSettings,
    SpecialPoint,
    continue_branch,
    critical_pair,
)
from .curves import trace_curve
from .equilibria import (
    EquilibriumSettings,
    NotConvergedError,
    SearchBox,
    fast_system_of,
    find_equilibria_at,
    solve_equilibrium_at,
)
from .system import theta_vector

__all__ = [
    "RegionSettings",
    "FirstLoss",
    "BoundaryCurve",
    "StabilityRegion",
    "first_loss",
    "stability_region",
    "BOUNDARY_KINDS",
]

#: Kinds of a boundary point: what is lost there, or ``delta_limit`` (no bound up to the
#: region's delta limit; a first-loss scan says ``none`` there).
BOUNDARY_KINDS = ("fold", "hopf", "wheel_lock", "delta_limit")


@dataclass(frozen=True)
class RegionSettings:
    """Settings of :func:`stability_region`.

    Attributes
    ----------
    tb_range : (float, float) or None
        Braking torques [N m] covered; None (the default) takes the vehicle family's
        (:attr:`~vehstab.models.family.ModelFamily.default_tb_range`: 0 to 900 N m for
        the paper's car, 0 to ``m R_w a_max`` for CommonRoad's), filled in by
        :meth:`for_vehicle` before a region is computed.
    n_tb : int
        First-loss scans (sampled torques, ends included); the boundary between them comes
        from the traced curves.
    delta_limit : float
        Largest steering angle [rad] considered (``--delta-max``).
    components : bool
        Also search for stable equilibria not connected to straight-line driving.
    box : SearchBox
    wheel_share : float
        A fold counts as wheel lock when the front-wheel share of its scaled null vector
        exceeds this.
    refine : int
        Bisection steps (first-loss scans) that locate in Tb where the kind of the boundary
        changes between two table points (each halves the uncertainty).
    scan_options : dict
        Fields of the :class:`~vehstab.region.ContinuationSettings` of the first-loss scans
        (unknown keys rejected), on top of their defaults ``h_max=0.5``, ``h0=0.05``,
        ``guard_stability=True``. (``solver_options``, its old name, is accepted for one
        release with a ``DeprecationWarning``: these are continuation settings, not a
        back-end's pass-through.)
    equilibrium : EquilibriumSettings
        How equilibria are solved (straight running, the other-components search); its
        ``box`` is replaced by :attr:`box`, so one box reaches every solver.
    curve_options : dict
        Passed to the :class:`~vehstab.region.ContinuationSettings` of the fold / Hopf
        curve tracing, on top of its defaults ``detect=("fold",)`` (the curves' turning
        points in Tb, where their pieces end), ``h_max=0.1``.
    """

    tb_range: tuple[float, float] | None = None
    n_tb: int = 19
    delta_limit: float = 0.2
    components: bool = False
    box: SearchBox = field(default_factory=SearchBox)
    wheel_share: float = 0.9
    refine: int = 4
    scan_options: dict[str, Any] = field(default_factory=dict)
    equilibrium: EquilibriumSettings = field(default_factory=EquilibriumSettings)
    curve_options: dict[str, Any] = field(default_factory=dict)
    solver_options: dataclasses.InitVar[dict[str, Any] | None] = None

    def __post_init__(self, solver_options: dict[str, Any] | None = None) -> None:
        if solver_options:
            import warnings

            warnings.warn("RegionSettings(solver_options=...) is deprecated: the first-loss "
                          "scans' continuation settings are scan_options=...",
                          DeprecationWarning, stacklevel=3)
            if self.scan_options:
                raise ValueError("give scan_options or the deprecated solver_options, not "
                                 "both")
            object.__setattr__(self, "scan_options", dict(solver_options))
        if not (isinstance(self.refine, int) and 0 <= self.refine <= 20):
            raise ValueError(f"refine = {self.refine!r} must be an integer in [0, 20]")
        if self.tb_range is not None:
            lo, hi = self.tb_range
            if not (np.isfinite(lo) and np.isfinite(hi) and 0 <= lo < hi):
                raise ValueError(f"tb_range = {self.tb_range!r} must satisfy 0 <= LO < HI "
                                 "[N m]")
        if not (isinstance(self.n_tb, int) and self.n_tb >= 2):
            raise ValueError(f"n_tb = {self.n_tb!r} must be an integer >= 2")
        if not (0 < self.delta_limit < np.pi / 2):
            raise ValueError(f"delta_limit = {self.delta_limit!r} rad is outside (0, pi/2)")
        if not (0 < self.wheel_share < 1):
            raise ValueError(f"wheel_share = {self.wheel_share!r} is outside (0, 1)")
        ContinuationSettings.from_dict(dict(self.scan_options))  # rejects unknown keys
        if not isinstance(self.equilibrium, EquilibriumSettings):
            raise ValueError("equilibrium must be an EquilibriumSettings")
        self.curve_settings()  # rejects unknown keys
        if self.tb_range is not None:
            object.__setattr__(self, "tb_range", (float(lo), float(hi)))

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> RegionSettings:
        d = dict(d)
        if "solver_options" in d:  # files written before scan_options had its name
            old = d.pop("solver_options") or {}
            d.setdefault("scan_options", old)
        d = check_keys(cls, d, "region")
        if isinstance(d.get("box"), dict):
            d["box"] = SearchBox(**d["box"])
        if isinstance(d.get("equilibrium"), dict):
            d["equilibrium"] = EquilibriumSettings.from_dict(d["equilibrium"])
        if d.get("tb_range") is not None:
            d["tb_range"] = tuple(d["tb_range"])
        return cls(**d)

    def to_dict(self) -> dict[str, Any]:
        d = dataclasses.asdict(self)
        d["tb_range"] = None if self.tb_range is None else list(self.tb_range)
        return d

    def for_vehicle(self, vehicle: Any) -> RegionSettings:
        """These settings with ``tb_range`` filled in from ``vehicle``'s family when it is
        None (unchanged otherwise)."""
        if self.tb_range is not None:
            return self
        from vehstab.models.family import family

        return dataclasses.replace(self, tb_range=tuple(
            family(vehicle).default_tb_range(vehicle)))

    def equilibrium_settings(self, **changes: Any) -> EquilibriumSettings:
        """The equilibrium settings with this region's box (and ``changes``)."""
        if changes:
            return dataclasses.replace(self.equilibrium, box=self.box, **changes)
        return self._derived("equilibrium", lambda: dataclasses.replace(
            self.equilibrium, box=self.box))

    def straight_settings(self) -> EquilibriumSettings:
        """The equilibrium settings of a first-loss scan's straight-running solve: Newton
        only where the method is ``"auto"`` (its Ipopt fallback is not needed: a failed
        solve is followed by the search over the whole box, :func:`_nearest_straight`)."""
        if self.equilibrium.method != "auto":
            return self.equilibrium_settings()
        return self._derived("straight", lambda: dataclasses.replace(
            self.equilibrium, box=self.box, method="newton"))

    def curve_settings(self) -> ContinuationSettings:
        """Continuation settings of the fold / Hopf curve tracing."""
        def make() -> ContinuationSettings:
            # fold: the curves' turning points in Tb, where pieces end exactly
            base: dict[str, Any] = {"detect": ("fold",), "h_max": 0.1}
            base.update(self.curve_options)
            return ContinuationSettings.from_dict(base)

        return self._derived("curve", make)

    def continuation(self, **changes: Any) -> ContinuationSettings:
        """Continuation settings of the first-loss scans (and ``changes``)."""
        def make() -> ContinuationSettings:
            # the guard: a Hopf pair 1e-3 rad apart fits in one 0.5 step (docs/REGION.md)
            base = {"h_max": 0.5, "h0": 0.05, "guard_stability": True}
            base.update(self.scan_options)
            base.update(changes)
            return ContinuationSettings.from_dict(base)

        return self._derived(f"continuation {sorted(changes.items())!r}", make)

    def _derived(self, what: str, make: Callable[[], Any]) -> Any:
        """A derived settings object, made once per instance (first-loss scans ask for
        them thousands of times); keyed with the option dicts' contents as well, so a
        dict changed in place (against the frozen contract) is still honoured."""
        key = (what, repr(sorted(self.scan_options.items())),
               repr(sorted(self.curve_options.items())))
        memo = self.__dict__.setdefault("_derived_memo", {})
        hit = memo.get(key)
        if hit is None:
            hit = memo[key] = make()
        return hit


@dataclass(frozen=True)
class FirstLoss:
    """Where the branch connected to straight-line driving first loses stability at one Tb.

    Attributes
    ----------
    Tb : float
        Braking torque [N m].
    delta : float
        Steering angle [rad] of the first loss (NaN: stable up to the limit; 0: the straight
        running itself is not stable).
    kind : str
        One of :data:`BOUNDARY_KINDS`.
    z : ndarray (4,)
        State at the first loss (vy, r, wf, wr).
    stretches : tuple of (float, float)
        Further stable delta intervals [rad] of the same branch beyond the first loss
        (e.g. past a Hopf gap).
    branch_stop : str
    """

    Tb: float
    delta: float
    kind: str
    z: np.ndarray
    stretches: tuple[tuple[float, float], ...] = ()
    branch_stop: str = ""

    def to_dict(self) -> dict[str, Any]:
        return {"Tb": self.Tb, "delta": None if np.isnan(self.delta) else self.delta,
                "kind": self.kind, "z": self.z.tolist(),
                "stretches": [list(s) for s in self.stretches], "branch_stop": self.branch_stop}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> FirstLoss:
        return cls(d["Tb"], np.nan if d["delta"] is None else d["delta"], d["kind"],
                   np.asarray(d["z"], float), tuple(tuple(s) for s in d["stretches"]),
                   d.get("branch_stop", ""))


@dataclass(frozen=True)
class BoundaryCurve:
    """A traced fold or Hopf curve in (delta, Tb).

    Attributes
    ----------
    kind : str
        ``fold``, ``hopf`` or ``wheel_lock`` (a fold curve of front-wheel lock).
    delta, Tb : ndarray
        Points of the curve [rad], [N m].
    z : ndarray (N, 4)
    special_points : tuple of SpecialPoint
        Codimension-2 points (``cusp``, ``bogdanov_takens``), the points where the curve
        turns back in Tb (``turning_point``) and the ends.
    on_boundary : ndarray (N,) bool
        Which points bound the connected region.
    stop_reason : str
    """

    kind: str
    delta: np.ndarray
    Tb: np.ndarray
    z: np.ndarray
    special_points: tuple[SpecialPoint, ...]
    on_boundary: np.ndarray
    stop_reason: str

    def to_dict(self) -> dict[str, Any]:
        return {"kind": self.kind, "delta": self.delta.tolist(), "Tb": self.Tb.tolist(),
                "z": self.z.tolist(), "special_points": [s.to_dict() for s in self.special_points],
                "on_boundary": self.on_boundary.tolist(), "stop_reason": self.stop_reason}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> BoundaryCurve:
        return cls(d["kind"], np.asarray(d["delta"], float), np.asarray(d["Tb"], float),
                   np.asarray(d["z"], float),
                   tuple(SpecialPoint.from_dict(s) for s in d["special_points"]),
                   np.asarray(d["on_boundary"], bool), d["stop_reason"])


@dataclass(frozen=True)
class StabilityRegion:
    """The stability region at one speed (see the module docstring).

    Attributes
    ----------
    vx : float
        Speed [m/s].
    settings : RegionSettings
    samples : tuple of FirstLoss
        The first-loss scans.
    curves : tuple of BoundaryCurve
        Traced fold / Hopf curves.
    boundary_tb, boundary_delta : ndarray
        The boundary ``delta_max(Tb)`` as a table [N m], [rad]: the nodes of the
        :attr:`segments` in Tb order (a switch appears twice, once per side; "no bound up
        to the delta limit" is the limit with kind ``delta_limit``).
    boundary_kind : tuple of str
        Kind of each row (:data:`BOUNDARY_KINDS`).
    components : tuple of dict
        Stable equilibria not connected to straight-line driving (when searched): each with
        ``Tb``, ``delta_lo``, ``delta_hi`` [rad] and ``lower_edge``, ``upper_edge`` (the kind
        of the located point bounding the stable stretch, or ``range``).
    vehicle : dict
    status : Status
        ``SUCCESS``, or ``PARTIAL`` when a boundary piece could not be traced or corrected
        (:attr:`failures` names it).
    failures : tuple of str
        One line per failed piece: its kind, Tb interval [N m] and what failed.
    segments : tuple of BoundarySegment
        The boundary by source (see :mod:`vehstab.region.boundary`), covering
        ``tb_range`` without gaps.
    notes : tuple of str
        What the computation could resolve only by scans, and similar remarks.
    """

    vx: float
    settings: RegionSettings
    samples: tuple[FirstLoss, ...]
    curves: tuple[BoundaryCurve, ...]
    boundary_tb: np.ndarray
    boundary_delta: np.ndarray
    boundary_kind: tuple[str, ...]
    components: tuple[dict[str, Any], ...] = ()
    vehicle: dict[str, Any] = field(default_factory=dict)
    status: Status = Status.SUCCESS
    failures: tuple[str, ...] = ()
    segments: tuple[BoundarySegment, ...] = ()
    notes: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        # a region always knows its torque axis: settings left at None take the family's
        if self.settings.tb_range is None:
            object.__setattr__(self, "settings", self.settings.for_vehicle(_vehicle_of(
                self.vehicle)))

    # ----------------------------------------------------------------- queries
    def delta_max(self, Tb: Any) -> np.ndarray:
        """Largest ``|delta|`` [rad] of the connected region at ``Tb`` [N m]: the first loss
        of stability along delta (:func:`first_loss`), from the segment holding ``Tb``
        (the delta limit where nothing bounds the region; 0 where straight running is
        itself unstable; NaN outside ``tb_range``). Never interpolated across a switch;
        at a switch the smaller side holds."""
        Tb = np.asarray(Tb, float)
        lo, hi = self.settings.tb_range
        segs = self.segments
        out = np.full(Tb.shape, np.nan)
        if not segs:
            return out
        starts = np.array([sg.tb_lo for sg in segs])
        flat = Tb.ravel()
        idx = np.clip(np.searchsorted(starts, flat, side="right") - 1, 0, len(segs) - 1)
        res = np.full(flat.shape, np.nan)
        for i in np.unique(idx):
            m = idx == i
            res[m] = segs[i](flat[m])
            # on a switch itself: the smaller of the two sides
            if i > 0:
                at = m & (np.abs(flat - starts[i]) <= 1e-12 * max(1.0, abs(starts[i])))
                if np.any(at):
                    res[at] = np.minimum(res[at], segs[i - 1](flat[at]))
        out = res.reshape(Tb.shape)
        return np.where((Tb < lo) | (Tb > hi) | ~np.isfinite(Tb), np.nan, out)

    def kind_at(self, Tb: float) -> str:
        """Kind of the boundary at ``Tb`` [N m] (:data:`BOUNDARY_KINDS`; ``""`` outside
        ``tb_range``)."""
        lo, hi = self.settings.tb_range
        if not (lo <= Tb <= hi) or not self.segments:
            return ""
        starts = np.array([sg.tb_lo for sg in self.segments])
        return self.segments[int(np.clip(np.searchsorted(starts, Tb, side="right") - 1, 0,
                                         len(self.segments) - 1))].kind

    def switches(self) -> list[tuple[float, str, str]]:
        """``(Tb [N m], kind before, kind after)`` at every change of source."""
        return [(b.tb_lo, a.kind, b.kind) for a, b in zip(self.segments[:-1], self.segments[1:],
                                                          strict=True)]

    def contains(self, delta: Any, Tb: Any) -> np.ndarray:
        """Is ``(delta [rad], Tb [N m])`` inside the connected region?"""
        delta, Tb = np.broadcast_arrays(np.asarray(delta, float), np.asarray(Tb, float))
        dm = self.delta_max(Tb)
        lo, hi = self.settings.tb_range
        inside_tb = (Tb >= lo) & (Tb <= hi)
        bound = np.where(np.isnan(dm), self.settings.delta_limit, dm)
        return inside_tb & (np.abs(delta) < bound)

    def min_tb(self, delta: float) -> float:
        """Smallest Tb [N m] at which ``|delta|`` is inside (NaN if never, in the range)."""
        d = abs(float(delta))
        grid = np.linspace(*self.settings.tb_range, 4001)
        ok = self.contains(d, grid)
        if not ok.any():
            return float("nan")
        i = int(np.argmax(ok))
        if i == 0:
            return float(grid[0])
        # refine on the boundary table between grid[i-1] and grid[i]
        a, b = grid[i - 1], grid[i]
        for _ in range(60):
            m = 0.5 * (a + b)
            if self.contains(d, m):
                b = m
            else:
                a = m
        return float(b)

    @property
    def area(self) -> float:
        """Area of the connected region [rad N m] (unbounded parts count up to the limit):
        segment by segment, exactly on each segment's nodes plus a fine grid."""
        return self.area_between(*self.settings.tb_range)

    def area_between(self, lo: float, hi: float) -> float:
        """:attr:`area` [rad N m] over the braking torques ``[lo, hi]`` [N m] only."""
        total = 0.0
        for sg in self.segments:
            a, b = max(sg.tb_lo, lo), min(sg.tb_hi, hi)
            if b <= a:
                continue
            g = np.unique(np.r_[np.linspace(a, b, 401), sg.Tb[(sg.Tb > a) & (sg.Tb < b)]])
            total += float(np.trapezoid(2 * sg(g), g))
        return total

    @property
    def pieces(self) -> int:
        """Number of Tb intervals on which the connected region is non-empty."""
        grid = np.linspace(*self.settings.tb_range, 4001)
        dm = np.nan_to_num(self.delta_max(grid), nan=1.0)
        on = dm > 0
        return int(on[0]) + int(np.sum(on[1:] & ~on[:-1]))

    # ----------------------------------------------------------------- export
    def boundary_rows(self) -> list[tuple[float, float, str]]:
        """``(Tb [N m], delta_max [rad], kind)`` rows of the boundary table (every value is
        a number: no bound is the delta limit with kind ``delta_limit``)."""
        return [(float(t), float(d), k)
                for t, d, k in zip(self.boundary_tb, self.boundary_delta, self.boundary_kind,
                                   strict=True)]

    def to_csv_text(self) -> str:
        lines = ["Tb,delta_max,kind"]
        for t, d, k in self.boundary_rows():
            lines.append(f"{t:.12g},{d:.12g},{k}")
        return "\n".join(lines) + "\n"

    def to_csv(self, path: str | Path) -> Path:
        from vehstab.core.io import atomic_write_text

        return atomic_write_text(path, self.to_csv_text())

    def to_dict(self) -> dict[str, Any]:
        return {
            "vx": self.vx, "settings": self.settings.to_dict(),
            "samples": [s.to_dict() for s in self.samples],
            "curves": [c.to_dict() for c in self.curves],
            "boundary": {"Tb": self.boundary_tb.tolist(),
                         "delta_max": [float(d) for d in self.boundary_delta],
                         "kind": list(self.boundary_kind)},
            "segments": [sg.to_dict() for sg in self.segments],
            "components": list(self.components), "vehicle": self.vehicle,
            "status": self.status.value, "failures": list(self.failures),
            "notes": list(self.notes), "area": self.area,
        }

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> StabilityRegion:
        """Inverse of :meth:`to_dict` (``ValueError`` naming what is missing or malformed)."""
        if not isinstance(d, dict):
            raise ValueError(f"a stability region must be a JSON object, got {type(d).__name__}")
        missing = sorted({"vx", "settings", "samples", "curves", "boundary"} - set(d))
        if missing:
            raise ValueError(f"stability region: missing field(s) {missing}")
        b = d["boundary"]
        if not (isinstance(b, dict) and {"Tb", "delta_max", "kind"} <= set(b)):
            raise ValueError("stability region: 'boundary' must hold Tb, delta_max and kind")
        return cls(
            vx=d["vx"], settings=RegionSettings.from_dict(d["settings"]),
            samples=tuple(FirstLoss.from_dict(s) for s in d["samples"]),
            curves=tuple(BoundaryCurve.from_dict(c) for c in d["curves"]),
            boundary_tb=np.asarray(b["Tb"], float),
            boundary_delta=np.array([np.nan if x is None else x for x in b["delta_max"]], float),
            boundary_kind=tuple(b["kind"]), components=tuple(d.get("components", ())),
            vehicle=d.get("vehicle", {}), status=Status(d.get("status", "success")),
            failures=tuple(d.get("failures", ())),
            segments=tuple(BoundarySegment.from_dict(x) for x in d.get("segments", ())),
            notes=tuple(d.get("notes", ())))

    def plot(self, ax: Any = None, **kw: Any) -> Any:
        from .plots import plot_region

        return plot_region([self], ax=ax, **kw)


# --------------------------------------------------------------------------- computation
def _vehicle_of(d: dict[str, Any]) -> Any:
    """The vehicle of a result's ``vehicle`` dict (the paper's car for an empty one)."""
    from vehstab.models import paper_vehicle
    from vehstab.models.family import vehicle_from_dict

    return vehicle_from_dict(d) if d else paper_vehicle()


def _wheel_dominated(v: np.ndarray, share: float) -> bool:
    """Is the (scaled) vector almost all one wheel's speed (front or rear)?"""
    vs = np.abs(np.asarray(v) / Z_SCALE)
    return bool(max(vs[2], vs[3]) / np.linalg.norm(vs) > share)


def _classify_fold(sp: SpecialPoint, share: float) -> str:
    v = sp.null_vector
    if v is None:
        return "fold"
    return "wheel_lock" if _wheel_dominated(v, share) else "fold"


def _classify_straight(e: Any, theta: np.ndarray, share: float) -> str:
    """Kind of instability of straight running itself: by the leading eigenvalue and its
    eigenvector (a wheel mode: wheel lock; a complex pair: Hopf; else a fold-type, real
    divergence)."""
    A = fast_system_of(theta).fj(e.z, theta)[1]
    ev, vecs = np.linalg.eig(A)
    k = int(np.argmax(ev.real))
    if abs(ev[k].imag) > 1e-9 * max(1.0, abs(ev[k])):
        return "hopf"
    return "wheel_lock" if _wheel_dominated(np.real(vecs[:, k]), share) else "fold"


def _stretches(b: Branch, start: int) -> tuple[tuple[float, float], ...]:
    out = []
    i = start
    n = b.n_points
    while i < n:
        if b.stable[i]:
            j = i
            while j + 1 < n and b.stable[j + 1]:
                j += 1
            if j > i:
                out.append((float(b.lam[i]), float(b.lam[j])))
            i = j + 1
        else:
            i += 1
    return tuple(out)


def first_loss(vx: float, Tb: float, vehicle: Vehicle | None = None,
               settings: RegionSettings | None = None) -> tuple[FirstLoss, Branch | None]:
    """First loss of stability along delta (from 0) of the branch connected to straight-line
    driving at ``(vx [m/s], Tb [N m])``. Returns the loss and the continued branch.

    Examples
    --------
    >>> from vehstab.region import first_loss
    >>> fl, branch = first_loss(30.0, 300.0)
    >>> fl.kind, round(fl.delta, 6)
    ('fold', 0.016166)
    """
    vehicle = vehicle_arg(vehicle)
    st = typed(settings, RegionSettings, "settings")
    th = theta_vector(vx, 0.0, Tb, vehicle)
    w = vx / vehicle.Re
    no_rolling = FirstLoss(Tb, 0.0, "wheel_lock", np.full(4, np.nan), (), "no_rolling_state")
    if Tb > vehicle.rolling_torque_limit * (1 + 1e-12):
        # straight running: a wheel's brake share beyond mu Dx Re has no rolling balance
        # (exact at delta = 0, no lateral slip); the solvers would only fail slowly
        return no_rolling, None
    try:
        e = solve_equilibrium_at(th, np.array([0.0, 0.0, 0.97 * w, 0.97 * w]),
                                 st.straight_settings())
    except NotConvergedError:
        # no straight equilibrium near the start below the rolling limit: the search over
        # the whole box tells a fold at delta = 0 (an imperfect pitchfork: CommonRoad's
        # tyre is slightly asymmetric, and braking makes its car oversteer) from lock
        e = _nearest_straight(th, st)
        if e is None:
            return no_rolling, None
    if e.slips[0] < -0.5 or e.slips[1] < -0.5:
        # a wheel on the falling side of its tyre curve: past lock
        return FirstLoss(Tb, 0.0, "wheel_lock", e.z, (), "straight_unstable"), None
    if not e.stable:
        # straight running itself unstable (e.g. rear braking: a lateral divergence)
        return FirstLoss(Tb, 0.0, _classify_straight(e, th, st.wheel_share), e.z, (),
                         "straight_unstable"), None
    prob = vehicle_problem(th, "delta", st.box)
    # past its first fold the connected branch turns back, unstable: stop there (past a
    # Hopf point it goes on, to find stable stretches beyond the gap)
    cs = st.continuation(stop_on=("fold",))
    b = continue_branch(prob, e.z, 0.0, (0.0, st.delta_limit), +1.0, cs)
    losses = []
    for sp in b.special_points:
        i = sp.index
        loses = i + 1 < b.n_points and b.stable[i] and not b.stable[i + 1]
        if sp.kind in ("fold", "hopf") and loses:
            kind = _classify_fold(sp, st.wheel_share) if sp.kind == "fold" else "hopf"
            losses.append((sp.value, kind, sp.z, i))
        elif sp.kind in ("wheel_lock", "left_box") and b.stable[min(i, b.n_points - 1)]:
            losses.append((sp.value, "wheel_lock" if sp.kind == "wheel_lock" else "fold", sp.z, i))
    # a stability change without a located point (e.g. a step across two of them)
    for i in range(b.n_points - 1):
        if b.stable[i] and not b.stable[i + 1] and not any(idx == i for *_, idx in losses):
            losses.append((float(b.lam[i + 1]), "fold", b.z[i + 1], i))
    # a loss located a hair past the limit (the last step overshoots it) is no bound
    losses = [w for w in losses if w[0] <= st.delta_limit]
    if not losses:
        return FirstLoss(Tb, float("nan"), "none", b.z[-1], (), b.stop_reason), b
    d, kind, z, idx = min(losses, key=lambda t: t[0])
    return FirstLoss(Tb, float(d), kind, np.asarray(z, float), _stretches(b, idx + 1),
                     b.stop_reason), b


def _nearest_straight(theta: np.ndarray, st: RegionSettings) -> Any:
    """The equilibrium at ``theta`` nearest straight running (smallest scaled ``(vy, r)``)
    among all in the search box with both wheels rolling, or None."""
    eqs = [e for e in find_equilibria_at(theta, st.equilibrium_settings())
           if e.slips[0] > -0.5 and e.slips[1] > -0.5]
    if not eqs:
        return None
    return min(eqs, key=lambda e: (e.vy / Z_SCALE[0]) ** 2 + (e.r / Z_SCALE[1]) ** 2)


def _loses_stability(ev: np.ndarray, kind: str) -> bool:
    """At a point of a fold (Hopf) curve: are all eigenvalues but the critical one (pair)
    in the open left half plane, so that crossing the curve loses stability?"""
    evl = np.asarray(ev, complex).ravel().tolist()  # Python numbers: 4 of them
    if kind in ("fold", "wheel_lock"):
        k = min(range(len(evl)), key=lambda m: abs(evl[m]))
        return all(e.real < 0 for m, e in enumerate(evl) if m != k)
    i, j = critical_pair(evl)
    c = evl[i]
    pair_imag = abs(c.imag) > 1e-9 and abs(c.real) < 1e-6 * max(1.0, abs(c))
    return pair_imag and all(e.real < 0 for m, e in enumerate(evl) if m not in (i, j))


def stability_region(vx: float, vehicle: Vehicle | None = None,
                     settings: RegionSettings | None = None) -> StabilityRegion:
    """The stability region at speed ``vx`` [m/s] (see the module docstring and
    :mod:`vehstab.region.boundary` for how the boundary is built)."""
    vehicle = vehicle_arg(vehicle)
    st = typed(settings, RegionSettings, "settings")
    if not (isinstance(vx, (int, float, np.integer, np.floating)) and not isinstance(vx, bool)):
        raise TypeError(f"vx must be a number [m/s], got {type(vx).__name__}")
    if not (np.isfinite(vx) and vx > 0):
        raise ValueError(f"vx = {vx!r} m/s is outside the allowed range (0, inf)")
    return _Builder(float(vx), vehicle, st.for_vehicle(vehicle)).run()


class _Builder:
    """One region's computation: probes, curves, labels, switches, segments."""

    def __init__(self, vx: float, vehicle: Vehicle, st: RegionSettings) -> None:
        self.vx, self.vehicle, self.st = vx, vehicle, st
        lo, hi = st.tb_range
        self.lo, self.hi = lo, hi
        limit = vehicle.rolling_torque_limit
        # above the rolling limit no wheel rolls: one probe at hi stands for all of it
        self.hi_eff = float(min(hi, max(lo, 1.02 * limit)))
        # the probe grid in the car's own torque scale (the paper's car: 1, 50 N m)
        scale = float(family(vehicle).torque_scale(vehicle))
        self.spacing = PROBE_SPACING * scale
        # switches bracketed (and slivers refined) to the same share of the car's torques
        self.switch_tol = SWITCH_TOL * scale
        self._scans: dict[float, FirstLoss] = {}
        self.curves: list[BoundaryCurve] = []
        self._traced: list[tuple[str, Branch]] = []
        self.pieces: list[Any] = []
        self.failures: list[str] = []
        self.notes: list[str] = []
        self._labels: dict[float, tuple[Any, ...]] = {}

    # -- first-loss scans, cached by Tb
    def scan(self, tb: float) -> FirstLoss:
        key = round(float(tb), 9)
        hit = self._scans.get(key)
        if hit is None:
            hit = first_loss(self.vx, key, self.vehicle, self.st)[0]
            self._scans[key] = hit
        return hit

    def label(self, tb: float) -> tuple[Any, ...]:
        key = round(float(tb), 9)
        hit = self._labels.get(key)
        if hit is not None:
            return hit
        fl = self.scan(key)
        if fl.delta == 0.0:
            lab: tuple[Any, ...] = ("zero", fl.kind)
        elif np.isnan(fl.delta):
            lab = ("limit",)
        else:
            lab = ("scan", fl.kind)
            want = "hopf" if fl.kind == "hopf" else "fold"
            # pieces of the scan's own kind first (near a Bogdanov-Takens point a fold and
            # a Hopf curve agree to the tolerance)
            order = sorted(range(len(self.pieces)), key=lambda n: self.pieces[n].kind != want)
            for n in order:
                pc = self.pieces[n]
                if pc.covers(key):
                    x = pc.exact(key)
                    if x is not None and abs(x[4] - fl.delta) < MATCH_TOL:
                        lab = ("piece", n, fl.kind)
                        break
        self._labels[key] = lab
        return lab

    @property
    def n_scans(self) -> int:
        return len(self._scans)

    # -- curves
    def trace(self, kind: str, z: np.ndarray, delta: float, tb: float, seed_kind: str,
              origin: str) -> None:
        st = self.st
        th = theta_vector(self.vx, delta, tb, self.vehicle)
        what = (f"{kind} curve seeded at Tb = {tb:.6g} N m, delta = {delta:.6g} rad "
                f"({origin}) at vx = {self.vx:g} m/s")
        try:
            c = trace_curve(kind, th, np.asarray(z, float)[:4], delta, tb,
                            (self.lo, self.hi_eff), p1_range=(0.0, st.delta_limit), box=st.box,
                            settings=st.curve_settings())
        except (np.linalg.LinAlgError, ValueError) as exc:
            self.failures.append(f"{what}: tracing failed ({type(exc).__name__}: {exc})")
            return
        if not (c.n_points >= 2 and c.status.ok):
            self.failures.append(f"{what}: tracing stopped ({c.status.value}: "
                                 f"{c.stop_reason}, {c.n_points} points)")
            return
        k = len(self._traced)
        self._traced.append((kind, c))
        prob = piece_problem(kind, th, st.box, st.delta_limit)
        new = curve_pieces(c, kind, k, prob, _loses_stability, st.curve_settings().engine)
        self.pieces.extend(new)
        self._labels.clear()  # labels may change with new pieces
        on = np.zeros(c.n_points, bool)
        for pc in new:
            on |= np.isin(c.lam, pc.T)
        codim2 = tuple(sp for sp in c.special_points if sp.kind in ("cusp", "bogdanov_takens"))
        ends = tuple(sp for sp in c.special_points
                     if sp.kind not in ("cusp", "bogdanov_takens"))  # (turning points too)
        bkind = "wheel_lock" if seed_kind == "wheel_lock" else kind
        self.curves.append(BoundaryCurve(bkind, c.z[:, 4].copy(), c.lam.copy(),
                                         c.z[:, :4].copy(), codim2 + ends, on, c.stop_reason))
        # every Bogdanov-Takens point of a fold curve seeds the Hopf curve through it
        if kind == "fold":
            for sp in codim2:
                if sp.kind == "bogdanov_takens" and not self._on_traced("hopf", sp):
                    self.trace("hopf", sp.z[:4], float(sp.z[4]), float(sp.value), "hopf",
                               "from a Bogdanov-Takens point")

    def _on_traced(self, kind: str, sp: Any) -> bool:
        for k, c in self._traced:
            if k != kind:
                continue
            d = np.hypot((c.z[:, 4] - sp.z[4]) / 0.01, (c.lam - sp.value) / 100.0)
            if d.min() < 1e-4:
                return True
        return False

    def probes(self) -> list[float]:
        pts = set(spacing_grid(self.lo, self.hi_eff, self.spacing).tolist())
        pts |= {self.hi} | {float(t) for t in np.linspace(self.lo, self.hi, self.st.n_tb)}
        for pc in self.pieces:
            # a piece that no probe falls in gets one (a stretch narrower than the grid)
            if any(pc.T[0] < t < pc.T[-1] for t in pts):
                continue
            t = 0.5 * (pc.T[0] + pc.T[-1])
            if self.lo <= t <= self.hi:
                pts.add(float(t))
        return sorted(round(t, 9) for t in pts)

    # -- the whole computation
    def run(self) -> StabilityRegion:
        st = self.st
        samples = [self.scan(float(t)) for t in np.linspace(self.lo, self.hi, st.n_tb)]
        unresolved: set[float] = set()
        for _ in range(20):
            seeded = False
            for tb in self.probes():
                lab = self.label(tb)
                if lab[0] != "scan" or tb in unresolved:
                    continue
                fl = self.scan(tb)
                kind = "hopf" if fl.kind == "hopf" else "fold"
                self.trace(kind, fl.z, float(fl.delta), tb, fl.kind, "an untraced first loss")
                if self.label(tb)[0] != "piece":
                    unresolved.add(tb)
                seeded = True
                break  # new pieces: new probes
            if not seeded:
                break
        probes = self.probes()
        switches: list[tuple[float, float, tuple[Any, ...], tuple[Any, ...]]] = []

        def locate(a: float, b: float) -> None:
            la, lb = self.label(a), self.label(b)

            def narrow(t: float) -> bool:
                """Move the bracket's end that ``t`` shares a label with; False (after
                locating both halves) when ``t`` carries a third label."""
                nonlocal a, b
                lt = self.label(t)
                if lt == la:
                    a = t
                elif lt == lb:
                    b = t
                else:
                    locate(a, t)
                    locate(t, b)
                    return False
                return True

            # where the pieces say the switch is (a piece end, a codimension-2 point, two
            # pieces crossing): two scans beside such a point shrink the bracket to it
            tol = self.switch_tol
            for c in self._candidates(a, b, la, lb):
                for t in (round(c - 0.4 * tol, 9), round(c + 0.4 * tol, 9)):
                    if a < t < b and not narrow(t):
                        return
                if b - a <= tol:
                    break
            while b - a > tol:  # then bisection
                m = round(0.5 * (a + b), 9)
                if m in (a, b):
                    break
                if not narrow(m):
                    return
            switches.append((a, b, la, lb))

        for a, b in zip(probes[:-1], probes[1:], strict=True):
            if self.label(a) != self.label(b):
                locate(a, b)
        switches.sort(key=lambda w: w[0])
        edges = [(self.lo, self.label(self.lo))] + [(0.5 * (a + b), lb)
                                                    for a, b, _, lb in switches]
        segs: list[BoundarySegment] = []
        for i, (t0, lab) in enumerate(edges):
            t1 = edges[i + 1][0] if i + 1 < len(edges) else self.hi
            segs.append(self._segment(lab, t0, t1))
        segs = _merge_constant(segs)
        tb_rows = np.concatenate([sg.Tb for sg in segs])
        d_rows = np.concatenate([sg.delta for sg in segs])
        k_rows = tuple(sg.kind for sg in segs for _ in range(sg.Tb.size))
        components: tuple[dict[str, Any], ...] = ()
        if st.components:
            components = _other_components(self.vx, self.vehicle, st, samples)
        return StabilityRegion(
            vx=self.vx, settings=st, samples=tuple(samples), curves=tuple(self.curves),
            boundary_tb=tb_rows, boundary_delta=d_rows, boundary_kind=k_rows,
            components=components, vehicle=self.vehicle.to_dict(),
            status=Status.PARTIAL if self.failures else Status.SUCCESS,
            failures=tuple(self.failures), segments=tuple(segs), notes=tuple(self.notes))

    def _candidates(self, a: float, b: float, la: tuple[Any, ...], lb: tuple[Any, ...]
                    ) -> list[float]:
        """Tb values in (a, b) where the traced pieces put a switch, nearest to the middle
        first."""
        cs: list[float] = []
        pcs = [self.pieces[lab[1]] for lab in (la, lb) if lab[0] == "piece"]
        for pc in pcs:
            cs += [float(pc.T[0]), float(pc.T[-1])]
        for _, c in self._traced:
            cs += [float(sp.value) for sp in c.special_points]
        if len(pcs) == 2 and pcs[0] is not pcs[1]:
            cs += _crossings(pcs[0], pcs[1], a, b)
        if la[0] == lb[0] == "zero" and "wheel_lock" in (la[1], lb[1]) and la != lb:
            cs += self._straight_fold(a, b, la[1] == "wheel_lock")
        m = 0.5 * (a + b)
        return sorted({c for c in cs if a < c < b}, key=lambda c: abs(c - m))

    def _straight_fold(self, a: float, b: float, locked_at_a: bool) -> list[float]:
        """Where straight running stops having a rolling state between ``a`` and ``b``
        [N m]: the fold in Tb of the straight states (they merge and vanish), continued
        in Tb at delta = 0 from the rolling end's scan. With load transfer it lies a
        little below ``rolling_torque_limit`` (the straight state's own deceleration
        moves the axle loads), and the scans past it are the dear ones (no equilibrium
        in the box: the search over the whole box runs). Empty when no fold is found."""
        t, sign = (b, -1.0) if locked_at_a else (a, 1.0)
        z = np.asarray(self.scan(t).z, float)[:4]
        if not np.all(np.isfinite(z)):  # no rolling state scanned there (NaN)
            return []
        th = theta_vector(self.vx, 0.0, t, self.vehicle)
        prob = vehicle_problem(th, "Tb", self.st.box)
        try:
            br = continue_branch(prob, z, t, (a, b), sign,
                                 self.st.continuation(stop_on=("fold",)))
        except (np.linalg.LinAlgError, ValueError):
            return []
        return [float(sp.value) for sp in br.special_points
                if sp.kind == "fold" and a < sp.value < b]

    def _segment(self, lab: tuple[Any, ...], t0: float, t1: float) -> BoundarySegment:
        limit = self.st.delta_limit
        if lab[0] == "zero":
            return BoundarySegment(lab[1], t0, t1, np.array([t0, t1]), np.zeros(2),
                                   "straight running")
        if lab[0] == "limit":
            return BoundarySegment("delta_limit", t0, t1, np.array([t0, t1]),
                                   np.full(2, limit), "delta limit")
        if lab[0] == "piece":
            pc = self.pieces[lab[1]]
            # a switch at a piece's end where the curve turns in Tb (a cusp) lies within
            # its bracket of that end, possibly just past it, where Newton at fixed Tb
            # finds no point of the piece: the nodes stop at the end (the segment holds
            # its end value over that overhang)
            tol = self.switch_tol
            lo_t = (float(pc.T[0]) if pc.T[0] - tol <= t0 < pc.T[0] and pc.exact(t0) is None
                    else t0)
            hi_t = (float(pc.T[-1]) if pc.T[-1] < t1 <= pc.T[-1] + tol
                    and pc.exact(t1) is None else t1)
            T, D, ok, err, where = refine_nodes(pc, lo_t, hi_t)
            if err > MATCH_TOL:
                self.notes.append(f"{lab[2]} segment on Tb in [{t0:.6g}, {t1:.6g}] N m: the "
                                  f"cubic is up to {err:.1e} rad from the curve, at {where:.6g} N "
                                  "m (a steep end of the curve)")
            if T.size == 1:
                T, D = np.array([t0, t1]), np.r_[D, D]
            if not ok:
                self.failures.append(f"{lab[2]} segment on Tb in [{t0:.6g}, {t1:.6g}] N m at "
                                     f"vx = {self.vx:g} m/s: Newton at fixed Tb did not "
                                     "converge at an end")
            return BoundarySegment(lab[2], t0, t1, T, D, f"{pc.kind} curve {pc.curve}")
        # scans only: linear between scans; a sliver (narrower than a quarter of the probe
        # grid) is made denser until a cubic through the scans is within MATCH_TOL / 10 of a
        # scan at every midpoint (or the scans are a tenth of switch_tol apart: 1e-4 N m on
        # the paper's car) and given that cubic's nodes (refine_scans); a wider stretch
        # keeps its probes
        pts = {t: self.scan(t).delta for t in self._scans
               if t0 <= t <= t1 and self.label(t) == lab}
        sliver = t1 - t0 < 0.25 * self.spacing
        unchecked = 0
        for t in ((t0 + 0.25 * (t1 - t0), 0.5 * (t0 + t1), t0 + 0.75 * (t1 - t0))
                  if sliver else ()):
            t = round(t, 9)
            if self.label(t) == lab:
                pts[t] = self.scan(t).delta
        if sliver:
            def fresh(t: float) -> float | None:
                return self.scan(t).delta if self.label(t) == lab else None

            pts, unchecked = refine_scans(fresh, pts, 0.1 * MATCH_TOL,
                                          min_gap=0.1 * self.switch_tol)
        T = np.array(sorted(pts))
        D = np.array([pts[t] for t in T])
        if T.size == 0:
            T, D = np.array([t0, t1]), np.full(2, np.nan)
        elif T.size == 1:
            T, D = np.array([t0, t1]), np.r_[D, D]
        else:
            T, D = np.r_[t0, T, t1], np.r_[D[0], D, D[-1]]
        how = ("; a cubic through the scans, checked by a scan at every midpoint" if sliver
               else "; linear between scans, not exact")
        if sliver and unchecked:
            how += (f" but {unchecked} interval(s) whose midpoint disagreed down to the "
                    "smallest spacing or carried another label: linear there, not held to "
                    "the tolerance")
        self.notes.append(f"Tb in [{t0:.6g}, {t1:.6g}] N m: {lab[1]} boundary from "
                          f"first-loss scans only (no traced curve passes through them{how})")
        return BoundarySegment(lab[1], t0, t1, T, D, "first-loss scans", exact=False)


def refine_scans(fresh: Callable[[float], float | None], pts: dict[float, float],
                 tol: float, rounds: int = 12, min_gap: float = 1e-4
                 ) -> tuple[dict[float, float], int]:
    """A boundary known only from first-loss scans, made dense enough that the line
    between its nodes is within ``tol`` [rad] of the scans.

    ``pts`` maps Tb [N m] to the scanned delta [rad]; ``fresh(t)`` scans at ``t`` (None
    where the scan carries another label: that midpoint is left out). Each round scans
    the midpoint of every interval not yet done and compares it with the cubic through
    the scans nearest the interval (:func:`_stencil`): within ``tol``, both halves
    are done; else they are halved again (at most ``rounds`` times, never below
    ``min_gap`` N m). The nodes returned are the scans and, on every done interval,
    points of that cubic spaced so that the line between them stays within ``tol``
    (``h^2/8 max|p''| <= tol``), and the number of intervals between scans left
    unchecked (their midpoint disagreed down to ``min_gap`` or ``rounds``: a jump or a
    kink; the line there is not held to ``tol``). The cubic checked by a scan it did not
    go through is what lets a smooth stretch take a few scans where a line needs many (the
    line's error falls as h^2 with the spacing h, the cubic's as h^4)."""
    pts = dict(pts)
    done: set[tuple[float, float]] = set()
    for _ in range(rounds):
        T = sorted(pts)
        added = False
        for i in range(len(T) - 1):
            a, b = T[i], T[i + 1]
            m = round(0.5 * (a + b), 9)
            if (a, b) in done or b - a < min_gap or m in pts:
                continue
            dm = fresh(m)
            if dm is None:
                continue
            pred = _stencil(T, pts, i)(m)
            pts[m] = dm
            if abs(pred - dm) <= tol:
                done |= {(a, m), (m, b)}
            else:
                added = True
        if not added:
            break
    T = sorted(pts)
    out = dict(pts)
    unchecked = 0
    for i in range(len(T) - 1):
        a, b = T[i], T[i + 1]
        if (a, b) not in done:
            unchecked += 1
            continue
        p = _stencil(T, pts, i)
        curv = max(abs(p.second(a)), abs(p.second(b)))
        n = int(np.ceil((b - a) * np.sqrt(curv / (8.0 * tol)))) if curv > 0 else 1
        for t in np.linspace(a, b, n + 1)[1:-1]:
            out[float(t)] = p(float(t))
    return out, unchecked


def _stencil(T: list[float], pts: dict[float, float], i: int) -> _Newton:
    """The polynomial through the scans nearest the interval ``[T[i], T[i+1]]``:
    ``T[i-1] .. T[i+2]`` where they exist, so a quadratic on the end intervals (a cubic
    shifted inwards there reached 1.4e-6 rad from the scans beside a steep end, measured
    on commonroad-1 at 40 m/s)."""
    lo, hi = max(0, i - 1), min(len(T), i + 3)
    return _Newton(T[lo:hi], [pts[t] for t in T[lo:hi]])


class _Newton:
    """The interpolating polynomial through up to four points in Newton's form (divided
    differences), on Python floats: a value and a second derivative cost a few
    multiplications (numpy's ``Polynomial.fit`` cost 0.35 ms a stencil)."""

    def __init__(self, x: list[float], y: list[float]) -> None:
        c = list(y)
        for k in range(1, len(x)):
            for j in range(len(x) - 1, k - 1, -1):
                c[j] = (c[j] - c[j - 1]) / (x[j] - x[j - k])
        # padded to a cubic: the missing coefficients are 0 (their nodes never matter)
        self.c = c + [0.0] * (4 - len(c))
        self.x = (list(x) + [0.0] * 3)[:3]

    def __call__(self, t: float) -> float:
        x, c = self.x, self.c
        return c[0] + (t - x[0]) * (c[1] + (t - x[1]) * (c[2] + (t - x[2]) * c[3]))

    def second(self, t: float) -> float:
        """The second derivative at ``t``."""
        x, c = self.x, self.c
        return 2.0 * c[2] + 2.0 * c[3] * ((t - x[0]) + (t - x[1]) + (t - x[2]))


def _crossings(pa: Any, pb: Any, a: float, b: float) -> list[float]:
    """Tb values [N m] in (a, b) where two pieces cross (their delta difference changes
    sign), each refined by bisection on exact curve points to 1e-7 N m."""
    lo, hi = max(a, pa.T[0], pb.T[0]), min(b, pa.T[-1], pb.T[-1])
    if not hi > lo:
        return []
    grid = np.unique(np.r_[np.linspace(lo, hi, 41), pa.T[(pa.T > lo) & (pa.T < hi)],
                           pb.T[(pb.T > lo) & (pb.T < hi)]])
    diff = np.array([pa.guess(t)[4] - pb.guess(t)[4] for t in grid])
    out = [float(t) for t, d in zip(grid[1:-1], diff[1:-1], strict=True) if d == 0.0]
    for i in np.flatnonzero(np.sign(diff[:-1]) * np.sign(diff[1:]) < 0):
        x0, x1 = float(grid[i]), float(grid[i + 1])

        def dd(t: float) -> float:
            xa, xb = pa.exact(t), pb.exact(t)
            if xa is None or xb is None:
                return float(pa.guess(t)[4] - pb.guess(t)[4])
            return float(xa[4] - xb[4])

        f0 = dd(x0)
        for _ in range(40):
            if x1 - x0 < 1e-7:
                break
            m = 0.5 * (x0 + x1)
            fm = dd(m)
            if np.sign(fm) == np.sign(f0):
                x0, f0 = m, fm
            else:
                x1 = m
        out.append(0.5 * (x0 + x1))
    return out


def _merge_constant(segs: list[BoundarySegment]) -> list[BoundarySegment]:
    """Neighbouring constant segments of one kind and value become one."""
    out: list[BoundarySegment] = []
    for sg in segs:
        prev = out[-1] if out else None
        if (prev is not None and prev.source == sg.source and prev.kind == sg.kind
                and sg.source in ("straight running", "delta limit")
                and prev.delta[0] == sg.delta[0]):
            out[-1] = BoundarySegment(sg.kind, prev.tb_lo, sg.tb_hi,
                                      np.array([prev.tb_lo, sg.tb_hi]), prev.delta[:1].repeat(2),
                                      sg.source)
        else:
            out.append(sg)
    return out


def _other_components(vx: float, vehicle: Vehicle, st: RegionSettings,
                      samples: list[FirstLoss]) -> tuple[dict[str, Any], ...]:
    """Stable equilibria at each sampled Tb that are not on the connected branch: every
    equilibrium found in the box at delta_limit/2 and delta_limit is continued in delta;
    stable stretches beyond the connected region are reported with their ends."""
    out = []
    for s in samples:
        dmax = s.delta if not np.isnan(s.delta) else st.delta_limit
        seen: list[tuple[float, float]] = []
        for d0 in (0.5 * st.delta_limit, st.delta_limit):
            th = theta_vector(vx, d0, s.Tb, vehicle)
            for e in find_equilibria_at(th, st.equilibrium_settings(n_vy=11, n_r=11)):
                if not e.stable or d0 < dmax:
                    continue
                prob = vehicle_problem(th, "delta", st.box)
                down = continue_branch(prob, e.z, d0, (0.0, st.delta_limit), -1.0,
                                       st.continuation())
                up = continue_branch(prob, e.z, d0, (0.0, st.delta_limit), +1.0,
                                     st.continuation())
                b = merge_halves(down, up)
                seed = down.n_points - 1
                lo_i = hi_i = seed
                while lo_i > 0 and b.stable[lo_i - 1]:
                    lo_i -= 1
                while hi_i < b.n_points - 1 and b.stable[hi_i + 1]:
                    hi_i += 1
                # the exact edges: special points located in the steps leaving the stretch
                lo_sp = [sp for sp in b.special_points if sp.index == lo_i - 1]
                hi_sp = [sp for sp in b.special_points if sp.index == hi_i]
                lo = lo_sp[0].value if lo_sp else float(b.lam[lo_i])
                hi = hi_sp[0].value if hi_sp else float(b.lam[hi_i])
                lo_kind = lo_sp[0].kind if lo_sp else ("range" if lo_i == 0 else "unlocated")
                hi_kind = hi_sp[0].kind if hi_sp else ("range" if hi_i == b.n_points - 1
                                                       else "unlocated")
                lo, hi = min(lo, hi), max(lo, hi)
                if lo <= dmax + 1e-9 or any(abs(lo - a) < 1e-6 and abs(hi - c) < 1e-6
                                             for a, c in seen):
                    continue
                seen.append((lo, hi))
                out.append({"Tb": s.Tb, "delta_lo": lo, "delta_hi": hi,
                            "lower_edge": lo_kind, "upper_edge": hi_kind})
    return tuple(out)
