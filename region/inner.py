"""The certified inner region: boxes of inputs proven to have a stable equilibrium (issue 26).

At a speed, the region's inside ``|delta| < delta_max(Tb)`` is covered by boxes in
``(delta, Tb)`` by adaptive bisection; each box is tested by
:func:`~vehstab.region.certify.certify_input_box` (a parametric Krawczyk test on the
equilibria's tangent plane and the Routh-Hurwitz conditions over the box, in ball
arithmetic): proven, every input in the box has exactly one equilibrium near the tangent
plane and it is asymptotically stable. Before its test a box is screened by a float
forecast of the test's contraction, second order in each input's half-width: a box it
rates too large is split untested, each input into as many pieces as bring its share
under the limit; a box whose test fails is split in two along the input the forecast
blames; a box the traced boundary crosses is split until it lies inside or is smaller
than the settings' smallest box. The largest boxes go first, so a time budget spends
itself where the area is.

:func:`certify_inner` returns an :class:`InnerCover`: the proven boxes (each with the
parametrisation a check re-runs), their area against the traced region's, and what was
left. :func:`check_inner` re-proves every box from the boxes alone.
"""

from __future__ import annotations

import dataclasses
import heapq
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from vehstab.core.settings import check_fields, check_keys, typed
from vehstab.core.status import Status
from vehstab.models.family import vehicle_arg

__all__ = ["InnerSettings", "InnerBox", "InnerCover", "certify_inner", "check_inner"]

#: The starting limit of the float forecast of the Krawczyk contraction
#: (:func:`~vehstab.region.certify.float_contraction`) under which a box is tested (above
#: it, split untested). The enclosures of the second-order terms are 20-50x their float
#: values, more for larger boxes, so the cover adapts the limit per box size (x 1.05 on a
#: proof, x 0.8 on a failure, within 1/16 and 4 times this): about 80 % of the tests then
#: prove their box. On the paper's car at 30 m/s a fixed limit of 0.006, 0.012 or 0.02
#: covered 81, 87 and 88 % of the region in a minute on two workers (the forecast then
#: the row sums of ``|I - Y(q) J(q)|``; since 2026-12-18 their spectral radius: 95.4 ->
#: 97.4 % at 50 m/s in 60 s, the limit learnt as before).
FORECAST_MAX = 0.02
#: A box with no parent's tangent plane takes its guess from the first-loss branch
#: scanned nearest its torque, when within this [N m] (else a new scan).
BRANCH_SPACING = 12.5
#: Seconds between the progress marks of a cover's ``stats["progress"]``.
PROGRESS_EVERY = 5.0


@dataclass(frozen=True)
class InnerSettings:
    """Settings of :func:`certify_inner`.

    Attributes
    ----------
    time_budget : float or None
        Seconds [s] of testing (per worker); None: until every box is proven or smaller
        than the smallest box (deterministic; with a budget, how far the cover gets
        depends on the machine).
    start_half_width : (float, float) or None
        Half-widths of the first boxes: steering [rad], braking torque [N m]. None: 2e-3
        rad and 1/36 of the region's torque range (25 N m on the paper's car).
    min_half_width : (float, float) or None
        A box smaller than this in both inputs is not split further: steering [rad],
        braking torque [N m]. None: 2e-5 rad and 1/4500 of the region's torque range
        (0.2 N m on the paper's car).
    tb_range : (float, float) or None
        Braking torques [N m] to cover (default the region's whole range).
    max_tests : int
        At most this many box tests (per worker).
    """

    time_budget: float | None = 60.0
    start_half_width: tuple[float, float] | None = None
    min_half_width: tuple[float, float] | None = None
    tb_range: tuple[float, float] | None = None
    max_tests: int = 200_000

    def __post_init__(self) -> None:
        if self.time_budget is not None and not (0 < float(self.time_budget) <= 86400):
            raise ValueError(f"time_budget = {self.time_budget!r} s is outside (0, 86400]")
        for name in ("start_half_width", "min_half_width"):
            if getattr(self, name) is None:
                continue
            v = tuple(float(x) for x in getattr(self, name))
            if len(v) != 2 or not all(np.isfinite(v)) or min(v) <= 0:
                raise ValueError(f"{name} = {getattr(self, name)!r} must be two numbers > 0 "
                                 "(steering [rad], braking torque [N m])")
            object.__setattr__(self, name, v)
        if self.start_half_width is not None and self.min_half_width is not None and any(
                a < b for a, b in zip(self.start_half_width, self.min_half_width,
                                      strict=True)):
            raise ValueError("start_half_width must be at least min_half_width in both "
                             f"inputs, got {self.start_half_width} and {self.min_half_width}")
        if self.tb_range is not None:
            lo, hi = (float(x) for x in self.tb_range)
            if not (np.isfinite(lo) and np.isfinite(hi) and 0 <= lo < hi):
                raise ValueError(f"tb_range = {self.tb_range!r} must satisfy 0 <= LO < HI "
                                 "[N m]")
            object.__setattr__(self, "tb_range", (lo, hi))
        if not (isinstance(self.max_tests, int) and self.max_tests >= 1):
            raise ValueError(f"max_tests = {self.max_tests!r} must be an integer >= 1")

    def to_dict(self) -> dict[str, Any]:
        d = dataclasses.asdict(self)
        for k in ("start_half_width", "min_half_width", "tb_range"):
            d[k] = None if d[k] is None else list(d[k])
        return d

    def resolved(self, tb_range: tuple[float, float], span: float) -> InnerSettings:
        """These settings with ``tb_range`` set and the box sizes left at None filled in
        for a region whose torques span ``span`` [N m]."""
        return dataclasses.replace(
            self, tb_range=tuple(tb_range),
            start_half_width=self.start_half_width or (2e-3, span / 36.0),
            min_half_width=self.min_half_width or (2e-5, span / 4500.0))

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> InnerSettings:
        d = check_keys(cls, d, "inner")
        for k in ("start_half_width", "min_half_width", "tb_range"):
            if d.get(k) is not None:
                d[k] = tuple(d[k])
        return cls(**d)


