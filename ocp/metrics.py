"""The closed-loop metrics as plain functions of arrays, each tested on a hand-computed case.

Every function takes the run's per-step samples: ``t`` holds the start of each control step
and one more entry at the end (``K + 1`` times), per-step quantities (the applied input,
the bound at that input) hold ``K`` values, one per step, held over ``[t_k, t_{k+1})``
(zero-order hold, as the plant applies them). None of them looks at the controller that
produced the run: the bound a run is judged against is handed in by the caller, from the
plant's own region, never from the controller's table.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

__all__ = ["time_outside", "min_margin", "rms", "integral_of_shortfall", "lock_intervals",
           "lock_times", "path_length", "time_where", "longest_stretch", "swd_metrics",
           "percentiles", "SWD_RATIO_TIMES", "SWD_DISPLACEMENT_AFTER", "basin_metrics",
           "BASIN_EVERY"]

#: Tolerance [rad] of "outside": a steering angle more than this above the bound.
OUTSIDE_TOL = 1e-9


def _steps(t: Any, *per_step: Any) -> tuple[np.ndarray, ...]:
    t = np.asarray(t, float).ravel()
    if t.size < 1 or np.any(np.diff(t) < 0):
        raise ValueError("t must hold non-decreasing times [s]")
    out = [np.diff(t)]
    for a in per_step:
        a = np.asarray(a, float).ravel()
        if a.size != t.size - 1:
            raise ValueError(f"per-step values must hold len(t) - 1 = {t.size - 1} entries, "
                             f"got {a.size}")
        out.append(a)
    return tuple(out)


def time_outside(t: Any, delta: Any, bound: Any, tol: float = OUTSIDE_TOL,
                 empty_outside: bool = False) -> float:
    """Time [s] during which ``|delta| > bound + tol``: the steering angle [rad] applied
    over each step against the region's bound [rad] at that step. Both signs count (the
    region is symmetric in delta); a NaN bound counts as no bound. With
    ``empty_outside``, a bound of 0 (no stable steady state at that torque, e.g. past wheel
    lock: the region ``|delta| < 0`` is empty) counts as outside whatever the steering."""
    dt, d, b = _steps(t, delta, bound)
    out = np.abs(d) > np.where(np.isnan(b), np.inf, b) + tol
    if empty_outside:
        out |= b <= 0.0
    return float(np.sum(dt[out]))


def min_margin(delta: Any, bound: Any) -> float | None:
    """Smallest ``bound - |delta|`` [rad] over the steps (negative: outside at some step);
    None without a finite bound."""
    d = np.abs(np.asarray(delta, float).ravel())
    b = np.asarray(bound, float).ravel()
    m = b - d
    m = m[np.isfinite(m)]
    return float(np.min(m)) if m.size else None


def rms(err: Any) -> float | None:
    """Root mean square of ``err`` (None when empty)."""
    e = np.asarray(err, float).ravel()
    return float(np.sqrt(np.mean(e**2))) if e.size else None


def integral_of_shortfall(t: Any, requested: Any, applied: Any) -> float:
    """``sum_k max(0, requested_k - applied_k) (t_{k+1} - t_k)``: the integral of how much
    less was applied than requested (e.g. braking torque [N m] over time [s] gives N m s),
    both held over each step."""
    dt, r, a = _steps(t, requested, applied)
    return float(np.sum(np.maximum(r - a, 0.0) * dt))


def lock_intervals(events: Sequence[dict[str, Any]], wheel: str, t_end: float
                   ) -> list[tuple[float, float]]:
    """The ``(start, end)`` [s] of each lock of ``wheel`` (``"front"``/``"rear"``) from the
    plant's lock and release events; a lock still held at the end closes at ``t_end``."""
    out: list[tuple[float, float]] = []
    start: float | None = None
    for e in sorted((e for e in events if e.get("wheel") == wheel), key=lambda e: e["t"]):
        if e["kind"] == "lock" and start is None:
            start = float(e["t"])
        elif e["kind"] == "release" and start is not None:
            out.append((start, float(e["t"])))
            start = None
    if start is not None:
        out.append((start, float(max(t_end, start))))
    return out


