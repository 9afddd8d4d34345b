"""Subcommands on equilibria, bifurcations and regions: ``equilibria``, ``bifurcation``,
``region``, ``phase``."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["COMMANDS"]


from vehstab._cli_common import (
    UserError,
    add_steering_ratio,
    add_vehicle_args,
    agg,
    angle,
    dask_client,
    output_dir,
    positive,
    positive_of,
    process_pool,
    shut_down_after,
    torque,
    validity_warnings,
    vehicle_from_args,
    workers_from_args,
)
from vehstab.core.io import dumps as _dumps


def _agg() -> None:
    agg()


def _vehicle_args(p: argparse.ArgumentParser) -> None:
    add_vehicle_args(p)


def _eq_dict(e: Any) -> dict[str, Any]:
    d = e.to_dict()
    keys = ("vx", "vy", "r", "wf", "wr", "residual", "stable", "type", "eigenvalues",
            "kappa_f", "kappa_r", "alpha_f", "alpha_r", "method")
    return {k: d[k] for k in keys}


def _cmd_equilibria(args: argparse.Namespace) -> int:
    from vehstab.region import find_equilibria

    vehicle = vehicle_from_args(args)
    validity_warnings(vehicle, args.delta, args.tb, "equilibria")
    eqs = find_equilibria(args.vx, args.delta, args.tb, vehicle)
    params = {"vx": args.vx, "delta": args.delta, "Tb": args.tb, "vehicle": vehicle.to_dict()}
    if args.json:
        print(_dumps({"equilibria": [_eq_dict(e) for e in eqs], "parameters": params}))
        return 0
    print(f"{len(eqs)} equilibria at vx = {args.vx:g} m/s, delta = {args.delta:g} rad, "
          f"Tb = {args.tb:g} N m")
    print(f"{'vy [m/s]':>10} {'r [rad/s]':>10} {'wf [rad/s]':>11} {'wr [rad/s]':>11} "
          f"{'residual':>9}  {'type':14} leading eigenvalue [1/s]")
    for e in eqs:
        lead = e.eigenvalues[0]
        print(f"{e.vy:10.5f} {e.r:10.5f} {e.wf:11.5f} {e.wr:11.5f} {e.residual:9.1e}  "
              f"{e.type.value:14} {lead.real:+.4f}{lead.imag:+.4f}j")
    return 0


def _cmd_bifurcation(args: argparse.Namespace) -> int:
    _agg()
    from vehstab.region import bifurcation_diagram, theta_index

    vehicle = vehicle_from_args(args)
    dest = output_dir(args)  # --out checked before any computation
    theta_index(args.param, vehicle)
    lo, hi = args.range
    if not lo < hi:
        raise UserError(f"--range needs LO < HI, got {lo:g} {hi:g}")
    vx, delta, tb = args.vx, args.delta, args.tb
    seed = {"vx": vx, "delta": delta, "Tb": tb}
    if args.param in seed:
        seed[args.param] = lo
    d = bifurcation_diagram(seed["vx"], seed["delta"], seed["Tb"], args.param, (lo, hi),
                            vehicle, n_seeds=args.n_seeds)
    with dest as out:
        _write_bifurcation(args, d, vehicle, out, lo, hi)
    out = Path(args.out)
    if args.json:
        print(_dumps(_bifurcation_summary(args, d)))
    else:
        print(f"{len(d.branches)} branches, {len(d.special_points)} special points; "
              f"wrote {out / 'bifurcation.png'}, branches.csv, special_points.csv, "
              "bifurcation.json")
        for s in d.special_points:
            print(f"  {s.kind:14s} {args.param} = {s.value:.10g}  vy = {s.z[0]:+.4f}  "
                  f"r = {s.z[1]:+.5f}")
    return 0


def _bifurcation_summary(args: argparse.Namespace, d: Any) -> dict[str, Any]:
    def sp_dict(s: Any) -> dict[str, Any]:
        vx_s = s.value if args.param == "vx" else d.theta[0]
        return {"kind": s.kind, "parameter": args.param, "value": s.value, "vx": float(vx_s),
                "vy": float(s.z[0]), "r": float(s.z[1]), "wf": float(s.z[2]),
                "wr": float(s.z[3]), "frequency": s.frequency,
                "eigenvalues": [[float(e.real), float(e.imag)] for e in s.eigenvalues]}

    # the bifurcations proper; box exits and neutral saddles (not bifurcations) apart
    main_kinds = ("fold", "hopf", "branch_point", "wheel_lock")
    return {"special_points": [sp_dict(s) for s in d.special_points if s.kind in main_kinds],
            "other_points": [sp_dict(s) for s in d.special_points if s.kind not in main_kinds],
            "branches": [{"n_points": b.n_points, "stop_reason": b.stop_reason,
                          "range": [float(b.lam.min()), float(b.lam.max())]}
                         for b in d.branches]}


def _write_bifurcation(args: argparse.Namespace, d: Any, vehicle: Any, out: Path, lo: float,
                       hi: float) -> None:
    from vehstab.core.io import atomic_write_text, result_metadata, save_figure, write_json

    summary = _bifurcation_summary(args, d)
    vx, delta, tb = args.vx, args.delta, args.tb
    lines = [f"branch,{args.param},vy,r,wf,wr,stable,max_real_eigenvalue"]
    for i, b in enumerate(d.branches):
        last = None
        for j in range(b.n_points):
            row = (f"{i},{b.lam[j]:.12g},{b.z[j, 0]:.12g},{b.z[j, 1]:.12g},"
                   f"{b.z[j, 2]:.12g},{b.z[j, 3]:.12g},{int(b.stable[j])},"
                   f"{b.eigenvalues[j].real.max():.9g}")
            if row != last:  # a branch's seed appears in both halves: once
                lines.append(row)
            last = row
    atomic_write_text(out / "branches.csv", "\n".join(lines) + "\n")
    sp_lines = [f"kind,{args.param},vy,r,wf,wr,frequency"]
    for s in d.special_points:
        sp_lines.append(f"{s.kind},{s.value:.12g},{s.z[0]:.12g},{s.z[1]:.12g},{s.z[2]:.12g},"
                        f"{s.z[3]:.12g},{s.frequency:.9g}")
    atomic_write_text(out / "special_points.csv", "\n".join(sp_lines) + "\n")
    meta = result_metadata(vehicle, command="bifurcation", param=args.param, range=[lo, hi],
                           vx=vx, delta=delta, Tb=tb, n_seeds=args.n_seeds)
    write_json(out / "bifurcation.json", {"metadata": meta, "diagram": d.to_dict(), **summary})
    fig = d.plot(state=args.state)
    save_figure(fig, out / "bifurcation.png")


def _cmd_phase(args: argparse.Namespace) -> int:
    _agg()
    from vehstab.core.io import result_metadata, save_figure, write_json
    from vehstab.region import phase_portrait

    vehicle = vehicle_from_args(args)
    dest = output_dir(args)  # --out checked before any computation
    for opt, (lo, hi) in (("--vy-range", args.vy_range), ("--r-range", args.r_range)):
        if not lo < hi:
            raise UserError(f"{opt} {lo:g} {hi:g}: LOW must be below HIGH")
    validity_warnings(vehicle, args.delta, args.tb, "phase")
    P = phase_portrait(args.vx, args.delta, args.tb, vehicle, vy_range=tuple(args.vy_range),
                       r_range=tuple(args.r_range))
    fig = P.plot()
    with dest as tmp:
        save_figure(fig, tmp / "phase.png")
        meta = result_metadata(vehicle, command="phase", vx=args.vx, delta=args.delta,
                               Tb=args.tb)
        write_json(tmp / "phase.json", {"metadata": meta, "portrait": P.to_dict()})
    out = Path(args.out)
    if args.json:
        print(_dumps({"equilibria": [_eq_dict(e) for e in P.equilibria],
                      "parameters": {"vx": args.vx, "delta": args.delta, "Tb": args.tb},
                      "files": ["phase.png", "phase.json"]}))
    else:
        print(f"wrote {out / 'phase.png'} and phase.json ({len(P.equilibria)} equilibria)")
    return 0


def _cmd_region(args: argparse.Namespace) -> int:
    _agg()
    from vehstab.core.io import save_figure
    from vehstab.region import RegionSettings, region_over_speed

    vehicle = vehicle_from_args(args)
    dest = output_dir(args)  # --out checked before any computation
    speeds = args.vx if args.vx else [float(v) for v in range(30, 51)]
    if any(v <= 0 for v in speeds):
        raise UserError("--vx: speeds must be > 0 m/s")
    if len(set(speeds)) != len(speeds):
        raise UserError(f"--vx: repeated speed in {speeds}")
    workers = workers_from_args(args)
    settings = RegionSettings(tb_range=_tb_range(args), delta_limit=args.delta_max,
                              n_tb=args.n_tb, components=args.components)
    fit = not args.no_fit and len(speeds) >= 2
    n_jobs = len(speeds) + (3 if fit else 0)
    if args.scheduler:
        ex = dask_client(args.scheduler)
    else:
        # spawned workers, like every other command's pool (fork cost 0.5 s less on the
        # quickstart, and inherits threads' locks)
        ex = process_pool(workers, serial=n_jobs <= 1)
    with shut_down_after(ex):  # a Dask client is closed, a pool shut down or stopped
        R = region_over_speed(speeds, vehicle, settings, executor=ex, progress=not args.json,
                              fit=fit)
    with dest as out:
        R.save(out / "region.json", command="region", speeds=list(speeds), workers=workers)
        for r in R.regions:
            r.to_csv(out / f"boundary_vx{r.vx:g}.csv")
        fig = R.plot("2d")
        save_figure(fig, out / "regions_2d.png")
        for r in (R.regions[0], R.regions[-1]) if len(R.regions) > 1 else R.regions:
            fig = r.plot()
            save_figure(fig, out / f"region_vx{r.vx:g}.png")
        if len(R.regions) > 1:
            fig = R.plot("3d")
            save_figure(fig, out / "region_3d.png")
        files = sorted(p.name for p in out.iterdir())
    out = Path(args.out)
    t0, t1, t2 = tbs = _table_torques(R.regions[0])
    summary = {
        "speeds": R.speeds.tolist(),
        "vehicle": getattr(vehicle, "name", "paper"),
        "area": [r.area for r in R.regions],
        "delta_max_at_Tb": {str(t): [_num(r.delta_max(t)) for r in R.regions]
                            for t in tbs},
        "fit": None if R.fit is None else {k: v for k, v in R.fit.to_dict().items()
                                           if k != "coef"},
        "files": files,
    }
    if args.json:
        print(_dumps(summary))
    else:
        print(f"stability regions at {len(R.regions)} speed(s) -> {out}/region.json, "
              f"boundary_vx*.csv, PNGs")
        heads = "".join(f" {'dmax@' + format(t, 'g'):>9}" for t in tbs)
        print(f"{'vx [m/s]':>9} {'area [rad N m]':>15}{heads}  [rad]")
        for r in R.regions:
            print(f"{r.vx:9g} {r.area:15.3f} {_fmt(r, t0)} {_fmt(r, t1)} {_fmt(r, t2)}")
        if any(r.kind_at(t) == "delta_limit" for r in R.regions for t in tbs):
            print("  * no bound up to the delta limit (kind delta_limit)")
        if R.fit is not None:
            f = R.fit
            print(f"fit on Tb in [{f.tb_domain[0]:g}, {f.tb_domain[1]:.1f}] N m: rms "
                  f"{f.rms:.2e} rad, max {f.max_error:.2e} rad; inner margin {f.margin:.2e} rad "
                  f"(validation at {', '.join(f'{v:g}' for v in f.validation_speeds)} m/s: "
                  f"worst {f.validation_max_violation:+.1e} rad)")
    failed = [(r.vx, m) for r in R.regions for m in r.failures]
    if failed:
        import sys

        print(f"vehstab region: {len(failed)} boundary piece(s) failed (results written, status "
              f"partial in region.json): {failed[0][1]}", file=sys.stderr)
        return 1
    return 0


def _tb_range(args: argparse.Namespace) -> tuple[float, float] | None:
    """``--tb-range``, or None: the vehicle family's default."""
    return None if args.tb_range is None else tuple(args.tb_range)


