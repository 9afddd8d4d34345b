"""One solver outcome: each back-end's own status reaches Status through its table (never
through its text), with the raw statistics kept beside it."""

import casadi as ca
import numpy as np
import pytest
import scipy.sparse as sp

from vehstab.core.outcome import (
    CASADI_UNIFIED_STATUS,
    IPOPT_STATUS,
    OSQP_STATUS,
    SolveOutcome,
    casadi_outcome,
    injected_fault,
    ipopt_outcome,
    osqp_outcome,
)
from vehstab.core.status import Status


def _osqp(l, u, **opts):
    import osqp

    P = sp.csc_matrix(np.eye(2))
    A = sp.csc_matrix(np.array([[1.0, 1.0], [1.0, 1.0]]))
    s = osqp.OSQP()
    s.setup(P, np.array([-1.0, -1.0]), A, np.asarray(l, float), np.asarray(u, float),
            verbose=False, **opts)
    return s.solve(raise_error=False)


def test_every_osqp_status_has_a_row():
    import osqp

    assert {int(v) for v in osqp.SolverStatus} == set(OSQP_STATUS)


def test_osqp_outcomes_by_status_code():
    ok = osqp_outcome(_osqp([-1, -1], [1, 1]).info)
    assert ok.status is Status.SUCCESS and ok.backend == "osqp" and ok.ok
    assert ok.stats["status_val"] == 1 and ok.iterations >= 1
    bad = osqp_outcome(_osqp([1, -1], [1, -1]).info)  # x1 + x2 = 1 and = -1
    assert bad.status is Status.INFEASIBLE and not bad.ok
    cap = osqp_outcome(_osqp([-1, -1], [0.3, 0.3], max_iter=1, check_termination=1).info)
    assert cap.status is Status.MAX_ITERATIONS and cap.stats["status_val"] == 7


class _Info:  # an OSQP info whose text says "solved" but whose code says otherwise
    status, status_val, iter, prim_res, dual_res, solve_time = "solved", 7, 4000, 1.0, 1.0, 0.1


def test_the_code_decides_not_the_text():
    assert osqp_outcome(_Info()).status is Status.MAX_ITERATIONS


def _nlp(max_iter, infeasible=False):
    x = ca.SX.sym("x", 2)
    nlp = {"x": x, "f": (x[0] - 1) ** 2 + x[1] ** 2, "g": ca.vertcat(x[0] + x[1], x[0] + x[1])}
    s = ca.nlpsol("s", "ipopt", nlp, {"print_time": 0, "ipopt": {
        "print_level": 0, "sb": "yes", "max_iter": max_iter}})
    lbg, ubg = ([1, -3], [2, -2]) if infeasible else ([1, 1], [2, 2])
    s(x0=[3, 3], lbg=lbg, ubg=ubg)
    return s.stats()


def test_ipopt_outcomes_by_return_status():
    assert ipopt_outcome(_nlp(100), 0.01, 0.0).status is Status.SUCCESS
    cap = ipopt_outcome(_nlp(1), 0.01, 0.1)
    assert cap.status is Status.MAX_ITERATIONS and cap.backend_status == \
        "Maximum_Iterations_Exceeded" and cap.iterations == 1
    inf = ipopt_outcome(_nlp(200, infeasible=True), 0.01, 1.0)
    assert inf.status is Status.INFEASIBLE
    # an unknown return status falls back to CasADi's unified one, never to SUCCESS
    assert ipopt_outcome({"return_status": "Something_New",
                          "unified_return_status": "SOLVER_RET_UNKNOWN"}, 0, 0).status \
        is Status.NOT_CONVERGED
    assert ipopt_outcome({"return_status": "Something_New"}, 0, 0).status is Status.FAILED
    assert IPOPT_STATUS["Maximum_WallTime_Exceeded"] is Status.DEADLINE


def test_conic_and_sqpmethod_outcomes_by_unified_status():
    H = ca.DM([[2, 0], [0, 2]])
    A = ca.DM([[1, 1]])
    for it, want in ((100, Status.SUCCESS), (1, Status.MAX_ITERATIONS)):
        q = ca.conic("q", "piqp", {"h": H.sparsity(), "a": A.sparsity()},
                     {"error_on_fail": False, "verbose": False, "piqp": {"max_iter": it}})
        q(h=H, g=[-2, 0], a=A, lba=1, uba=2)
        out = casadi_outcome(q.stats(), "piqp", 0.0, 0.0)
        assert out.status is want and out.backend == "piqp"
    assert set(CASADI_UNIFIED_STATUS) >= {"SOLVER_RET_SUCCESS", "SOLVER_RET_LIMITED",
                                          "SOLVER_RET_INFEASIBLE", "SOLVER_RET_NAN"}


def test_outcome_round_trip_and_faults():
    out = SolveOutcome(Status.MAX_ITERATIONS, 7, 0.01, 1e-3, np.nan, "osqp: max iter", "osqp",
                       "maximum iterations reached", {"iter": 7, "obj_val": float("inf")})
    back = SolveOutcome.from_dict(out.to_dict())
    assert back.status is out.status and back.iterations == 7 and back.stats["iter"] == 7
    assert back.stats["obj_val"] is None and np.isnan(back.dual_residual)
    assert injected_fault("solver").status is Status.FAULT
    assert injected_fault("stall").status is Status.DEADLINE
    with pytest.raises(TypeError):
        out.stats["iter"] = 8  # read-only
