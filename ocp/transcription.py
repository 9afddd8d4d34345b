"""A multiple-shooting OCP builder on CasADi: build once, solve many times.

Decision variables are the scaled states ``X_0..X_N``, inputs ``U_0..U_{N-1}`` and, for each
soft path constraint, one slack per stage (exact L1 penalty). ``X_0`` is fixed to the
measured state through its bounds. Problem data that change between solves (the measured
state, the previous input, references, speeds) are OCP *parameters*, so the NLP is built
once and each solve only passes numbers; solves are warm-started from the previous solution
shifted by one stage.

State constraints (:class:`StateConstraint`, :meth:`MultipleShootingOCP.state_constraints`)
are rows ``h(x, u, p) <= 0`` on the state at the end of each stage (``"path"``: ``x_1 ..
x_N``) or on the last state only (``"terminal"``), relaxed by one shared slack per stage;
:func:`state_constraint_rows` writes them, so a stage Function of
:meth:`MultipleShootingOCP.build_stagewise` uses the same formula (the terminal rows there
are weighted by a stage parameter that is 1 at the last stage, 0 elsewhere).

A user's own OCP on the vehicle in ten lines (run as a test)::

    from vehstab.ocp import MultipleShootingOCP, rk4_step
    from vehstab.models import paper_vehicle
    F = rk4_step("original", 0.05, 1)
    ocp = MultipleShootingOCP(F, horizon=20, x_scale=[30, 1, 0.5, 134, 134],
                              u_scale=[0.1, 1000])
    ocp.stage_cost(lambda x, u, k: (x[2] - 0.1) ** 2 / 0.01 + u[1] ** 2 / 1e6)
    ocp.bounds(u_lb=[-0.1, 0], u_ub=[0.1, 1000])
    ocp.rate_limit([0.5 * 0.05, 5000 * 0.05])
    ocp.path_constraint(lambda x, u, k: x[1] / x[0], -0.05, 0.05, soft=1e3)
    solver = ocp.build("ipopt")
    sol = solver.solve(x0=[30, 0, 0, 134, 134], p=paper_vehicle().to_vector())
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import casadi as ca
import numpy as np

from vehstab.core.outcome import SolveOutcome, casadi_outcome, ipopt_outcome
from vehstab.core.status import Status

__all__ = ["MultipleShootingOCP", "OCPSolver", "OCPSolution", "StateConstraint",
           "state_constraint_rows", "terminal_flags"]

#: Largest constraint violation (in the scaled variables) of a solve reported as a
#: solution; a back-end's "success" beyond it is reported as not converged.
SOLUTION_VIOLATION = 1e-4

#: Where a state constraint acts.
STATE_CONSTRAINT_WHERE = ("path", "terminal")


@dataclass(frozen=True)
class StateConstraint:
    """Rows ``fn(x, u, p) <= 0`` on the predicted state.

    Attributes
    ----------
    fn : callable
        ``(x, u, p) -> rows``: ``x`` the state at the end of the stage, ``u`` the stage's
        input (physical units, CasADi symbols), ``p`` the model's parameters; the rows are
        in the constraint's own units (a slack of ``s`` relaxes every row by ``s``).
    where : {"path", "terminal"}
        ``path``: at every stage's end state ``x_1 .. x_N``; ``terminal``: at ``x_N`` only.
    name : str
    """

    fn: Callable[[Any, Any, Any], Any]
    where: str = "path"
    name: str = ""

    def __post_init__(self) -> None:
        if not callable(self.fn):
            raise TypeError(f"StateConstraint.fn must be callable, got {type(self.fn).__name__}")
        if self.where not in STATE_CONSTRAINT_WHERE:
            raise ValueError(f"StateConstraint.where = {self.where!r} must be 'path' or "
                             "'terminal'")


def state_constraint_rows(constraints: Sequence[StateConstraint], x_next: Any, u: Any,
                          p: Any, terminal: Any) -> Any:
    """The rows ``<= 0`` of ``constraints`` at one stage: each constraint's ``fn(x_next,
    u, p)``, a terminal one's multiplied by ``terminal`` (1 at the last stage, 0 before:
    its rows are then 0, met). One formula for the expanded and the stagewise builds."""
    rows = []
    for c in constraints:
        e = ca.vertcat(c.fn(x_next, u, p))
        rows.append(e * terminal if c.where == "terminal" else e)
    return ca.vertcat(*rows) if rows else ca.DM(0, 1)


def terminal_flags(N: int) -> np.ndarray:
    """The stage parameter of the terminal rows: 0 at stages 0..N-2, 1 at N-1."""
    out = np.zeros(N)
    out[-1] = 1.0
    return out

@dataclass(frozen=True)
class OCPSolution:
    """A solve's result.

    Attributes
    ----------
    x : ndarray (N+1, nx)
        State plan (physical units).
    u : ndarray (N, nu)
        Input plan.
    slack : ndarray (N, n_soft)
        Slacks of the soft path constraints (0: the constraint holds).
    cost : float
    outcome : SolveOutcome
    """

    x: np.ndarray
    u: np.ndarray
    slack: np.ndarray
    cost: float
    outcome: SolveOutcome


class MultipleShootingOCP:
    """Builder of a multiple-shooting OCP (see the module docstring).

    Parameters
    ----------
    step : casadi.Function
        The discrete model ``(x, u, p) -> x_next``.
    horizon : int
        Stages N >= 1.
    x_scale, u_scale : sequence of float
        Typical sizes of states and inputs (physical units): the NLP works on
        ``x / x_scale`` and ``u / u_scale``.
    """

    def __init__(self, step: ca.Function, horizon: int, x_scale: Sequence[float] | None = None,
                 u_scale: Sequence[float] | None = None) -> None:
        if isinstance(horizon, bool) or not isinstance(horizon, (int, np.integer)) or \
                horizon < 1:
            raise ValueError(f"horizon = {horizon!r} must be an integer >= 1")
        self.F = step
        self.N = int(horizon)
        self.nx, self.nu, self.np_ = step.size1_in(0), step.size1_in(1), step.size1_in(2)
        self.xs = np.ones(self.nx) if x_scale is None else np.asarray(x_scale, float)
        self.us = np.ones(self.nu) if u_scale is None else np.asarray(u_scale, float)
        if self.xs.shape != (self.nx,) or self.us.shape != (self.nu,) or \
                np.any(self.xs <= 0) or np.any(self.us <= 0):
            raise ValueError("x_scale / u_scale must be positive, one per state / input")
        N = self.N
        self._X = ca.MX.sym("X", self.nx, N + 1)
        self._U = ca.MX.sym("U", self.nu, N)
        self._p = ca.MX.sym("p", self.np_)
        self._x0 = ca.MX.sym("x0", self.nx)
        self.u_prev = ca.MX.sym("u_prev", self.nu)
        self._params: dict[str, ca.MX] = {}
        self._stage: list[Callable[..., Any]] = []
        self._lsq: list[Callable[..., Any]] = []
        self._terminal: list[Callable[..., Any]] = []
        self._paths: list[tuple[Callable[..., Any], Any, Any, float | None]] = []
        self._u_lb = np.full(self.nu, -np.inf)
        self._u_ub = np.full(self.nu, np.inf)
        self._x_lb = np.full(self.nx, -np.inf)
        self._x_ub = np.full(self.nx, np.inf)
        self._rate: np.ndarray | None = None

    # ----------------------------------------------------------------- problem
    def parameter(self, name: str, rows: int = 1, cols: int = 1) -> ca.MX:
        """A named parameter (set at each solve by ``solve(..., params={name: value})``)."""
        if name in self._params or name in ("p", "x0", "u_prev"):
            raise ValueError(f"parameter {name!r} exists already")
        sym = ca.MX.sym(name, rows, cols)
        self._params[name] = sym
        return sym

    def x(self, k: int) -> ca.MX:
        """State at stage ``k`` (physical units)."""
        return self._X[:, k] * self.xs

    def u(self, k: int) -> ca.MX:
        """Input at stage ``k`` (physical units)."""
        return self._U[:, k] * self.us

    @property
    def p(self) -> ca.MX:
        """The model's parameter vector (symbol)."""
        return self._p

    def stage_cost(self, fn: Callable[[ca.MX, ca.MX, int], Any]) -> MultipleShootingOCP:
        """Add ``sum_k fn(x_k, u_k, k)`` for k = 0..N-1 (physical units)."""
        self._stage.append(fn)
        return self

    def least_squares(self, fn: Callable[[ca.MX, ca.MX, int], Any]) -> MultipleShootingOCP:
        """Add ``sum_k |fn(x_k, u_k, k)|^2`` (a residual vector per stage). With
        ``build(hessian="gauss-newton")`` these terms enter the Hessian as ``2 J'J``."""
        self._lsq.append(fn)
        return self

    def terminal_cost(self, fn: Callable[[ca.MX], Any]) -> MultipleShootingOCP:
        """Add ``fn(x_N)``."""
        self._terminal.append(fn)
        return self

    def bounds(self, *, u_lb: Any = None, u_ub: Any = None, x_lb: Any = None,
               x_ub: Any = None) -> MultipleShootingOCP:
        """Box bounds on inputs and on the states x_1..x_N (physical units)."""
        for name, val, attr in (("u_lb", u_lb, "_u_lb"), ("u_ub", u_ub, "_u_ub"),
                                ("x_lb", x_lb, "_x_lb"), ("x_ub", x_ub, "_x_ub")):
            if val is not None:
                arr = np.asarray(val, float).ravel()
                n = self.nu if name.startswith("u") else self.nx
                if arr.size != n:
                    raise ValueError(f"{name} must have {n} entries, got {arr.size}")
                setattr(self, attr, arr)
        if np.any(self._u_lb > self._u_ub) or np.any(self._x_lb > self._x_ub):
            raise ValueError("bounds: a lower bound exceeds its upper bound")
        return self

    def rate_limit(self, du_max: Any) -> MultipleShootingOCP:
        """``|u_k - u_{k-1}| <= du_max`` per stage (``u_{-1}``: the ``u_prev`` of a solve)."""
        d = np.asarray(du_max, float).ravel()
        if d.size != self.nu or np.any(d <= 0):
            raise ValueError(f"du_max must be {self.nu} positive numbers, got {du_max!r}")
        self._rate = d
        return self

    def path_constraint(self, fn: Callable[[ca.MX, ca.MX, int], Any], lb: Any, ub: Any,
                        soft: float | None = None) -> MultipleShootingOCP:
        """``lb <= fn(x_k, u_k, k) <= ub`` at every stage; ``soft=w``: relaxed by a slack
        ``s_k >= 0`` (``lb - s <= g <= ub + s``) costing ``w * s_k`` (exact L1 penalty:
        equal to the hard constraint whenever that is feasible and ``w`` exceeds its
        multiplier)."""
        if soft is not None and not (np.isfinite(soft) and soft > 0):
            raise ValueError(f"soft = {soft!r} must be a positive weight or None")
        self._paths.append((fn, lb, ub, soft))
        return self

    def state_constraints(self, constraints: Sequence[StateConstraint], soft: float
                          ) -> MultipleShootingOCP:
        """``h(x, u, p) <= 0`` for each :class:`StateConstraint`, on ``x_1 .. x_N``
        (``path``) or ``x_N`` (``terminal``), relaxed by one slack per stage costing
        ``soft`` per unit (exact L1 penalty)."""
        cons = tuple(constraints)
        for c in cons:
            if not isinstance(c, StateConstraint):
                raise TypeError(f"constraints must be StateConstraint, got {type(c).__name__}")
        if not cons:
            return self
        N = self.N
        return self.path_constraint(
            lambda x, u, k: state_constraint_rows(cons, self.x(k + 1), u, self._p,
                                                  1.0 if k == N - 1 else 0.0),
            -np.inf, 0.0, soft=soft)

    # ----------------------------------------------------------------- build
    def build(self, solver: str = "ipopt", options: dict[str, Any] | None = None, *,
              max_iter: int = 100, tol: float = 1e-6, qp: str = "osqp",
              hessian: str = "exact") -> OCPSolver:
        """The NLP solver: ``"ipopt"`` or ``"sqp"`` (CasADi ``sqpmethod`` with the QP
        back-end ``qp``). ``options`` are passed through to ``nlpsol``.

        ``hessian="gauss-newton"``: the Hessian of the Lagrangian is ``2 J'J`` of the
        least-squares residuals plus the exact Hessians of the other costs and the path
        constraints, without the curvature of the dynamics (it stays positive
        semi-definite and costs first derivatives only; the solution, a KKT point of the
        same NLP, is the same)."""
        if solver not in ("ipopt", "sqp"):
            raise ValueError(f"solver = {solver!r} must be 'ipopt' or 'sqp'")
        if hessian not in ("exact", "gauss-newton"):
            raise ValueError(f"hessian = {hessian!r} must be 'exact' or 'gauss-newton'")
        N, X, U = self.N, self._X, self._U
        n_soft = sum(1 for *_, s in self._paths if s is not None)
        S = ca.MX.sym("S", max(n_soft, 1), N) if n_soft else ca.MX(0, N)
        g, lbg, ubg = [], [], []
        is_dyn: list[bool] = []
        J = 0
        J_other = 0
        resid: list[Any] = []
        stage_rows: list[int] = []
        for k in range(N):
            rows0 = sum(int(np.size(b)) for b in lbg)
            xk, uk = self.x(k), self.u(k)
            xn = self.F(xk, uk, self._p)
            g.append(X[:, k + 1] - xn / self.xs)
            lbg.append(np.zeros(self.nx))
            ubg.append(np.zeros(self.nx))
            is_dyn.append(True)
            for fn in self._stage:
                c = fn(xk, uk, k)
                J = J + c
                J_other = J_other + c
            for fn in self._lsq:
                r = ca.vertcat(fn(xk, uk, k))
                resid.append(r)
                J = J + ca.sumsqr(r)
            if self._rate is not None:
                prev = self.u(k - 1) if k > 0 else self.u_prev
                g.append((uk - prev) / self.us)
                lbg.append(-self._rate / self.us)
                ubg.append(self._rate / self.us)
                is_dyn.append(False)
            j = 0
            for fn, lb, ub, soft in self._paths:
                e = ca.vertcat(fn(xk, uk, k))
                lbv = np.broadcast_to(np.asarray(lb, float), (e.numel(),))
                ubv = np.broadcast_to(np.asarray(ub, float), (e.numel(),))
                if soft is None:
                    g.append(e)
                    lbg.append(lbv)
                    ubg.append(ubv)
                else:
                    s = S[j, k]
                    lo_rows = np.isfinite(lbv)  # only the sides that bound something
                    hi_rows = np.isfinite(ubv)
                    if lo_rows.any():
                        idx = np.flatnonzero(lo_rows).tolist()
                        g.append(e[idx] + s)
                        lbg.append(lbv[lo_rows])
                        ubg.append(np.full(int(lo_rows.sum()), np.inf))
                        is_dyn.append(False)
                    if hi_rows.any():
                        idx = np.flatnonzero(hi_rows).tolist()
                        g.append(e[idx] - s)
                        lbg.append(np.full(int(hi_rows.sum()), -np.inf))
                        ubg.append(ubv[hi_rows])
                        is_dyn.append(False)
                    J = J + soft * s
                    J_other = J_other + soft * s
                    j += 1
                    continue
                is_dyn.append(False)
            stage_rows.append(sum(int(np.size(b)) for b in lbg) - rows0)
        for fn in self._terminal:
            c = fn(self.x(N))
            J = J + c
            J_other = J_other + c
        w = ca.vertcat(ca.vec(X), ca.vec(U), ca.vec(S))
        pars = [self._p, self._x0, self.u_prev, *self._params.values()]
        P = ca.vertcat(*[ca.vec(q) for q in pars])
        G = ca.vertcat(*g)
        nlp = {"x": w, "f": J, "g": G, "p": P}
        opts: dict[str, Any] = {"error_on_fail": False}
        if hessian == "gauss-newton":
            lam_f = ca.MX.sym("lam_f")
            lam_g = ca.MX.sym("lam_g", G.numel())
            # the dynamics rows are left out (their curvature is dropped), structurally: no
            # second derivative of the step function is ever formed, so a compiled step
            # with first derivatives only serves
            rows = np.cumsum([0] + [gi.numel() for gi in g])
            keep = [(gi, list(range(int(rows[i]), int(rows[i + 1]))))
                    for i, (gi, d) in enumerate(zip(g, is_dyn, strict=True)) if not d]
            Rv = ca.vertcat(*resid) if resid else ca.MX(0, 1)
            Jr = ca.jacobian(Rv, w)
            H = lam_f * 2 * ca.mtimes(Jr.T, Jr)
            other = lam_f * J_other
            if keep:
                idx = [i for _, ix in keep for i in ix]
                other = other + ca.dot(lam_g[idx], ca.vertcat(*[gi for gi, _ in keep]))
            if not (isinstance(other, (int, float)) or ca.MX(other).is_zero()):
                H = H + ca.hessian(other, w)[0]
            H = H + ca.MX(ca.Sparsity.diag(w.numel()), 0)  # a structural diagonal
            # Ipopt takes the upper triangle, sqpmethod the full symmetric matrix
            Hout = ca.triu(H) if solver == "ipopt" else H
            opts["hess_lag"] = ca.Function(
                "nlp_hess_l", [w, P, lam_f, lam_g], [Hout], ["x", "p", "lam_f", "lam_g"],
                ["triu_hess_gamma_x_x" if solver == "ipopt" else "hess_gamma_x_x"]).expand()
        return self._finish(nlp, opts, solver, options, max_iter, tol, qp,
                            np.concatenate(lbg), np.concatenate(ubg), n_soft, pars,
                            stage_rows[0] if len(set(stage_rows)) == 1 else None)

    def _finish(self, nlp: dict[str, Any], opts: dict[str, Any], solver: str,
                options: dict[str, Any] | None, max_iter: int, tol: float, qp: str,
                lbg: np.ndarray, ubg: np.ndarray, n_soft: int, pars: list[Any],
                block: int | None) -> OCPSolver:
        """The nlpsol of ``nlp`` with the solver's options, wrapped in an OCPSolver."""
        N = self.N
        if solver == "ipopt":
            opts.update({"print_time": False, "ipopt": {
                "print_level": 0, "max_iter": int(max_iter), "tol": tol,
                "acceptable_tol": 10 * tol, "warm_start_init_point": "yes",
                "warm_start_bound_push": 1e-8, "warm_start_mult_bound_push": 1e-8,
                "mu_init": 1e-3, "mu_strategy": "adaptive", "sb": "yes",
                "linear_solver": "mumps"}})
            name = "ipopt"
        else:
            qp_opts: dict[str, Any] = {"error_on_fail": False}
            if qp == "osqp":
                qp_opts["osqp"] = {"verbose": False, "eps_abs": tol, "eps_rel": tol,
                                   "max_iter": 4000, "polish": True}
            opts.update({"qpsol": qp, "qpsol_options": qp_opts, "max_iter": int(max_iter),
                         "print_header": False, "print_iteration": False,
                         "print_status": False, "print_time": False, "tol_pr": tol,
                         "tol_du": tol, "hessian_approximation": "exact"})
            name = "sqpmethod"
        if options:
            _merge(opts, options)
        nl = ca.nlpsol("nmpc", name, nlp, opts)
        lbw = np.r_[np.zeros(self.nx), np.tile(self._x_lb / self.xs, N),
                    np.tile(self._u_lb / self.us, N), np.zeros(n_soft * N)]
        ubw = np.r_[np.zeros(self.nx), np.tile(self._x_ub / self.xs, N),
                    np.tile(self._u_ub / self.us, N), np.full(n_soft * N, np.inf)]
        sizes = [(k, q.numel()) for k, q in zip(["p", "x0", "u_prev", *self._params], pars,
                                               strict=True)]
        return OCPSolver(nl, self, lbw, ubw, lbg, ubg, n_soft, sizes, solver, block)

    def build_stagewise(self, stage: ca.Function, stage_params: Sequence[str],
                        lbg: Any, ubg: Any, solver: str = "ipopt",
                        options: dict[str, Any] | None = None, *, max_iter: int = 100,
                        tol: float = 1e-6, qp: str = "osqp", slack_weight: float = 0.0,
                        n_soft: int = 0, compiled: bool = True,
                        curved_rows: Sequence[int] = ()) -> OCPSolver:
        """The same NLP layout as :meth:`build`, its stages all given by one Function,
        with every derivative formed per stage and assembled by fixed sparse maps.

        ``stage(x, u, x_next, u_prev, p, q, s) -> (g, r)`` (an SX Function, or one that
        expands to SX) maps one stage's scaled state, input, next state and previous input
        (``u_prev`` of the solve at k = 0), the model parameters, the stage's parameters
        ``q`` (the k-th entries of the named parameters ``stage_params``, each of length
        N) and its ``n_soft`` slacks to its constraint rows ``g`` (bounds ``lbg <= g <=
        ubg``, the same at every stage) and least-squares residuals ``r``. The cost is
        ``sum |r|^2 + slack_weight * sum s``; the Hessian is Gauss-Newton, ``2 J'J`` of the
        residuals (the curvature of the constraints is left out: first derivatives only,
        the same KKT points), except for the stage rows ``curved_rows``, whose exact
        curvature (their multipliers times their Hessians) is added, its positive
        semi-definite part (:func:`_psd_curvature`): a constraint whose curvature decides
        where the solution lies (the rounded region bound) would otherwise leave the
        iterates cycling round it, and the indefinite rest (the bilinear twist) would have
        Ipopt regularise every iteration. The bounds and scales set on this
        builder bound the variables; the stage Function encodes rate rows and path
        constraints itself.

        One stage's value, constraint Jacobian, cost gradient and Gauss-Newton block are
        generated from the stage's SX graph as C and compiled once (``compiled=True``;
        cached on disk by content, see :func:`vehstab.models.codegen.compile_function`),
        evaluated over the horizon in one mapped call, and scattered into the NLP's
        sparse Jacobian, gradient and Hessian by constant sparse matrices: no automatic
        differentiation through the horizon at solve time.
        """
        if solver not in ("ipopt", "sqp"):
            raise ValueError(f"solver = {solver!r} must be 'ipopt' or 'sqp'")
        if not stage.is_a("SXFunction"):
            stage = stage.expand()
        N, nx, nu, ns = self.N, self.nx, self.nu, int(n_soft)
        if stage.size1_in(6) != ns:
            raise ValueError(f"stage: its slack input has {stage.size1_in(6)} entries, "
                             f"n_soft = {ns}")
        # ---- one stage's derivatives, from its SX graph
        ins = stage.sx_in()
        gs, rs = stage(*ins)
        z = ca.vertcat(ins[0], ins[1], ins[2], ins[3], ins[6])
        nz = z.numel()
        cost = ca.sumsqr(rs) + (slack_weight * ca.sum1(ins[6]) if ns else 0)
        Jg = ca.jacobian(gs, z)
        Jr = ca.jacobian(rs, z)
        grad = ca.gradient(cost, z)
        Hz = ca.triu(2 * ca.mtimes(Jr.T, Jr))
        curved = [int(i) for i in curved_rows]
        if any(not 0 <= i < gs.numel() for i in curved):
            raise ValueError(f"curved_rows = {list(curved_rows)!r}: the stage has "
                             f"{gs.numel()} constraint rows")
        lam_c = ca.SX.sym("lam_c", len(curved))
        Hc = _psd_curvature(ca.hessian(ca.dot(lam_c, gs[curved]), z)[0]) if curved \
            else ca.SX(nz, nz)
        sp_H = Hz.sparsity() + Hc.sparsity()
        Hz, Hc = ca.project(Hz, sp_H), ca.project(Hc, sp_H)
        sp_J = Jg.sparsity()
        names = ["x", "u", "x_next", "u_prev", "p", "q", "s"]
        f_val = ca.Function(f"{stage.name()}_fg", ins, [gs, cost], names, ["g", "c"])
        # each derivative Ipopt asks for its own Function: the cost's gradient (about twice
        # an iteration), the constraint Jacobian (the RK4 step's sensitivities) and the
        # Gauss-Newton block (the residuals' Jacobian only), none computing the others
        f_jac = ca.Function(f"{stage.name()}_jac", ins, [gs, ca.vertcat(*Jg.nonzeros())], names,
                            ["g", "jac"])
        f_hgn = ca.Function(f"{stage.name()}_gn", ins, [ca.vertcat(*Hz.nonzeros())], names,
                            ["hess"])
        f_grad = ca.Function(f"{stage.name()}_grad", ins, [cost, grad], names, ["c", "grad"])
        f_curv = ca.Function(f"{stage.name()}_curv", [*ins, lam_c],
                             [ca.vertcat(*Hc.nonzeros())], [*names, "lam"], ["hess"]) \
            if curved else None
        if compiled:
            from vehstab.models.codegen import compile_function

            # with its Jacobian: CasADi builds the NLP's Lagrangian gradient from it at set-up
            f_val = compile_function(f_val, "-O1", with_jacobian=True)
            f_jac = compile_function(f_jac, "-O1")
            f_hgn = compile_function(f_hgn, "-O1")
            f_grad = compile_function(f_grad, "-O1")
            if f_curv is not None:
                f_curv = compile_function(f_curv, "-O1")
        # ---- where each stage entry goes in the NLP's vectors and matrices
        nX, nU = nx * (N + 1), nu * N
        nw = nX + nU + ns * N

        def col(k: int, i: int) -> int | None:
            if i < nx:
                return nx * k + i
            i -= nx
            if i < nu:
                return nX + nu * k + i
            i -= nu
            if i < nx:
                return nx * (k + 1) + i
            i -= nx
            if i < nu:
                return nX + nu * (k - 1) + i if k > 0 else None  # u_prev: a parameter
            return nX + nU + ns * k + (i - nu)

        ng = gs.numel()
        jr, jc = sp_J.get_triplet()
        hr, hc = sp_H.get_triplet()
        J_rows, J_cols, J_src = [], [], []
        H_ent: dict[tuple[int, int], list[int]] = {}
        G_rows, G_src = [], []
        for k in range(N):
            for e, (r_, c_) in enumerate(zip(jr, jc, strict=True)):
                cc = col(k, c_)
                if cc is not None:
                    J_rows.append(k * ng + r_)
                    J_cols.append(cc)
                    J_src.append(k * len(jr) + e)
            for e, (r_, c_) in enumerate(zip(hr, hc, strict=True)):
                a, b = col(k, r_), col(k, c_)
                if a is not None and b is not None:
                    H_ent.setdefault((min(a, b), max(a, b)), []).append(k * len(hr) + e)
            for i in range(nz):
                cc = col(k, i)
                if cc is not None:
                    G_rows.append(cc)
                    G_src.append(k * nz + i)
        spJ = ca.Sparsity.triplet(N * ng, nw, J_rows, J_cols)
        # nonzero j of the NLP Jacobian takes stage entry J_src[order[j]]
        order = np.asarray(ca.DM.triplet(J_rows, J_cols, ca.DM(np.arange(1, len(J_rows) + 1)),
                                         N * ng, nw).nonzeros(), int) - 1
        MJ = ca.DM.triplet(list(range(len(order))), [J_src[o] for o in order],
                           ca.DM.ones(len(order)), len(order), N * len(jr))
        keys = list(H_ent) + [(i, i) for i in range(nw) if (i, i) not in H_ent]
        spH = ca.Sparsity.triplet(nw, nw, [k_[0] for k_ in keys], [k_[1] for k_ in keys])
        pos = {rc: j for j, rc in enumerate(zip(*spH.get_triplet(), strict=True))}
        h_r, h_c = [], []
        for rc, srcs in H_ent.items():
            for src in srcs:
                h_r.append(pos[rc])
                h_c.append(src)
        MH = ca.DM.triplet(h_r, h_c, ca.DM.ones(len(h_r)), spH.nnz(), N * len(hr))
        MG = ca.DM.triplet(G_rows, G_src, ca.DM.ones(len(G_rows)), nw, N * nz)
        # ---- the NLP's functions: one mapped stage call each, then fixed sparse maps
        X, U = self._X, self._U
        S = ca.MX.sym("S", ns, N) if ns else ca.MX(0, N)
        q = [self._params[nm] for nm in stage_params]
        Q = ca.horzcat(*q).T if q else ca.MX(0, N)
        Up = ca.horzcat(self.u_prev / self.us, U[:, :N - 1])
        args = (X[:, :N], U, X[:, 1:], Up, self._p, Q, S)  # p: the same at every stage
        w = ca.vertcat(ca.vec(X), ca.vec(U), ca.vec(S))
        pars = [self._p, self._x0, self.u_prev, *self._params.values()]
        P = ca.vertcat(*[ca.vec(v) for v in pars])
        Gm, Cm = _stage_map(f_val, N)(*args)
        nlp = {"x": w, "f": ca.sum2(Cm), "g": ca.vec(Gm), "p": P}
        Gd, Dj = _stage_map(f_jac, N)(*args)
        Dh = _stage_map(f_hgn, N)(*args)
        Cd, Dg = _stage_map(f_grad, N)(*args)
        lam_f = ca.MX.sym("lam_f")
        lam_g = ca.MX.sym("lam_g", Gm.numel())
        hess = lam_f * ca.MX(spH, ca.mtimes(MH, ca.vec(Dh)))
        if f_curv is not None:
            Lc = ca.reshape(lam_g, ng, N)[curved, :]
            hess = hess + ca.MX(spH, ca.mtimes(MH, ca.vec(_stage_map(f_curv, N)(*args, Lc))))
        if solver != "ipopt":  # sqpmethod takes the full symmetric matrix
            hess = hess + hess.T - ca.diag(ca.diag(hess))
        fopts = {"error_on_fail": False}
        opts: dict[str, Any] = {
            "error_on_fail": False, "calc_lam_p": False,  # lam_p would need AD of the stage
            "grad_f": ca.Function("nlp_grad_f", [w, P], [ca.sum2(Cd), ca.mtimes(MG, ca.vec(Dg))],
                                  ["x", "p"], ["f", "grad_f_x"], fopts),
            "jac_g": ca.Function("nlp_jac_g", [w, P],
                                 [ca.vec(Gd), ca.MX(spJ, ca.mtimes(MJ, ca.vec(Dj)))],
                                 ["x", "p"], ["g", "jac_g_x"], fopts),
            "hess_lag": ca.Function(
                "nlp_hess_l", [w, P, lam_f, lam_g], [hess], ["x", "p", "lam_f", "lam_g"],
                ["triu_hess_gamma_x_x" if solver == "ipopt" else "hess_gamma_x_x"], fopts)}
        if solver != "ipopt":
            # sqpmethod takes no custom gradient or Jacobian: it differentiates the mapped
            # stage itself (through the compiled Jacobian)
            del opts["grad_f"], opts["jac_g"]
        lbs = np.broadcast_to(np.asarray(lbg, float), (ng,))
        ubs = np.broadcast_to(np.asarray(ubg, float), (ng,))
        return self._finish(nlp, opts, solver, options, max_iter, tol, qp, np.tile(lbs, N),
                            np.tile(ubs, N), ns, pars, ng)


