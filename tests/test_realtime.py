"""Real time, the standard manoeuvre and the baselines (issue 23): deadlines that fire and
are counted, iterates that are applied or refused, the sine with dwell and its FMVSS 126
metrics on hand-computed cases, the OCP builder's state constraints (path and terminal, both
builds), the envelope MPC and the ESC-like baseline."""

import dataclasses

import numpy as np
import pytest
from conftest import ideal

from vehstab.models import paper_vehicle, tyre_forces
from vehstab.models.actuators import ActuatorSettings
from vehstab.ocp import (
    ESC,
    LTVMPC,
    NMPC,
    DriverRequest,
    ESCSettings,
    Fallback,
    MPCSettings,
    StateConstraint,
    envelope_constraints,
    run_closed_loop,
    scenario,
    swd_reference_steer,
    swd_steer,
)
from vehstab.ocp.envelope import _peak_angle, rear_peak_slip_angle
from vehstab.ocp.metrics import swd_metrics
from vehstab.ocp.safety import usable_iterate
from vehstab.ocp.scenarios import SWD_STEPS, swd_end_of_steer
from vehstab.ocp.task import max_lateral_acceleration

CAR = paper_vehicle()
NO_ACT = ActuatorSettings.none()


# ----------------------------------------------------------------- the sine with dwell
def test_swd_steer_shape_by_hand():
    """0.7 Hz: the first peak at 1/(4 f) = 0.357 s after BOS, the sign change at 0.714 s,
    the second peak at 1.071 s held 0.5 s, back to zero at 1/f + 0.5 = 1.929 s."""
    A, bos, f = 0.02, 1.0, 0.7
    t = bos + np.array([-0.1, 0.0, 0.25 / f, 0.5 / f, 0.75 / f, 0.75 / f + 0.25,
                        0.75 / f + 0.5, 0.875 / f + 0.5, 1.0 / f + 0.5, 3.0])
    d = swd_steer(t, A, bos)
    want = [0.0, 0.0, A, 0.0, -A, -A, -A, -A * np.sin(np.pi / 4), 0.0, 0.0]
    assert np.allclose(d, want, atol=1e-12)
    assert swd_end_of_steer(bos) == pytest.approx(bos + 1 / f + 0.5)
    # continuous: no jump anywhere (sampled at 1 ms, the largest step is the slope's)
    tt = np.arange(0.9, 3.1, 1e-3)
    assert np.max(np.abs(np.diff(swd_steer(tt, A, bos)))) <= 2 * np.pi * f * A * 1e-3 * 1.01
    assert SWD_STEPS[0] == 1.5 and SWD_STEPS[-1] == 6.5 and len(SWD_STEPS) == 11


def test_swd_reference_steer_gives_the_lateral_acceleration():
    """At a small share of the grip the tyres are linear: the linear single-track steer
    ``a L (1 + K vx^2) / vx^2`` is the answer to 1 %; at a third of the grip the steady
    turn at ``A`` (its state's model residual below 1e-8) has ``vx r = a_max / 3``, within
    10 % of the linear steer."""
    from vehstab.region import solve_equilibrium

    vx = 35.0
    a = 0.02 * max_lateral_acceleration(CAR)
    lin = a * 2.5 * (1 + CAR.understeer_gradient * vx**2) / vx**2
    assert swd_reference_steer(CAR, vx, share=0.02) == pytest.approx(lin, rel=0.01)
    A = swd_reference_steer(CAR, vx)
    e = solve_equilibrium(vx, A, 0.0, CAR)
    assert e.residual < 1e-8 and e.stable
    assert vx * e.x[2] == pytest.approx(max_lateral_acceleration(CAR) / 3, rel=1e-7)
    assert A == pytest.approx(50 / 3 * lin, rel=0.1)
    sc = scenario("sine-with-dwell", vx, CAR)
    assert sc.params["amplitude"] == pytest.approx(6.5 * A)
    assert sc.params["tb"] == 0.0 and scenario("sine-with-dwell-brake", vx, CAR).params["tb"] \
        == 300.0
    assert scenario("sine-with-dwell", vx, CAR, amplitude=2.0).params["amplitude"] == \
        pytest.approx(2 * A)
    with pytest.raises(ValueError, match="amplitude"):
        scenario("sine-with-dwell", vx, CAR, amplitude=0.0)
    with pytest.raises(ValueError, match="amplitude"):
        scenario("brake-in-turn", vx, CAR, amplitude=2.0)


