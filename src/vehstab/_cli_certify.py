"""``vehstab certify``: interval certificates of the region's boundary points, and their
check from scratch."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

from vehstab._cli_common import (
    UserError,
    add_vehicle_args,
    agg,
    output_dir,
    positive,
    vehicle_from_args,
    workers_from_args,
)
from vehstab.core.io import dumps as _dumps

__all__ = ["COMMANDS"]


def _cmd_certify(args: argparse.Namespace) -> int:
    from vehstab.core.executor import process_pool, shut_down_after

    workers = workers_from_args(args)
    if args.check:
        from vehstab.region.certify import check_certificate

        path = Path(args.check)
        try:
            data = json.loads(path.read_text(encoding="utf-8"))
        except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
            raise UserError(f"--check {args.check}: cannot read a certificate ({e})") from None
        cert = data.get("certificate", data) if isinstance(data, dict) else None
        if not isinstance(cert, dict):
            raise UserError(f"--check {args.check}: not a vehstab certificate")
        n_inner = len((cert.get("inner") or {}).get("boxes", []))
        try:
            with shut_down_after(process_pool(workers, serial=n_inner < 200)) as ex:
                r = check_certificate(cert, executor=ex, workers=workers)
        except (KeyError, ValueError, TypeError) as e:
            raise UserError(f"--check {args.check}: {e}") from None
        if args.json:
            print(_dumps(r))
        else:
            print(f"{path}: {r['message']} ({r['reproven']} boundary and "
                  f"{r['inner_reproven']} inner boxes re-proven; model hash "
                  f"{'matches' if r['hash_ok'] else 'DIFFERS'})")
        return 0 if r["ok"] else 1
    agg()
    from vehstab.core.io import result_metadata, save_figure, write_json
    from vehstab.region import stability_region
    from vehstab.region.certify import certify_boundary
    from vehstab.region.inner import InnerSettings, certify_inner

    vehicle = vehicle_from_args(args)
    if not 1 <= args.stride <= 1000:
        raise UserError(f"--stride {args.stride} is outside the allowed range [1, 1000]")
    if not 0 <= args.inner_budget <= 86400:
        raise UserError(f"--inner-budget {args.inner_budget:g} is outside the allowed range "
                        "[0, 86400] s (0: no inner region)")
    dest = output_dir(args)
    region = stability_region(args.vx, vehicle)
    cert = certify_boundary(region, vehicle, stride=args.stride)
    cover = None
    if args.inner_budget > 0:
        try:
            st = InnerSettings(time_budget=args.inner_budget, tb_range=(
                None if args.inner_tb is None else tuple(args.inner_tb)))
        except ValueError as e:
            raise UserError(f"--inner-tb: {e}") from None
        with shut_down_after(process_pool(workers)) as ex:
            try:
                cover = certify_inner(region, vehicle, st, executor=ex, workers=workers)
            except ValueError as e:
                raise UserError(f"--inner-tb: {e}") from None
        cert["inner"] = cover.to_dict()
    with dest as out:
        meta = result_metadata(vehicle, command="certify", vx=args.vx, stride=args.stride,
                               inner_budget=args.inner_budget, workers=workers)
        write_json(out / "certificate.json", {"metadata": meta, "certificate": cert})
        save_figure(_figure(region, cert, cover), out / f"certify_vx{args.vx:g}.png")
    nothing = cert["proven"] + cert["failed"] == 0 and (cover is None or not cover.boxes)
    if nothing:  # nothing to prove is no certificate
        print(f"vehstab certify: the region at {args.vx:g} m/s has no traced fold or Hopf "
              "point on its boundary and no inner box was proven: nothing was certified",
              file=sys.stderr)
        return 1
    summary = {k: cert[k] for k in ("vx", "proven", "failed", "model_hash", "library",
                                    "library_version", "exclusion_zones")}
    if cover is not None:
        summary["inner"] = {k: getattr(cover, k) for k in (
            "certified_area", "traced_area", "fraction", "n_tests", "elapsed_s",
            "remaining_area")}
        summary["inner"].update(boxes=len(cover.boxes), status=cover.status.value)
    if args.json:
        print(_dumps(summary))
    else:
        print(f"vx = {args.vx:g} m/s: {cert['proven']} of {cert['proven'] + cert['failed']} "
              f"boundary boxes proven (python-flint {cert['library_version']})")
        for z in cert["exclusion_zones"]:
            print(f"  {z['kind'].replace('_', '-')} point at Tb = {z['Tb']:.2f} N m, delta = "
                  f"{z['delta']:.5f} rad: {z['unproven']} unproven point(s) within "
                  f"{z['radius']:.3g} (Tb / 100 N m, delta / 0.01 rad)")
        if cover is not None:
            print(f"inner region: {cover.message}")
        print(f"wrote {args.out}/certificate.json, certify_vx{args.vx:g}.png")
        if cert["failed"]:
            cov = cert.get("covered", 0)
            print(f"vehstab certify: {cert['failed']} boundary box(es) not proven (near a "
                  "cusp, a Bogdanov-Takens point or a kink: listed with proven = false)" +
                  (f"; {cov} of them at the lock point, proven by the lock margin"
                   if cov else ""), file=sys.stderr)
    return 0


def _figure(region: Any, cert: dict[str, Any], cover: Any = None) -> Any:
    import numpy as np
    from matplotlib.collections import PatchCollection
    from matplotlib.patches import Rectangle

    out = region.plot()
    ax = out.axes[0] if hasattr(out, "axes") and not hasattr(out, "plot") else out
    if cover is not None and cover.boxes:
        pats = [Rectangle((b.delta - b.half_width[0], b.Tb - b.half_width[1]),
                          2 * b.half_width[0], 2 * b.half_width[1]) for b in cover.boxes]
        ax.add_collection(PatchCollection(pats, facecolor="tab:green", edgecolor="none",
                                          alpha=0.45, zorder=0))
        ax.plot([], [], "s", color="tab:green", alpha=0.45,
                label=f"proven stable ({len(cover.boxes)} boxes, "
                      f"{100 * cover.fraction:.1f} % of the area)")
    lock_kinds = ("lock_point", "locked")
    locks = [b for b in cert["boxes"] if b["kind"] in lock_kinds]
    for b in locks:
        col = "tab:green" if b["proven"] else "tab:red"
        if b["kind"] == "locked":
            ax.plot([0.0, 0.0], [b["tb_lo"], b["tb_hi"]], "-", color=col, lw=3, alpha=0.6,
                    label="proven locked (no rolling state)" if b["proven"] else None)
        else:
            ax.plot([0.0], [b["Tb"]], "D", color=col, ms=5,
                    label="proven lock point" if b["proven"] else "lock point not proven")
    for ok, col, lab in ((True, "tab:green", "proven"), (False, "tab:red", "not proven")):
        pts = [b for b in cert["boxes"]
               if bool(b["proven"]) is ok and b["kind"] not in lock_kinds]
        if pts:
            d = np.array([0.5 * (b["x_lo"][4] + b["x_hi"][4]) for b in pts])
            t = np.array([b["Tb"] for b in pts])
            ax.plot(d, t, ".", color=col, ms=3, label=f"{lab} boundary points ({len(pts)})")
            ax.plot(-d, t, ".", color=col, ms=3)
    ax.legend(fontsize=8)
    ax.set_title(f"{ax.get_title()}: interval certificates")
    return ax.figure


def _register(sub: Any) -> None:
    p = sub.add_parser(
        "certify", help="interval certificates of the region's boundary and inside",
        description="Prove, in interval (ball) arithmetic on the model's own CasADi "
                    "Functions, that each fold and Hopf point of the region's traced "
                    "boundary at --vx is the one point of its kind in a small box "
                    "(Krawczyk on the augmented system), and cover the region's inside "
                    "with boxes of (steering, braking torque) in which every input has "
                    "exactly one nearby equilibrium and it is stable (parametric Krawczyk "
                    "and Routh-Hurwitz, adaptive bisection for --inner-budget seconds); "
                    "writes certificate.json (the boxes, what each proves, a hash of the "
                    "model and parameters, the library and its version) and a figure of "
                    "the boxes over the region. --check FILE re-proves a certificate from "
                    "scratch.",
        epilog="example:\n  vehstab certify --vx 30 --out out/cert\n"
               "  vehstab certify --check out/cert/certificate.json",
        formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--vx", type=positive("--vx"), default=30.0,
                   help="frozen speed [m/s] (default 30)")
    p.add_argument("--stride", type=int, default=1,
                   help="certify every N-th boundary point of each curve (default 1: all)")
    p.add_argument("--inner-budget", type=float, default=60.0, metavar="SECONDS",
                   help="seconds per worker to cover the inside with boxes proven stable "
                        "(default 60; 0: the boundary only)")
    p.add_argument("--inner-tb", type=float, nargs=2, default=None, metavar=("LO", "HI"),
                   help="braking torques [N m] of the inner cover (default the region's)")
    p.add_argument("--workers", type=int, default=0,
                   help="processes for the inner cover and --check (default: cores, max 4)")
    p.add_argument("--check", metavar="FILE", help="re-check a certificate instead")
    p.add_argument("--out", default="out", metavar="DIR", help="output folder (default out)")
    p.add_argument("--json", action="store_true", help="print a JSON summary")
    add_vehicle_args(p)
    p.set_defaults(func=_cmd_certify)


COMMANDS = [_register]