def _table_torques(region: Any) -> tuple[float, float, float]:
    """The three torques [N m] of the summary table: 0, 250 and 500 N m on the paper's
    range; on another range its start and the round torques nearest a quarter and a half
    of it."""
    lo, hi = region.settings.tb_range
    if (lo, hi) == (0.0, 900.0):
        return (0.0, 250.0, 500.0)
    step = 10 ** np.floor(np.log10(max(hi - lo, 1.0) / 4))
    return (lo, float(lo + np.round((hi - lo) / 4 / step) * step),
            float(lo + np.round((hi - lo) / 2 / step) * step))


def _num(x: Any) -> float | None:
    v = float(x)
    return None if v != v else v


def _fmt(r: Any, tb: float) -> str:
    """delta_max at ``tb`` for the table: '*' marks the delta limit (no bound), '-' a torque
    outside the computed range."""
    v = float(r.delta_max(tb))
    if v != v:
        return f"{'-':>9}"
    return f"{v:8.5f}*" if r.kind_at(tb) == "delta_limit" else f"{v:9.5f}"


def _cmd_sweep(args: argparse.Namespace) -> int:
    from vehstab.core.io import atomic_write_text
    from vehstab.region import RegionSettings, sweep

    vehicle = vehicle_from_args(args)
    dest = output_dir(args)  # --out checked before any computation
    grid: dict[str, list[float]] = {}
    for item in args.grid:
        if "=" not in item:
            raise UserError(f"--grid expects NAME=V1,V2,..., got {item!r}")
        name, vals = item.split("=", 1)
        if name.strip() in grid:
            raise UserError(f"--grid {name.strip()}: given twice (give one --grid per name)")
        try:
            grid[name.strip()] = [float(v) for v in vals.split(",") if v.strip()]
        except ValueError:
            raise UserError(f"--grid {name}: values must be numbers, got {vals!r}") from None
        if not grid[name.strip()]:
            raise UserError(f"--grid {name}: give at least one value")
    if args.vx and len(set(args.vx)) != len(args.vx):
        raise UserError(f"--vx: repeated speed in {args.vx}")
    if args.workers is not None and not 1 <= args.workers <= 64:
        raise UserError(f"--workers {args.workers} is outside the allowed range [1, 64]")
    settings = RegionSettings(tb_range=_tb_range(args), delta_limit=args.delta_max,
                              n_tb=args.n_tb)
    if not args.serial:
        try:
            import dask.distributed  # noqa: F401
        except ImportError:
            raise UserError("sweep on Dask needs the dask extra: pip install 'vehstab[dask]' "
                            "(or run it here with --serial)") from None
    kw: dict[str, Any] = {"executor": "serial"} if args.serial else {
        "address": args.scheduler, "n_workers": args.workers}
    res = sweep(grid, args.vx or [30.0, 40.0, 50.0], vehicle, settings, progress=not args.json,
                **kw)
    names = list(res.names)
    lines = [",".join([*names, "vx", "area"] + [f"delta_max_Tb{t:g}" for t in res.tb[::10]])]
    import itertools

    import numpy as np

    for idx in itertools.product(*[range(v.size) for v in res.values]):
        for k, v in enumerate(res.speeds):
            dm = res.delta_max[idx + (k,)][::10]
            cells = [f"{res.values[i][j]:g}" for i, j in enumerate(idx)] + [
                f"{v:g}", f"{res.area[idx + (k,)]:.6g}"] + [
                "" if np.isnan(d) else f"{d:.8g}" for d in dm]
            lines.append(",".join(cells))
    with dest as tmp:
        res.save(tmp / "sweep.json", vehicle)
        atomic_write_text(tmp / "sweep.csv", "\n".join(lines) + "\n")
    out = Path(args.out)
    if args.json:
        print(_dumps({"names": names, "values": [v.tolist() for v in res.values],
                      "speeds": res.speeds.tolist(), "area": res.area.tolist()}))
    else:
        print(f"{len(res.regions)} regions -> {out}/sweep.json, sweep.csv")
    return 0


