"""Controllers: the LTV-MPC's QP against a hand-built dense QP, in-place updates, KKT,
fallbacks, exact penalty, the NMPC's region constraint, the OCP builder, discretisation."""

import dataclasses

import numpy as np
import osqp
import pytest
from conftest import central_jacobian

from vehstab.core.status import Status
from vehstab.models import SimulationSettings, paper_vehicle, simulate
from vehstab.models.actuators import ActuatorSettings
from vehstab.ocp import (
    LTVMPC,
    NMPC,
    DriverRequest,
    Limits,
    MPCSettings,
    Weights,
    discrete_step,
    scenario,
    substeps,
    yaw_rate_reference,
)
from vehstab.ocp import transcription as tr

#: The controllers' nominal actuators: none (the 5-state model, the command acts at once) and
#: the default lags behind a dead time (the 7-state model, the OCP starting a step ahead).
ACTUATORS = {"ideal": ActuatorSettings.none(), "lagged": ActuatorSettings()}


@pytest.fixture(params=list(ACTUATORS))
def act(request):
    return ACTUATORS[request.param]


def _drive(mpc, n, delta=0.03, tb=300.0, vx=30.0):
    car = paper_vehicle()
    from vehstab.models import HybridPlant

    plant = HybridPlant(car)
    w = vx / car.Re
    s = plant.initial_state([vx, 0.0, 0.0, w, w])
    for k in range(n):
        u, info = mpc.step(s.t, s.xa, DriverRequest(delta if k > 2 else 0.0, tb))
        s = plant.advance(s, u, s.t + mpc.settings.dt).state
    return s, u, info


def _dense_qp(L, st, table_rows):
    """The LTV-MPC's QP written out densely from the same linearisation, independently of
    the sparse assembly."""
    N, lim = st.horizon, st.limits
    xs, us = L["xs"], L["us"]
    nx, nu = len(xs), 2
    n = nx * N + nu * N + N
    iX = lambda k: slice(nx * k, nx * (k + 1))  # noqa: E731  X_{k+1}
    iU = lambda k: slice(nx * N + nu * k, nx * N + nu * (k + 1))  # noqa: E731
    iS = lambda k: nx * N + nu * N + k  # noqa: E731
    rows, lo, hi = [], [], []
    Sx, Su = np.diag(xs), np.diag(us)
    for k in range(N):
        A, B = L["A_k"][k], L["B_k"][k]
        c = L["F"][:, k] - A @ L["xb"][:, k] - B @ L["ub"][k]
        for i in range(nx):
            r = np.zeros(n)
            r[iX(k)] = np.eye(nx)[i] * xs[i] / xs[i]
            # x_{k+1} = A x_k + B u_k + c, x = Sx X, u = Su U
            r[iU(k)] -= (B @ Su)[i] / xs[i]
            rhs = c[i] / xs[i]
            if k > 0:
                r[iX(k - 1)] -= (A @ Sx)[i] / xs[i]
            else:
                rhs += (A @ L["x0"])[i] / xs[i]
            rows.append(r)
            lo.append(rhs)
            hi.append(rhs)
    for k in range(N):
        for j in range(nu):
            r = np.zeros(n)
            r[iU(k).start + j] = 1.0
            rows.append(r)
            if j == 0:
                lo.append(-lim.delta / us[0])
                hi.append(lim.delta / us[0])
            else:
                tlo, thi = 0.0, lim.tb_max
                if st.region:
                    tlo = max(tlo, L["ub"][k, 1] - st.tb_window)
                    thi = min(thi, L["ub"][k, 1] + st.tb_window)
                lo.append(tlo / us[1])
                hi.append(thi / us[1])
    du = np.array([lim.delta_rate, lim.tb_rate]) * st.dt
    for k in range(N):
        for j in range(nu):
            r = np.zeros(n)
            r[iU(k).start + j] = 1.0
            if k > 0:
                r[iU(k - 1).start + j] = -1.0
                lo.append(-du[j] / us[j])
                hi.append(du[j] / us[j])
            else:
                lo.append((L["u_prev"][j] - du[j]) / us[j])
                hi.append((L["u_prev"][j] + du[j]) / us[j])
            rows.append(r)
    c_, a_, tbar, _ = table_rows
    for k in range(N):
        for sgn in (1.0, -1.0):
            r = np.zeros(n)
            r[iU(k).start] = sgn * us[0]
            r[iU(k).start + 1] = -a_[k] * us[1]
            r[iS(k)] = -0.01
            rows.append(r)
            lo.append(-np.inf)
            hi.append(c_[k] - a_[k] * tbar[k] - 1e-5)
    for k in range(N):
        r = np.zeros(n)
        r[iS(k)] = 1.0
        rows.append(r)
        lo.append(0.0)
        hi.append(np.inf)
    return np.array(rows), np.array(lo), np.array(hi)