def test_swd_metrics_by_hand():
    """A yaw rate that rises to 0.1 rad/s at the first lobe, turns, peaks at -0.2 rad/s at
    t = 2.2 s and decays linearly to 0 at COS + 2 s: the ratios are read by hand."""
    bos, t_sign, cos = 1.0, 1.714, 2.929
    t = np.linspace(0.0, 6.0, 601)
    r = np.interp(t, [0, 1.357, t_sign, 2.2, cos + 2.0, 6.0], [0, 0.1, 0.0, -0.2, 0.0, 0.0])
    Y = 0.5 * np.maximum(t - bos, 0.0) ** 2  # Y(bos + 1.07) = 0.5 * 1.07^2
    m = swd_metrics(t, r, Y, bos, t_sign, cos, -1.0)
    assert m["yaw_rate_peak_radps"] == pytest.approx(-0.2)
    # r(cos + 1) = -0.2 (1 - (cos + 1 - 2.2) / (cos + 2 - 2.2)), over -0.2
    assert m["yaw_rate_ratio_1s"] == pytest.approx(1 - (cos + 1 - 2.2) / (cos + 2 - 2.2),
                                                   abs=1e-9)
    assert m["yaw_rate_ratio_175s"] == pytest.approx(1 - (cos + 1.75 - 2.2) /
                                                     (cos + 2 - 2.2), abs=1e-9)
    assert m["lateral_displacement_m"] == pytest.approx(0.5 * 1.07**2, rel=1e-3)
    # the mirror manoeuvre (steering to the other side first): the same ratios, the peak
    # and the displacement mirrored
    mir = swd_metrics(t, -r, -Y, bos, t_sign, cos, 1.0)
    assert mir["yaw_rate_peak_radps"] == pytest.approx(0.2)
    assert mir["yaw_rate_ratio_1s"] == pytest.approx(m["yaw_rate_ratio_1s"], abs=1e-12)
    assert mir["lateral_displacement_m"] == pytest.approx(m["lateral_displacement_m"])
    short = swd_metrics(t[t <= 3.5], r[t <= 3.5], Y[t <= 3.5], bos, t_sign, cos, -1.0)
    assert short["yaw_rate_ratio_1s"] is None and short["lateral_displacement_m"] is not None


# ----------------------------------------------------------------- deadlines
def test_usable_iterate_by_hand(bound):
    st = MPCSettings(actuators=NO_ACT)
    x = np.array([40.0, -0.3, 0.03, 133.0, 133.0])
    u_prev = np.array([0.005, 300.0])
    dmax = float(bound(40.0, 300.0))
    assert usable_iterate([0.005, 300.0], u_prev, x, st, bound, 900.0)
    # one step's rate: 0.5 rad/s * 0.02 s = 0.01 rad; 5000 N m/s * 0.02 s = 100 N m
    assert usable_iterate([0.0149, 399.0], u_prev, x, dataclasses.replace(st, region=False),
                          None, 900.0)
    assert not usable_iterate([0.0151, 300.0], u_prev, x, st, None, 900.0)
    assert not usable_iterate([0.005, 401.0], u_prev, x, st, None, 900.0)
    assert not usable_iterate([0.005, 300.0], u_prev, x, st, None, 250.0)  # the lock cap
    assert not usable_iterate([np.nan, 300.0], u_prev, x, st, None, 900.0)
    # the region at the iterate's own torque: just outside is refused
    near = np.array([dmax - 0.002, 300.0])
    assert usable_iterate(near + [0.001, 0], near, x, st, bound, 900.0)
    assert not usable_iterate(near + [0.003, 0], near, x, st, bound, 900.0)
    # a negative steer: the same bound on the other side, the same rate
    neg = near * [-1, 1]
    assert usable_iterate(neg - [0.001, 0], neg, x, st, bound, 900.0)
    assert not usable_iterate(neg - [0.003, 0], neg, x, st, bound, 900.0)
    assert not usable_iterate([-0.0151, 300.0], [-0.005, 300.0], x, st, None, 900.0)


