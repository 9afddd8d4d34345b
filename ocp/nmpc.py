"""NMPC: the same task and constraints as the LTV-MPC on the nonlinear model.

Multiple shooting (:class:`~vehstab.ocp.transcription.MultipleShootingOCP`) over the 5-state
model discretised by RK4 with sub-steps for the lowest speed of the horizon (one NLP per
sub-step count, built on first use), the smooth region constraint
``|delta_k| <= delta_max(vx_k, Tb_k)`` as a CasADi expression of the region's bound with an
exact L1 slack, Ipopt warm-started from the shifted previous solution (or CasADi's SQP
method with a QP back-end). By default the NLP is built from one compiled stage Function
mapped over the horizon (:meth:`MultipleShootingOCP.build_stagewise`, Gauss-Newton
Hessian; 1.9x faster than the expanded SX graph at the same solution); the exact Hessian
and collocation use the expanded graph (:attr:`MPCSettings.nlp_functions`).
If the solver does not converge within its iteration cap the
controller falls back to the shifted previous plan, then to a safe input, and counts it.
"""

from __future__ import annotations

import time
from typing import Any

import casadi as ca
import numpy as np

from vehstab.models import ModelForm, Vehicle
from vehstab.region.bound import REGION_TOL, RegionBound, clip_to_bound, held_bound

from .discretize import collocation_step, substeps
from .prediction import Prediction
from .safety import (
    _MU,
    SAFE_SHARE,
    band_for,
    belief_of,
    brake_cap,
    cap_road,
    controller_arguments,
    fallback_input,
    injected_outcome,
    step_inputs,
)
from .task import Belief, DriverRequest, Fallback, MPCSettings, StepInfo, yaw_rate_reference
from .transcription import MultipleShootingOCP, OCPSolver

__all__ = ["NMPC"]



