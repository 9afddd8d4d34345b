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
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from vehstab._settings import check_keys
from vehstab.models import Vehicle, paper_vehicle
from vehstab.status import Status

from .bifurcation import Z_SCALE, merge_halves, vehicle_problem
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
    _fast,
    _find_theta,
    _solve_theta,
)
from .system import polyline_distance, theta_vector

__all__ = [
    "RegionSettings",
    "FirstLoss",
    "BoundaryCurve",
    "StabilityRegion",
    "first_loss",
    "stability_region",
    "BOUNDARY_KINDS",
]

BOUNDARY_KINDS = ("fold", "hopf", "wheel_lock", "none")


@dataclass(frozen=True)
class RegionSettings:
    """Settings of :func:`stability_region`.

    Attributes
    ----------
    tb_range : (float, float)
        Braking torques [N m] covered.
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
    solver_options : dict
        Passed to :class:`~vehstab.region.ContinuationSettings` of the first-loss scans
        (keys of its fields).
    equilibrium : EquilibriumSettings
        How equilibria are solved (straight running, the other-components search); its
        ``box`` is replaced by :attr:`box`, so one box reaches every solver.
    curve_options : dict
        Passed to the :class:`~vehstab.region.ContinuationSettings` of the fold / Hopf
        curve tracing, on top of its defaults ``detect=()``, ``h_max=0.1``.
    """

    tb_range: tuple[float, float] = (0.0, 900.0)
    n_tb: int = 19
    delta_limit: float = 0.2
    components: bool = False
    box: SearchBox = field(default_factory=SearchBox)
    wheel_share: float = 0.9
    refine: int = 4
    solver_options: dict[str, Any] = field(default_factory=dict)
    equilibrium: EquilibriumSettings = field(default_factory=EquilibriumSettings)
    curve_options: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if not (isinstance(self.refine, int) and 0 <= self.refine <= 20):
            raise ValueError(f"refine = {self.refine!r} must be an integer in [0, 20]")
        lo, hi = self.tb_range
        if not (np.isfinite(lo) and np.isfinite(hi) and 0 <= lo < hi):
            raise ValueError(f"tb_range = {self.tb_range!r} must satisfy 0 <= LO < HI [N m]")
        if not (isinstance(self.n_tb, int) and self.n_tb >= 2):
            raise ValueError(f"n_tb = {self.n_tb!r} must be an integer >= 2")
        if not (0 < self.delta_limit < np.pi / 2):
            raise ValueError(f"delta_limit = {self.delta_limit!r} rad is outside (0, pi/2)")
        if not (0 < self.wheel_share < 1):
            raise ValueError(f"wheel_share = {self.wheel_share!r} is outside (0, 1)")
        ContinuationSettings.from_dict(dict(self.solver_options))  # rejects unknown keys
        if not isinstance(self.equilibrium, EquilibriumSettings):
            raise ValueError("equilibrium must be an EquilibriumSettings")
        self.curve_settings()  # rejects unknown keys
        object.__setattr__(self, "tb_range", (float(lo), float(hi)))

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> RegionSettings:
        d = check_keys(cls, d, "region")
        if isinstance(d.get("box"), dict):
            d["box"] = SearchBox(**d["box"])
        if isinstance(d.get("equilibrium"), dict):
            d["equilibrium"] = EquilibriumSettings.from_dict(d["equilibrium"])
        if "tb_range" in d:
            d["tb_range"] = tuple(d["tb_range"])
        return cls(**d)

    def to_dict(self) -> dict[str, Any]:
        d = dataclasses.asdict(self)
        d["tb_range"] = list(self.tb_range)
        return d

    def equilibrium_settings(self, **changes: Any) -> EquilibriumSettings:
        """The equilibrium settings with this region's box (and ``changes``)."""
        return dataclasses.replace(self.equilibrium, box=self.box, **changes)

    def curve_settings(self) -> ContinuationSettings:
        """Continuation settings of the fold / Hopf curve tracing."""
        base: dict[str, Any] = {"detect": (), "h_max": 0.1}
        base.update(self.curve_options)
        return ContinuationSettings.from_dict(base)

    def continuation(self) -> ContinuationSettings:
        base = {"h_max": 0.5, "h0": 0.05}
        base.update(self.solver_options)
        return ContinuationSettings.from_dict(base)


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
        Codimension-2 points (``cusp``, ``bogdanov_takens``) and the ends.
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
        The boundary ``delta_max(Tb)`` as a table [N m], [rad] (NaN: unbounded up to the
        limit), sorted by Tb; exact on traced curves.
    boundary_kind : tuple of str
    components : tuple of dict
        Stable equilibria not connected to straight-line driving (when searched): each with
        ``Tb``, ``delta_lo``, ``delta_hi`` [rad] and ``lower_edge``, ``upper_edge`` (the kind
        of the located point bounding the stable stretch, or ``range``).
    vehicle : dict
    status : Status
        ``SUCCESS``, or ``PARTIAL`` when a boundary piece could not be traced (the boundary
        there comes from the first-loss samples alone; :attr:`failures` names the piece).
    failures : tuple of str
        One line per failed piece: its kind, Tb interval [N m] and what failed.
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

    # ----------------------------------------------------------------- queries
    def delta_max(self, Tb: Any) -> np.ndarray:
        """Largest |delta| [rad] of the connected region at ``Tb`` [N m] (NaN: no bound up
        to ``delta_limit``; outside ``tb_range``: NaN too).

        Between exact boundary points of one kind the boundary is a monotone cubic
        (PCHIP) through them; across a change of kind it is linear.
        """
        Tb = np.asarray(Tb, float)
        lo, hi = self.settings.tb_range
        limit = self.settings.delta_limit
        d = np.where(np.isnan(self.boundary_delta), limit, self.boundary_delta)
        out = np.interp(Tb, self.boundary_tb, d)
        for a, b, f in self._smooth_runs():
            m = (Tb >= a) & (Tb <= b)
            if np.any(m):
                out = np.where(m, f(np.where(m, Tb, a)), out)
        # a sample that is unbounded on either side of Tb stays unbounded only if both are
        j = np.clip(np.searchsorted(self.boundary_tb, Tb), 1, self.boundary_tb.size - 1)
        unb = np.isnan(self.boundary_delta[j - 1]) & np.isnan(self.boundary_delta[j])
        out = np.where(unb, np.nan, out)
        return np.where((Tb < lo) | (Tb > hi), np.nan, out)

    def _smooth_runs(self) -> list[tuple[float, float, Any]]:
        """PCHIP interpolants on the maximal runs (>= 3 points) of one bounded kind."""
        cached = self.__dict__.get("_runs")
        if cached is not None:
            return cached
        from scipy.interpolate import PchipInterpolator

        runs = []
        kinds, tb, dl = self.boundary_kind, self.boundary_tb, self.boundary_delta
        i = 0
        while i < tb.size:
            j = i
            while (j + 1 < tb.size and kinds[j + 1] == kinds[i] and kinds[i] != "none"
                   and not np.isnan(dl[j + 1]) and dl[j + 1] > 0):
                j += 1
            ok = j - i >= 2 and not np.isnan(dl[i]) and dl[i] > 0
            if ok and np.all(np.diff(tb[i:j + 1]) > 0):
                runs.append((float(tb[i]), float(tb[j]), PchipInterpolator(tb[i:j + 1],
                                                                           dl[i:j + 1])))
            i = j + 1
        object.__setattr__(self, "_runs", runs)  # cache: the instance is frozen
        return runs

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
        """Area of the connected region [rad N m] (unbounded parts count up to the limit)."""
        grid = np.linspace(*self.settings.tb_range, 4001)
        dm = self.delta_max(grid)
        dm = np.where(np.isnan(dm), self.settings.delta_limit, dm)
        return float(np.trapezoid(2 * dm, grid))

    @property
    def pieces(self) -> int:
        """Number of Tb intervals on which the connected region is non-empty."""
        grid = np.linspace(*self.settings.tb_range, 4001)
        dm = np.nan_to_num(self.delta_max(grid), nan=1.0)
        on = dm > 0
        return int(on[0]) + int(np.sum(on[1:] & ~on[:-1]))

    # ----------------------------------------------------------------- export
    def boundary_rows(self) -> list[tuple[float, float | None, str]]:
        """``(Tb, delta_max or None, kind)`` rows of the boundary table."""
        return [(float(t), None if np.isnan(d) else float(d), k)
                for t, d, k in zip(self.boundary_tb, self.boundary_delta, self.boundary_kind,
                                   strict=True)]

    def to_csv_text(self) -> str:
        lines = ["Tb,delta_max,kind"]
        for t, d, k in self.boundary_rows():
            lines.append(f"{t:.10g},{'' if d is None else f'{d:.12g}'},{k}")
        return "\n".join(lines) + "\n"

    def to_csv(self, path: str | Path) -> Path:
        from vehstab._io import atomic_write_text

        return atomic_write_text(path, self.to_csv_text())

    def to_dict(self) -> dict[str, Any]:
        return {
            "vx": self.vx, "settings": self.settings.to_dict(),
            "samples": [s.to_dict() for s in self.samples],
            "curves": [c.to_dict() for c in self.curves],
            "boundary": {"Tb": self.boundary_tb.tolist(),
                         "delta_max": [None if np.isnan(d) else float(d)
                                       for d in self.boundary_delta],
                         "kind": list(self.boundary_kind)},
            "components": list(self.components), "vehicle": self.vehicle,
            "status": self.status.value, "failures": list(self.failures), "area": self.area,
        }

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> StabilityRegion:
        b = d["boundary"]
        return cls(
            vx=d["vx"], settings=RegionSettings.from_dict(d["settings"]),
            samples=tuple(FirstLoss.from_dict(s) for s in d["samples"]),
            curves=tuple(BoundaryCurve.from_dict(c) for c in d["curves"]),
            boundary_tb=np.asarray(b["Tb"], float),
            boundary_delta=np.array([np.nan if x is None else x for x in b["delta_max"]], float),
            boundary_kind=tuple(b["kind"]), components=tuple(d.get("components", ())),
            vehicle=d.get("vehicle", {}), status=Status(d.get("status", "success")),
            failures=tuple(d.get("failures", ())))

    def plot(self, ax: Any = None, **kw: Any) -> Any:
        from .plots import plot_region

        return plot_region([self], ax=ax, **kw)