def test_ltv_qp_equals_hand_built_dense_qp(bound, act):
    mpc = LTVMPC(bound=bound, settings=MPCSettings(horizon=12, actuators=act))
    _drive(mpc, 15)
    L = mpc.last_qp
    Ad, lod, hid = _dense_qp(L, mpc.settings, L["half_planes"])
    A = mpc.qp.A.toarray()
    assert A.shape == Ad.shape
    assert np.abs(A - Ad).max() < 1e-9 * max(1.0, np.abs(Ad).max())
    fin = np.isfinite(lod)
    assert np.array_equal(fin, np.isfinite(mpc.qp.l))
    assert np.abs(mpc.qp.l[fin] - lod[fin]).max() < 1e-9
    fin = np.isfinite(hid)
    assert np.abs(mpc.qp.u[fin] - hid[fin]).max() < 1e-9


def test_ltv_cost_equals_the_task_cost(bound, act):
    """1/2 z'Pz + q'z + const is the stage cost of the task module's docstring, evaluated
    directly in physical units at random z."""
    st = MPCSettings(horizon=8, actuators=act)
    mpc = LTVMPC(bound=bound, settings=st)
    _drive(mpc, 6)
    L, N, W = mpc.last_qp, st.horizon, st.weights
    P = mpc.qp.P.toarray()
    P = P + P.T - np.diag(np.diag(P))
    rng = np.random.default_rng(1)

    nx = len(L["xs"])

    def task_cost(z):
        X = z[:nx * N].reshape(N, nx) * L["xs"]
        U = z[nx * N:(nx + 2) * N].reshape(N, 2) * L["us"]
        S = z[(nx + 2) * N:] * 0.01
        J = 0.0
        for k in range(N):
            vk = max(abs(L["xb_next"][0, k]), 1.0)  # sideslip = vy / vx on the plan
            J += ((X[k, 2] - L["r_ref"][k]) / W.yaw_rate) ** 2
            J += (X[k, 1] / (vk * W.sideslip)) ** 2
            J += ((U[k, 0] - L["d_req"][k]) / W.delta) ** 2
            J += ((U[k, 1] - L["t_req"][k]) / W.tb) ** 2
            prev = U[k - 1] if k > 0 else L["u_prev"]
            J += ((U[k, 0] - prev[0]) / W.delta_rate) ** 2
            J += ((U[k, 1] - prev[1]) / W.tb_rate) ** 2
            J += W.slack * S[k] + 0.5 * (S[k] / 0.01) ** 2
        return J

    z0 = np.zeros(P.shape[0])
    c0 = task_cost(z0)
    for _ in range(3):
        z = rng.normal(size=P.shape[0])
        z[(nx + 2) * N:] = np.abs(z[(nx + 2) * N:])
        qp_val = 0.5 * z @ P @ z + mpc.qp.q @ z
        assert qp_val + c0 == pytest.approx(task_cost(z), rel=1e-9, abs=1e-6)