def test_deadline_setting_is_checked():
    assert MPCSettings().deadline_s == pytest.approx(0.015)
    assert MPCSettings(dt=0.01).deadline_s == pytest.approx(0.0075)
    assert MPCSettings(deadline_ms=8).deadline_s == pytest.approx(0.008)
    assert MPCSettings(deadline_ms=np.inf).deadline_s == np.inf
    for bad in (0, -1.0, np.nan, "15", True):
        with pytest.raises(ValueError, match="deadline_ms"):
            MPCSettings(deadline_ms=bad)


def _drive(c, steps, x=(40.0, -0.3, 0.03, 133.0, 133.0), req=None):
    x = np.asarray(x, float)
    req = req or DriverRequest(0.01, 300.0)
    out = [c.step(0.02 * k, x, req) for k in range(steps)]
    return out


@pytest.mark.parametrize("kind", ["nmpc", "ltv"])
def test_a_deadline_that_fires_is_counted_and_its_iterate_applied(bound, kind):
    """A deadline far below one iteration: every solve after the first is stopped by the
    solver's own time limit (Ipopt max_wall_time, OSQP time_limit), each step is a miss, and
    the applied input is the iterate's first input where it passes the check, the fallback
    where it does not."""
    st = MPCSettings(horizon=10, actuators=NO_ACT, deadline_ms=1e-3)
    c = NMPC(CAR, bound, st) if kind == "nmpc" else LTVMPC(CAR, bound, st)
    out = _drive(c, 6)
    later = out[1:]  # the first step sets the back-end up
    assert all(info.outcome.status.value == "deadline" for _, info in later)
    assert all(info.deadline_missed for _, info in later)
    assert all(info.fallback in (Fallback.ITERATE, Fallback.SHIFTED_PLAN,
                                 Fallback.SAFE_INPUT) for _, info in later)
    assert c.n_nonconverged == sum(1 for _, i in out if i.fallback)
    x = np.array([40.0, -0.3, 0.03, 133.0, 133.0])
    for k in range(1, len(out)):
        u, info = out[k]
        if info.fallback is Fallback.ITERATE:  # the iterate's first input, as checked
            assert np.allclose(u, info.plan_u[0])
            assert usable_iterate(u, out[k - 1][0], x, st, bound, 1e9)


def test_no_deadline_no_miss_and_the_whole_step_check(bound):
    """Without a deadline nothing is missed. With OSQP's own time limit switched off (the
    user's solver_options win) a tiny deadline is caught by the check around the whole
    step: counted as a miss, the solution still applied (as for piqp and sqpmethod, which
    have only iteration caps)."""
    free = LTVMPC(CAR, bound, MPCSettings(horizon=10, actuators=NO_ACT, deadline_ms=np.inf))
    assert not any(i.deadline_missed for _, i in _drive(free, 4))
    late = LTVMPC(CAR, bound, MPCSettings(horizon=10, actuators=NO_ACT, deadline_ms=1e-3,
                                          solver_options={"time_limit": 1e10}))
    out = _drive(late, 4)
    assert all(i.deadline_missed and i.outcome.ok and i.fallback is Fallback.NONE
               for _, i in out[1:])