class NMPC:
    """Region-constrained NMPC (see the module docstring).

    Parameters
    ----------
    vehicle : Vehicle, optional
        The controller's model (its belief).
    bound : RegionBound, optional
        The region's bound; required when ``settings.region`` is true.
    settings : MPCSettings, optional
    table : RegionBound, optional
        Deprecated name of ``bound``.
    """

    name = "nmpc"

    def __init__(self, vehicle: Vehicle | None = None, bound: RegionBound | None = None,
                 settings: MPCSettings | None = None, *, table: Any = None) -> None:
        self.vehicle, self.bound, self.settings = controller_arguments(vehicle, bound, settings,
                                                                       "NMPC", table)
        self.p = self.vehicle.to_vector()
        self.pred = Prediction(self.settings)  # the car behind its actuators, dead time
        self._np = self.p.size
        self._solvers: dict[int, OCPSolver] = {}
        self._active: int | None = None
        self.n_fallbacks = 0
        self.n_nonconverged = 0
        self._plan_u: np.ndarray | None = None
        self._plan_age = 0  # steps since the plan was solved (the fallback's reach)
        self._plan_x: np.ndarray | None = None
        self._u_prev: np.ndarray | None = None

    def reset(self) -> None:
        self._plan_u = self._plan_x = self._u_prev = None
        self._plan_age = 0
        self.pred.reset()
        self.n_fallbacks = self.n_nonconverged = 0
        for s in self._solvers.values():
            s.reset()

    # ----------------------------------------------------------------- the NLP
    def build(self, n_sub: int) -> OCPSolver:
        """The NLP for ``n_sub`` RK4 sub-steps (cached)."""
        if n_sub in self._solvers:
            return self._solvers[n_sub]
        st, N, lim, W = self.settings, self.settings.horizon, self.settings.limits, \
            self.settings.weights
        if st.discretization == "collocation":
            if self.pred.lagged:
                raise ValueError("MPCSettings.discretization = 'collocation' models no "
                                 "actuator lags: use actuators=ActuatorSettings.none()")
            F = collocation_step(ModelForm.ORIGINAL, float(st.dt))
        else:
            F = self.pred.step_function(n_sub)
        region = bool(st.region and self.bound is not None)
        F = self._with_region_parameters(F, region)
        nx = self.pred.nx
        w = 30.0 / self.vehicle.Re
        xscale = [30.0, 1.0, 0.5, w, w] + ([lim.delta, lim.tb_max] if self.pred.lagged else [])
        ocp = MultipleShootingOCP(F, N, x_scale=xscale, u_scale=[lim.delta, lim.tb_max])
        r_ref = ocp.parameter("r_ref", N)
        d_req = ocp.parameter("delta_req", N)
        t_req = ocp.parameter("Tb_req", N)

        def residuals(x: Any, u: Any, k: int) -> Any:
            xn = ocp.x(k + 1)  # cost on the state at the end of the stage
            beta = xn[1] / ca.fmax(xn[0], 1.0)
            prev = ocp.u(k - 1) if k > 0 else ocp.u_prev
            du = u - prev
            return ca.vertcat((xn[2] - r_ref[k]) / W.yaw_rate, beta / W.sideslip,
                              (u[0] - d_req[k]) / W.delta, (u[1] - t_req[k]) / W.tb,
                              du[0] / W.delta_rate, du[1] / W.tb_rate)

        ocp.bounds(u_lb=[-lim.delta, 0.0], u_ub=[lim.delta, lim.tb_max],
                   x_lb=[0.5, -np.inf, -np.inf, 0.0, 0.0] + ([-np.inf, 0.0] if nx == 7 else []))
        kind = "ipopt" if st.nlp == "ipopt" else "sqp"
        if self.stagewise:
            stage = self._stage_function(F, ocp.xs, ocp.us, region)
            solver = ocp.build_stagewise(
                stage, ("r_ref", "delta_req", "Tb_req"),
                np.r_[np.zeros(nx), -np.r_[lim.delta_rate, lim.tb_rate] * st.dt / ocp.us,
                      np.full(2 if region else 0, -np.inf)],
                np.r_[np.zeros(nx), np.r_[lim.delta_rate, lim.tb_rate] * st.dt / ocp.us,
                      np.zeros(2 if region else 0)],
                kind, dict(st.solver_options), max_iter=st.nlp_max_iter,
                tol=max(st.nlp_tol, 1e-10), qp="piqp", slack_weight=W.slack,
                n_soft=1 if region else 0, compiled=st.nlp_functions != "interpreted")
            self._solvers[n_sub] = solver
            return solver
        ocp.least_squares(residuals)
        ocp.rate_limit([lim.delta_rate * st.dt, lim.tb_rate * st.dt])
        if region:
            fn = self._region_function(ocp.p)
            # |delta| <= delta_max, as two smooth inequalities; slack costs W.slack per rad
            ocp.path_constraint(lambda x, u, k: ca.vertcat(
                u[0] - fn(x[0], u[1]) + REGION_TOL, -u[0] - fn(x[0], u[1]) + REGION_TOL),
                -np.inf, 0.0, soft=W.slack)
        opts: dict[str, Any] = {"expand": True}  # SX graph: 2-3x faster than MX here
        opts.update(st.solver_options)
        solver = ocp.build(kind, opts, max_iter=st.nlp_max_iter,
                           tol=max(st.nlp_tol, 1e-10), qp="piqp",
                           hessian=st.hessian)
        self._solvers[n_sub] = solver
        return solver

    def _stage_function(self, F: ca.Function, xs: np.ndarray, us: np.ndarray,
                        region: bool) -> ca.Function:
        """One stage of the NLP for :meth:`MultipleShootingOCP.build_stagewise`: the
        dynamics defect, the rate rows and the region rows, and the task's residuals, the
        same formulas as the expanded build (tested equal)."""
        W = self.settings.weights
        nx = F.size1_in(0)
        x, xn = ca.SX.sym("x", nx), ca.SX.sym("x_next", nx)
        u, up = ca.SX.sym("u", 2), ca.SX.sym("u_prev", 2)
        p, q = ca.SX.sym("p", F.size1_in(2)), ca.SX.sym("q", 3)
        s = ca.SX.sym("s", 1 if region else 0)
        X, Uu, Xn, Up = x * xs, u * us, xn * xs, up * us
        g = [xn - F(X, Uu, p) / xs, u - up]
        if region:
            dmax = self._region_function(p)(X[0], Uu[1])
            g.append(ca.vertcat(Uu[0] - dmax + REGION_TOL - s, -Uu[0] - dmax + REGION_TOL - s))
        beta = Xn[1] / ca.fmax(Xn[0], 1.0)
        du = Uu - Up
        r = ca.vertcat((Xn[2] - q[0]) / W.yaw_rate, beta / W.sideslip,
                       (Uu[0] - q[1]) / W.delta, (Uu[1] - q[2]) / W.tb,
                       du[0] / W.delta_rate, du[1] / W.tb_rate)
        return ca.Function(f"nmpc_stage_{F.name()}", [x, u, xn, up, p, q, s],
                           [ca.vertcat(*g), r], ["x", "u", "x_next", "u_prev", "p", "q", "s"],
                           ["g", "r"])

    def _with_region_parameters(self, F: ca.Function, region: bool) -> ca.Function:
        """``F`` taking the extended parameters ``(model p, region grid values, margin)``:
        the region's numbers are NLP parameters, so one NLP serves every road the
        controller may come to believe in."""
        if not (region and self._parametric):
            return F
        nE = self.bound.speeds.size * self.bound.tb.size
        x = ca.MX.sym("x", F.size1_in(0))
        u = ca.MX.sym("u", F.size1_in(1))
        pe = ca.MX.sym("p", self._np + nE + 1)
        return ca.Function(F.name(), [x, u, pe], [F(x, u, pe[:self._np])], ["x", "u", "p"],
                           ["x_next"])

    def _region_function(self, p: Any) -> Any:
        """``(vx, Tb) -> delta_max`` with the region's numbers taken from the extended
        parameters ``p`` (symbolic); a bound of one road is a constant Function."""
        if not self._parametric:
            return self.bound.function()
        f = self.bound.parametric_function()
        nE = self.bound.speeds.size * self.bound.tb.size
        E, m = p[self._np:self._np + nE], p[self._np + nE]
        return lambda vx, tb: f(vx, tb, E, m)

    def _parameters(self, band: Any) -> np.ndarray:
        """The NLP's parameters now: the model's (mu as believed) and, with the region,
        the grid values and margin of the bound over the believed roads."""
        if not (self.settings.region and self._parametric):
            return self.p
        E, m = self.bound.flat_values(band)
        return np.r_[self.p, E, m]

    @property
    def _parametric(self) -> bool:
        """Are the region's numbers NLP parameters (a bound over several roads)?"""
        return self.bound is not None and self.bound.mu.size > 1

    @property
    def stagewise(self) -> bool:
        """Is the NLP built from one stage Function (Gauss-Newton, RK4)?"""
        st = self.settings
        if st.nlp_functions == "auto":
            return st.hessian == "gauss-newton" and st.discretization == "rk4"
        return st.nlp_functions != "expanded"

    # ----------------------------------------------------------------- one step
    def step(self, t: float, x: Any, request: DriverRequest, belief: Belief | None = None
             ) -> tuple[np.ndarray, StepInfo]:
        """Command ``u = (delta [rad], Tb [N m])`` for state ``x`` at ``t`` [s], with what
        the controller is told beside it (``belief``; default its own model's road and its
        last command)."""
        t0 = time.perf_counter()
        st, N, lim = self.settings, self.settings.horizon, self.settings.limits
        d = self.pred.delay
        x, d_req, t_req, u_prev, vx_low = step_inputs(x, request, self._u_prev, st, d)
        mu, band_, actual = belief_of(belief, self.vehicle, u_prev)
        self.p[_MU] = mu
        band = band_for(self.bound, band_)
        # wheel-lock protection on the lowest road believed in
        cap, cap_now = brake_cap(x, np.r_[actual[0], u_prev[1]], self.vehicle, st,
                                 cap_road(self.bound, band_[0]))
        n_sub = substeps(st.dt, vx_low)
        x = self.pred.ahead(self.pred.state(x, actual), self.p, n_sub, u_prev)
        solver = self.build(n_sub)
        if self._active is not None and self._active != n_sub:
            solver.reset()
        self._active = n_sub
        vx_plan = (self._plan_x[1:, 0] if self._plan_x is not None
                   else np.full(N, x[0]))
        r_ref = yaw_rate_reference(d_req, vx_plan, self.vehicle, mu=mu)
        params = {"r_ref": r_ref, "delta_req": d_req, "Tb_req": t_req}
        guess = None
        if not solver.warm:
            ug = np.column_stack([np.clip(d_req, -lim.delta, lim.delta),
                                  np.clip(t_req, 0, min(lim.tb_max, cap))])
            ug[0, 1] = min(ug[0, 1], cap_now)
            if st.region and self.bound is not None:
                ug[:, 0] = clip_to_bound(self.bound, ug[:, 0], x[0], ug[:, 1], SAFE_SHARE,
                                         band)
            guess = (np.tile(x, (N + 1, 1)), ug)
        u_ub = np.tile([lim.delta, min(lim.tb_max, cap)], (N, 1))
        u_ub[0, 1] = min(u_ub[0, 1], cap_now)
        injected = injected_outcome(st, t)
        if injected is None:
            sol = solver.solve(x, self._parameters(band), u_prev, params, guess, u_ub=u_ub)
            outcome = sol.outcome
        else:
            sol, outcome = None, injected
        fallback = Fallback.NONE
        slack = np.zeros(N)
        if sol is not None and outcome.ok:
            self._plan_u, self._plan_x = sol.u.copy(), sol.x.copy()
            self._plan_age = 0
            u = sol.u[0].copy()
            if sol.slack.size:
                slack = np.max(sol.slack, axis=1)
        else:
            self.n_nonconverged += 1
            self.n_fallbacks += 1
            u, self._plan_u, fallback = fallback_input(self._plan_u, x, request, u_prev, st,
                                                       self.bound, self._plan_age, cap_now,
                                                       band)
            self._plan_age += 1
            solver.reset()
        u[0] = float(np.clip(u[0], -lim.delta, lim.delta))
        u[1] = float(np.clip(u[1], 0.0, min(lim.tb_max, cap_now)))
        self._u_prev = u.copy()
        self.pred.issued(u)
        delta_max = float(held_bound(self.bound, x[0], u[1], band)) \
            if (st.region and self.bound is not None) else float("nan")
        info = StepInfo(outcome, fallback, delta_max, np.maximum(slack, 0.0),
                        float(yaw_rate_reference(request.delta, x[0], self.vehicle,
                                                 mu=mu)),
                        np.zeros(N), time.perf_counter() - t0, self._plan_u.copy())
        return u, info
