"""vehstab's continuation against AUTO-07p on the same model, side by side (issue 11).

Run by hand: ``python benchmarks/bench_auto.py``. Needs AUTO-07p (``apt-get install
auto-07p gfortran``) and the peer harness in ``../shared/peers/auto`` (or
``$VEHSTAB_AUTO_PEER``); without them it says so and exits 0. It runs AUTO's jobs (through
the harness's ``run.sh``, with its ``bench.auto`` copied and the stop box aligned with
vehstab's: ``|vy| <= 10`` m/s, a wheel reaching 0 rad/s ends a branch, Tb in [0, 800] N m,
``|delta| <= 0.3`` rad on the fold curve), then vehstab's same jobs in this process, and
prints times, points and ratios. It also checks that both locate the same fold (1e-6 N m),
so the comparison is of equal work. Figures go to BENCHMARKS.md.
"""

from __future__ import annotations

import json
import os
import platform
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
PEER = Path(os.environ.get("VEHSTAB_AUTO_PEER", HERE.parent.parent / "shared" / "peers" / "auto"))

ALIGN = {  # bench.auto's stop box -> vehstab's
    "STOP1 = {'Tbh': [-0.01, 8.01], 'wfo': [-110.0], 'wro': [-110.0], 'vyo': [-50.0, 50.0]}":
    "STOP1 = {'Tbh': [0.0, 8.0], 'wfo': [0.0], 'wro': [0.0], 'vyo': [-10.0, 10.0]}",
}


def run_auto() -> dict[str, dict] | None:
    if not (PEER / "run.sh").exists():
        print(f"AUTO-07p peer harness not found at {PEER}: skipped")
        return None
    if not Path(os.environ.get("AUTO_DIR", "/usr/lib/auto-07p")).is_dir():
        print("AUTO-07p is not installed (apt-get install auto-07p gfortran): skipped")
        return None
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp) / "auto"
        shutil.copytree(PEER, work)
        src = (work / "bench.auto").read_text()
        for old, new in ALIGN.items():
            if old not in src:
                raise SystemExit(f"bench.auto changed: cannot align its stop box ({old!r})")
            src = src.replace(old, new)
        (work / "bench.auto").write_text(src)
        res = subprocess.run(["sh", str(work / "run.sh")], capture_output=True, text=True)
    if res.returncode != 0:
        print(f"AUTO-07p run failed ({res.returncode}): {res.stderr.strip()[-300:]}")
        return None
    out = {}
    for line in res.stdout.splitlines():
        d = json.loads(line)
        out[d.get("run", "fold")] = d
    return out


def best_of(fn, reps: int = 3) -> tuple[float, object]:
    fn()  # builds, compiles and caches once
    best, res = np.inf, None
    for _ in range(reps):
        t0 = time.perf_counter()
        res = fn()
        best = min(best, time.perf_counter() - t0)
    return best, res


def main() -> None:
    auto = run_auto()
    from vehstab.models import paper_vehicle
    from vehstab.region import (
        bifurcation_diagram,
        continue_branch,
        solve_equilibrium,
        stability_region,
        vehicle_problem,
    )
    from vehstab.region.curves import trace_curve
    from vehstab.region.system import theta_vector

    veh = paper_vehicle()
    e0 = solve_equilibrium(30.0, 0.015, 300.0, veh)
    th = theta_vector(30.0, 0.015, 300.0, veh)
    prob = vehicle_problem(th, "Tb")

    def branch():
        return [continue_branch(prob, e0.z, 300.0, (0.0, 800.0), d) for d in (-1.0, 1.0)]

    t_br, (dn, up) = best_of(branch)
    fold = [s for s in dn.special_points if s.kind == "fold"][0]

    def curve():
        return trace_curve("fold", th, fold.z, 0.015, fold.value, (0.0, 800.0),
                           p1_range=(-0.3, 0.3))

    t_fc, fc = best_of(curve)
    t_diag, diag = best_of(lambda: bifurcation_diagram(30.0, 0.015, 300.0, "Tb", (0.0, 800.0),
                                                       veh), reps=2)
    t_reg, _ = best_of(lambda: stability_region(30.0, veh), reps=2)
    n_br = dn.n_points + up.n_points
    n_diag = sum(b.n_points for b in diag.branches)

    print(f"machine: {platform.machine()}, python {platform.python_version()}, "
          f"{os.cpu_count()} cores; {time.strftime('%Y-%m-%d')}")
    print(f"{'job':44s} {'AUTO-07p':>22s} {'vehstab':>22s} {'ratio':>14s}")

    def row(name: str, a_s: float | None, a_n: int | None, v_s: float, v_n: int | None
            ) -> None:
        a = f"{a_s * 1e3:8.1f} ms {a_n:5d} pts" if a_s is not None else "-"
        v = f"{v_s * 1e3:8.1f} ms {v_n:5d} pts" if v_n else f"{v_s * 1e3:8.1f} ms          "
        if a_s is not None:
            r = f"{v_s / a_s:5.2f}x job"
            r += f", {(v_s / v_n) / (a_s / a_n):5.2f}x pt" if v_n else "          "
        else:
            r = "-"
        print(f"{name:44s} {a:>22s} {v:>22s} {r:>24s}")

    if auto:
        a_br = auto["branch_Tb_down_vx30"]["wall_s"] + auto["branch_Tb_up_vx30"]["wall_s"]
        n_abr = auto["branch_Tb_down_vx30"]["points"] + auto["branch_Tb_up_vx30"]["points"]
        a_fc = auto["fold_curve_vx30_plus"]["wall_s"] + auto["fold_curve_vx30_minus"]["wall_s"]
        n_afc = auto["fold_curve_vx30_plus"]["points"] + auto["fold_curve_vx30_minus"]["points"]
        a_start = auto["start_delta_0_to_0.015"]["wall_s"]
    else:
        a_br = n_abr = a_fc = n_afc = a_start = None
    row("Tb branch at 30 m/s, delta 0.015 (both ways)", a_br, n_abr, t_br, n_br)
    row("fold curve at 30 m/s (both ways)", a_fc, n_afc, t_fc, fc.n_points)
    if auto:
        print(f"{'whole Tb diagram: AUTO start run + branches;':44s}")
    row("  vehstab bifurcation_diagram (5 seeds)", None if a_br is None else a_br + a_start,
        None if n_abr is None else n_abr + auto["start_delta_0_to_0.015"]["points"],
        t_diag, n_diag)
    row("region at 30 m/s vs AUTO's fold curve", a_fc, n_afc, t_reg, None)  # (no points)
    if auto:
        fa = auto["fold"]["fold_Tb"]
        print(f"fold at vx 30, delta 0.015: AUTO {fa:.8f} N m, vehstab {fold.value:.8f} N m, "
              f"difference {abs(fa - fold.value):.1e} N m "
              f"({'same fold' if abs(fa - fold.value) <= 1e-6 else 'DIFFERENT'}: AUTO prints 8 "
              "decimals)")
    print(f"vehstab stop reasons: branch {dn.stop_reason} / {up.stop_reason}; "
          f"fold curve {fc.stop_reason}")


if __name__ == "__main__":
    sys.exit(main())