def test_updated_problem_equals_a_fresh_one(bound, act):
    st = MPCSettings(horizon=10, actuators=act)
    a = LTVMPC(bound=bound, settings=st)
    s, u, _ = _drive(a, 20)
    plan, uprev = a._plan_u.copy(), a._u_prev.copy()
    req = DriverRequest(0.03, 300.0)
    ua, _ = a.step(s.t, s.xa, req)
    b = LTVMPC(bound=bound, settings=st)
    b._plan_u, b._u_prev = plan, uprev
    ub, _ = b.step(s.t, s.xa, req)
    for name in ("l", "u", "q"):
        assert np.array_equal(getattr(a.qp, name), getattr(b.qp, name))
    assert (a.qp.A != b.qp.A).nnz == 0 and (a.qp.P != b.qp.P).nnz == 0
    assert np.array_equal(a.qp.A.indices, b.qp.A.indices)  # the pattern never changes
    assert np.abs(ua - ub).max() < 1e-6 * np.array([0.1, 1000]).max()


def test_pattern_keeps_structural_zeros(bound):
    """At delta = 0 and vy = r = 0 the lateral-longitudinal couplings are exactly zero;
    they stay in the pattern so later values fit in place."""
    mpc = LTVMPC(bound=bound, settings=MPCSettings(horizon=5))
    car = paper_vehicle()
    w = 30 / car.Re
    mpc.step(0.0, [30.0, 0.0, 0.0, w, w], DriverRequest(0.0, 0.0))
    assert np.sum(mpc.qp.A.data == 0.0) > 0
    nnz = mpc.qp.A.nnz
    mpc.step(0.02, [30.0, 0.1, 0.05, w, w], DriverRequest(0.02, 300.0))
    assert mpc.qp.A.nnz == nnz


def test_ltv_solution_meets_kkt(bound, act):
    mpc = LTVMPC(bound=bound, settings=MPCSettings(horizon=15, eps=1e-7, actuators=act))
    _drive(mpc, 25, delta=0.05)
    z, y = mpc.last_qp["z"], mpc.last_qp["y"]
    P = mpc.qp.P.toarray()
    P = P + P.T - np.diag(np.diag(P))
    A, lo, hi = mpc.qp.A, mpc.qp.l, mpc.qp.u
    Az = A @ z
    assert np.max(np.maximum(np.maximum(lo - Az, Az - hi), 0)) < 1e-6
    stat = P @ z + mpc.qp.q + A.T @ y
    assert np.abs(stat).max() < 1e-4 * max(1.0, np.abs(mpc.qp.q).max())
    # complementarity: y > 0 only on active upper bounds, y < 0 only on active lower bounds
    act_hi = y > 1e-6
    act_lo = y < -1e-6
    assert np.all(np.abs(Az[act_hi] - hi[act_hi]) < 1e-5)
    assert np.all(np.abs(Az[act_lo] - lo[act_lo]) < 1e-5)


def test_exact_penalty_equals_hard_constraint_when_feasible(bound, act):
    """With the slacks forced to zero (hard region constraint) the QP has the same
    solution as with the L1-penalised slacks: the penalty is exact."""
    mpc = LTVMPC(bound=bound, settings=MPCSettings(horizon=12, actuators=act))
    _drive(mpc, 30, delta=0.05)
    qp = mpc.qp
    N = mpc.settings.horizon
    sols = []
    for hard in (False, True):
        hi = qp.u.copy()
        if hard:
            hi[-N:] = 0.0
        m = osqp.OSQP()
        m.setup(qp.P, qp.q, qp.A, qp.l, hi, verbose=False, eps_abs=1e-9, eps_rel=1e-9,
                max_iter=200000, polishing=True)
        r = m.solve(raise_error=False)
        assert str(r.info.status) == "solved"
        sols.append(r.x)
    # the region binds at this point (otherwise the test would prove nothing)
    L = mpc.last_qp
    c, a, tbar, _ = L["half_planes"]
    nx = len(L["xs"])
    U = sols[1][nx * N:(nx + 2) * N].reshape(N, 2) * L["us"]
    assert np.min(c - a * (U[:, 1] - tbar) - np.abs(U[:, 0])) < 1e-6
    assert np.abs(sols[0][-N:]).max() < 1e-7
    assert np.abs(sols[0] - sols[1]).max() < 1e-5