# --------------------------------------------------------------------------- computation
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
    A = _fast().fj(e.z, theta)[1]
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
    driving at ``(vx [m/s], Tb [N m])``. Returns the loss and the continued branch."""
    vehicle = vehicle or paper_vehicle()
    st = settings or RegionSettings()
    th = theta_vector(vehicle, vx, 0.0, Tb)
    w = vx / vehicle.Re
    try:
        e = _solve_theta(th, np.array([0.0, 0.0, 0.97 * w, 0.97 * w]), st.equilibrium_settings())
    except NotConvergedError:
        return FirstLoss(Tb, 0.0, "wheel_lock", np.full(4, np.nan), (), "no_rolling_state"), None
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
    cs = dataclasses.replace(st.continuation(), stop_on=("fold",))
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
    if not losses:
        return FirstLoss(Tb, float("nan"), "none", b.z[-1], (), b.stop_reason), b
    d, kind, z, idx = min(losses, key=lambda t: t[0])
    return FirstLoss(Tb, float(d), kind, np.asarray(z, float), _stretches(b, idx + 1),
                     b.stop_reason), b


def _loses_stability(ev: np.ndarray, kind: str) -> bool:
    """At a point of a fold (Hopf) curve: are all eigenvalues but the critical one (pair)
    in the open left half plane, so that crossing the curve loses stability?"""
    ev = np.asarray(ev, complex)
    if kind in ("fold", "wheel_lock"):
        rest = np.delete(ev, np.argmin(np.abs(ev)))
        return bool(np.all(rest.real < 0))
    i, j = critical_pair(ev)
    pair_imag = abs(ev[i].imag) > 1e-9 and abs(ev[i].real) < 1e-6 * max(1.0, abs(ev[i]))
    rest = np.delete(ev, [i, j])
    return bool(pair_imag and np.all(rest.real < 0))


def _curve_piece(curve: Branch, pts: list[FirstLoss], tb_lo: float, tb_hi: float
                 ) -> np.ndarray:
    """Indices of the traced curve forming the boundary through the samples ``pts``: the
    contiguous stretch through the curve points nearest the samples, extended while Tb
    stays monotone and within [tb_lo, tb_hi]."""
    D, T = curve.z[:, 4], curve.lam
    near = [int(np.argmin(np.hypot((D - p.delta) / 0.01, (T - p.Tb) / 100.0))) for p in pts]
    i0, i1 = min(near), max(near)
    inside = (T >= tb_lo - 1e-9) & (T <= tb_hi + 1e-9)
    # extend to the left while the curve keeps the direction it has there, and likewise
    # to the right: a turning point in Tb ends the piece
    lo = i0
    if lo > 0:
        sgn_l = np.sign(T[lo] - T[lo - 1])
        while lo > 0 and inside[lo - 1] and np.sign(T[lo] - T[lo - 1]) == sgn_l != 0:
            lo -= 1
    hi = i1
    if hi < T.size - 1:
        sgn_r = np.sign(T[hi + 1] - T[hi])
        while hi < T.size - 1 and inside[hi + 1] and np.sign(T[hi + 1] - T[hi]) == sgn_r != 0:
            hi += 1
    return np.arange(lo, hi + 1)


def _segments(idx: np.ndarray) -> list[np.ndarray]:
    """Split sorted indices into runs of consecutive integers."""
    if idx.size == 0:
        return []
    cuts = np.flatnonzero(np.diff(idx) > 1) + 1
    return np.split(idx, cuts)


def _envelope(samples: list[FirstLoss], pieces: list[tuple[str, np.ndarray, np.ndarray]]
              ) -> tuple[np.ndarray, np.ndarray, tuple[str, ...]]:
    """The boundary table: at every sample and curve-point Tb the smallest delta among the
    curve pieces covering it (the first loss); at a sample's own Tb the sample (exact)."""
    at_sample = {round(sm.Tb, 9): sm for sm in samples}
    grid = sorted(set(at_sample) | {round(float(t), 9) for _, T, _ in pieces for t in T})
    tb, dl, kd = [], [], []
    for t in grid:
        if t in at_sample:
            sm = at_sample[t]
            tb.append(t)
            dl.append(sm.delta)
            kd.append(sm.kind)
            continue
        cands = [(float(np.interp(t, T, D)), k) for k, T, D in pieces
                 if T[0] - 1e-9 <= t <= T[-1] + 1e-9]
        if cands:
            d, k = min(cands)
            tb.append(t)
            dl.append(d)
            kd.append(k)
    return np.array(tb), np.array(dl, float), tuple(kd)