def test_closed_loop_counts_deadline_misses(bound):
    st, run = ideal(horizon=10, deadline_ms=1e-3)
    sc = scenario("brake-in-turn", 40.0, CAR, t_final=0.3)
    r = run_closed_loop(sc, NMPC(CAR, bound, st), CAR, bound=bound, run=run)
    m = r.metrics
    K = r.t.size - 1
    assert m["deadline_misses"] == int(np.sum(r.deadline_missed[:-1])) >= K - 1
    assert m["deadline_miss_share"] == pytest.approx(m["deadline_misses"] / K)
    assert m["iterate_steps"] == sum(f is Fallback.ITERATE for f in r.fallback[:-1])
    assert m["failed_steps"] >= m["iterate_steps"]
    back = type(r).from_dict(r.to_dict())
    assert np.array_equal(back.deadline_missed, r.deadline_missed)
    free = run_closed_loop(sc, NMPC(CAR, bound, dataclasses.replace(st, deadline_ms=np.inf)),
                           CAR, bound=bound, run=run)
    assert free.metrics["deadline_misses"] == 0 and free.deadline_missed is None


def test_no_garbage_collection_inside_a_controller_step(bound):
    """The closed loop pauses Python's cyclic collector for its steps and collects the
    young generations itself between them (a full collection inside a step took 12.5 ms:
    a spike in the step's time that was not the controller's). A controller that leaves
    2000 reference cycles a step would set off automatic collections inside its steps (the
    threshold is 700 allocations); none runs there, the collector is on again after the
    run, and the cycles are collected."""
    import gc

    class Littering:
        name = "littering"

        def __init__(self, inner):
            self.inner, self.in_step, self.inside = inner, False, 0

        def __getattr__(self, key):
            return getattr(self.inner, key)

        def step(self, *args):
            self.in_step = True
            try:
                for _ in range(2000):
                    cycle: list = []
                    cycle.append(cycle)
                return self.inner.step(*args)
            finally:
                self.in_step = False

    st, run = ideal()
    ctrl = Littering(ESC(CAR, None, st))

    def watch(phase, info):
        if phase == "start" and ctrl.in_step:
            ctrl.inside += 1

    sc = scenario("brake-in-turn", 30.0, CAR, t_final=1.0)
    assert gc.isenabled()
    gc.callbacks.append(watch)
    try:
        r = run_closed_loop(sc, ctrl, CAR, bound=bound, run=run)
    finally:
        gc.callbacks.remove(watch)
    assert r.t.size == 51 and ctrl.inside == 0
    assert gc.isenabled() and not gc.get_freeze_count()
    before = gc.collect()
    assert before < 2000  # the loop's own collections took the cycles of 49 of 50 steps


# ----------------------------------------------------------------- state constraints
def _plan(nmpc):
    s = nmpc._solvers[nmpc._active]
    nx = s.ocp.xs.size
    return s._last["w"][:nx * (nmpc.settings.horizon + 1)].reshape(-1, nx) * s.ocp.xs


