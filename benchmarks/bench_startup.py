"""Start-up budgets of issue 11, measured against a bare ``import casadi`` in the same run.

Run by hand: ``python benchmarks/bench_startup.py [--runs N]``. Each command runs in a
fresh interpreter, best of N wall times; the ratio is against the best of N for
``python -c "import casadi"``. Budgets: ``import vehstab.models`` and ``import
vehstab.region`` within 1.5x; ``vehstab params`` and ``vehstab equilibria`` (all
equilibria in the box) within 2.5x. Figures go to BENCHMARKS.md. (Budgets are checked
here, not in a unit test: wall times depend on the machine.)
"""

from __future__ import annotations

import argparse
import os
import platform
import subprocess
import sys
import tempfile
import time

JOBS = [
    ("python -c 'import casadi'  [baseline]", [sys.executable, "-c", "import casadi"], None),
    ("import vehstab.models", [sys.executable, "-c", "import vehstab.models"], 1.5),
    ("import vehstab.region", [sys.executable, "-c", "import vehstab.region"], 1.5),
    ("from vehstab.region import find_equilibria",
     [sys.executable, "-c", "from vehstab.region import find_equilibria"], 1.5),
    ("vehstab params", [sys.executable, "-m", "vehstab", "params"], 2.5),
    ("vehstab equilibria --vx 30 --delta 0.015 --tb 322.56",
     [sys.executable, "-m", "vehstab", "equilibria", "--vx", "30", "--delta", "0.015",
      "--tb", "322.56"], 2.5),
]


def best_wall(cmd: list[str], runs: int) -> float:
    best = float("inf")
    with tempfile.TemporaryDirectory() as tmp:
        for _ in range(runs):
            t0 = time.perf_counter()
            subprocess.run(cmd, cwd=tmp, check=True, stdout=subprocess.DEVNULL,
                           stderr=subprocess.DEVNULL)
            best = min(best, time.perf_counter() - t0)
    return best


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--runs", type=int, default=5, help="runs per command (default 5)")
    args = ap.parse_args()
    print(f"machine: {platform.machine()}, python {platform.python_version()}, "
          f"{os.cpu_count()} cores; {time.strftime('%Y-%m-%d')}; best of {args.runs}")
    base = best_wall(JOBS[0][1], args.runs)
    print(f"{'command':56s} {'wall':>8s} {'ratio':>7s} {'budget':>7s}")
    failed = 0
    for name, cmd, budget in JOBS:
        t = best_wall(cmd, args.runs) if budget is not None else base
        ratio = t / base
        verdict = "" if budget is None else ("ok" if ratio <= budget else "OVER")
        failed += verdict == "OVER"
        print(f"{name:56s} {t:7.3f}s {ratio:6.2f}x {'' if budget is None else f'{budget:.1f}x':>7s}"
              f" {verdict}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