def test_fallback_under_injected_failure(bound):
    st = MPCSettings(horizon=10, max_iter=1)
    mpc = LTVMPC(bound=bound, settings=st)
    car = paper_vehicle()
    w = 30 / car.Re
    x = [30.0, 0.0, 0.0, w, w]
    u, info = mpc.step(0.0, x, DriverRequest(0.08, 400.0))
    assert info.fallback == "safe_input" and info.outcome.status is Status.MAX_ITERATIONS
    assert mpc.n_fallbacks == 1 and mpc.n_nonconverged == 1
    assert abs(u[0]) <= bound(30.0, u[1]) + 1e-12
    u2, info2 = mpc.step(0.02, x, DriverRequest(0.08, 400.0))
    assert info2.fallback == "shifted_plan" and mpc.n_fallbacks == 2
    assert abs(u2[0] - u[0]) <= st.limits.delta_rate * st.dt + 1e-12


@pytest.mark.parametrize("qp", ["osqp", "piqp"])
def test_qp_backends_agree(bound, qp, act):
    st = MPCSettings(horizon=10, qp=qp, eps=1e-8, actuators=act, deadline_ms=np.inf)
    mpc = LTVMPC(bound=bound, settings=st)
    _, u, info = _drive(mpc, 10)
    ref = LTVMPC(bound=bound, settings=dataclasses.replace(st, qp="osqp"))
    _, uref, _ = _drive(ref, 10)
    assert info.outcome.ok and mpc.n_fallbacks == 0
    assert abs(u[0] - uref[0]) < 1e-5 and abs(u[1] - uref[1]) < 0.1  # N m of ~300


def test_nmpc_meets_the_region_constraint_and_matches_ltv(bound, act):
    sc = scenario("brake-in-turn", 40.0)
    st = MPCSettings(horizon=15, actuators=act, deadline_ms=np.inf)  # convergence, not time
    n = NMPC(bound=bound, settings=st)
    from vehstab.models import HybridPlant

    plant = HybridPlant(paper_vehicle(), settings=SimulationSettings(pose=True))
    s = plant.initial_state(sc.x0)
    for _ in range(130):
        req = sc.request(s.t, s.xa, st.dt, st.horizon)
        u, info = n.step(s.t, s.xa[:5], req)
        assert info.outcome.ok
        s = plant.advance(s, u, s.t + st.dt).state
    solver = n._solvers[n._active]
    nx = solver.ocp.xs.size
    X = solver._last["w"][:nx * (st.horizon + 1)].reshape(-1, nx) * solver.ocp.xs
    U = n._plan_u
    dmax = bound(X[:-1, 0], U[:, 1])
    assert np.all(np.abs(U[:, 0]) <= dmax + 1e-7)
    assert np.min(dmax - np.abs(U[:, 0])) < 1e-4  # it binds at t = 2.6 s
    assert n.n_fallbacks == 0


def test_nmpc_exact_and_gauss_newton_hessians_agree(bound):
    car = paper_vehicle()
    w = 40 / car.Re
    x = [40.0, -0.3, 0.04, w, w]
    us = []
    for h in ("gauss-newton", "exact"):
        n = NMPC(bound=bound, settings=MPCSettings(horizon=10, hessian=h, nlp_tol=1e-9,
                                                   nlp_acceptable_tol=None, deadline_ms=np.inf))
        u, info = n.step(0.0, x, DriverRequest(0.03, 300.0))
        assert info.outcome.ok
        us.append(u)
    assert np.abs(us[0] - us[1]).max() < 1e-5 * 1000