def _psd_curvature(H: ca.SX) -> ca.SX:
    """The upper triangle of the positive semi-definite part of a symmetric SX matrix whose
    structural nonzeros lie in at most two rows and columns (one constraint row curved in
    two variables), in closed form: with the eigenvalues ``l1 >= l2`` of the 2x2 block
    ``B``, ``P = (l1+ (B - l2 I) - l2+ (B - l1 I)) / (l1 - l2)`` (``l+ = max(l, 0)``),
    ``l+ I`` where they coincide."""
    idx = sorted(set(H.sparsity().row()) | set(H.sparsity().get_col()))
    n = H.size1()
    if len(idx) > 2:
        raise ValueError(f"curved_rows: their curvature involves {len(idx)} variables; the "
                         "closed-form positive part takes at most 2")
    out = ca.SX(n, n)
    if not idx:
        return out
    if len(idx) == 1:
        i = idx[0]
        out[i, i] = ca.fmax(H[i, i], 0)
        return out
    i, j = idx
    a, b, c = H[i, i], H[i, j], H[j, j]
    r = ca.sqrt(0.25 * (a - c) ** 2 + b * b)
    l1, l2 = 0.5 * (a + c) + r, 0.5 * (a + c) - r
    p1, p2 = ca.fmax(l1, 0), ca.fmax(l2, 0)
    d = ca.fmax(l1 - l2, 1e-300)
    sep = l1 - l2 > 1e-12 * (ca.fabs(l1) + ca.fabs(l2) + 1e-300)
    pa = ca.if_else(sep, (p1 * (a - l2) - p2 * (a - l1)) / d, 0.5 * (p1 + p2))
    pc = ca.if_else(sep, (p1 * (c - l2) - p2 * (c - l1)) / d, 0.5 * (p1 + p2))
    pb = ca.if_else(sep, (p1 - p2) * b / d, 0)
    out[i, i], out[i, j], out[j, j] = pa, pb, pc
    return out


