"""NMPC: the same task and constraints as the LTV-MPC on the nonlinear model.

Multiple shooting (:class:`~vehstab.ocp.transcription.MultipleShootingOCP`) over the 5-state
model discretised by RK4 with sub-steps for the lowest speed of the horizon (one NLP per
sub-step count, built on first use), the region constraint
``|delta_k| <= delta_max(vx_k, Tb_k)`` as a CasADi expression of the region's bound with an
exact L1 slack (the bound is bilinear on its grid, with kinks at the grid's nodes; by default
each kink along Tb is rounded below it, C1, and the rounding's curvature is in the Hessian:
:attr:`MPCSettings.region_rounding`), Ipopt warm-started from the shifted previous solution
(or CasADi's SQP method with a QP back-end). By default the NLP is built from one compiled
stage Function mapped over the horizon (:meth:`MultipleShootingOCP.build_stagewise`, Gauss-Newton
Hessian; 1.9x faster than the expanded SX graph at the same solution); the exact Hessian
and collocation use the expanded graph (:attr:`MPCSettings.nlp_functions`).
If the solver does not converge within its iteration cap the
controller falls back to the shifted previous plan, then to a safe input, and counts it.

The step's deadline (:attr:`MPCSettings.deadline_ms`) is Ipopt's ``max_wall_time``, less
:data:`DEADLINE_RESERVE_S` for the work around the solve and the iteration in flight when
the time runs out; stopped there, the controller applies the current iterate's first input
when it meets the limits, the rates and the region (:func:`~vehstab.ocp.safety.usable_iterate`),
else its fallback. sqpmethod has no time limit: a step that overran is counted, its answer
applied. A run's first solve is its initialisation: continued from its iterate until it
converges (:data:`WARMUP_ROUNDS`), neither timed nor counted.

Where the NLP is hard the deadline is what bounds the step: on the sine with dwell at 30 m/s
(6.5 A), from 0.14 s before the steer begins, when the horizon first sees a request four
times the region's bound, Ipopt on the bilinear bound (``region_rounding=0``) takes full
steps that cycle over the bound's kinks along Tb (``inf_du`` stays near 1e-2, the same with
the exact Hessian) and hits its 200-iteration cap without a deadline (266 ms a solve). The
rounded bound, the default, ends the cycling (at most 7 iterations a solve). With the
deadline the iterate is applied there (it meets the limits and the region).
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from typing import Any

import casadi as ca
import numpy as np

from vehstab.core.status import Status
from vehstab.models import ModelForm, Vehicle
from vehstab.models.family import family
from vehstab.region.bound import REGION_TOL, RegionBound, clip_to_bound, held_bound

from .discretize import collocation_step, substeps
from .prediction import Prediction
from .safety import (
    SAFE_SHARE,
    band_for,
    belief_of,
    brake_cap,
    cap_road,
    controller_arguments,
    fallback_input,
    injected_outcome,
    mu_index,
    step_inputs,
    usable_iterate,
)
from .task import Belief, DriverRequest, Fallback, MPCSettings, StepInfo, yaw_rate_reference
from .transcription import (
    MultipleShootingOCP,
    OCPSolver,
    StateConstraint,
    state_constraint_rows,
    terminal_flags,
)

__all__ = ["NMPC", "DEADLINE_RESERVE_S"]

#: Time [s] of the deadline kept from Ipopt's ``max_wall_time``: the step's work before and
#: after the solve (1.3 ms median, 2.6 ms max measured with the EKF and actuators) and the
#: iteration under way when the time is up (an Ipopt iteration takes about 2 ms here); at
#: most half the deadline.
DEADLINE_RESERVE_S = 0.003

#: Rise of the speed [m/s] a horizon allows for in the region's rows (vx grows only by the
#: yaw rate times the lateral speed, under 0.1 m/s over a horizon in the suite).
SPEED_RISE = 2.0

#: Share above the tyres' and the drag's deceleration (:func:`max_deceleration`) that the
#: region's rows allow for (the lateral speed times the yaw rate, ``vy r``, adds to
#: ``dvx/dt`` and is not bounded by the tyres; a plan that leaves the rows is refused).
DECEL_MARGIN = 2.0

#: Continuations of a run's first solve that its deadline stopped (the initialisation).
WARMUP_ROUNDS = 10


def max_deceleration(vehicle: Any, mu: float, vx: float, delta: float) -> float:
    """The largest ``-dvx/dt`` [m/s^2] the tyres and the drag give at speed ``vx`` [m/s] on
    the road ``mu`` with the steering within ``delta`` [rad], leaving out ``vy r``: both
    axles' longitudinal peaks and the front's lateral peak turned by the steering, ``mu (Dx_f
    + Dx_r + Dy_f sin delta)`` (:attr:`~vehstab.models.Vehicle.peak_forces`, upper bounds
    under load transfer), plus the model's drag ``Fwx(vx)`` (its output; none on
    CommonRoad's car), over the mass (the Magic Formula never exceeds its peak ``mu D``,
    combined slip only lowers it)."""
    from vehstab.models import OUTPUT_NAMES
    from vehstab.models.family import vehicle_model

    w = vx / vehicle.Re
    y = vehicle_model(vehicle, "original").outputs([vx, 0.0, 0.0, w, w], [0.0, 0.0],
                                                   vehicle.to_vector())
    fwx = float(np.asarray(y).ravel()[OUTPUT_NAMES.index("Fwx")])
    dxf, dxr, dyf, _ = vehicle.peak_forces
    tyres = mu * (dxf + dxr + dyf * np.sin(abs(delta)))
    return float((tyres + fwx) / vehicle.m)


class NMPC:
    """Region-constrained NMPC (see the module docstring).

    Parameters
    ----------
    vehicle : Vehicle, optional
        The controller's model (its belief).
    bound : RegionBound, optional
        The region's bound; required when ``settings.region`` is true.
    settings : MPCSettings, optional
    state_constraints : sequence of StateConstraint, optional
        Rows ``h(x, u, p) <= 0`` on the predicted states (path or terminal,
        :class:`~vehstab.ocp.transcription.StateConstraint`), relaxed by one slack per
        stage at the region's exact-penalty weight ``weights.slack`` (the envelope MPC's
        sideslip and yaw-rate bounds, :mod:`vehstab.ocp.envelope`).
    table : RegionBound, optional
        Deprecated name of ``bound``.
    """

    name = "nmpc"

    def __init__(self, vehicle: Vehicle | None = None, bound: RegionBound | None = None,
                 settings: MPCSettings | None = None, *,
                 state_constraints: Sequence[StateConstraint] = (), table: Any = None) -> None:
        self.vehicle, self.bound, self.settings = controller_arguments(vehicle, bound, settings,
                                                                       "NMPC", table)
        self.state_constraints = tuple(state_constraints)
        for c in self.state_constraints:
            if not isinstance(c, StateConstraint):
                raise TypeError("state_constraints must hold StateConstraint objects, got "
                                f"{type(c).__name__}")
        self.p = self.vehicle.to_vector()
        self.pred = Prediction(self.settings, self.vehicle)  # behind its actuators, dead time
        self._mu_i = mu_index(self.vehicle)
        self._wheel_rate = family(self.vehicle).wheel_rate(self.vehicle)
        self._np = self.p.size
        self._solvers: dict[int, OCPSolver] = {}
        self._active: int | None = None
        self.n_fallbacks = 0
        self.n_nonconverged = 0
        self._plan_u: np.ndarray | None = None
        self._plan_age = 0  # steps since the plan was solved (the fallback's reach)
        self._plan_x: np.ndarray | None = None
        self._u_prev: np.ndarray | None = None
        self._first = True  # the run's first solve: its initialisation

    def reset(self) -> None:
        self._first = True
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
            F = collocation_step(ModelForm.ORIGINAL, float(st.dt), fam=family(self.vehicle).name)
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
        cons = self.state_constraints
        if self._terminal:
            ocp.parameter("terminal", N)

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
        options = self._solver_options(kind)
        if self.stagewise:
            stage = self._stage_function(F, ocp.xs, ocp.us, region)
            n_rows = stage.size1_out(0) - nx - 2  # region and state-constraint rows
            solver = ocp.build_stagewise(
                stage, ("r_ref", "delta_req", "Tb_req") + (("terminal",) if self._terminal
                                                           else ()),
                np.r_[np.zeros(nx), -np.r_[lim.delta_rate, lim.tb_rate] * st.dt / ocp.us,
                      np.full(n_rows, -np.inf)],
                np.r_[np.zeros(nx), np.r_[lim.delta_rate, lim.tb_rate] * st.dt / ocp.us,
                      np.zeros(n_rows)],
                kind, options, max_iter=st.nlp_max_iter,
                tol=max(st.nlp_tol, 1e-10), qp="piqp", slack_weight=W.slack,
                n_soft=int(region) + int(bool(cons)),
                compiled=st.nlp_functions != "interpreted",
                # the rounded region's curvature: the two region rows after the defect and
                # the rate rows (Gauss-Newton alone cycles round it)
                curved_rows=(nx + 2, nx + 3) if region and st.region_rounding > 0 else ())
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
        if cons:
            ocp.state_constraints(cons, soft=W.slack)
        opts: dict[str, Any] = {"expand": True}  # SX graph: 2-3x faster than MX here
        opts.update(options)
        solver = ocp.build(kind, opts, max_iter=st.nlp_max_iter,
                           tol=max(st.nlp_tol, 1e-10), qp="piqp",
                           hessian=st.hessian)
        self._solvers[n_sub] = solver
        return solver

    def _solver_options(self, kind: str) -> dict[str, Any]:
        """The back-end's options: Ipopt's time limit from the deadline, then the user's
        ``solver_options`` (which win)."""
        opts: dict[str, Any] = {}
        st = self.settings
        T = st.deadline_s
        if kind == "ipopt":
            ip: dict[str, Any] = {}
            if np.isfinite(T):
                ip["max_wall_time"] = max(T - DEADLINE_RESERVE_S, 0.5 * T)
            if st.nlp_acceptable_tol is not None:
                ip.update(acceptable_iter=1, acceptable_tol=st.nlp_acceptable_tol,
                          # within the region rows' tightening (REGION_TOL): at 1e-4 the
                          # plans left the region by up to 7e-6 rad (tried, issue 23)
                          acceptable_constr_viol_tol=REGION_TOL)
            opts["ipopt"] = ip
        for k, v in self.settings.solver_options.items():
            if isinstance(v, dict) and isinstance(opts.get(k), dict):
                opts[k] = {**opts[k], **v}
            else:
                opts[k] = v
        return opts

    def _stage_function(self, F: ca.Function, xs: np.ndarray, us: np.ndarray,
                        region: bool) -> ca.Function:
        """One stage of the NLP for :meth:`MultipleShootingOCP.build_stagewise`: the
        dynamics defect, the rate rows and the region rows, and the task's residuals, the
        same formulas as the expanded build (tested equal)."""
        W = self.settings.weights
        nx = F.size1_in(0)
        x, xn = ca.SX.sym("x", nx), ca.SX.sym("x_next", nx)
        u, up = ca.SX.sym("u", 2), ca.SX.sym("u_prev", 2)
        p, q = ca.SX.sym("p", F.size1_in(2)), ca.SX.sym("q", 4 if self._terminal else 3)
        cons = self.state_constraints
        s = ca.SX.sym("s", int(region) + int(bool(cons)))
        X, Uu, Xn, Up = x * xs, u * us, xn * xs, up * us
        g = [xn - F(X, Uu, p) / xs, u - up]
        if region:
            dmax = self._region_function(p)(X[0], Uu[1])
            g.append(ca.vertcat(Uu[0] - dmax + REGION_TOL - s[0],
                                -Uu[0] - dmax + REGION_TOL - s[0]))
        if cons:  # the builder's formula (state_constraint_rows), the last slack
            g.append(state_constraint_rows(cons, Xn, Uu, p[:self._np],
                                           q[3] if self._terminal else 0.0) - s[-1])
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
        nE = self._n_region
        x = ca.MX.sym("x", F.size1_in(0))
        u = ca.MX.sym("u", F.size1_in(1))
        pe = ca.MX.sym("p", self._np + nE + 1)
        return ca.Function(F.name(), [x, u, pe], [F(x, u, pe[:self._np])], ["x", "u", "p"],
                           ["x_next"])

    def _region_function(self, p: Any) -> Any:
        """``(vx, Tb) -> delta_max`` with the region's numbers taken from the extended
        parameters ``p`` (symbolic); a bound of one road is a constant Function."""
        r = float(self.settings.region_rounding)
        if not self._parametric:
            return self.bound.function(None, r)
        f = self.bound.parametric_function(r, self._rows)
        nE = self._n_region
        E, m = p[self._np:self._np + nE], p[self._np + nE]
        return lambda vx, tb: f(vx, tb, E, m)

    def _parameters(self, band: Any, vx: float) -> np.ndarray:
        """The NLP's parameters now: the model's (mu as believed) and, with the region,
        the grid values and margin of the bound over the believed roads."""
        if not (self.settings.region and self._parametric):
            return self.p
        lo, hi = self._speed_span(vx)
        E, m = self.bound.flat_values(band, self._window(lo, hi),
                                      float(self.settings.region_rounding))
        return np.r_[self.p, E, m]

    def _speed_span(self, vx: float) -> tuple[float, float]:
        """The speeds [m/s] a horizon from ``vx`` can reach: down by
        :data:`DECEL_MARGIN` times the hardest braking the tyres and the drag allow on the
        bound's highest road (:func:`max_deceleration`) over the horizon and the actuators'
        delay, up by :data:`SPEED_RISE`."""
        drop = self.__dict__.get("_speed_drop")
        if drop is None:  # the drag at the grid's top speed: the largest it gets
            st = self.settings
            a = max_deceleration(self.vehicle, float(np.max(self.bound.mu)),
                                 self.bound.vx_range[1], st.limits.delta)
            drop = DECEL_MARGIN * a * (st.horizon + self.pred.delay + 1) * st.dt
            self.__dict__["_speed_drop"] = drop
        return vx - drop, vx + SPEED_RISE

    def _left_rows(self, sol: Any, vx: float) -> float | None:
        """The speed [m/s] by which a solution's plan runs below the region rows it was
        given (the region past there was the lowest row's: not the bound), or None."""
        if not (self.settings.region and self._parametric) or sol is None:
            return None
        i0, _ = self._window(*self._speed_span(vx))
        lo = float(self.bound.speeds[i0])
        below = lo - float(np.min(sol.x[:, 0]))
        return below if i0 > 0 and below > 1e-6 else None

    def _window(self, lo: float, hi: float) -> tuple[int, int]:
        """``rows`` of the bound the NLP takes: :attr:`_rows` consecutive grid speeds
        covering ``[lo, hi]``."""
        i0, _ = self.bound.window(lo, hi)
        return min(i0, self.bound.speeds.size - self._rows), self._rows

    @property
    def _rows(self) -> int:
        """How many grid speeds the NLP's region numbers cover: the most any speed's
        horizon needs (:meth:`_speed_span`, :meth:`RegionBound.window`)."""
        n = self.__dict__.get("_rows_n")
        if n is None:
            sp = self.bound.speeds
            probe = np.unique(np.r_[sp, 0.5 * (sp[:-1] + sp[1:]), sp + 1e-6, sp - 1e-6])
            n = max(self.bound.window(*self._speed_span(float(v)))[1] for v in probe)
            self.__dict__["_rows_n"] = n
        return n

    @property
    def _n_region(self) -> int:
        """How many of the NLP's parameters are the region's grid numbers."""
        return self.bound._n_numbers(self._rows, float(self.settings.region_rounding))

    @property
    def _terminal(self) -> bool:
        """Has it terminal state constraints (a stage parameter flags the last stage)?"""
        return any(c.where == "terminal" for c in self.state_constraints)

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
        self.p[self._mu_i] = mu
        band = band_for(self.bound, band_)
        # wheel-lock protection on the lowest road believed in
        cap, cap_now = brake_cap(x, np.r_[actual[0], u_prev[1]], self.vehicle, st,
                                 cap_road(self.bound, band_[0]))
        n_sub = substeps(st.dt, vx_low, wheel_rate=self._wheel_rate)
        x = self.pred.ahead(self.pred.state(x, actual), self.p, n_sub, u_prev)
        tb0 = time.perf_counter()
        fresh = n_sub not in self._solvers
        solver = self.build(n_sub)
        built = time.perf_counter() - tb0 if fresh else 0.0  # a one-off build is not timed
        if self._active is not None and self._active != n_sub:
            solver.reset()
        self._active = n_sub
        vx_plan = (self._plan_x[1:, 0] if self._plan_x is not None
                   else np.full(N, x[0]))
        r_ref = yaw_rate_reference(d_req, vx_plan, self.vehicle, mu=mu)
        params = {"r_ref": r_ref, "delta_req": d_req, "Tb_req": t_req}
        if self._terminal:
            params["terminal"] = terminal_flags(N)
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
        warmup = 0.0
        if injected is None:
            pars = self._parameters(band, float(x[0]))
            sol = solver.solve(x, pars, u_prev, params, guess, u_ub=u_ub)
            # the first solve of a run is its initialisation: cold, it may need more than
            # the deadline; it is continued from its iterate (up to WARMUP_ROUNDS times)
            # and neither timed nor counted, as a controller that runs from the car's start
            # has converged long before the manoeuvre
            rounds = 0
            tw = time.perf_counter()
            while (self._first and sol.outcome.status is Status.DEADLINE
                   and rounds < WARMUP_ROUNDS):
                sol = solver.solve(x, pars, u_prev, params, None, u_ub=u_ub)
                rounds += 1
            if rounds:
                warmup = time.perf_counter() - tw
            outcome = sol.outcome
            short = self._left_rows(sol, float(x[0]))
            if short is not None:  # its region rows were wrong past there: no answer
                outcome = outcome.replace(
                    status=Status.NOT_CONVERGED,
                    message=f"{outcome.message}; the plan ran {short:.3g} m/s below the "
                            "region rows it was given")
        else:
            sol, outcome = None, injected
        first, self._first = self._first, False
        fallback = Fallback.NONE
        slack = np.zeros(N)
        late = outcome.status is Status.DEADLINE
        iterate = (late and sol is not None and
                   usable_iterate(sol.u[0], u_prev, x, st, self.bound, cap_now, band))
        if sol is not None and (outcome.ok or iterate):
            self._plan_u, self._plan_x = sol.u.copy(), sol.x.copy()
            self._plan_age = 0
            u = sol.u[0].copy()
            if sol.slack.size:
                slack = np.max(sol.slack, axis=1)
            if iterate:
                fallback = Fallback.ITERATE
        else:
            u, self._plan_u, fallback = fallback_input(self._plan_u, x, request, u_prev, st,
                                                       self.bound, self._plan_age, cap_now,
                                                       band)
            self._plan_age += 1
            solver.reset()
        if fallback:  # an iterate or a fallback: the solve did not converge
            self.n_nonconverged += 1
            self.n_fallbacks += 1
        u[0] = float(np.clip(u[0], -lim.delta, lim.delta))
        u[1] = float(np.clip(u[1], 0.0, min(lim.tb_max, cap_now)))
        self._u_prev = u.copy()
        self.pred.issued(u)
        delta_max = float(held_bound(self.bound, x[0], u[1], band)) \
            if (st.region and self.bound is not None) else float("nan")
        elapsed = time.perf_counter() - t0 - built - warmup
        late = late or (not first and elapsed > st.deadline_s)
        info = StepInfo(outcome, fallback, delta_max, np.maximum(slack, 0.0),
                        float(yaw_rate_reference(request.delta, x[0], self.vehicle,
                                                 mu=mu)),
                        np.zeros(N), elapsed, self._plan_u.copy(), late)
        return u, info
