"""Scenario x controller x speed suites, summaries and the road-mismatch study.

Runs are independent and deterministic (no randomness; the same inputs give the same
metrics, solve times aside), so they are spread over processes (or a Dask client) with
:func:`vehstab.core.executor.parallel_map`. The region bounds are built or loaded once, here,
and handed to the workers as objects (their arrays), so a worker reads no file.
"""

from __future__ import annotations

import io
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from vehstab.core.executor import parallel_map
from vehstab.core.settings import typed
from vehstab.models import Vehicle
from vehstab.models.family import vehicle_arg, vehicle_from_dict
from vehstab.region.bound import DEFAULT_ROADS, BoundSettings, RegionBound, region_bound

from .closed_loop import ClosedLoopResult, DriverController, RunSettings, run_closed_loop
from .ltv import LTVMPC
from .nmpc import NMPC
from .scenarios import SCENARIOS, scenario
from .task import CONTROLLERS, MPCSettings

__all__ = ["CONTROLLERS", "make_controller", "run_one", "run_suite", "summary_rows",
           "summary_csv", "summary_markdown", "SUMMARY_KEYS", "mismatch_study",
           "controller_bound", "controller_table", "controller_markdown"]

#: Columns of the summary (after scenario, controller, vx).
SUMMARY_KEYS = ("stable", "stopped_by", "max_sideslip_rad", "yaw_rate_rms_error",
                "time_outside_plant_region_s", "time_outside_controller_bound_s",
                "time_outside_basin_s", "time_outside_basin_estimate_s", "min_basin_margin",
                "basin_failed_checks",
                "braking_distance_m", "stopping_distance_m", "final_speed_mps",
                "wheel_lock_time_front_s", "wheel_lock_time_rear_s", "longest_wheel_lock_s",
                "brake_shortfall_Nms", "brake_shortfall_protection_Nms",
                "brake_shortfall_fault_Nms", "path_deviation_m", "saturation_time_s",
                "min_controller_bound_margin_rad", "max_slack", "failed_steps",
                "nonconverged_solves", "control_steps", "deadline_misses",
                "deadline_miss_share",
                "iterate_steps", "stage_cost",
                "yaw_rate_ratio_1s", "yaw_rate_ratio_175s", "lateral_displacement_m",
                "sideslip_estimate_error_rms_rad",
                "sideslip_estimate_error_max_rad", "mu_estimate_error_end", "mu_found_after_s",
                "solve_time_ms_median", "solve_time_ms_p99", "solve_time_ms_max")


def make_controller(name: str, vehicle: Vehicle, bound: RegionBound | None,
                    settings: MPCSettings | None = None) -> Any:
    """A controller by name (:data:`CONTROLLERS`) with the controller's vehicle model."""
    st = typed(settings, MPCSettings, "settings", lambda: MPCSettings.default_for(vehicle))
    if name == "driver":
        return DriverController(vehicle, bound)
    if name == "ltv":
        return LTVMPC(vehicle, bound, _replace(st, region=True))
    if name == "ltv-noregion":
        c = LTVMPC(vehicle, bound, _replace(st, region=False))
        c.name = "ltv-noregion"
        return c
    if name == "nmpc":
        return NMPC(vehicle, bound, _replace(st, region=True))
    if name == "envelope":
        from .envelope import envelope_constraints

        c = NMPC(vehicle, None, _replace(st, region=False),
                 state_constraints=envelope_constraints(vehicle))
        c.name = "envelope"
        return c
    if name == "esc":
        from .esc import ESC

        return ESC(vehicle, None, st)
    raise ValueError(f"controller = {name!r} is not one of {', '.join(CONTROLLERS)}")


def _replace(st: MPCSettings, **kw: Any) -> MPCSettings:
    import dataclasses

    return dataclasses.replace(st, **kw)