def _stage_map(f: ca.Function, N: int) -> ca.Function:
    """``f`` over ``N`` stages with its parameter input (``p``, input 4) given once, not
    repeated into an N-column matrix in the graph (``reduce_in``; no faster measurably
    here: a compiled SX stage still reads each parameter it is given at every stage)."""
    return f.map(f"{f.name()}_map", "serial", N, [4], [])


def _merge(a: dict[str, Any], b: dict[str, Any]) -> None:
    for k, v in b.items():
        if isinstance(v, dict) and isinstance(a.get(k), dict):
            _merge(a[k], v)
        else:
            a[k] = v


class OCPSolver:
    """A built OCP: ``solve`` passes numbers only, warm-started from the last solution."""

    def __init__(self, nlp: ca.Function, ocp: MultipleShootingOCP, lbw: np.ndarray,
                 ubw: np.ndarray, lbg: np.ndarray, ubg: np.ndarray, n_soft: int,
                 sizes: list[tuple[str, int]], kind: str, block: int | None = None) -> None:
        self.nlp, self.ocp = nlp, ocp
        self.block = block  # constraint rows per stage (None: stages differ)
        self.lbw, self.ubw, self.lbg, self.ubg = lbw, ubw, lbg, ubg
        self.n_soft, self.sizes, self.kind = n_soft, sizes, kind
        self._last: dict[str, np.ndarray] | None = None

    @property
    def warm(self) -> bool:
        """Does the next solve start from the previous solution (shifted)?"""
        return self._last is not None

    def reset(self) -> None:
        self._last = None

    def _pack(self, p: Any, x0: np.ndarray, u_prev: np.ndarray, params: dict[str, Any]
              ) -> np.ndarray:
        vals = {"p": p, "x0": x0, "u_prev": u_prev, **params}
        out = []
        for name, n in self.sizes:
            if name not in vals:
                raise ValueError(f"params: the value of {name!r} is missing")
            v = np.asarray(vals[name], float).ravel(order="F")
            if v.size != n:
                raise ValueError(f"params: {name!r} needs {n} numbers, got {v.size}")
            out.append(v)
        unknown = set(params) - {n for n, _ in self.sizes}
        if unknown:
            raise ValueError(f"params: unknown name(s) {sorted(unknown)}")
        return np.concatenate(out)

    def solve(self, x0: Any, p: Any, u_prev: Any = None, params: dict[str, Any] | None = None,
              guess: tuple[np.ndarray, np.ndarray] | None = None,
              u_ub: np.ndarray | None = None) -> OCPSolution:
        """Solve from the measured state ``x0`` with model parameters ``p``.

        ``guess = (x_plan (N+1, nx), u_plan (N, nu))`` overrides the warm start (default:
        the previous solution shifted by one stage; at the first solve, ``x0`` held).
        ``u_ub`` (N, nu), physical units, tightens the inputs' upper bounds for this solve
        (a bound looser than the built one is ignored; the lower bounds hold)."""
        o, N = self.ocp, self.ocp.N
        x0 = np.asarray(x0, float).ravel()
        u_prev = np.zeros(o.nu) if u_prev is None else np.asarray(u_prev, float).ravel()
        P = self._pack(p, x0, u_prev, params or {})
        lbw, ubw = self.lbw.copy(), self.ubw.copy()
        lbw[:o.nx] = ubw[:o.nx] = x0 / o.xs
        if u_ub is not None:
            a, b = o.nx * (N + 1), o.nx * (N + 1) + o.nu * N
            ub_u = np.minimum(ubw[a:b], (np.asarray(u_ub, float).reshape(N, o.nu)
                                         / o.us).ravel())
            ubw[a:b] = np.maximum(ub_u, lbw[a:b])
        nw = lbw.size
        if guess is not None:
            xg, ug = guess
            w0 = np.r_[(np.asarray(xg, float) / o.xs).ravel(),
                       (np.asarray(ug, float) / o.us).ravel(), np.zeros(self.n_soft * N)]
            lam_x0, lam_g0 = np.zeros(nw), np.zeros(self.lbg.size)
        elif self._last is not None:
            w0, lam_x0, lam_g0 = self._shift()
            w0[:o.nx] = x0 / o.xs
        else:
            w0 = np.r_[np.tile(x0 / o.xs, N + 1), np.tile(np.clip(u_prev, o._u_lb, o._u_ub) /
                                                         o.us, N), np.zeros(self.n_soft * N)]
            lam_x0, lam_g0 = np.zeros(nw), np.zeros(self.lbg.size)
        w0 = np.clip(w0, lbw, ubw)
        t0 = time.perf_counter()
        r = self.nlp(x0=w0, p=P, lbx=lbw, ubx=ubw, lbg=self.lbg, ubg=self.ubg,
                     lam_x0=lam_x0, lam_g0=lam_g0)
        dt = time.perf_counter() - t0
        st = self.nlp.stats()
        w = np.asarray(r["x"], float).ravel()
        gval = np.asarray(r["g"], float).ravel()
        pres = float(np.max(np.maximum(np.maximum(self.lbg - gval, gval - self.ubg), 0.0),
                            initial=0.0))
        lam_g = np.asarray(r["lam_g"], float).ravel()
        grad = st.get("iterations", {}) if isinstance(st.get("iterations"), dict) else {}
        dres = float(grad.get("inf_du", [np.nan])[-1]) if grad.get("inf_du") else float("nan")
        out = (ipopt_outcome(st, dt, pres, dres) if self.kind == "ipopt"
               else casadi_outcome(st, "sqpmethod", dt, pres, dres))
        if out.ok and pres > SOLUTION_VIOLATION:  # "success" with constraints violated
            out = out.replace(status=Status.NOT_CONVERGED,
                              message=f"{out.message}; constraints violated by {pres:.2g}")
        self._last = {"w": w, "lam_x": np.asarray(r["lam_x"], float).ravel(), "lam_g": lam_g}
        nx, nu = o.nx, o.nu
        X = w[:nx * (N + 1)].reshape(N + 1, nx) * o.xs
        U = w[nx * (N + 1):nx * (N + 1) + nu * N].reshape(N, nu) * o.us
        Sl = w[nx * (N + 1) + nu * N:].reshape(N, self.n_soft) if self.n_soft else \
            np.zeros((N, 0))
        return OCPSolution(X, U, Sl, float(r["f"]), out)

    def _shift(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        o, N, last = self.ocp, self.ocp.N, self._last
        assert last is not None
        nx, nu, ns = o.nx, o.nu, self.n_soft

        def sh(v: np.ndarray) -> np.ndarray:
            a = v[:nx * (N + 1)].reshape(N + 1, nx)
            b = v[nx * (N + 1):nx * (N + 1) + nu * N].reshape(N, nu)
            c = v[nx * (N + 1) + nu * N:].reshape(N, ns) if ns else np.zeros((N, 0))
            return np.r_[np.vstack([a[1:], a[-1:]]).ravel(), np.vstack([b[1:], b[-1:]]).ravel(),
                         np.vstack([c[1:], c[-1:]]).ravel() if ns else np.zeros(0)]

        lam_g = last["lam_g"].copy()
        if self.block is not None and lam_g.size == self.block * N:
            g = lam_g.reshape(N, self.block)
            lam_g = np.vstack([g[1:], g[-1:]]).ravel()
        return sh(last["w"]), sh(last["lam_x"]), lam_g