@dataclass(frozen=True)
class InnerBox:
    """One proven box of inputs and the parametrisation its proof used.

    Attributes
    ----------
    delta, Tb : float
        The box's centre: steering [rad], braking torque [N m].
    half_width : (float, float)
        Steering [rad] and braking torque [N m] half-widths.
    zc : tuple of 4 floats
        The equilibrium at the centre (vy [m/s], r [rad/s], wf, wr [rad/s]).
    S : tuple of 8 floats
        Its sensitivity to (delta, Tb), row by row (4 x 2).
    rho : tuple of 4 floats
        Half-widths of the offset box around the tangent plane (state units).
    """

    delta: float
    Tb: float
    half_width: tuple[float, float]
    zc: tuple[float, ...]
    S: tuple[float, ...]
    rho: tuple[float, ...]

    @property
    def area(self) -> float:
        """The box's area [rad N m]."""
        return 4.0 * self.half_width[0] * self.half_width[1]

    def to_dict(self) -> dict[str, Any]:
        return {"delta": self.delta, "Tb": self.Tb, "half_width": list(self.half_width),
                "zc": list(self.zc), "S": list(self.S), "rho": list(self.rho)}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> InnerBox:
        d = check_fields(cls, d, "inner box")
        return cls(float(d["delta"]), float(d["Tb"]),
                   tuple(float(v) for v in d["half_width"]),  # type: ignore[arg-type]
                   tuple(float(v) for v in d["zc"]), tuple(float(v) for v in d["S"]),
                   tuple(float(v) for v in d["rho"]))