def stability_region(vx: float, vehicle: Vehicle | None = None,
                     settings: RegionSettings | None = None) -> StabilityRegion:
    """The stability region at speed ``vx`` [m/s] (see the module docstring)."""
    vehicle = vehicle or paper_vehicle()
    st = settings or RegionSettings()
    if not (np.isfinite(vx) and vx > 0):
        raise ValueError(f"vx = {vx!r} m/s is outside the allowed range (0, inf)")
    tbs = np.linspace(*st.tb_range, st.n_tb)
    samples = [first_loss(vx, float(tb), vehicle, st)[0] for tb in tbs]
    spacing = tbs[1] - tbs[0]
    curves: list[BoundaryCurve] = []
    pieces: list[tuple[str, np.ndarray, np.ndarray]] = []
    failures: list[str] = []
    # runs of samples bounded by the same kind of traced curve
    i = 0
    while i < len(samples):
        s = samples[i]
        kind = s.kind
        if kind not in ("fold", "hopf", "wheel_lock") or s.delta == 0.0 or np.isnan(s.delta):
            i += 1
            continue
        j = i
        while j + 1 < len(samples) and samples[j + 1].kind == kind and samples[j + 1].delta > 0:
            j += 1
        run = samples[i:j + 1]
        tb_lo = max(st.tb_range[0], run[0].Tb - spacing)
        tb_hi = min(st.tb_range[1], run[-1].Tb + spacing)
        th = theta_vector(vehicle, vx, s.delta, s.Tb)
        piece = f"{kind} curve for Tb in [{run[0].Tb:g}, {run[-1].Tb:g}] N m at vx = {vx:g} m/s"
        try:
            c = trace_curve("hopf" if kind == "hopf" else "fold", th, s.z, s.delta, s.Tb,
                            (tb_lo, tb_hi), p1_range=(0.0, st.delta_limit), box=st.box,
                            settings=st.curve_settings())
        except (np.linalg.LinAlgError, ValueError) as exc:
            failures.append(f"{piece}: tracing failed ({type(exc).__name__}: {exc})")
            i = j + 1
            continue
        if not (c.n_points >= 2 and c.status.ok):
            failures.append(f"{piece}: tracing stopped ({c.status.value}: {c.stop_reason}, "
                            f"{c.n_points} points)")
        if c.n_points >= 2 and c.status.ok:
            idx = _curve_piece(c, run, tb_lo, tb_hi)
            # the piece must pass through every sample of the run (the same curve) ...
            P = np.column_stack([c.z[idx, 4] / 0.01, c.lam[idx] / 100.0])
            good = all(polyline_distance(P, np.array([p.delta / 0.01, p.Tb / 100.0])) < 2e-3
                       for p in run)
            # ... and only points where stability is really lost count: every other
            # eigenvalue in the left half plane (and, for Hopf, a truly imaginary pair)
            keep = np.array([_loses_stability(c.eigenvalues[k], kind) for k in idx], bool)
            on = np.zeros(c.n_points, bool)
            if good:
                on[idx[keep]] = True
                for seg in _segments(idx[keep]):
                    order = np.argsort(c.lam[seg])
                    pieces.append((kind, c.lam[seg][order], c.z[seg, 4][order]))
            codim2 = tuple(sp for sp in c.special_points
                           if sp.kind in ("cusp", "bogdanov_takens"))
            ends = tuple(sp for sp in c.special_points if sp.kind not in ("cusp",
                                                                         "bogdanov_takens"))
            curves.append(BoundaryCurve(kind, c.z[:, 4].copy(), c.lam.copy(), c.z[:, :4].copy(),
                                        codim2 + ends, on, c.stop_reason))
        i = j + 1
    btb, bdelta, bkind = _envelope(samples, pieces)
    btb, bdelta, bkind = _refine_switches(vx, vehicle, st, btb, bdelta, bkind)
    components: tuple[dict[str, Any], ...] = ()
    if st.components:
        components = _other_components(vx, vehicle, st, samples)
    return StabilityRegion(
        vx=float(vx), settings=st, samples=tuple(samples), curves=tuple(curves),
        boundary_tb=btb, boundary_delta=bdelta, boundary_kind=bkind, components=components,
        vehicle=vehicle.to_dict(), status=Status.PARTIAL if failures else Status.SUCCESS,
        failures=tuple(failures))