def _nlp_point(solver, rng, p=None):
    """A random NLP point (scaled variables near a 30-45 m/s turn) and its parameters
    (``p``: the model's and, for a bound over roads, the region's numbers)."""
    o, N = solver.ocp, solver.ocp.N
    car = paper_vehicle()
    vx = rng.uniform(30, 45, N + 1)
    wheel = vx / car.Re * rng.uniform(0.9, 1.0, (2, N + 1))
    cols = [vx, rng.normal(0, 0.5, N + 1), rng.normal(0, 0.1, N + 1), wheel.T]
    if o.xs.size == 7:  # the actual steering and torque behind the actuators' lags
        cols += [rng.uniform(-0.05, 0.05, N + 1), rng.uniform(0, 800, N + 1)]
    X = np.column_stack(cols) / o.xs
    U = np.column_stack([rng.uniform(-0.05, 0.05, N), rng.uniform(0, 800, N)]) / o.us
    S = rng.uniform(0, 1e-3, N * solver.n_soft)
    w = np.r_[X.ravel(), U.ravel(), S]
    P = solver._pack(car.to_vector() if p is None else p, X[0] * o.xs, [0.01, 200.0],
                     {"r_ref": rng.normal(0, 0.1, N), "delta_req": rng.normal(0, 0.03, N),
                      "Tb_req": rng.uniform(0, 600, N)})
    return w, P


def test_nmpc_stagewise_nlp_equals_the_expanded_one(bound, rng, act):
    """The stage-wise NLP (one compiled stage, derivatives scattered by fixed sparse maps)
    has the value, constraint Jacobian, gradient and Gauss-Newton Hessian of the NLP the
    generic builder writes stage by stage and CasADi differentiates (1e-9)."""
    st = MPCSettings(horizon=8, actuators=act)
    solvers = {m: NMPC(bound=bound, settings=dataclasses.replace(st, nlp_functions=m)).build(1)
               for m in ("compiled", "interpreted", "expanded")}
    ref = solvers["expanded"].nlp
    for _ in range(3):
        w, P = _nlp_point(solvers["expanded"], rng)
        f0, g0 = (np.array(v, float) for v in ref.get_function("nlp_jac_g")(w, P))
        gf0 = [np.array(v, float) for v in ref.get_function("nlp_grad_f")(w, P)]
        # with lam_g = 0 the expanded Gauss-Newton Hessian is 2 lam_f J'J as well
        h0 = np.array(ref.get_function("nlp_hess_l")(w, P, 1.7, np.zeros(f0.size)), float)
        for mode in ("compiled", "interpreted"):
            nl = solvers[mode].nlp
            f1, g1 = (np.array(v, float) for v in nl.get_function("nlp_jac_g")(w, P))
            assert np.abs(f1 - f0).max() < 1e-9
            assert np.abs(g1 - g0).max() < 1e-9 * max(1.0, np.abs(g0).max())
            gf1 = [np.array(v, float) for v in nl.get_function("nlp_grad_f")(w, P)]
            assert abs(gf1[0].item() - gf0[0].item()) < 1e-9 * max(1.0, abs(gf0[0].item()))
            assert np.abs(gf1[1] - gf0[1]).max() < 1e-9 * max(1.0, np.abs(gf0[1]).max())
            h1 = np.array(nl.get_function("nlp_hess_l")(w, P, 1.7, np.zeros(f0.size)), float)
            assert np.abs(np.triu(h1) - np.triu(h0)).max() < 1e-9 * np.abs(h0).max()