@dataclass(frozen=True)
class InnerCover:
    """The certified inner approximation of a region at one speed.

    Attributes
    ----------
    vx : float
        Speed [m/s].
    boxes : tuple of InnerBox
        The proven boxes (disjoint interiors).
    certified_area : float
        Their total area [rad N m].
    traced_area : float
        The traced region's area over the covered torques [rad N m] (both signs of delta).
    fraction : float
        ``certified_area / traced_area``.
    n_tests : int
        Box tests run.
    elapsed_s : float
        Wall time [s] of the cover (all workers).
    remaining_area : float
        Area [rad N m] of the boxes inside or across the traced region still queued when
        the budget ended (0 when the cover ran to its smallest boxes).
    status : Status
        ``SUCCESS`` when the cover ran to its smallest boxes, ``DEADLINE`` when the time
        budget (or ``max_tests``) stopped it.
    message : str
    stats : dict
        Where the work went: boxes ``popped``, ``outside`` the traced region, ``across``
        its boundary (split untested), ``no_equilibrium`` and ``unstable`` at the centre,
        ``screened_out`` by the float forecast, interval ``tests``, ``proven``,
        ``failed_equilibrium`` (Krawczyk), ``failed_stability`` (Routh-Hurwitz), and the
        seconds in Newton (``t_newton_s``), the forecast (``t_screen_s``) and the tests
        (``t_test_s``), summed over workers.
    settings : InnerSettings
    vehicle : dict
    """

    vx: float
    boxes: tuple[InnerBox, ...]
    certified_area: float
    traced_area: float
    fraction: float
    n_tests: int
    elapsed_s: float
    remaining_area: float
    status: Status
    message: str
    stats: dict[str, Any] = field(default_factory=dict)
    settings: InnerSettings = field(default_factory=InnerSettings)
    vehicle: dict[str, Any] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        return {"vx": self.vx, "boxes": [b.to_dict() for b in self.boxes],
                "certified_area": self.certified_area, "traced_area": self.traced_area,
                "fraction": self.fraction, "n_tests": self.n_tests,
                "elapsed_s": self.elapsed_s, "remaining_area": self.remaining_area,
                "status": self.status.value, "message": self.message,
                "stats": dict(self.stats), "settings": self.settings.to_dict(),
                "vehicle": self.vehicle}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> InnerCover:
        d = check_fields(cls, d, "inner cover")
        return cls(float(d["vx"]), tuple(InnerBox.from_dict(b) for b in d["boxes"]),
                   float(d["certified_area"]), float(d["traced_area"]),
                   float(d["fraction"]), int(d["n_tests"]), float(d["elapsed_s"]),
                   float(d["remaining_area"]), Status(d["status"]), str(d["message"]),
                   dict(d["stats"]), InnerSettings.from_dict(d["settings"]), dict(d["vehicle"]))


# ----------------------------------------------------------------------------- the cover
def _extent(region: Any, lo: float, hi: float) -> tuple[float, float]:
    """Smallest and largest ``delta_max`` [rad] over ``[lo, hi]`` [N m] on the traced
    table (its segments' nodes inside, and 9 even samples)."""
    tb = [np.linspace(lo, hi, 9)]
    for sg in region.segments:
        if sg.tb_hi >= lo and sg.tb_lo <= hi:
            tb.append(np.clip([sg.tb_lo, sg.tb_hi], lo, hi))
            tb.append(sg.Tb[(sg.Tb > lo) & (sg.Tb < hi)])
    dm = region.delta_max(np.concatenate(tb))
    dm = np.where(np.isnan(dm), 0.0, dm)
    return float(np.min(dm)), float(np.max(dm))


def _size_class(hd: float, ht: float) -> int:
    """The box-size class the forecast's limit is learnt for: ``floor(log2(area))``."""
    return int(np.floor(np.log2(4 * hd * ht)))


def _check_workers(workers: Any) -> None:
    if not (isinstance(workers, int) and 1 <= workers <= 64):
        raise ValueError(f"workers = {workers!r} must be an integer in [1, 64]")


@dataclass(order=True)
class _Item:
    key: float  # minus the area: the heap pops the largest first
    order: int
    delta: float = field(compare=False)
    tb: float = field(compare=False)
    hd: float = field(compare=False)
    ht: float = field(compare=False)
    guess: Any = field(compare=False)  # (zc, S, delta, Tb) of the parent, or None


