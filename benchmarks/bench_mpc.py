"""Per-step cost of the MPC controllers against do-mpc, on brake-in-turn at 40 m/s.

Run by hand: ``pip install ".[bench]" && python benchmarks/bench_mpc.py [--t-final 8]``.
Every controller runs the same closed loop (the nonlinear hybrid plant, 50 Hz) in this one
process, one after the other. Printed per controller: the step time (the whole
``step()``: linearisation, QP/NLP set-up and solve; first call excluded) as median, p90,
p99 and max, the share of steps over the 20 ms control period, fallbacks, non-converged
solves, and the task's stage cost summed over the plant's trajectory; then the ratios the
issue asks for against do-mpc.

do-mpc gets the same model (the CasADi expressions of :mod:`vehstab.models.dynamics`),
horizon, step, stage cost (its ``lterm`` and ``rterm``), bounds, scaling and the same
region constraint (the region table's CasADi function, as soft nonlinear constraints with
the same L1 weight), with its own defaults otherwise (orthogonal collocation, Ipopt with
MUMPS), and a second time with Ipopt's ``warm_start_init_point``. It cannot express input
rate limits (its ``rterm`` penalises the rates, and they do not bind in this scenario for
the vehstab controllers either: checked below).
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import platform
import sys
import time
import warnings

import numpy as np

from vehstab.models import paper_vehicle, vehicle_equations
from vehstab.models.actuators import ActuatorSettings
from vehstab.ocp import (
    LTVMPC,
    NMPC,
    MPCSettings,
    StepInfo,
    run_closed_loop,
    scenario,
    yaw_rate_reference,
)
from vehstab.ocp.closed_loop import RunSettings
from vehstab.ocp.task import DriverRequest, Fallback
from vehstab.region import region_bound


class DoMPCController:
    """The same NMPC written in do-mpc (benchmark only)."""

    def __init__(self, vehicle, table, settings: MPCSettings, warm: bool,
                 equal_options: bool = False) -> None:
        warnings.filterwarnings("ignore", module="do_mpc")
        import casadi as ca
        import do_mpc

        self.name = "do-mpc" + (" (warm start)" if warm else "")
        self.settings, self.vehicle, self.table = settings, vehicle, table
        self.n_fallbacks = 0
        self.n_nonconverged = 0
        st, W, lim = settings, settings.weights, settings.limits
        model = do_mpc.model.Model("continuous", "SX")
        names = ("vx", "vy", "r", "wf", "wr")
        xs = [model.set_variable("_x", n) for n in names]
        delta = model.set_variable("_u", "delta")
        tb = model.set_variable("_u", "Tb")
        r_ref = model.set_variable("_tvp", "r_ref")
        d_req = model.set_variable("_tvp", "delta_req")
        t_req = model.set_variable("_tvp", "Tb_req")
        p = ca.DM(vehicle.to_vector())
        e = vehicle_equations(*xs, delta, tb, p)
        for n, k in zip(names, ("dvx_noFI", "dvy", "dr", "dwf", "dwr"), strict=True):
            model.set_rhs(n, e[k])
        model.setup()
        mpc = do_mpc.controller.MPC(model)
        opts = {"ipopt.print_level": 0, "print_time": 0, "ipopt.sb": "yes",
                "ipopt.max_iter": 200}
        if warm:
            opts.update({"ipopt.warm_start_init_point": "yes",
                         "ipopt.warm_start_bound_push": 1e-8,
                         "ipopt.warm_start_mult_bound_push": 1e-8})
        if equal_options:  # vehstab's NMPC's own Ipopt options (ocp/transcription.py,
            # ocp/nmpc.py: the acceptable stop), without a deadline on either side
            opts.update({"ipopt.tol": settings.nlp_tol, "ipopt.acceptable_tol":
                         10 * settings.nlp_tol, "ipopt.mu_init": 1e-3,
                         "ipopt.mu_strategy": "adaptive",
                         "ipopt.max_iter": settings.nlp_max_iter,
                         "ipopt.linear_solver": "mumps"})
            if settings.nlp_acceptable_tol is not None:
                opts.update({"ipopt.acceptable_iter": 1,
                             "ipopt.acceptable_tol": settings.nlp_acceptable_tol,
                             "ipopt.acceptable_constr_viol_tol": 1e-5})
        mpc.set_param(n_horizon=st.horizon, t_step=st.dt, store_full_solution=False,
                      nlpsol_opts=opts)
        vx, vy, r = xs[0], xs[1], xs[2]
        beta = vy / ca.fmax(vx, 1.0)
        lterm = (((r - r_ref) / W.yaw_rate) ** 2 + (beta / W.sideslip) ** 2
                 + ((delta - d_req) / W.delta) ** 2 + ((tb - t_req) / W.tb) ** 2)
        mpc.set_objective(lterm=lterm, mterm=ca.DM(0))
        mpc.set_rterm(delta=1 / W.delta_rate**2, Tb=1 / W.tb_rate**2)
        mpc.bounds["lower", "_u", "delta"] = -lim.delta
        mpc.bounds["upper", "_u", "delta"] = lim.delta
        mpc.bounds["lower", "_u", "Tb"] = 0.0
        mpc.bounds["upper", "_u", "Tb"] = lim.tb_max
        mpc.bounds["lower", "_x", "vx"] = 0.5
        mpc.bounds["lower", "_x", "wf"] = 0.0
        mpc.bounds["lower", "_x", "wr"] = 0.0
        w = 30 / vehicle.Re
        for n, s in zip(names, (30.0, 1.0, 0.5, w, w), strict=True):
            mpc.scaling["_x", n] = s
        mpc.scaling["_u", "delta"] = lim.delta
        mpc.scaling["_u", "Tb"] = lim.tb_max
        fn = table.function()
        mpc.set_nl_cons("region_pos", delta - fn(vx, tb) + 1e-5, ub=0.0, soft_constraint=True,
                        penalty_term_cons=W.slack)
        mpc.set_nl_cons("region_neg", -delta - fn(vx, tb) + 1e-5, ub=0.0,
                        soft_constraint=True, penalty_term_cons=W.slack)
        self._tvp = mpc.get_tvp_template()
        zero = np.zeros(st.horizon)
        self._req = (zero, zero, zero)  # do-mpc calls the tvp function once at set-up
        mpc.set_tvp_fun(self._tvp_fun)
        mpc.setup()
        self.mpc = mpc
        self._first = True

    def _tvp_fun(self, t_now):
        d, tbq, rr = self._req
        for k in range(self.settings.horizon + 1):
            j = min(k, len(d) - 1)
            self._tvp["_tvp", k, "r_ref"] = rr[j]
            self._tvp["_tvp", k, "delta_req"] = d[j]
            self._tvp["_tvp", k, "Tb_req"] = tbq[j]
        return self._tvp

    def reset(self) -> None:
        self._first = True

    def step(self, t, x, request: DriverRequest):
        t0 = time.perf_counter()
        x = np.asarray(x, float)
        N = self.settings.horizon
        d, tbq = request.preview(N)
        self._req = (d, tbq, yaw_rate_reference(d, np.full(N, x[0]), self.vehicle))
        if self._first:
            self.mpc.x0 = x
            self.mpc.u0 = np.array([request.delta, request.Tb])
            self.mpc.set_initial_guess()
            self._first = False
        u = np.asarray(self.mpc.make_step(x.reshape(-1, 1)), float).ravel()
        ok = self.mpc.solver_stats["success"]
        if not ok:
            self.n_nonconverged += 1
        bound = float(self.table(x[0], u[1]))
        info = StepInfo(None, Fallback.NONE, bound, np.zeros(1), float(self._req[2][0]),
                        np.zeros(1), time.perf_counter() - t0, u[None, :])
        return u, info


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--t-final", type=float, default=8.0, help="scenario length [s]")
    ap.add_argument("--vx", type=float, default=40.0, help="initial speed [m/s]")
    ap.add_argument("--skip-dompc", action="store_true", help="vehstab controllers only")
    ap.add_argument("--only", nargs="+", help="run only controllers whose name contains one "
                                              "of these words")
    args = ap.parse_args()
    car = paper_vehicle()
    t0 = time.perf_counter()
    table = region_bound(car, progress=True)
    t_table = time.perf_counter() - t0
    sc = scenario("brake-in-turn", args.vx, car, args.t_final)
    # ideal runs (perfect information, commands that act at once): what do-mpc's NMPC is
    # given too; the realistic run's cost against this one is in bench_realcar.py
    # no deadline here: do-mpc has none, the comparison is of speed and cost at equal
    # options (bench_realtime.py measures the deadlines)
    st = MPCSettings(actuators=ActuatorSettings.none(), deadline_ms=float("inf"))
    rep = dataclasses.replace
    # the converse: vehstab's NMPC given Ipopt's defaults, as do-mpc runs them (tol 1e-8,
    # monotone barrier from mu 0.1, no warm start of the point, 15 acceptable iterations)
    dompc_opts = rep(st, nlp_tol=1e-8, nlp_acceptable_tol=None, solver_options={"ipopt": {
        "mu_strategy": "monotone", "mu_init": 0.1, "warm_start_init_point": "no",
        "acceptable_tol": 1e-6}})
    runs = [("LTV-MPC, OSQP", lambda: LTVMPC(car, table, st)),
            ("LTV-MPC, piqp", lambda: LTVMPC(car, table, rep(st, qp="piqp"))),
            ("NMPC, Ipopt (Gauss-Newton)", lambda: NMPC(car, table, st)),
            ("NMPC, Ipopt (GN, expanded SX)", lambda: NMPC(car, table, rep(
                st, nlp_functions="expanded"))),
            ("NMPC, Ipopt (GN, interpreted)", lambda: NMPC(car, table, rep(
                st, nlp_functions="interpreted"))),
            ("NMPC, Ipopt (exact Hessian)", lambda: NMPC(car, table,
                                                           rep(st, hessian="exact"))),
            ("NMPC, SQP + piqp", lambda: NMPC(car, table, rep(st, nlp="sqp"))),
            ("NMPC, do-mpc's Ipopt options", lambda: NMPC(car, table, dompc_opts))]
    if not args.skip_dompc:
        try:
            import do_mpc  # noqa: F401

            runs += [("do-mpc, defaults", lambda: DoMPCController(car, table, st, False)),
                     ("do-mpc, warm_start_init_point",
                      lambda: DoMPCController(car, table, st, True)),
                     ("do-mpc, vehstab's Ipopt options",
                      lambda: DoMPCController(car, table, st, True, equal_options=True))]
        except ImportError:
            print("do-mpc is not installed (pip install '.[bench]'): skipped", file=sys.stderr)
    if args.only:
        runs = [r for r in runs if any(w.lower() in r[0].lower() for w in args.only)]
    print(f"machine: {platform.machine()}, {os.cpu_count()} cores, python "
          f"{platform.python_version()}; region table {t_table:.1f} s "
          f"({'cache' if t_table < 5 else 'computed'})")
    print(f"scenario: brake-in-turn at {args.vx:g} m/s, {args.t_final:g} s, 50 Hz, horizon "
          f"{st.horizon}")
    hdr = (f"{'controller':32s} {'first s':>8s} {'median':>8s} {'p90':>8s} {'p99':>8s} "
           f"{'max':>8s} {'>20ms':>6s} {'fallb':>5s} {'nonconv':>7s} {'stable':>6s} "
           f"{'cost':>9s} {'rate hit':>8s}")
    print(hdr)
    print("-" * len(hdr))
    res = {}
    for name, make in runs:
        tb = time.perf_counter()
        ctrl = make()
        build = time.perf_counter() - tb
        r = run_closed_loop(sc, ctrl, car, bound=table, run=RunSettings.ideal())
        m = r.metrics
        stt = r.solve_time_s[1:-1] * 1e3
        du = np.abs(np.diff(r.u[:, 0])) / st.dt
        dT = np.abs(np.diff(r.u[:, 1])) / st.dt
        rate_hit = int(np.sum((du >= 0.999 * st.limits.delta_rate) |
                              (dT >= 0.999 * st.limits.tb_rate)))
        over = float(np.mean(stt > 20.0))
        res[name] = (np.median(stt), np.percentile(stt, 99), m["stage_cost"])
        first = build + float(r.solve_time_s[0])  # construction + first step (NLP set-up)
        print(f"{name:32s} {first:8.2f} {np.median(stt):8.2f} {np.percentile(stt, 90):8.2f} "
              f"{np.percentile(stt, 99):8.2f} {np.max(stt):8.2f} {over:6.1%} "
              f"{m['failed_steps']:5d} {m['nonconverged_solves']:7d} "
              f"{'yes' if m['stable'] else 'no':>6s} {m['stage_cost']:9.2f} {rate_hit:8d}",
              flush=True)
    if "do-mpc, defaults" in res and "do-mpc, warm_start_init_point" in res:
        d0, dw = res["do-mpc, defaults"], res["do-mpc, warm_start_init_point"]
        lt, nm = res["LTV-MPC, OSQP"], res["NMPC, Ipopt (Gauss-Newton)"]
        print()
        print(f"LTV-MPC (OSQP) median / do-mpc default median:  {lt[0] / d0[0]:.3f} "
              f"(floor <= 0.1)")
        print(f"LTV-MPC (OSQP) p99 / its median:                {lt[1] / lt[0]:.2f} "
              f"(floor <= 3)")
        print(f"do-mpc warm median / NMPC median:               {dw[0] / nm[0]:.1f}x "
              f"(floor >= 5x)")
        print(f"NMPC closed-loop cost / do-mpc warm cost:       {nm[2] / dw[2]:.4f} "
              f"(floor: at most 1.02)")
        de = res.get("do-mpc, vehstab's Ipopt options")
        if de is not None:
            print(f"do-mpc with vehstab's Ipopt options median / NMPC median: "
                  f"{de[0] / nm[0]:.1f}x, cost ratio NMPC / do-mpc {nm[2] / de[2]:.4f}")
        nd = res.get("NMPC, do-mpc's Ipopt options")
        if nd is not None:
            print(f"do-mpc defaults median / NMPC with do-mpc's Ipopt options median: "
                  f"{d0[0] / nd[0]:.1f}x, cost ratio NMPC / do-mpc {nd[2] / d0[2]:.4f}")
        ex = res.get("NMPC, Ipopt (GN, expanded SX)")
        if ex is not None:
            print(f"NMPC expanded SX median / compiled stages median: {ex[0] / nm[0]:.2f}x, "
                  f"cost ratio {nm[2] / ex[2]:.7f}")


if __name__ == "__main__":
    main()