def test_nmpc_stagewise_gradient_against_finite_differences(bound, rng, act):
    """The scattered gradient and Jacobian are the derivatives of the stage-wise NLP's own
    f and g (central differences), independently of the expanded build."""
    solver = NMPC(bound=bound, settings=MPCSettings(horizon=5, actuators=act)).build(1)
    w, P = _nlp_point(solver, rng)
    nl = solver.nlp
    fg = nl.get_function("nlp_jac_g")
    g_of = lambda v: np.array(fg(v, P)[0], float).ravel()  # noqa: E731
    J_fd = central_jacobian(g_of, w, 1e-6)
    J = np.array(fg(w, P)[1], float)
    assert np.abs(J - J_fd).max() < 1e-5 * max(1.0, np.abs(J).max())
    gf = nl.get_function("nlp_grad_f")
    f_of = lambda v: np.array([float(gf(v, P)[0])])  # noqa: E731
    g_fd = central_jacobian(f_of, w, 1e-6).ravel()
    assert np.abs(np.array(gf(w, P)[1], float).ravel() - g_fd).max() < \
        1e-5 * max(1.0, np.abs(g_fd).max())


def test_nmpc_modes_give_the_same_input(bound):
    """compiled, interpreted and expanded NLP functions reach the same KKT point."""
    car = paper_vehicle()
    w = 40 / car.Re
    x = [40.0, -0.3, 0.04, w, w]
    us = {}
    for m in ("compiled", "interpreted", "expanded"):
        n = NMPC(bound=bound, settings=MPCSettings(horizon=10, nlp_functions=m, nlp_tol=1e-9,
                                                   nlp_acceptable_tol=None, deadline_ms=np.inf))
        u, info = n.step(0.0, x, DriverRequest(0.03, 300.0))
        assert info.outcome.ok, m
        us[m] = u
    for m in ("compiled", "interpreted"):
        assert abs(us[m][0] - us["expanded"][0]) < 1e-6
        assert abs(us[m][1] - us["expanded"][1]) < 1e-3


def test_nmpc_stagewise_refuses_what_it_cannot_serve():
    with pytest.raises(ValueError, match="nlp_functions"):
        MPCSettings(nlp_functions="jit")
    with pytest.raises(ValueError, match="expanded"):
        MPCSettings(nlp_functions="compiled", hessian="exact")
    with pytest.raises(ValueError, match="expanded"):
        MPCSettings(nlp_functions="interpreted", discretization="collocation")
    assert MPCSettings(hessian="exact").nlp_functions == "auto"  # auto: expanded there


def test_ocp_builder_ten_lines_docstring_example():
    code = tr.__doc__.split("::", 1)[1]
    lines = [ln[4:] for ln in code.splitlines() if ln.strip()]
    ns: dict = {}
    exec("\n".join(lines), ns)  # noqa: S102 - the documented example, run as written
    sol = ns["sol"]
    assert sol.outcome.status is Status.SUCCESS
    beta = sol.x[:, 1] / sol.x[:, 0]
    assert np.all(np.abs(beta) <= 0.05 + 1e-6)
    du = np.diff(np.vstack([[0, 0], sol.u]), axis=0)
    assert np.all(np.abs(du[1:, 0]) <= 0.5 * 0.05 + 1e-8)
    # it steers towards the yaw-rate target 0.1 rad/s
    assert sol.x[-1, 2] > 0.05


@pytest.mark.parametrize("vx", [3.0, 10.0, 40.0])
@pytest.mark.parametrize("method", ["rk4", "collocation"])
def test_discretisation_against_simulate(vx, method):
    car = paper_vehicle()
    p = car.to_vector()
    w = vx / car.Re
    x0 = np.array([vx, 0.05, 0.02, 0.97 * w, 0.97 * w])
    u = [0.02, 150.0]
    ref = simulate(x0, u, 0.2, car, dt=0.02,
                   settings=SimulationSettings(method="Radau", rtol=1e-12, atol=1e-12))
    F = discrete_step("original", 0.02, vx, method)
    x = x0.copy()
    for k in range(10):
        x = np.asarray(F(x, u, p)).ravel()
        scale = np.array([vx, 1.0, 1.0, w, w])
        assert np.abs((x - ref.x[k + 1]) / scale).max() < 1e-3
    # the frozen-speed form too
    Fe = discrete_step("equivalent", 0.02, vx, method)
    ze = np.asarray(Fe(x0[1:], u, np.r_[p, vx])).ravel()
    refe = simulate(x0[1:], u, 0.02, car, form="equivalent", vx=vx, dt=0.02,
                    settings=SimulationSettings(method="Radau", rtol=1e-12, atol=1e-12))
    assert np.abs((ze - refe.x[-1]) / np.array([1.0, 1.0, w, w])).max() < 1e-3