def run_one(job: dict[str, Any]) -> dict[str, Any]:
    """One run from plain data and the bounds themselves (for worker processes): keys
    ``scenario``, ``vx``, ``controller``, ``vehicle``, ``plant_vehicle`` (dicts),
    ``settings`` (MPCSettings dict), ``bound``, ``plant_bound`` (RegionBound objects,
    pickled as their arrays: a worker reads no file), ``t_final``. Returns the result's
    dict."""
    vehicle = vehicle_from_dict(job["vehicle"])
    plant = vehicle_from_dict(job["plant_vehicle"])
    bound, plant_bound = job["bound"], job["plant_bound"]
    st = MPCSettings.from_dict(job["settings"])
    run = RunSettings.from_dict(job["run"]) if job.get("run") else RunSettings.ideal()
    ctrl = make_controller(job["controller"], vehicle, bound, st)
    # the driver's requests come from the nominal car (the driver does not know the road);
    # the run starts on the plant's road
    sc = scenario(job["scenario"], float(job["vx"]), vehicle, float(job.get("t_final", 8.0)),
                  road=plant)
    res = run_closed_loop(sc, ctrl, plant, bound=bound, plant_bound=plant_bound, run=run)
    d = res.to_dict()
    d["metrics"]["belief_mu"] = vehicle.mu
    d["metrics"]["plant_mu"] = plant.mu
    return d


def controller_bound(vehicle: Vehicle, settings: BoundSettings, run: RunSettings, *,
                     cache: bool | str | Path = True, executor: Any = None,
                     progress: bool = False) -> RegionBound:
    """The bound a controller needs in ``run``: over the roads it may come to believe in
    (:data:`~vehstab.region.bound.DEFAULT_ROADS` and its own) when it estimates the road,
    else its own road's."""
    mus = None
    if run.estimator == "ekf":
        mus = sorted({*DEFAULT_ROADS, float(vehicle.mu)})
    return region_bound(vehicle, settings, mus=mus, cache=cache, executor=executor,
                        progress=progress)


def _bound_settings(bound_settings: Any, table_settings: Any) -> BoundSettings:
    if table_settings is not None:
        import warnings

        warnings.warn("table_settings= is deprecated: pass bound_settings=; the old name goes "
                      "in the next release", DeprecationWarning, stacklevel=3)
        bound_settings = table_settings
    return typed(bound_settings, BoundSettings, "bound_settings")


def run_suite(scenarios: Sequence[str], controllers: Sequence[str], speeds: Sequence[float],
              vehicle: Vehicle | None = None, plant_vehicle: Vehicle | None = None,
              settings: MPCSettings | None = None, bound_settings: BoundSettings | None = None,
              *, bound: RegionBound | None = None, plant_bound: RegionBound | None = None,
              cache: bool | str | Path = True, executor: Any = None,
              progress: bool = False, t_final: float = 8.0, run: RunSettings | None = None,
              table_settings: Any = None) -> list[ClosedLoopResult]:
    """Every scenario x controller x speed, in input order, with ``run``'s sensors,
    estimator and actuators (default the realistic run). The region bounds of the
    controller's and the plant's vehicle are taken as given, or computed (or loaded from
    the cache) once, here, and handed to every run (the controller's over the roads
    :data:`~vehstab.region.bound.DEFAULT_ROADS` when it estimates the road)."""
    vehicle = vehicle_arg(vehicle)
    plant_vehicle = vehicle if plant_vehicle is None else vehicle_arg(plant_vehicle,
                                                                      "plant_vehicle")
    st = typed(settings, MPCSettings, "settings", lambda: MPCSettings.default_for(vehicle))
    bs = _bound_settings(bound_settings, table_settings)
    for s in scenarios:
        if s not in SCENARIOS:
            raise ValueError(f"scenario = {s!r} is not one of {', '.join(SCENARIOS)}")
    for c in controllers:
        if c not in CONTROLLERS:
            raise ValueError(f"controller = {c!r} is not one of {', '.join(CONTROLLERS)}")
    run = typed(run, RunSettings, "run")
    if bound is None:
        bound = controller_bound(vehicle, bs, run, cache=cache, executor=executor,
                                 progress=progress)
    if plant_bound is None:
        plant_bound = region_bound(plant_vehicle, bs, cache=cache, executor=executor,
                                   progress=progress)
    jobs = [{"scenario": s, "vx": float(v), "controller": c, "vehicle": vehicle.to_dict(),
             "plant_vehicle": plant_vehicle.to_dict(), "settings": st.to_dict(),
             "bound": bound, "plant_bound": plant_bound, "t_final": t_final,
             "run": run.to_dict()}
            for s in scenarios for v in speeds for c in controllers]
    out = parallel_map(run_one, jobs, executor, progress, desc="closed-loop runs")
    return [ClosedLoopResult.from_dict(d) for d in out]