@pytest.mark.parametrize("where", ["path", "terminal"])
def test_state_constraints_path_and_terminal_in_both_builds(where):
    """Ask for a yaw rate at the end of the horizon above the free plan's, ``r_N >= 1.05
    r_free(N)`` (terminal): the last predicted state meets it, with no slack, while the
    first states are far below it (the car takes time to yaw). As a path constraint, ``r_k
    >= 0.8 r_free(N)`` at every stage: the first stages cannot meet it, so their slack is
    positive. The expanded NLP and the stage Function give the
    same plan."""
    st = MPCSettings(horizon=12, region=False, actuators=NO_ACT, deadline_ms=np.inf,
                     nlp_acceptable_tol=None, nlp_tol=1e-6)
    x = [30.0, 0.0, 0.0, 100.0, 100.0]
    req = DriverRequest(0.02, 0.0)
    free = NMPC(CAR, None, st)
    free.step(0.0, x, req)
    r_min = (1.05 if where == "terminal" else 0.8) * float(_plan(free)[-1, 2])
    con = StateConstraint(lambda x, u, p: r_min - x[2], where)
    plans = []
    for build in ("expanded", "interpreted"):
        c = NMPC(CAR, None, dataclasses.replace(st, nlp_functions=build),
                 state_constraints=[con])
        _, info = c.step(0.0, x, req)
        assert info.outcome.ok
        X = _plan(c)
        plans.append(X)
        if where == "terminal":
            assert X[-1, 2] >= r_min - 1e-6 and X[1, 2] < 0.5 * r_min
            assert np.max(info.slack) < 1e-6
        else:
            assert info.slack[0] > 0.5 * r_min  # stage 0's end state cannot yaw that fast
    assert np.allclose(plans[0], plans[1], atol=1e-5)
    with pytest.raises(ValueError, match="where"):
        StateConstraint(lambda x, u, p: x[2], "initial")
    with pytest.raises(TypeError, match="StateConstraint"):
        NMPC(CAR, None, st, state_constraints=[lambda x, u, p: x[2]])


def test_rear_peak_slip_angle_is_the_tyre_peak():
    """Analytic for E = 0 (``tan(pi / (2 C)) / B``); for the car, the lateral force's slope
    by central differences of the tyre model is zero there."""
    assert _peak_angle(10.0, 1.5, 0.0) == pytest.approx(np.tan(np.pi / 3) / 10, rel=1e-6)
    a = rear_peak_slip_angle(CAR)
    h = 1e-5
    fp = tyre_forces(0.0, a + h, CAR, "rear", pure=True)[1]
    fm = tyre_forces(0.0, a - h, CAR, "rear", pure=True)[1]
    f0 = tyre_forces(0.0, a, CAR, "rear", pure=True)[1]
    assert abs(fp - fm) / (2 * h) < 1e-4 * abs(f0) / a
    assert abs(f0) == pytest.approx(CAR.mu * CAR.rear.Dy, rel=1e-6)


def test_envelope_mpc_keeps_its_bounds_on_the_plan(bound):
    """The envelope NMPC's plan meets ``|r| <= a_max / vx`` and the rear slip-angle bound at
    every predicted state (slack 0), and it keeps the car stable where the driver spins."""
    from vehstab.ocp.suite import make_controller

    st, run = ideal(horizon=15)
    c = make_controller("envelope", CAR, bound, st)
    assert c.name == "envelope" and not c.settings.region and len(c.state_constraints) == 2
    sc = scenario("brake-in-turn", 40.0, CAR, t_final=3.0)
    r = run_closed_loop(sc, c, CAR, bound=bound, run=run)
    assert r.metrics["stable"]
    X = _plan(c)
    a_max = max_lateral_acceleration(CAR)
    assert np.all(np.abs(X[1:, 2]) <= a_max / X[1:, 0] + 1e-6)
    t = (X[1:, 1] - CAR.lr * X[1:, 2]) / X[1:, 0]
    assert np.all(np.abs(t) <= np.tan(rear_peak_slip_angle(CAR)) + 1e-6)
    with pytest.raises(ValueError, match="alpha_peak"):
        envelope_constraints(CAR, alpha_peak=2.0)