def _refine_switches(vx: float, vehicle: Vehicle, st: RegionSettings, tb: np.ndarray,
                     dl: np.ndarray, kd: tuple[str, ...]
                     ) -> tuple[np.ndarray, np.ndarray, tuple[str, ...]]:
    """Where consecutive table points differ in kind, bisect in Tb with first-loss scans
    so the switch is located to (gap / 2^refine)."""
    rows = list(zip(tb.tolist(), dl.tolist(), kd, strict=True))
    extra: list[tuple[float, float, str]] = []
    for (t0, _d0, k0), (t1, _d1, k1) in zip(rows[:-1], rows[1:], strict=True):
        if k0 == k1:
            continue
        a, b, ka, kb = t0, t1, k0, k1
        for _ in range(st.refine):
            m = 0.5 * (a + b)
            fl = first_loss(vx, m, vehicle, st)[0]
            extra.append((m, fl.delta, fl.kind))
            if fl.kind == ka:
                a = m
            elif fl.kind == kb:
                b = m
            else:
                break
    rows = sorted(rows + extra, key=lambda r: r[0])
    return (np.array([r[0] for r in rows]), np.array([r[1] for r in rows], float),
            tuple(r[2] for r in rows))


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
            th = theta_vector(vehicle, vx, d0, s.Tb)
            for e in _find_theta(th, st.equilibrium_settings(n_vy=11, n_r=11)):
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