def summary_rows(results: Sequence[ClosedLoopResult]) -> list[dict[str, Any]]:
    """One flat row per run: scenario, controller, vx and :data:`SUMMARY_KEYS`."""
    rows = []
    for r in results:
        m = r.metrics
        row: dict[str, Any] = {"scenario": r.scenario, "controller": r.controller,
                               "vx": r.vx0}
        for k in SUMMARY_KEYS:
            if k.startswith("solve_time_ms_"):
                row[k] = m["solve_time_ms"].get(k.rsplit("_", 1)[1])
            elif k.startswith("wheel_lock_time_"):
                row[k] = m["wheel_lock_time_s"][k.split("_")[3]]
            elif k == "mu_found_after_s":  # one road change at most in the scenarios
                v = m.get(k)
                row[k] = v[0] if v else None
            else:
                row[k] = m.get(k)
        for k in ("belief_mu", "plant_mu"):
            if k in m:
                row[k] = m[k]
        rows.append(row)
    return rows


def _fmt(v: Any) -> str:
    if v is None:
        return ""
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, float):
        return f"{v:.6g}"
    return str(v)


def summary_csv(rows: Sequence[dict[str, Any]]) -> str:
    if not rows:
        return ""
    keys = list(rows[0])
    buf = io.StringIO()
    buf.write(",".join(keys) + "\n")
    for r in rows:
        buf.write(",".join("" if r.get(k) is None else (str(int(r[k])) if isinstance(r[k], bool)
                                                         else f"{r[k]}") for k in keys) + "\n")
    return buf.getvalue()


def summary_markdown(rows: Sequence[dict[str, Any]],
                     keys: Sequence[str] = ("scenario", "vx", "controller", "stable",
                                            "max_sideslip_rad", "yaw_rate_rms_error",
                                            "time_outside_plant_region_s",
                                            "time_outside_basin_s", "min_basin_margin",
                                            "longest_wheel_lock_s", "brake_shortfall_Nms",
                                            "path_deviation_m", "failed_steps",
                                            "sideslip_estimate_error_max_rad",
                                            "mu_found_after_s",
                                            "deadline_misses",
                                            "solve_time_ms_median", "solve_time_ms_p99",
                                            "solve_time_ms_max")
                     ) -> str:
    """A Markdown table of the chosen columns (units in the header)."""
    units = {"vx": "vx [m/s]", "max_sideslip_rad": "max abs sideslip [rad]",
             "yaw_rate_rms_error": "yaw-rate rms error [rad/s]",
             "time_outside_controller_bound_s": "time beyond the controller's bound [s]",
             "time_outside_plant_region_s": "time outside the plant's region [s]",
             "time_outside_basin_s": "time outside the basin [s]",
             "min_basin_margin": "min Lyapunov margin [-]",
             "longest_wheel_lock_s": "longest wheel lock [s]",
             "brake_shortfall_Nms": "brake shortfall [N m s]",
             "path_deviation_m": "path deviation [m]", "max_slack": "max slack [rad]",
             "solve_time_ms_median": "step time median [ms]",
             "solve_time_ms_p99": "step time p99 [ms]", "solve_time_ms_max": "step time max [ms]",
             "failed_steps": "fallback steps", "deadline_misses": "deadline misses",
             "iterate_steps": "iterate steps",
             "yaw_rate_ratio_1s": "yaw-rate ratio 1.0 s", "yaw_rate_ratio_175s":
             "yaw-rate ratio 1.75 s", "lateral_displacement_m": "lateral displacement [m]",
             "stopping_distance_m": "stopping distance [m]",
             "braking_distance_m": "braking distance [m]",
             "plant_mu": "road mu", "belief_mu": "controller mu",
             "sideslip_estimate_error_max_rad": "sideslip estimate max error [rad]",
             "mu_found_after_s": "mu found after [s]"}
    head = "| " + " | ".join(units.get(k, k) for k in keys) + " |"
    sep = "|" + "|".join("---" for _ in keys) + "|"
    lines = [head, sep]
    for r in rows:
        lines.append("| " + " | ".join(_fmt(r.get(k)) for k in keys) + " |")
    return "\n".join(lines) + "\n"