# ----------------------------------------------------------------- the ESC-like baseline
def test_esc_law_by_hand():
    """kp = 1, no integral, no dead band, no sideslip term: an oversteering car is
    counter-steered by ``per_r * e`` and its brake released by ``|e| / brake_span``; an
    understeering one keeps the driver's steering, its brake released alike."""
    g = ESCSettings(kp=1.0, ki=0.0, deadband=0.0, deadband_share=0.0, brake_span=0.1,
                    sideslip_gain=0.0)
    esc = ESC(CAR, None, MPCSettings(actuators=NO_ACT), g)
    vx = 30.0
    req = DriverRequest(0.005, 200.0)
    from vehstab.ocp import yaw_rate_reference

    r_ref = float(yaw_rate_reference(0.005, vx, CAR))
    per_r = 2.5 * (1 + CAR.understeer_gradient * vx**2) / vx
    u, ref, c = esc.law(np.array([vx, 0.0, r_ref + 0.04, 100.0, 100.0]), req, CAR.mu, 0.02)
    assert ref == pytest.approx(r_ref) and c == pytest.approx(0.04)
    assert u[0] == pytest.approx(0.005 - per_r * 0.04)
    assert u[1] == pytest.approx(200.0 * (1 - 0.4))
    u, _, c = esc.law(np.array([vx, 0.0, r_ref - 0.02, 100.0, 100.0]), req, CAR.mu, 0.02)
    assert u[0] == pytest.approx(0.005) and u[1] == pytest.approx(200.0 * 0.8)
    with pytest.raises(ValueError, match="brake_span"):
        ESCSettings(brake_span=0.0)


def test_esc_holds_the_car_the_driver_spins(bound):
    st, run = ideal()
    sc = scenario("brake-in-turn", 40.0, CAR, t_final=5.0)
    from vehstab.ocp import DriverController

    drv = run_closed_loop(sc, DriverController(CAR, bound), CAR, bound=bound, run=run)
    esc = run_closed_loop(sc, ESC(CAR, None, st), CAR, bound=bound, run=run)
    assert not drv.metrics["stable"] and esc.metrics["stable"]
    du = np.abs(np.diff(esc.u[:, 0])) / st.dt
    assert np.all(du <= st.limits.delta_rate + 1e-9)
    assert esc.metrics["time_outside_controller_bound_s"] is None  # it knows no region
    # its deadline is checked around the step: a deadline below any step's time is missed
    # at every step but the first
    late = ESC(CAR, None, dataclasses.replace(st, deadline_ms=1e-6))
    req = DriverRequest(0.01, 100.0)
    x = np.array([30.0, 0.0, 0.0, 100.0, 100.0])
    assert [late.step(0.02 * k, x, req)[1].deadline_missed for k in range(3)] == \
        [False, True, True]


def test_controller_table_by_hand():
    """Two controllers, hand-made summary rows: counts, maxima, means and totals."""
    from vehstab.ocp.suite import controller_markdown, controller_table

    def row(c, stable, beta, dist, yaw, out, short, miss, steps, med, p99, mx, stop=None):
        return {"controller": c, "stable": stable, "max_sideslip_rad": beta,
                "braking_distance_m": dist, "stopping_distance_m": stop,
                "yaw_rate_rms_error": yaw, "time_outside_plant_region_s": out,
                "brake_shortfall_Nms": short, "deadline_misses": miss,
                "control_steps": steps, "solve_time_ms_median": med,
                "solve_time_ms_p99": p99, "solve_time_ms_max": mx}

    rows = [row("a", True, 0.02, 100.0, 0.01, 0.0, 10.0, 2, 200, 5.0, 8.0, 9.0),
            row("b", False, 0.5, 80.0, 0.2, 1.5, 0.0, 0, 100, 0.1, 0.2, 0.3, stop=70.0),
            row("a", True, 0.04, 120.0, 0.03, 0.5, 30.0, 3, 400, 7.0, 12.0, 16.0),
            row("a", True, 0.03, 110.0, 0.02, 0.0, 0.0, 0, 400, 6.0, 9.0, 10.0)]
    for r, (tb, mb) in zip(rows, ((0.2, 0.5), (None, None), (0.3, -0.25), (0.0, 0.9)),
                           strict=True):
        r["time_outside_basin_s"], r["min_basin_margin"] = tb, mb
    a, b = controller_table(rows)
    assert a["time_outside_basin_s"] == pytest.approx(0.5) and a["min_basin_margin"] == -0.25
    assert b["time_outside_basin_s"] == 0 and b["min_basin_margin"] is None
    assert (a["controller"], a["runs"], a["stable"]) == ("a", 3, 3)
    assert a["max_sideslip_rad"] == 0.04 and a["braking_distance_m"] == pytest.approx(110.0)
    assert a["yaw_rate_rms_error"] == pytest.approx(0.02)
    assert a["time_outside_plant_region_s"] == 0.5 and a["brake_shortfall_Nms"] == 40.0
    # 2 misses of 200 steps, 3 of 400 and none of 400: 5 of 1000
    assert a["deadline_misses"] == 5 and a["deadline_miss_share"] == pytest.approx(5 / 1000)
    assert a["solve_time_ms_median"] == 6.0 and a["solve_time_ms_p99"] == 12.0
    assert a["solve_time_ms_max"] == 16.0 and a["stopping_distance_m"] is None
    assert (b["stable"], b["stopped"], b["stopping_distance_m"]) == (0, 1, 70.0)
    md = controller_markdown(rows)
    assert "| a | 3/3 |" in md and "| b | 0/1 |" in md