def test_substeps_scale_with_speed():
    assert substeps(0.02, 40.0) == 1
    assert substeps(0.02, 3.0) >= 4 and substeps(0.02, 1.0) >= substeps(0.02, 3.0)


def test_yaw_reference_analytic():
    car = paper_vehicle()
    cf = car.mu * car.front.By * car.front.Cy * car.front.Dy  # by hand, not the code's
    cr = car.mu * car.rear.By * car.rear.Cy * car.rear.Dy
    K = car.m * (car.lr / cf - car.lf / cr) / (car.lf + car.lr) ** 2
    assert K == pytest.approx(1.23e-3, rel=0.02) and car.understeer_gradient == \
        pytest.approx(K, rel=1e-12)
    L = car.lf + car.lr
    assert yaw_rate_reference(0.001, 30.0, car) == pytest.approx(30 * 0.001 / (L * (1 + K * 900)))
    amax = car.mu * (car.front.Dy + car.rear.Dy) / car.m
    assert amax / 9.81 == pytest.approx(0.294, abs=0.002)
    assert yaw_rate_reference(0.1, 30.0, car) == pytest.approx(0.85 * amax / 30)


@pytest.mark.parametrize("kw,field", [
    ({"horizon": 0}, "horizon"), ({"qp": "superscs"}, "qp"), ({"qp": "mosek"}, "qp"),
    ({"dt": -0.1}, "dt"), ({"qp": "hpipm"}, "hpipm"),
    ({"nlp_max_iter": 0}, "nlp_max_iter"), ({"nlp": "snopt"}, "nlp"),
    ({"hessian": "bfgs"}, "hessian"),
    ({"max_iter": 0}, "max_iter"), ({"tb_window": 0}, "tb_window"),
])
def test_bad_settings_named(kw, field):
    with pytest.raises(ValueError, match=field):
        MPCSettings(**kw)


def test_nmpc_iteration_cap_reaches_the_solver(bound):
    """nlp_max_iter is Ipopt's cap (it was silently min(max_iter, 200))."""
    car = paper_vehicle()
    w = 40 / car.Re
    n = NMPC(bound=bound, settings=MPCSettings(horizon=10, nlp_max_iter=1))
    u, info = n.step(0.0, [40.0, -0.3, 0.04, w, w], DriverRequest(0.03, 300.0))
    assert info.outcome.status is Status.MAX_ITERATIONS and info.outcome.iterations == 1
    assert info.fallback == "safe_input" and n.n_fallbacks == 1


def test_ltv_refuses_a_discretisation_it_does_not_use(bound):
    with pytest.raises(ValueError, match="discretization"):
        LTVMPC(bound=bound, settings=MPCSettings(discretization="collocation"))


def test_bad_weights_limits_and_keys():
    with pytest.raises(ValueError, match="Weights.yaw_rate"):
        Weights(yaw_rate=-1)
    with pytest.raises(ValueError, match="Limits.delta"):
        Limits(delta=2.0)
    with pytest.raises(ValueError, match="unknown MPC setting"):
        MPCSettings.from_dict({"horizn": 30})
    with pytest.raises(ValueError, match="unknown weights setting"):
        MPCSettings.from_dict({"weights": {"yaw": 1}})
    with pytest.raises(ValueError, match="bound"):
        LTVMPC(settings=MPCSettings(region=True))
    with pytest.raises(TypeError, match="vehicle"):
        NMPC("car")