def _register(sub: Any) -> None:

    p = sub.add_parser("equilibria", help="all equilibria of the equivalent system",
                       description="All equilibria of the frozen-speed equivalent system in "
                                   "the physical box, with residual, eigenvalues and type.")
    p.add_argument("--vx", type=positive("--vx"), required=True, help="speed [m/s]")
    p.add_argument("--delta", type=angle, required=True,
                   help="steering angle [rad] (or 1.5deg, 30hw)")
    p.add_argument("--tb", type=torque, required=True,
                   help="total braking torque [N m] (or 300Nm, 0.2g)")
    add_steering_ratio(p)
    p.add_argument("--json", action="store_true", help="print JSON")
    _vehicle_args(p)
    p.set_defaults(func=_cmd_equilibria)

    p = sub.add_parser("bifurcation", help="bifurcation diagram in one parameter",
                       description="Every branch of equilibria over a parameter range by "
                                   "pseudo-arclength continuation; folds, Hopf points, branch "
                                   "points and wheel lock located.")
    p.add_argument("--param", default="Tb",
                   help="continuation parameter: Tb, delta, vx or any --set name (default Tb)")
    p.add_argument("--range", type=float, nargs=2, metavar=("LO", "HI"), required=True,
                   help="range of the continuation parameter, in its unit (Tb [N m], delta "
                        "[rad], vx [m/s], or the --set name's)")
    p.add_argument("--vx", type=positive("--vx"), default=30.0, help="speed [m/s] (30)")
    p.add_argument("--delta", type=angle, default=0.015,
                   help="steering angle [rad] (0.015; or 0.86deg, 30hw)")
    p.add_argument("--tb", type=torque, default=0.0, help="braking torque [N m] (0; or 0.2g)")
    add_steering_ratio(p)
    p.add_argument("--n-seeds", type=int, default=5, help="parameter values seeding branches")
    p.add_argument("--state", default="vy", choices=("vy", "r", "wf", "wr"), help="plotted state")
    p.add_argument("--out", default="out", metavar="DIR", help="output folder (default out)")
    p.add_argument("--json", action="store_true", help="print special points and branches")
    _vehicle_args(p)
    p.set_defaults(func=_cmd_bifurcation)

    p = sub.add_parser("region", help="the stability region (the main job)",
                       description="Stability region connected to straight-line driving in "
                                   "(delta, Tb) at each speed, its boundary traced exactly, the "
                                   "3-D region over speed fitted; writes region.json, "
                                   "boundary_vx{speed}.csv and PNGs into --out.")
    p.add_argument("--vx", type=positive("--vx"), nargs="+",
                   help="speed(s) [m/s] (default 30 to 50 step 1)")
    p.add_argument("--tb-range", type=torque, nargs=2, default=None, metavar=("LO", "HI"),
                   help="braking torques [N m] (default 0 900 for the paper's car; 0 to "
                        "m R_w a_max for a CommonRoad car)")
    p.add_argument("--delta-max", type=positive_of(angle, "--delta-max"), default=0.2,
                   help="largest steering angle considered [rad] (default 0.2)")
    p.add_argument("--n-tb", type=int, default=19, help="first-loss scans per speed (19)")
    p.add_argument("--workers", type=int, default=0, help="processes (default: cores, max 4)")
    p.add_argument("--scheduler", metavar="ADDRESS",
                   help="run on an existing Dask cluster (tcp://host:port) instead of local "
                        "processes")
    p.add_argument("--components", action="store_true",
                   help="also search stable equilibria not connected to straight running")
    p.add_argument("--no-fit", action="store_true", help="skip the fit over speed")
    p.add_argument("--out", default="out", metavar="DIR", help="output folder (default out)")
    p.add_argument("--json", action="store_true", help="print a JSON summary")
    _vehicle_args(p)
    p.set_defaults(func=_cmd_region)

    p = sub.add_parser("sweep", help="stability regions over a grid of vehicle parameters",
                       description="Regions for every combination of --grid values and every "
                                   "speed, on Dask (a local cluster on loopback, or --scheduler)"
                                   "; writes sweep.json and sweep.csv.")
    p.add_argument("--grid", action="append", required=True, metavar="NAME=V1,V2,...",
                   help="a vehicle parameter and its values, e.g. --grid mu=0.8,1.0")
    p.add_argument("--vx", type=positive("--vx"), nargs="+", help="speeds [m/s] (30 40 50)")
    p.add_argument("--tb-range", type=torque, nargs=2, default=None, metavar=("LO", "HI"),
                   help="braking torques covered [N m] (default 0 900 for the paper's car; "
                        "0 to m R_w a_max for a CommonRoad car)")
    p.add_argument("--delta-max", type=positive_of(angle, "--delta-max"), default=0.2,
                   help="largest steering angle considered [rad] (default 0.2)")
    p.add_argument("--n-tb", type=int, default=19,
                   help="first-loss scans per speed, >= 2 (default 19)")
    p.add_argument("--scheduler", metavar="ADDRESS", help="an existing Dask scheduler")
    p.add_argument("--workers", type=int, default=2, help="local cluster workers (2)")
    p.add_argument("--serial", action="store_true", help="run here, without Dask")
    p.add_argument("--out", default="out", metavar="DIR", help="output folder (default out)")
    p.add_argument("--json", action="store_true", help="print a JSON summary")
    _vehicle_args(p)
    p.set_defaults(func=_cmd_sweep)

    p = sub.add_parser("phase", help="phase portrait in (vy, r)",
                       description="Phase portrait of the equivalent system in (vy, r) with "
                                   "its equilibria and trajectories; writes phase.png and "
                                   "phase.json into --out.")
    p.add_argument("--vx", type=positive("--vx"), default=30.0, help="speed [m/s] (default 30)")
    p.add_argument("--delta", type=angle, default=0.015,
                   help="steering angle [rad] (default 0.015)")
    p.add_argument("--tb", type=torque, default=400.0,
                   help="total braking torque [N m] (default 400)")
    p.add_argument("--vy-range", type=float, nargs=2, default=(-4.0, 4.0), metavar=("LO", "HI"),
                   help="lateral speed window [m/s] (default -4 4)")
    p.add_argument("--r-range", type=float, nargs=2, default=(-0.3, 0.3), metavar=("LO", "HI"),
                   help="yaw-rate window [rad/s] (default -0.3 0.3)")
    p.add_argument("--out", default="out", metavar="DIR", help="output folder (default out)")
    p.add_argument("--json", action="store_true",
                   help="print the equilibria (with eigenvalues and type) as JSON")
    add_steering_ratio(p)
    _vehicle_args(p)
    p.set_defaults(func=_cmd_phase)


COMMANDS = [_register]
