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
)
from vehstab.core.io import dumps as _dumps

__all__ = ["COMMANDS"]


def _cmd_certify(args: argparse.Namespace) -> int:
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
        try:
            r = check_certificate(cert)
        except (KeyError, ValueError, TypeError) as e:
            raise UserError(f"--check {args.check}: {e}") from None
        if args.json:
            print(_dumps(r))
        else:
            print(f"{path}: {r['message']} ({r['reproven']} boxes re-proven; model hash "
                  f"{'matches' if r['hash_ok'] else 'DIFFERS'})")
        return 0 if r["ok"] else 1
    agg()
    from vehstab.core.io import result_metadata, save_figure, write_json
    from vehstab.region import stability_region
    from vehstab.region.certify import certify_boundary

    vehicle = vehicle_from_args(args)
    if not 1 <= args.stride <= 1000:
        raise UserError(f"--stride {args.stride} is outside the allowed range [1, 1000]")
    dest = output_dir(args)
    region = stability_region(args.vx, vehicle)
    cert = certify_boundary(region, vehicle, stride=args.stride)
    with dest as out:
        meta = result_metadata(vehicle, command="certify", vx=args.vx, stride=args.stride)
        write_json(out / "certificate.json", {"metadata": meta, "certificate": cert})
        save_figure(_figure(region, cert), out / f"certify_vx{args.vx:g}.png")
    if cert["proven"] + cert["failed"] == 0:  # nothing to prove is no certificate
        print(f"vehstab certify: the region at {args.vx:g} m/s has no traced fold or Hopf "
              "point on its boundary: nothing was certified (certificate.json is empty)",
              file=sys.stderr)
        return 1
    summary = {k: cert[k] for k in ("vx", "proven", "failed", "model_hash", "library",
                                    "library_version")}
    if args.json:
        print(_dumps(summary))
    else:
        print(f"vx = {args.vx:g} m/s: {cert['proven']} of {cert['proven'] + cert['failed']} "
              f"boundary points proven (python-flint {cert['library_version']}); wrote "
              f"{args.out}/certificate.json, certify_vx{args.vx:g}.png")
        if cert["failed"]:
            print(f"vehstab certify: {cert['failed']} point(s) not proven (near a cusp, a "
                  "Bogdanov-Takens point or a kink: listed with proven = false)",
                  file=sys.stderr)
    return 0


def _figure(region: Any, cert: dict[str, Any]) -> Any:
    import numpy as np

    out = region.plot()
    ax = out.axes[0] if hasattr(out, "axes") and not hasattr(out, "plot") else out
    for ok, col, lab in ((True, "tab:green", "proven"), (False, "tab:red", "not proven")):
        pts = [b for b in cert["boxes"] if bool(b["proven"]) is ok]
        if pts:
            d = np.array([0.5 * (b["x_lo"][4] + b["x_hi"][4]) for b in pts])
            t = np.array([b["Tb"] for b in pts])
            ax.plot(d, t, ".", color=col, ms=3, label=f"{lab} ({len(pts)})")
            ax.plot(-d, t, ".", color=col, ms=3)
    ax.legend(fontsize=8)
    ax.set_title(f"{ax.get_title()}: interval certificates of the boundary points")
    return ax.figure


def _register(sub: Any) -> None:
    p = sub.add_parser(
        "certify", help="interval certificates of the region's boundary points",
        description="Prove, in interval (ball) arithmetic on the model's own CasADi "
                    "Functions, that each fold and Hopf point of the region's traced "
                    "boundary at --vx is the one point of its kind in a small box "
                    "(Krawczyk on the augmented system); writes certificate.json (the "
                    "boxes, what each proves, a hash of the model and parameters, the "
                    "library and its version) and a figure. --check FILE re-proves a "
                    "certificate from scratch.",
        epilog="example:\n  vehstab certify --vx 30 --out out/cert\n"
               "  vehstab certify --check out/cert/certificate.json",
        formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--vx", type=positive("--vx"), default=30.0,
                   help="frozen speed [m/s] (default 30)")
    p.add_argument("--stride", type=int, default=1,
                   help="certify every N-th boundary point of each curve (default 1: all)")
    p.add_argument("--check", metavar="FILE", help="re-check a certificate instead")
    p.add_argument("--out", default="out", metavar="DIR", help="output folder (default out)")
    p.add_argument("--json", action="store_true", help="print a JSON summary")
    add_vehicle_args(p)
    p.set_defaults(func=_cmd_certify)


COMMANDS = [_register]
