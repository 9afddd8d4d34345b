"""LTV-MPC: the 5-state model re-linearised along the shifted plan, one sparse QP per step.

Each step:

1. the previous input plan, shifted by one stage (at the first step: the driver's request),
   is rolled out through the discrete model (RK4, sub-steps for the lowest speed on the
   plan) from the measured state, and the model is linearised exactly (CasADi) along that
   rollout: ``x_{k+1} ~ F(xb_k, ub_k) + A_k (x_k - xb_k) + B_k (u_k - ub_k)``;
2. the region ``|delta| <= delta_max(Tb, vx)`` becomes, per stage, two half-planes at the
   planned ``Tb`` and speed (:func:`~vehstab.region.bound.half_planes`), valid over a
   trust window of Tb that is enforced as a bound; a slack ``s_k >= 0`` with an exact L1
   penalty keeps the QP feasible;
3. the QP, in variables scaled to order one (states by their speed-dependent sizes, inputs
   by their limits), is updated **in place**: its sparsity pattern is fixed at set-up from
   the structural sparsity of the linearisation (entries that are exactly zero at
   ``delta = 0`` stay in the pattern), only the numbers change; OSQP is warm-started with
   the previous primal (shifted by one stage) and dual;
4. if the back-end does not converge within its iteration cap the controller falls back to
   the shifted previous plan, or, without one, to a safe input inside the region, and
   counts it.

The step's deadline (:attr:`MPCSettings.deadline_ms`) is OSQP's ``time_limit``, set at each
step to the time the step has left less :data:`DEADLINE_RESERVE_S`; stopped there, the
controller applies the iterate's first input when it meets the limits, the rates and the
region (:func:`~vehstab.ocp.safety.usable_iterate`), else its fallback. piqp has only an
iteration cap: a step that overran is counted as a miss and its answer applied.

QP variables ``z = (X_1..X_N, U_0..U_{N-1}, S_0..S_{N-1})`` (scaled states, inputs, slacks).
"""

from __future__ import annotations

import time
from typing import Any

import casadi as ca
import numpy as np
import scipy.sparse as sp

from vehstab.core.outcome import SolveOutcome, casadi_outcome, osqp_outcome
from vehstab.core.status import Status
from vehstab.models import Vehicle
from vehstab.models.family import family
from vehstab.region.bound import REGION_TOL, RegionBound, half_planes, held_bound