def controller_table(rows: Sequence[dict[str, Any]]) -> list[dict[str, Any]]:
    """One row per controller over its runs (summary rows, :func:`summary_rows`), in the
    order they first appear: ``runs``, ``stable`` (how many), the largest
    ``max_sideslip_rad``, the mean ``stopping_distance_m`` over the runs that stopped (and
    how many did: ``stopped``), the mean ``braking_distance_m``, the mean
    ``yaw_rate_rms_error``, the total ``time_outside_plant_region_s``,
    ``time_outside_basin_s`` and ``brake_shortfall_Nms``, the smallest
    ``min_basin_margin``, the total ``deadline_misses`` and their share of all the
    runs' ``control_steps`` (``deadline_miss_share``), and the step time's median of the
    runs' medians, the largest p99 and the largest max [ms]."""
    order: list[str] = []
    by: dict[str, list[dict[str, Any]]] = {}
    for r in rows:
        if r["controller"] not in by:
            order.append(r["controller"])
            by[r["controller"]] = []
        by[r["controller"]].append(r)
    out = []
    for c in order:
        rs = by[c]

        def vals(k: str, rs: list[dict[str, Any]] = rs) -> list[float]:
            return [float(r[k]) for r in rs if r.get(k) is not None]

        def mean(k: str) -> float | None:
            v = vals(k)
            return sum(v) / len(v) if v else None

        def top(k: str) -> float | None:
            v = vals(k)
            return max(v) if v else None

        steps = sum(int(r.get("control_steps") or 0) for r in rs)
        misses = sum(int(r.get("deadline_misses") or 0) for r in rs)
        med = sorted(vals("solve_time_ms_median"))
        out.append({"controller": c, "runs": len(rs),
                    "stable": sum(bool(r["stable"]) for r in rs),
                    "max_sideslip_rad": top("max_sideslip_rad"),
                    "stopping_distance_m": mean("stopping_distance_m"),
                    "stopped": len(vals("stopping_distance_m")),
                    "braking_distance_m": mean("braking_distance_m"),
                    "yaw_rate_rms_error": mean("yaw_rate_rms_error"),
                    "time_outside_plant_region_s": sum(vals("time_outside_plant_region_s")),
                    "time_outside_basin_s": sum(vals("time_outside_basin_s")),
                    "min_basin_margin": (min(vals("min_basin_margin"))
                                         if vals("min_basin_margin") else None),
                    "brake_shortfall_Nms": sum(vals("brake_shortfall_Nms")),
                    "deadline_misses": misses,
                    "deadline_miss_share": (misses / steps if steps else 0.0),
                    "solve_time_ms_median": med[len(med) // 2] if med else None,
                    "solve_time_ms_p99": top("solve_time_ms_p99"),
                    "solve_time_ms_max": top("solve_time_ms_max")})
    return out


def controller_markdown(rows: Sequence[dict[str, Any]]) -> str:
    """:func:`controller_table` as Markdown (units in the header; the braking distance, from
    the driver's first braking to the end of the run: the scenarios' 200-300 N m stop no car
    within their 8 s, so the stopping distance is in the table's data only)."""
    tab = controller_table(rows)
    keys = ["controller", "stable", "max_sideslip_rad", "braking_distance_m",
            "yaw_rate_rms_error", "time_outside_plant_region_s", "time_outside_basin_s",
            "brake_shortfall_Nms", "deadline_misses", "solve_time_ms_median",
            "solve_time_ms_p99", "solve_time_ms_max"]
    head = ["controller", "stable runs", "max abs sideslip [rad]",
            "mean braking distance [m]",
            "mean yaw-rate rms error [rad/s]", "time outside the plant's region [s]",
            "time outside the basin [s]", "brake shortfall [N m s]", "deadline misses",
            "step time median [ms]",
            "step time p99 [ms]", "step time max [ms]"]
    lines = ["| " + " | ".join(head) + " |", "|" + "|".join("---" for _ in head) + "|"]
    for r in tab:
        cells = []
        for k in keys:
            v = r[k]
            if k == "stable":
                cells.append(f"{v}/{r['runs']}")
            elif k == "deadline_misses":
                cells.append(f"{v} ({100 * r['deadline_miss_share']:.2g} %)")
            else:
                cells.append(_fmt(v))
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def mismatch_study(scenario_name: str, vx: float, controllers: Sequence[str] = ("ltv", "nmpc"),
                   plant_mus: Sequence[float] = (0.9, 0.8, 0.7), vehicle: Vehicle | None = None,
                   settings: MPCSettings | None = None,
                   bound_settings: BoundSettings | None = None, *,
                   cache: bool | str | Path = True, executor: Any = None,
                   progress: bool = False, run: RunSettings | None = None,
                   table_settings: Any = None) -> list[dict[str, Any]]:
    """Road mismatch: the plant at each ``plant_mus``; the controller believing the
    vehicle's own mu (1.0 by default), and believing the plant's mu. One row per run with
    ``controller``, ``belief`` (``"nominal"`` / ``"matched"``), ``plant_mu``, ``belief_mu``,
    ``stable``, ``max_sideslip_rad``, ``time_outside_controller_bound_s`` (the controller's
    bound), ``time_outside_plant_region_s`` (the plant's true region)."""
    vehicle = vehicle_arg(vehicle)
    st = typed(settings, MPCSettings, "settings", lambda: MPCSettings.default_for(vehicle))
    bs = _bound_settings(bound_settings, table_settings)
    run = typed(run, RunSettings, "run")
    nominal = controller_bound(vehicle, bs, run, cache=cache, executor=executor,
                               progress=progress)
    jobs = []
    tags = []
    for mu in plant_mus:
        plant = vehicle.with_values({"mu": float(mu)})
        pb = region_bound(plant, bs, cache=cache, executor=executor, progress=progress)
        mb = controller_bound(plant, bs, run, cache=cache, executor=executor,
                              progress=progress)
        for c in controllers:
            for belief, model, b in (("nominal", vehicle, nominal), ("matched", plant, mb)):
                jobs.append({"scenario": scenario_name, "vx": float(vx), "controller": c,
                             "vehicle": model.to_dict(), "plant_vehicle": plant.to_dict(),
                             "settings": st.to_dict(), "bound": b, "plant_bound": pb,
                             "run": run.to_dict()})
                tags.append((c, belief, float(mu), model.mu))
    out = parallel_map(run_one, jobs, executor, progress, desc="road mismatch")
    rows = []
    for (c, belief, mu, bmu), d in zip(tags, out, strict=True):
        m = d["metrics"]
        rows.append({"scenario": scenario_name, "vx": float(vx), "controller": c,
                     "belief": belief, "plant_mu": mu, "belief_mu": bmu,
                     "stable": m["stable"], "max_sideslip_rad": m["max_sideslip_rad"],
                     "time_outside_controller_bound_s": m["time_outside_controller_bound_s"],
                     "time_outside_plant_region_s": m["time_outside_plant_region_s"],
                     "longest_wheel_lock_s": m["longest_wheel_lock_s"],
                     "brake_shortfall_Nms": m["brake_shortfall_Nms"],
                     "yaw_rate_rms_error": m["yaw_rate_rms_error"],
                     "braking_distance_m": m["braking_distance_m"],
                     "stopping_distance_m": m["stopping_distance_m"]})
    return rows