def test_stage_cost_by_hand():
    """Three steps (four samples), weights of 1 except where named: the yaw-rate term is
    taken against the reference handed in (the driver's intent on the true road), not the
    one the controller recorded."""
    from vehstab.ocp.closed_loop import ClosedLoopResult, StoppedBy, stage_cost
    from vehstab.ocp.task import Weights

    t = np.array([0.0, 0.02, 0.04, 0.06])
    x = np.array([[10.0, 0.1, 0.2, 30.0, 30.0], [10.0, 0.0, 0.1, 30.0, 30.0],
                  [0.5, 0.2, 0.0, 30.0, 30.0], [0.5, 0.2, 0.0, 30.0, 30.0]])
    u = np.array([[0.01, 100.0], [0.03, 100.0], [0.03, 300.0], [0.03, 300.0]])
    drv = np.array([[0.0, 100.0], [0.0, 200.0], [0.0, 200.0], [0.0, 200.0]])
    own = np.full(4, 99.0)  # the controller's own reference: must not enter
    z = np.zeros(4)
    res = ClosedLoopResult("hand", "none", 10.0, t, x, np.zeros((4, 3)), u, drv, own, z, z,
                           z, ("",) * 4, (Fallback.NONE,) * 4, StoppedBy.END_TIME, "", (), {})
    W = Weights(yaw_rate=0.1, sideslip=1.0, delta=1.0, tb=100.0, delta_rate=0.01,
                tb_rate=100.0)
    ref = np.array([0.1, 0.1, 0.0])
    # step 0: yaw (0.2-0.1)/0.1 = 1 -> 1; sideslip 0.1/10 = 0.01 -> 1e-4; delta 0.01 -> 1e-4;
    #         Tb 0; rates 0 (the first step's change is from itself)
    # step 1: yaw 0; sideslip 0; delta 0.03 -> 9e-4; Tb (100-200)/100 -> 1;
    #         d delta 0.02/0.01 = 2 -> 4; d Tb 0
    # step 2: yaw 0; sideslip 0.2 / max(0.5, 1) = 0.2 -> 0.04; delta 9e-4;
    #         Tb (300-200)/100 -> 1; d delta 0; d Tb 200/100 = 2 -> 4
    want = (1 + 1e-4 + 1e-4) + (9e-4 + 1 + 4) + (0.04 + 9e-4 + 1 + 4)
    assert stage_cost(res, W, ref) == pytest.approx(want, rel=1e-12)


def test_percentiles_by_hand():
    """1..101 with a NaN: the median 51, p90 91, p99 100, max 101 (linear percentiles);
    nothing finite: None everywhere."""
    from vehstab.ocp.metrics import percentiles

    p = percentiles(np.r_[np.arange(1.0, 102.0), np.nan])
    assert p == {"median": 51.0, "p90": 91.0, "p99": 100.0, "max": 101.0}
    assert percentiles([np.nan]) == {"median": None, "p90": None, "p99": None, "max": None}