def lock_times(events: Sequence[dict[str, Any]], t_end: float) -> dict[str, float]:
    """Per wheel, the total time locked [s] and the longest single lock [s]:
    ``{"front": total, "rear": total, "front_longest": ..., "rear_longest": ...,
    "longest": the larger of the two}``."""
    out: dict[str, float] = {}
    for w in ("front", "rear"):
        iv = lock_intervals(events, w, t_end)
        lengths = [b - a for a, b in iv]
        out[w] = float(sum(lengths))
        out[f"{w}_longest"] = float(max(lengths, default=0.0))
    out["longest"] = max(out["front_longest"], out["rear_longest"])
    return out


def path_length(X: Any, Y: Any) -> float:
    """Length [m] of the ground path through the points ``(X, Y)`` [m]."""
    X, Y = np.asarray(X, float).ravel(), np.asarray(Y, float).ravel()
    return float(np.sum(np.hypot(np.diff(X), np.diff(Y))))


def time_where(t: Any, mask: Any) -> float:
    """Total time [s] of the steps where ``mask`` holds (each held over its step)."""
    dt, m = _steps(t, mask)
    return float(np.sum(dt[m.astype(bool)]))


def longest_stretch(t: Any, mask: Any) -> float:
    """The longest run of consecutive steps where ``mask`` holds, in seconds."""
    dt, m = _steps(t, mask)
    best = cur = 0.0
    for d, on in zip(dt, m.astype(bool), strict=True):
        cur = cur + d if on else 0.0
        best = max(best, cur)
    return float(best)


#: FMVSS 126 S5.2: the yaw-rate ratios are read this long [s] after the end of steer.
SWD_RATIO_TIMES = (1.0, 1.75)
#: FMVSS 126 S5.3: the lateral displacement is read this long [s] after the beginning of
#: steer.
SWD_DISPLACEMENT_AFTER = 1.07


def swd_metrics(t: Any, r: Any, Y: Any, bos: float, t_sign: float, cos: float,
                second_lobe_sign: float) -> dict[str, float | None]:
    """The sine with dwell's metrics as FMVSS 126 defines them.

    ``t`` [s] the sample times, ``r`` [rad/s] the yaw rate and ``Y`` [m] the lateral
    position (ground frame, the car heading along X before the steer) at them; ``bos``,
    ``t_sign`` and ``cos`` [s] the beginning of steer, the time the steering changes sign
    and the end of steer; ``second_lobe_sign`` the sign of the steering's second lobe.

    * ``yaw_rate_peak_radps``: the first peak of the yaw rate after the steering changes
      sign (the first local maximum of ``second_lobe_sign * r`` after ``t_sign``; the
      largest, if it never turns), signed;
    * ``yaw_rate_ratio_1s`` and ``yaw_rate_ratio_175s``: the yaw rate 1.0 s and 1.75 s
      after the end of steer over that peak (the standard's limits: 0.35 and 0.20; None
      when the run ended earlier);
    * ``lateral_displacement_m``: ``|Y(bos + 1.07) - Y(bos)|`` (the standard's floor is
      1.83 m for a car of 3500 kg or less at 5 A and more, on a car with three times this
      one's grip; None when the run ended earlier).

    Values between samples are linear interpolations.
    """
    t, r, Y = (np.asarray(a, float).ravel() for a in (t, r, Y))
    if not (t.size == r.size == Y.size) or t.size < 2 or np.any(np.diff(t) <= 0):
        raise ValueError("t, r and Y must be equal-length samples at increasing times")
    s = 1.0 if second_lobe_sign >= 0 else -1.0
    after = np.flatnonzero(t >= t_sign)
    peak = None
    if after.size:
        sr = s * r[after]
        idx = None
        for j in range(1, sr.size - 1):
            if sr[j] > 0 and sr[j] >= sr[j - 1] and sr[j] > sr[j + 1]:
                idx = j
                break
        if idx is None:
            idx = int(np.argmax(sr))
        peak = float(r[after[idx]])

    def at(tq: float) -> float | None:
        return float(np.interp(tq, t, r)) if tq <= t[-1] + 1e-12 else None

    ratios = []
    for dt in SWD_RATIO_TIMES:
        v = at(cos + dt)
        ratios.append(None if v is None or not peak else v / peak)
    tq = bos + SWD_DISPLACEMENT_AFTER
    disp = (float(abs(np.interp(tq, t, Y) - np.interp(bos, t, Y))) if tq <= t[-1] + 1e-12
            else None)
    return {"yaw_rate_peak_radps": peak, "yaw_rate_ratio_1s": ratios[0],
            "yaw_rate_ratio_175s": ratios[1], "lateral_displacement_m": disp}