def test_the_positive_part_of_a_2x2_curvature_by_hand():
    """[[1, 2], [2, 1]] has eigenvalues 3 and -1 along (1, 1) and (1, -1): its positive
    part is 3/2 [[1, 1], [1, 1]]; a definite block is kept, a negative one dropped."""
    import casadi as ca

    from vehstab.ocp.transcription import _psd_curvature

    a, b, c = ca.SX.sym("a"), ca.SX.sym("b"), ca.SX.sym("c")
    H = ca.SX(3, 3)
    H[0, 0], H[0, 2], H[2, 0], H[2, 2] = a, b, b, c
    f = ca.Function("P", [a, b, c], [ca.densify(_psd_curvature(H))])
    P = np.array(f(1.0, 2.0, 1.0))
    assert np.allclose(P, [[1.5, 0, 1.5], [0, 0, 0], [0, 0, 1.5]], atol=1e-14)
    assert np.allclose(np.array(f(2.0, 0.5, 1.0)), [[2, 0, 0.5], [0, 0, 0], [0, 0, 1]])
    assert np.allclose(np.array(f(-2.0, 0.5, -1.0)), 0.0)
    assert np.allclose(np.array(f(1.0, 0.0, 1.0)), np.diag([1.0, 0.0, 1.0]))
    # curved in one variable: its curvature where positive, else none
    H1 = ca.SX(3, 3)
    H1[1, 1] = a
    f1 = ca.Function("P1", [a], [ca.densify(_psd_curvature(H1))])
    assert np.allclose(np.array(f1(2.5)), np.diag([0.0, 2.5, 0.0]))
    assert np.allclose(np.array(f1(-2.5)), 0.0)


def test_the_rounded_regions_curvature_in_the_stagewise_hessian(bound, rng):
    """With region_rounding, the stage-wise Hessian carries the positive part of the
    region rows' curvature: for lam_f = 0 and multipliers on those rows only, per stage
    the positive part (numpy eigh) of the exact Hessian CasADi forms in the expanded
    build (1e-9), and nothing from the other rows."""
    st = MPCSettings(horizon=5, region_rounding=1.0)
    s_c = NMPC(bound=bound, settings=st).build(1)
    s_e = NMPC(bound=bound, settings=dataclasses.replace(
        st, hessian="exact", nlp_functions="expanded")).build(1)
    o, N = s_c.ocp, s_c.ocp.N
    ng = s_c.block
    assert ng is not None
    nx, nX = o.nx, o.nx * (N + 1)
    checked = 0
    for _ in range(3):
        w, P = _nlp_point(s_e, rng)
        lam = np.zeros(N * ng)
        for k in range(N):
            lam[k * ng + nx + 2: k * ng + nx + 4] = rng.uniform(0.5, 2.0, 2)
        He = np.array(s_e.nlp.get_function("nlp_hess_l")(w, P, 0.0, lam), float)
        Hc = np.array(s_c.nlp.get_function("nlp_hess_l")(w, P, 0.0, lam), float)
        He = np.triu(He) + np.triu(He, 1).T
        want = np.zeros_like(He)
        for k in range(N):
            idx = [nx * k, nX + o.nu * k + 1]  # vx of stage k, its Tb
            B = He[np.ix_(idx, idx)]
            ev, V = np.linalg.eigh(B)
            want[np.ix_(idx, idx)] = (V * np.maximum(ev, 0)) @ V.T
            checked += bool(np.abs(B).max() > 1e-9)
        mask = np.zeros(He.shape, bool)
        for k in range(N):
            idx = [nx * k, nX + o.nu * k + 1]
            mask[np.ix_(idx, idx)] = True
        assert np.abs(He[~mask]).max() < 1e-12  # the region rows curve in (vx, Tb) alone
        assert np.abs(np.triu(Hc) - np.triu(want)).max() < 1e-9 * max(1.0, np.abs(want).max())
    assert checked > 0  # the rounding is curved at some of these points