def _cover(region: Any, vehicle: Any, st: InnerSettings, strips: list[tuple[float, float]],
           strip_ids: list[int]) -> tuple[list[InnerBox], dict[str, Any], float]:
    """The bisection over the given strips (one worker's share). Returns the proven boxes,
    the counts and times of what was done (``stats``) and the area still queued at the
    end."""
    from .bifurcation import Z_SCALE
    from .certify import certify_input_box, float_contraction, tangent_plane
    from .stability import first_loss
    from .system import theta_vector

    vx = float(region.vx)
    hd0 = st.start_half_width[0]
    hd_min, ht_min = st.min_half_width
    heap: list[_Item] = []
    branches: dict[float, Any] = {}
    n = 0

    def push(d: float, tb: float, hd: float, ht: float, guess: Any) -> None:
        nonlocal n
        n += 1
        heapq.heappush(heap, _Item(-4 * hd * ht, n, d, tb, hd, ht, guess))

    for sid in strip_ids:
        lo, hi = strips[sid]
        ht = 0.5 * (hi - lo)
        tb = 0.5 * (lo + hi)
        _, dmax = _extent(region, lo, hi)
        k = int(np.ceil(dmax / (2 * hd0)))
        for j in range(k):
            for sign in (1.0, -1.0):
                push(sign * (2 * j + 1) * hd0, tb, hd0, ht, None)

    def branch_guess(tb: float, d: float) -> np.ndarray | None:
        """A guess of the equilibrium at (d, tb): on the branch from straight running (the
        first-loss scan at the nearest torque scanned within BRANCH_SPACING, else a new
        scan at tb; mirrored for d < 0), or None past its end (Newton does the rest)."""
        near = min(branches, key=lambda t: abs(t - tb), default=None)
        if near is None or abs(near - tb) > BRANCH_SPACING:
            try:
                _, b = first_loss(vx, tb, vehicle, region.settings)
            except Exception:  # noqa: BLE001 - no branch: the boxes go without a guess
                b = None
            branches[tb] = b
            near = tb
        b = branches[near]
        if b is None or b.n_points < 2:
            return None
        lam, Z = np.asarray(b.lam, float), np.asarray(b.z, float)
        a = abs(d)
        if a > lam.max():
            return None
        z = np.array([np.interp(a, lam, Z[:, i]) for i in range(4)])
        return z * np.array([np.sign(d) or 1.0, np.sign(d) or 1.0, 1.0, 1.0])

    extents: dict[tuple[float, float], tuple[float, float]] = {}

    def extent(lo: float, hi: float) -> tuple[float, float]:
        if (lo, hi) not in extents:  # boxes split in delta share their torque range
            extents[(lo, hi)] = _extent(region, lo, hi)
        return extents[(lo, hi)]

    proven: list[InnerBox] = []
    stats = dict.fromkeys(("popped", "outside", "across", "no_equilibrium", "unstable",
                           "screened_out", "tests", "proven", "failed_equilibrium",
                           "failed_stability", "t_newton_s", "t_screen_s", "t_test_s"), 0)
    t0 = time.perf_counter()
    budget = st.time_budget
    clock = time.perf_counter
    progress: list[tuple[float, float]] = []
    next_mark = PROGRESS_EVERY
    thresholds: dict[int, float] = {}
    while heap:
        if (budget is not None and clock() - t0 > budget) or stats["tests"] >= st.max_tests:
            break
        it = heapq.heappop(heap)
        stats["popped"] += 1
        if clock() - t0 >= next_mark:  # the cover's progress, for the report
            progress.append((round(clock() - t0, 3), float(sum(b.area for b in proven))))
            next_mark += PROGRESS_EVERY
        d, tb, hd, ht = it.delta, it.tb, it.hd, it.ht
        dm_lo, dm_hi = extent(tb - ht, tb + ht)
        a_lo, a_hi = max(abs(d) - hd, 0.0), abs(d) + hd
        if a_lo >= dm_hi:
            stats["outside"] += 1
            continue  # outside the traced region
        can_split = hd > hd_min * (1 + 1e-9) or ht > ht_min * (1 + 1e-9)
        sens = None
        forecast = None
        guess = None
        reguess = False
        if a_hi > dm_lo:
            stats["across"] += 1
        elif it.guess is not None:
            zc, S, d0, tb0 = it.guess
            guess = zc + S @ np.array([d - d0, tb - tb0])
        else:
            guess = branch_guess(tb, d)
        if guess is not None:
            th = theta_vector(vx, d, tb, vehicle)
            t1 = clock()
            try:
                zc_, Jz, S_ = tangent_plane(guess, th)
            except ValueError:
                zc_ = None
            t2 = clock()
            stats["t_newton_s"] += t2 - t1
            if zc_ is None:
                stats["no_equilibrium"] += 1
                reguess = True
            elif np.max(np.linalg.eigvals(Jz).real) >= 0:
                # Newton found another (unstable) equilibrium: the children guess afresh
                # from the branch, not from this one's tangent plane
                stats["unstable"] += 1
                reguess = True
            else:
                sens = (zc_, S_, d, tb)
                # the float forecast first: a test it says fails is a split for free
                fc, hurwitz, along = float_contraction(zc_, S_, th, (hd, ht))
                if hurwitz:
                    forecast = along
                t3 = clock()
                stats["t_screen_s"] += t3 - t2
                size = _size_class(hd, ht)
                limit = thresholds.get(size, FORECAST_MAX)
                if (fc <= limit and hurwitz) or not can_split:
                    stats["tests"] += 1
                    c = certify_input_box(zc_, th, (hd, ht), tangent=(zc_, Jz, S_))
                    stats["t_test_s"] += clock() - t3
                    # the forecast's limit learns per box size: the interval test's
                    # overestimate grows with the box (multiplicative steps that settle
                    # where about 80 % of the tests prove their box)
                    thresholds[size] = float(np.clip(
                        limit * (1.05 if c.proven else 0.8), FORECAST_MAX / 16,
                        FORECAST_MAX * 4))
                    if c.proven:
                        stats["proven"] += 1
                        proven.append(InnerBox(d, tb, (hd, ht), tuple(c.details["zc"]),
                                               tuple(np.ravel(c.details["S"])),
                                               tuple(c.details["rho"])))
                        continue
                    stats["failed_equilibrium" if not c.details.get("equilibrium")
                          else "failed_stability"] += 1
                else:
                    stats["screened_out"] += 1
        if not can_split:
            continue
        # split: by the forecast, each input into as many pieces as bring its share under
        # the limit (the forecast is second order in each input's half-width: a box
        # forecast r times the limit in one input needs ceil(sqrt(r)) pieces there); a
        # box the forecast passed but the test failed, in two along the input the
        # forecast blames; without a forecast in two, along the input the equilibria are
        # more sensitive to, or along the traced boundary's spread (a box across it)
        kd = kt = 1
        if forecast is not None and np.all(np.isfinite(forecast)):
            lim = thresholds.get(_size_class(hd, ht), FORECAST_MAX)
            kd, kt = (int(min(2 ** np.ceil(0.5 * np.log2(f / (0.7 * lim))), 16))
                      if f > 0.7 * lim else 1
                      for f in forecast)
            if kd == kt == 1:
                kd, kt = (2, 1) if forecast[0] >= forecast[1] else (1, 2)
        else:
            if sens is not None:
                S_ = sens[1]
                along_d = np.max(np.abs(S_[:, 0]) * hd / Z_SCALE) >= \
                    np.max(np.abs(S_[:, 1]) * ht / Z_SCALE)
            else:
                along_d = (dm_hi - dm_lo) <= hd
            kd, kt = (2, 1) if along_d else (1, 2)
        while kd > 1 and hd / kd < hd_min * (1 - 1e-9):
            kd //= 2
        while kt > 1 and ht / kt < ht_min * (1 - 1e-9):
            kt //= 2
        if kd == kt == 1:  # the blamed input is at its smallest: split the other
            if hd / 2 >= hd_min * (1 - 1e-9):
                kd = 2
            else:
                kt = 2
        # the children's guess: this box's tangent plane, else its parent's (none when
        # Newton here went astray: they guess afresh from the branch)
        if sens is not None:
            g = sens
        else:
            g = None if reguess else it.guess
        for i in range(kd):
            for j in range(kt):
                push(d - hd + (2 * i + 1) * hd / kd, tb - ht + (2 * j + 1) * ht / kt,
                     hd / kd, ht / kt, g)
    progress.append((round(clock() - t0, 3), float(sum(b.area for b in proven))))
    stats["progress"] = progress
    remaining = 0.0
    for it in heap:
        if abs(it.delta) - it.hd < extent(it.tb - it.ht, it.tb + it.ht)[1]:
            remaining += 4 * it.hd * it.ht
    return proven, stats, remaining