def percentiles(values: Any) -> dict[str, float | None]:
    """``{"median", "p90", "p99", "max"}`` of the finite ``values`` (None when empty)."""
    v = np.asarray(values, float).ravel()
    v = v[np.isfinite(v)]
    if not v.size:
        return {"median": None, "p90": None, "p99": None, "max": None}
    return {"median": float(np.percentile(v, 50)), "p90": float(np.percentile(v, 90)),
            "p99": float(np.percentile(v, 99)), "max": float(np.max(v))}


#: Control steps between two basin checks of a run (0.1 s at 50 Hz).
BASIN_EVERY = 5
#: Speed [m/s] below which a run's state is not judged against a basin (nearly stopped).
BASIN_V_MIN = 5.0


def held_durations(t_check: Any, t_end: float) -> np.ndarray:
    """How long each check stands [s]: until the next one, the last until ``t_end``."""
    tc = np.asarray(t_check, float).ravel()
    return np.diff(np.r_[tc, max(float(t_end), float(tc[-1]) if tc.size else 0.0)])


def basin_metrics(t: Any, x: Any, u: Any, vehicle: Any, every: int = BASIN_EVERY,
                  road_mu: Any = None) -> dict[str, float | None]:
    """The basin metrics of a run, judged on the plant's vehicle.

    Every ``every`` steps (0.1 s at 50 Hz) the state is tested against the basin of the
    stable equilibrium of the input applied then, at the speed then, of the frozen-speed
    system (:func:`vehstab.region.basin.basin_margins`): first against that equilibrium's
    sampled Lyapunov estimate, which lies inside the basin (a few ms), and where it is
    beyond it by integrating it with the input held (the basin's own test). A check counts
    as outside when the state does not return or no stable equilibrium exists, and stands
    until the next check; checks below 5 m/s are not judged. ``road_mu``: the road's
    friction at each sample where it changes during the run (the plant's road).

    Returns
    -------
    dict
        ``time_outside_basin_s`` [s]; ``time_outside_basin_estimate_s`` [s] (outside the
        Lyapunov estimate: the cheap, conservative reading); ``min_basin_margin``: the
        smallest Lyapunov margin ``1 - sqrt(V / level)`` (1 at the equilibrium, 0 on the
        estimate's edge, negative beyond it, which is not necessarily outside the basin;
        None when no check had a stable equilibrium); ``basin_failed_checks``: checks
        whose equilibrium solve failed (judged neither inside nor outside, counted here).
    """
    from vehstab.region.basin import basin_margins

    t = np.asarray(t, float).ravel()
    if t.size < 2:
        return {"time_outside_basin_s": 0.0, "time_outside_basin_estimate_s": 0.0,
                "min_basin_margin": None, "basin_failed_checks": 0}
    tc, m, has, inside, failed = basin_margins(t, x, u, vehicle, every=every,
                                               road_mu=road_mu, v_min=BASIN_V_MIN)
    x0 = np.asarray(x, float)
    judged = (x0[np.searchsorted(t, tc), 0] >= BASIN_V_MIN) & ~failed
    dur = held_durations(tc, float(t[-1]))
    out = judged & ~(has & inside)
    out_est = judged & ~(has & (np.nan_to_num(m, nan=-1.0) >= 0))
    finite = m[np.isfinite(m)]
    return {"time_outside_basin_s": float(np.sum(dur[out])),
            "time_outside_basin_estimate_s": float(np.sum(dur[out_est])),
            "min_basin_margin": float(np.min(finite)) if finite.size else None,
            "basin_failed_checks": int(np.sum(failed))}