from .discretize import substeps
from .prediction import Prediction
from .safety import (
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

__all__ = ["LTVMPC", "QPData", "DEADLINE_RESERVE_S"]

#: Time [s] of the step's deadline kept from OSQP's time limit for the work after the solve
#: (unscaling, the fallback's checks: 0.1-0.3 ms measured) and one ADMM check interval.
DEADLINE_RESERVE_S = 0.0008

_NU = 2
_SLACK_SCALE = 0.01  # rad per unit of scaled slack
_SLACK_QUAD = 1.0    # quadratic weight on the scaled slack


class QPData:
    """The QP ``min 1/2 z'Pz + q'z  s.t.  l <= Az <= u`` with a fixed sparsity pattern.

    ``P`` (upper triangle) and ``A`` are CSC matrices; ``p_vals`` / ``a_vals`` fill their
    data in the order of the pattern's COO entries (``p_perm`` / ``a_perm`` map COO order
    to CSC order)."""

    def __init__(self, n: int, m: int, p_rows: np.ndarray, p_cols: np.ndarray,
                 a_rows: np.ndarray, a_cols: np.ndarray) -> None:
        self.n, self.m = n, m
        self.P, self.p_perm = self._pattern(p_rows, p_cols, (n, n))
        self.A, self.a_perm = self._pattern(a_rows, a_cols, (m, n))
        self.q = np.zeros(n)
        self.l = np.zeros(m)
        self.u = np.zeros(m)

    @staticmethod
    def _pattern(rows: np.ndarray, cols: np.ndarray, shape: tuple[int, int]
                 ) -> tuple[sp.csc_matrix, np.ndarray]:
        key = rows.astype(np.int64) * shape[1] + cols
        if np.unique(key).size != key.size:
            raise RuntimeError("duplicate entries in a QP pattern")
        ids = np.arange(1, rows.size + 1, dtype=float)
        M = sp.csc_matrix((ids, (rows, cols)), shape=shape)
        M.sort_indices()
        perm = M.data.astype(np.int64) - 1
        M.data = np.zeros_like(M.data)
        return M, perm

    def set_values(self, p_vals: np.ndarray, a_vals: np.ndarray) -> None:
        self.P.data = np.asarray(p_vals, float)[self.p_perm]
        self.A.data = np.asarray(a_vals, float)[self.a_perm]


class LTVMPC:
    """Region-constrained LTV-MPC (see the module docstring).

    Parameters
    ----------
    vehicle : Vehicle, optional
        The controller's model of the vehicle (its belief; the plant may differ).
    bound : RegionBound, optional
        The region's bound; required when ``settings.region`` is true.
    settings : MPCSettings, optional
    table : RegionBound, optional
        Deprecated name of ``bound``.

    Examples
    --------
    >>> from vehstab.ocp import LTVMPC, MPCSettings, DriverRequest
    >>> mpc = LTVMPC(settings=MPCSettings(region=False, horizon=10))
    >>> u, info = mpc.step(0.0, [30.0, 0.0, 0.0, 133.9, 133.9], DriverRequest(0.01, 200.0))
    >>> info.outcome.status.value, bool(abs(u[0]) <= 0.1)
    ('success', True)
    """

    name = "ltv"

    def __init__(self, vehicle: Vehicle | None = None, bound: RegionBound | None = None,
                 settings: MPCSettings | None = None, *, table: Any = None) -> None:
        self.vehicle, self.bound, self.settings = controller_arguments(vehicle, bound, settings,
                                                                       "LTVMPC", table)
        if self.settings.discretization != "rk4":
            raise ValueError(f"MPCSettings.discretization = {self.settings.discretization!r}: "
                             "the LTV-MPC linearises the RK4 map; collocation is for the NMPC")
        self.p = self.vehicle.to_vector()
        self.pred = Prediction(self.settings, self.vehicle)  # behind its actuators, dead time
        self._mu_i = mu_index(self.vehicle)
        self._wheel_rate = family(self.vehicle).wheel_rate(self.vehicle)
        self.nx = self.pred.nx
        self._band: Any = None  # the roads the bound is read for (None: its own)
        self._mu = float(self.vehicle.mu)  # the road its model uses now
        N = self.settings.horizon
        self.n_fallbacks = 0
        self.n_nonconverged = 0
        self._plan_u: np.ndarray | None = None
        self._plan_age = 0  # steps since the plan was solved (the fallback's reach)
        self._u_prev: np.ndarray | None = None
        self._funcs: dict[int, tuple[ca.Function, ca.Function]] = {}
        self._build_pattern(N)
        self._backend: Any = None
        self.last_qp: dict[str, Any] = {}

    # ----------------------------------------------------------------- structure
    def _idx(self) -> tuple[int, int, int]:
        N = self.settings.horizon
        return 0, self.nx * N, self.nx * N + _NU * N  # offsets of X, U, S

    def _build_pattern(self, N: int) -> None:
        """Fixed sparsity of P and A, from the structural sparsity of the linearisation."""
        a_sp, b_sp = jac_structure(self.pred.step_function(1))
        ox, ou, os_ = self._idx()
        n = os_ + N
        rows: list[np.ndarray] = []
        cols: list[np.ndarray] = []
        r0 = 0
        # dynamics: X_{k+1} - At_k X_k - Bt_k U_k = rhs   (rows r0 + 5k ... )
        ai, aj = np.nonzero(a_sp)
        bi, bj = np.nonzero(b_sp)
        for k in range(N):
            rr = r0 + self.nx * k
            rows.append(rr + np.arange(self.nx))
            cols.append(ox + self.nx * k + np.arange(self.nx))  # identity on X_{k+1}
            if k > 0:
                rows.append(rr + ai)
                cols.append(ox + self.nx * (k - 1) + aj)
            rows.append(rr + bi)
            cols.append(ou + _NU * k + bj)
        self._n_dyn = self.nx * N
        r0 = self._n_dyn
        # input bounds (and Tb trust window): U_k
        rows.append(r0 + np.arange(_NU * N))
        cols.append(ou + np.arange(_NU * N))
        r0 += _NU * N
        # rates: U_k - U_{k-1}
        for k in range(N):
            rows.append(r0 + _NU * k + np.arange(_NU))
            cols.append(ou + _NU * k + np.arange(_NU))
            if k > 0:
                rows.append(r0 + _NU * k + np.arange(_NU))
                cols.append(ou + _NU * (k - 1) + np.arange(_NU))
        r0 += _NU * N
        # region: +-delta_k - a_k Tb_k - S_k <= c_k  (two rows per stage)
        self._r_region = r0
        for k in range(N):
            for sgn in range(2):
                rr = r0 + 2 * k + sgn
                rows.append(np.array([rr, rr, rr]))
                cols.append(np.array([ou + _NU * k, ou + _NU * k + 1, os_ + k]))
        r0 += 2 * N
        # slack >= 0
        rows.append(r0 + np.arange(N))
        cols.append(os_ + np.arange(N))
        r0 += N
        m = r0
        ar, ac = np.concatenate(rows), np.concatenate(cols)
        # P (upper triangle): states r (idx 2) and vy (idx 1) per stage; inputs with rates
        pr: list[int] = []
        pc: list[int] = []
        for k in range(N):
            for j in (1, 2):
                pr.append(ox + self.nx * k + j)
                pc.append(ox + self.nx * k + j)
        for k in range(N):
            for j in range(_NU):
                pr.append(ou + _NU * k + j)
                pc.append(ou + _NU * k + j)
                if k + 1 < N:
                    pr.append(ou + _NU * k + j)
                    pc.append(ou + _NU * (k + 1) + j)
        for k in range(N):  # slack: a small quadratic term beside the exact L1 penalty
            pr.append(os_ + k)
            pc.append(os_ + k)
        self.qp = QPData(n, m, np.array(pr), np.array(pc), ar, ac)
        self._a_rows, self._a_cols = ar, ac
        self._p_rows, self._p_cols = np.array(pr), np.array(pc)
        self._ai, self._aj, self._bi, self._bj = ai, aj, bi, bj

    def _functions(self, n_sub: int) -> tuple[ca.Function, ca.Function]:
        """Rollout (mapaccum) and mapped linearisation for one sub-step count."""
        if n_sub not in self._funcs:
            N = self.settings.horizon
            F = self.pred.step_function(n_sub)
            x, u, p = ca.SX.sym("x", self.nx), ca.SX.sym("u", _NU), ca.SX.sym("p", self.p.size)
            xn = F(x, u, p)
            lin = ca.Function("lin", [x, u, p], [xn, ca.densify(ca.jacobian(xn, x)),
                                                 ca.densify(ca.jacobian(xn, u))])
            roll = ca.Function("roll", [x, u, p], [xn]).mapaccum("rollout", N, [0], [0])
            self._funcs[n_sub] = (roll, lin.map(N))
        return self._funcs[n_sub]

    # ----------------------------------------------------------------- one step
    def reset(self) -> None:
        """Forget the plan, the warm start and the counters."""
        self._plan_u = None
        self._plan_age = 0
        self._u_prev = None
        self.n_fallbacks = 0
        self.n_nonconverged = 0
        self.pred.reset()
        if self.settings.qp == "osqp":
            self._backend = None

    def step(self, t: float, x: Any, request: DriverRequest, belief: Belief | None = None
             ) -> tuple[np.ndarray, StepInfo]:
        """Command ``u = (delta [rad], Tb [N m])`` for state ``x`` at time ``t`` [s], with
        what the controller is told beside it (``belief``: the road's estimate and band,
        the actuators' position; default its own model's road and its last command)."""
        t0 = time.perf_counter()
        st, N, lim = self.settings, self.settings.horizon, self.settings.limits
        d = self.pred.delay
        x, d_req, t_req, u_prev, vx_low = step_inputs(x, request, self._u_prev, st, d)
        mu, band, actual = belief_of(belief, self.vehicle, u_prev)
        self.p[self._mu_i] = mu
        # wheel-lock protection on the lowest road believed in
        cap, cap_now = brake_cap(x, np.r_[actual[0], u_prev[1]], self.vehicle, st,
                                 cap_road(self.bound, band[0]))
        self._band = band_for(self.bound, band)
        self._mu = mu
        n_sub = substeps(st.dt, vx_low, wheel_rate=self._wheel_rate)
        x = self.pred.ahead(self.pred.state(x, actual), self.p, n_sub, u_prev)
        if self._plan_u is None:
            ub = np.column_stack([np.clip(d_req, -lim.delta, lim.delta),
                                  np.clip(t_req, 0, lim.tb_max)])
        else:
            ub = np.vstack([self._plan_u[1:], self._plan_u[-1:]])
        ub[:, 1] = np.minimum(ub[:, 1], cap)
        ub[0, 1] = min(ub[0, 1], cap_now)
        tb0 = time.perf_counter()
        new_fn = n_sub not in self._funcs
        fresh = self._backend is None  # the run's first solve sets the back-end up
        roll, lin = self._functions(n_sub)
        built = time.perf_counter() - tb0 if new_fn else 0.0  # a one-off build is not timed
        xb_next = np.asarray(roll(x, ub.T, self.p))          # (5, N): xb_1..xb_N
        xb = np.column_stack([x, xb_next[:, :-1]])             # xb_0..xb_{N-1}
        Fv, Av, Bv = (np.asarray(m) for m in lin(xb, ub.T, self.p))
        self._fill(x, xb, xb_next, ub, Fv, Av, Bv, d_req, t_req, u_prev, (cap, cap_now))
        outcome = injected_outcome(st, t)
        z = None
        if outcome is None:
            # the first solve sets the back-end up: no time limit, not timed
            outcome, z = self._solve(np.inf if fresh else
                                     st.deadline_s - (time.perf_counter() - t0 - built))
        info_area = self.last_qp.get("area", np.zeros(N))
        fallback = Fallback.NONE
        late = outcome.status is Status.DEADLINE
        U = None
        if z is not None and (outcome.ok or late):
            U = z[self._idx()[1]:self._idx()[2]].reshape(N, _NU) * self._us
            if late and not usable_iterate(U[0], u_prev, x, st, self.bound, cap_now,
                                           self._band):
                U = None
        if U is not None and z is not None:
            S = z[self._idx()[2]:] * _SLACK_SCALE
            U[:, 0] = np.clip(U[:, 0], -lim.delta, lim.delta)
            U[:, 1] = np.clip(U[:, 1], 0.0, np.minimum(lim.tb_max, cap))
            U[0, 1] = min(U[0, 1], cap_now)
            self._plan_u = U
            self._plan_age = 0
            u = U[0].copy()
            if late:
                fallback = Fallback.ITERATE
        else:
            S = np.zeros(N)
            u, self._plan_u, fallback = fallback_input(self._plan_u, x, request, u_prev, st,
                                                       self.bound, self._plan_age, cap_now,
                                                       self._band)
            self._plan_age += 1
        if fallback:  # an iterate or a fallback: the solve did not converge
            self.n_nonconverged += 1
            self.n_fallbacks += 1
        self._u_prev = u.copy()
        self.pred.issued(u)
        delta_max = float(held_bound(self.bound, x[0], u[1], self._band)) \
            if (st.region and self.bound is not None) else float("nan")
        r_ref = float(yaw_rate_reference(request.delta, x[0], self.vehicle, mu=mu))
        elapsed = time.perf_counter() - t0 - built
        info = StepInfo(outcome, fallback, delta_max, np.maximum(S, 0.0), r_ref, info_area,
                        elapsed, self._plan_u.copy(),
                        late or (not fresh and elapsed > st.deadline_s))
        return u, info

    # ----------------------------------------------------------------- QP values
    def _scales(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        xs = self.pred.scales(x, self.vehicle.Re, self.settings.limits)
        us = np.array([self.settings.limits.delta, self.settings.limits.tb_max])
        return xs, us

    def _fill(self, x0: np.ndarray, xb: np.ndarray, xb_next: np.ndarray, ub: np.ndarray,
              Fv: np.ndarray, Aall: np.ndarray, Ball: np.ndarray, d_req: np.ndarray,
              t_req: np.ndarray, u_prev: np.ndarray,
              caps: tuple[float, float] = (np.inf, np.inf)) -> None:
        st, N, lim, W = self.settings, self.settings.horizon, self.settings.limits, \
            self.settings.weights
        xs, us = self._scales(x0)
        self._xs, self._us = xs, us
        ox, ou, os_ = self._idx()
        A_k = [Aall[:, self.nx * k:self.nx * (k + 1)] for k in range(N)]
        B_k = [Ball[:, _NU * k:_NU * (k + 1)] for k in range(N)]
        a_vals: list[np.ndarray] = []
        lo = np.zeros(self.qp.m)
        hi = np.zeros(self.qp.m)
        for k in range(N):
            At = A_k[k] * xs[None, :] / xs[:, None]   # S^-1 A S
            Bt = B_k[k] * us[None, :] / xs[:, None]
            a_vals.append(np.ones(self.nx))
            c = Fv[:, k] - A_k[k] @ xb[:, k] - B_k[k] @ ub[k]
            if k > 0:
                a_vals.append(-At[self._ai, self._aj])
                rhs = c / xs
            else:
                rhs = (A_k[0] @ x0 + c) / xs
            a_vals.append(-Bt[self._bi, self._bj])
            lo[self.nx * k:self.nx * (k + 1)] = rhs
            hi[self.nx * k:self.nx * (k + 1)] = rhs
        r0 = self._n_dyn
        # input bounds with the Tb trust window
        a_vals.append(np.ones(_NU * N))
        tb_lo = np.zeros(N)
        tb_hi = np.full(N, min(lim.tb_max, caps[0]))  # the lock protection's caps
        tb_hi[0] = min(tb_hi[0], caps[1])
        if st.region:
            tb_lo = np.maximum(tb_lo, ub[:, 1] - st.tb_window)
            tb_hi = np.minimum(tb_hi, ub[:, 1] + st.tb_window)
        tb_lo = np.minimum(tb_lo, tb_hi)
        lo[r0:r0 + _NU * N] = np.column_stack([np.full(N, -lim.delta), tb_lo]).ravel() / \
            np.tile(us, N)
        hi[r0:r0 + _NU * N] = np.column_stack([np.full(N, lim.delta), tb_hi]).ravel() / \
            np.tile(us, N)
        r0 += _NU * N
        # rates
        du = np.array([lim.delta_rate, lim.tb_rate]) * st.dt / us
        for k in range(N):
            a_vals.append(np.ones(_NU))
            if k > 0:
                a_vals.append(-np.ones(_NU))
                lo[r0 + _NU * k:r0 + _NU * (k + 1)] = -du
                hi[r0 + _NU * k:r0 + _NU * (k + 1)] = du
            else:
                lo[r0:r0 + _NU] = u_prev / us - du
                hi[r0:r0 + _NU] = u_prev / us + du
        r0 += _NU * N
        # region half-planes: sgn*delta - a Tb - s <= c - a Tb_bar
        if st.region:
            c, a, area = half_planes(self.bound, xb[0, :], ub[:, 1], st.tb_window,
                                     mu=self._band, tb_max=tb_hi)
        else:
            c, a, area = np.full(N, np.inf), np.zeros(N), np.zeros(N)
        self.last_qp["area"] = area
        self.last_qp["half_planes"] = (c, a, ub[:, 1].copy(), xb[0, :].copy())
        for k in range(N):
            for sgn in (1.0, -1.0):
                a_vals.append(np.array([sgn * us[0], -a[k] * us[1], -_SLACK_SCALE]))
                rr = r0 + 2 * k + (0 if sgn > 0 else 1)
                lo[rr] = -np.inf
                hi[rr] = c[k] - a[k] * ub[k, 1] - REGION_TOL
        r0 += 2 * N
        a_vals.append(np.ones(N))
        lo[r0:r0 + N] = 0.0
        hi[r0:r0 + N] = np.inf if st.region else 0.0
        # cost
        p_vals: list[float] = []
        q = np.zeros(self.qp.n)
        r_ref = yaw_rate_reference(d_req, xb_next[0, :], self.vehicle, mu=self._mu)
        for k in range(N):
            vk = max(abs(xb_next[0, k]), 1.0)
            wb = (xs[1] / (vk * W.sideslip)) ** 2            # sideslip = vy / vx
            wr = (xs[2] / W.yaw_rate) ** 2
            p_vals += [2 * wb, 2 * wr]
            q[ox + self.nx * k + 2] = -2 * wr * r_ref[k] / xs[2]
        wd = np.array([(us[0] / W.delta) ** 2, (us[1] / W.tb) ** 2])
        wdd = np.array([(us[0] / W.delta_rate) ** 2, (us[1] / W.tb_rate) ** 2])
        ureq = np.column_stack([d_req, t_req]) / us
        for k in range(N):
            for j in range(_NU):
                diag = wd[j] + wdd[j] * (2 if k + 1 < N else 1)
                p_vals.append(2 * diag)
                if k + 1 < N:
                    p_vals.append(-2 * wdd[j])
                q[ou + _NU * k + j] = -2 * wd[j] * ureq[k, j]
        q[ou:ou + _NU] -= 2 * wdd * u_prev / us               # rate from the applied input
        # slack: s^2 / 2 beside the L1 term (its slope at s = 0 is still the L1 weight, so
        # the penalty stays exact; it makes the QP strictly convex and OSQP's ADMM converge)
        p_vals += [_SLACK_QUAD] * N
        q[os_:] = W.slack * _SLACK_SCALE if st.region else 0.0
        self.qp.set_values(np.array(p_vals), np.concatenate(a_vals))
        self.qp.q, self.qp.l, self.qp.u = q, lo, hi
        self.last_qp.update(A_k=A_k, B_k=B_k, F=Fv, xb=xb, xb_next=xb_next, ub=ub, x0=x0,
                            xs=xs, us=us,
                            r_ref=r_ref, u_prev=u_prev, d_req=d_req, t_req=t_req)

    # ----------------------------------------------------------------- back-ends
    def _solve(self, time_left: float = np.inf) -> tuple[SolveOutcome, np.ndarray | None]:
        """Solve the QP with ``time_left`` [s] of the step's deadline. Returns the outcome
        and the solution, or, stopped by the deadline, the iterate (None otherwise)."""
        if self.settings.qp == "osqp":
            return self._solve_osqp(time_left)
        return self._solve_conic()

    def _solve_osqp(self, time_left: float = np.inf) -> tuple[SolveOutcome, np.ndarray | None]:
        import osqp

        st, qp = self.settings, self.qp
        # OSQP's time limit [s] (positive; its default 1e10 s is none), at least 1 us
        limit = 1e10 if not np.isfinite(time_left) else max(time_left - DEADLINE_RESERVE_S,
                                                             1e-6)
        if "time_limit" in st.solver_options:
            limit = float(st.solver_options["time_limit"])
        if self._backend is None:
            # Ruiz scaling helps the region's QP (brake-in-turn at 40 m/s: 110 OSQP
            # iterations at most against 460 without) and hurts the QP without it (the
            # sine with dwell at 30 m/s: 950 against 70; its variables are scaled to order
            # one already)
            opts = dict(verbose=False, eps_abs=st.eps, eps_rel=st.eps, max_iter=st.max_iter,
                        polishing=True, warm_starting=True, scaling=10 if st.region else 0,
                        adaptive_rho=True, check_termination=10)
            opts.update(st.solver_options)
            self._backend = osqp.OSQP()
            self._backend.setup(qp.P, qp.q, qp.A, qp.l, qp.u, **opts)
            self._backend.update_settings(time_limit=limit)
        else:
            self._backend.update_settings(time_limit=limit)
            self._backend.update(q=qp.q, l=qp.l, u=qp.u, Px=qp.P.data, Ax=qp.A.data)
            zprev, yprev = self.last_qp.get("z"), self.last_qp.get("y")
            if zprev is not None:
                # the previous primal shifted by one stage, and the previous dual as it was:
                # measured over the suite's scenarios at 30 and 50 m/s, the dual shifted by
                # a stage too costs 15 % more OSQP iterations (109,200 against 95,020)
                self._backend.warm_start(x=self._shift(zprev), y=yprev)
        res = self._backend.solve(raise_error=False)
        out = osqp_outcome(res.info)
        z = np.asarray(res.x, float) if out.ok or out.status is Status.DEADLINE else None
        if z is not None and not np.all(np.isfinite(z)):
            z = None
        if z is not None:
            self.last_qp["z"], self.last_qp["y"] = z, np.asarray(res.y, float)
        return out, z

    def _shift(self, z: np.ndarray) -> np.ndarray:
        N = self.settings.horizon
        ox, ou, os_ = self._idx()
        out = z.copy()
        for a, w in ((ox, self.nx), (ou, _NU), (os_, 1)):
            blk = z[a:a + w * N].reshape(N, w)
            out[a:a + w * N] = np.vstack([blk[1:], blk[-1:]]).ravel()
        return out

    def _solve_conic(self) -> tuple[SolveOutcome, np.ndarray | None]:
        st, qp = self.settings, self.qp
        if self._backend is None:
            H = (qp.P + qp.P.T - sp.diags(qp.P.diagonal())).tocsc()
            H.sort_indices()
            self._h_sp = _casadi_sparsity(H)
            self._h_from_p = _upper_to_full_map(qp.P, H)
            self._a_sp = _casadi_sparsity(qp.A)
            opts: dict[str, Any] = {"error_on_fail": False, "verbose": False}
            if st.qp == "piqp":
                opts["piqp"] = {"max_iter": st.max_iter, "eps_abs": st.eps, "eps_rel": st.eps,
                                "verbose": False}
            opts.update(st.solver_options)
            self._backend = ca.conic("ltv_qp", st.qp, {"h": self._h_sp, "a": self._a_sp},
                                     opts)
        hv = qp.P.data[self._h_from_p]
        lba, uba = qp.l, qp.u
        t0 = time.perf_counter()
        sol = self._backend(h=ca.DM(self._h_sp, hv), g=qp.q, a=ca.DM(self._a_sp, qp.A.data),
                            lba=lba, uba=uba, lbx=-np.inf, ubx=np.inf)
        dt = time.perf_counter() - t0
        z = np.asarray(sol["x"], float).ravel()
        Az = qp.A @ z
        pres = float(np.max(np.maximum(np.maximum(lba - Az, Az - uba), 0.0)))
        out = casadi_outcome(self._backend.stats(), st.qp, dt, pres)
        ok = out.ok
        if ok:
            self.last_qp["z"] = z
            self.last_qp["y"] = np.asarray(sol["lam_a"], float).ravel()
        return out, (z if ok else None)


def _casadi_sparsity(M: sp.csc_matrix) -> ca.Sparsity:
    return ca.Sparsity(M.shape[0], M.shape[1], M.indptr.tolist(), M.indices.tolist())


def _upper_to_full_map(P: sp.csc_matrix, H: sp.csc_matrix) -> np.ndarray:
    """For each entry of the full symmetric H, the index of its value in P.data."""
    Pc = P.tocoo()
    where = {(int(i), int(j)): k for k, (i, j) in enumerate(zip(Pc.row, Pc.col, strict=True))}
    # P.tocoo() keeps CSC data order
    Hc = H.tocoo()
    return np.array([where[(min(i, j), max(i, j))] for i, j in zip(Hc.row, Hc.col,
                                                                      strict=True)])


def jac_structure(F: ca.Function) -> tuple[np.ndarray, np.ndarray]:
    """Structural sparsity (bool arrays) of ``dF/dx`` and ``dF/du`` of a discrete model
    ``F(x, u, p)``: every entry that can be non-zero anywhere (CasADi's sparsity of the
    symbolic Jacobian, not the values at one point)."""
    x, u, p = (ca.SX.sym("x", F.size1_in(0)), ca.SX.sym("u", F.size1_in(1)),
               ca.SX.sym("p", F.size1_in(2)))
    xn = F(x, u, p)
    ja = ca.jacobian(xn, x).sparsity()
    jb = ca.jacobian(xn, u).sparsity()
    A = np.array(ca.DM(ja, 1)).astype(bool)
    B = np.array(ca.DM(jb, 1)).astype(bool)
    return A, B