def certify_inner(region: Any, vehicle: Any = None, settings: InnerSettings | None = None,
                  *, executor: Any = None, workers: int = 1) -> InnerCover:
    """Cover the inside of ``region`` with boxes of inputs proven stable (module docstring).

    Parameters
    ----------
    region : StabilityRegion
        The traced region at one speed (its ``vx`` and boundary table).
    vehicle : Vehicle, optional
        The region's vehicle (default the paper's car).
    settings : InnerSettings, optional
    executor : concurrent.futures executor, optional
        Runs ``workers`` shares of the torque strips in parallel (each with the whole
        time budget); None runs here.
    workers : int
        Shares to split the strips into (with an executor).

    Returns
    -------
    InnerCover
    """
    vehicle = vehicle_arg(vehicle)
    st = typed(settings, InnerSettings, "settings")
    _check_workers(workers)
    lo, hi = st.tb_range or region.settings.tb_range
    rlo, rhi = region.settings.tb_range
    if lo < rlo or hi > rhi:
        raise ValueError(f"tb_range = {(lo, hi)} N m is outside the region's "
                         f"{(rlo, rhi)} N m")
    st = st.resolved((lo, hi), rhi - rlo)
    if any(a < b for a, b in zip(st.start_half_width, st.min_half_width, strict=True)):
        raise ValueError("start_half_width must be at least min_half_width in both inputs, "
                         f"got {st.start_half_width} and {st.min_half_width}")
    n_strips = max(int(np.ceil((hi - lo) / (2 * st.start_half_width[1]) - 1e-9)), 1)
    edges = np.linspace(lo, hi, n_strips + 1)
    strips = [(float(a), float(b)) for a, b in zip(edges[:-1], edges[1:], strict=True)]
    t0 = time.perf_counter()
    # with an executor, every workers-th strip to each share; without one, all strips here
    n_shares = workers if executor is not None else 1
    shares = [s for s in (list(range(k, n_strips, n_shares)) for k in range(n_shares)) if s]
    if executor is None or len(shares) == 1:
        parts = [_cover(region, vehicle, st, strips, s) for s in shares]
    else:
        futs = [executor.submit(_cover, region, vehicle, st, strips, s) for s in shares]
        parts = [f.result() for f in futs]
    boxes = sorted((b for p in parts for b in p[0]), key=lambda b: (b.Tb, b.delta))
    stats: dict[str, Any] = {k: sum(p[1][k] for p in parts) for k in parts[0][1]
                             if k != "progress"} if parts else {}
    stats["progress"] = [p[1]["progress"] for p in parts]
    tests = int(stats.get("tests", 0))
    remaining = sum(p[2] for p in parts)
    area = float(sum(b.area for b in boxes))
    traced = region.area_between(lo, hi)
    frac = area / traced if traced > 0 else float("nan")
    elapsed = time.perf_counter() - t0
    done = remaining == 0.0
    msg = (f"{len(boxes)} boxes proven stable in {tests} tests: {100 * frac:.1f} % of the "
           f"traced area ({area:.4g} of {traced:.4g} rad N m) in {elapsed:.1f} s" +
           ("" if done else f"; stopped by the budget with {remaining:.3g} rad N m queued"))
    return InnerCover(float(region.vx), tuple(boxes), area, traced, frac, tests, elapsed,
                      float(remaining), Status.SUCCESS if done else Status.DEADLINE, msg,
                      stats, st, vehicle.to_dict())


def _reprove(vx: float, vehicle: Any, boxes: list[InnerBox], start: int) -> list[int]:
    """Indices (offset by ``start``) of the boxes whose test fails."""
    from .certify import input_box_test
    from .system import theta_vector

    failed = []
    for k, b in enumerate(boxes):
        th = theta_vector(vx, b.delta, b.Tb, vehicle)
        r = input_box_test(np.asarray(b.zc), np.asarray(b.S).reshape(4, 2),
                           np.asarray(b.rho), th, b.half_width)
        if not r["proven"]:
            failed.append(start + k)
    return failed


def check_inner(cover: Any, vehicle: Any = None, *, executor: Any = None, workers: int = 1
                ) -> dict[str, Any]:
    """Re-prove every box of ``cover`` (an :class:`InnerCover` or its dict) from the boxes
    alone: the test (:func:`~vehstab.region.certify.input_box_test`) re-runs on each
    box's own centre, half-widths and parametrisation (which decide only whether the
    proof succeeds); nothing else is trusted. ``executor`` runs ``workers`` shares of the
    boxes in parallel. Returns ``{"ok", "reproven", "failed": [indices]}``."""
    if isinstance(cover, dict):
        cover = InnerCover.from_dict(cover)
    vehicle = vehicle_arg(vehicle)
    _check_workers(workers)
    boxes = list(cover.boxes)
    if executor is None or workers == 1 or len(boxes) < 2:
        failed = _reprove(cover.vx, vehicle, boxes, 0)
    else:
        step = -(-len(boxes) // workers)
        futs = [executor.submit(_reprove, cover.vx, vehicle, boxes[i:i + step], i)
                for i in range(0, len(boxes), step)]
        failed = sorted(k for f in futs for k in f.result())
    return {"ok": not failed, "reproven": len(boxes) - len(failed), "failed": failed}
