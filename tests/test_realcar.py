"""The controllers on a real car (issue 22): sensors, the EKF, the road as an axis of the
region bound, actuators, and the floors (short runs; the whole suite is in
benchmarks/bench_realcar.py)."""

import json

import numpy as np
import pytest
from conftest import TEST_BOUND, ideal

from vehstab.models import paper_vehicle, vehicle_equations
from vehstab.models.actuators import Actuators, ActuatorSettings
from vehstab.models.sensors import SENSOR_NAMES, Sensors, SensorSettings, specific_forces
from vehstab.ocp import LTVMPC, NMPC, DriverController, MPCSettings, run_closed_loop, scenario
from vehstab.ocp.closed_loop import ClosedLoopResult, RunSettings, StoppedBy, estimation_metrics
from vehstab.ocp.estimator import EKF, EKFSettings
from vehstab.ocp.task import Belief, DriverRequest, Fallback
from vehstab.region import BoundSettings, RegionSettings, first_loss, region_bound

CAR = paper_vehicle()
ROADS = (0.3, 0.5, 0.7, 0.9, 0.95, 1.0)


@pytest.fixture(scope="module")
def roads_bound(bound_cache):
    """The coarse test grid over four roads (what a controller that estimates mu needs)."""
    return region_bound(CAR, BoundSettings(**TEST_BOUND), mus=ROADS, cache=bound_cache)


# ----------------------------------------------------------------------------- sensors
def test_specific_forces_are_the_tyre_and_drag_forces_over_the_mass():
    """By hand from the model's own force outputs (body axes, the front forces turned by
    the steering angle)."""
    x, u = [30.0, 0.5, 0.2, 30 / CAR.Re * 0.98, 30 / CAR.Re * 0.99], [0.02, 300.0]
    p = CAR.to_vector()
    e = {k: float(v) for k, v in vehicle_equations(*x, *u, p).items()
         if k in ("Fxf", "Fyf", "Fxr", "Fyr", "Fwx", "Fwy")}
    c, s = np.cos(u[0]), np.sin(u[0])
    ax = (e["Fxf"] * c - e["Fyf"] * s + e["Fxr"] - e["Fwx"]) / CAR.m
    ay = (e["Fxf"] * s + e["Fyf"] * c + e["Fyr"] - e["Fwy"]) / CAR.m
    got = [float(v) for v in specific_forces(np.array(x), np.array(u), p)]
    assert got == pytest.approx([ax, ay], rel=1e-12, abs=1e-12)


def test_sensor_noise_bias_and_seed():
    x, a, p = np.array([30.0, 0.3, 0.1, 90.0, 91.0]), np.array([0.01, 200.0]), CAR.to_vector()
    clean = Sensors(SensorSettings.none()).measure(x, a, p)
    ax, ay = specific_forces(x, a, p)
    assert clean.tolist() == pytest.approx([0.1, float(ax), float(ay), 90.0, 91.0, 0.01,
                                            200.0], abs=1e-12)
    st = SensorSettings(seed=7)
    s = Sensors(st)
    Y = np.array([s.measure(x, a, p) for _ in range(20000)])
    assert abs(s.gyro_bias) <= st.gyro_bias_max
    noise = Y - clean
    noise[:, 0] -= s.gyro_bias  # the bias is constant over the run
    assert np.std(noise, axis=0) == pytest.approx(st.std, rel=0.03)
    assert np.abs(np.mean(noise, axis=0)).max() < 4 * st.std.max() / np.sqrt(20000)
    # the same seed, the same measurements; another seed, others
    again = Sensors(SensorSettings(seed=7))
    assert np.array_equal(again.measure(x, a, p), Y[0])
    assert not np.array_equal(Sensors(SensorSettings(seed=8)).measure(x, a, p), Y[0])
    assert len(SENSOR_NAMES) == Y.shape[1]
    with pytest.raises(ValueError, match="SensorSettings.gyro"):
        SensorSettings(gyro=-1.0)
    with pytest.raises(ValueError, match="SensorSettings.seed"):
        SensorSettings(seed=-1)


# ----------------------------------------------------------------------------- actuators
def test_actuators_are_an_exact_lag_behind_a_dead_time():
    """By hand: a unit step commanded at t = 0 reaches the actuator at the dead time d and
    then 1 - exp(-(t - d) / tau); and against scipy's integration of da/dt = (c(t - d) -
    a) / tau for a random command sequence."""
    from scipy.integrate import solve_ivp

    st = ActuatorSettings(dead_time=0.03, tau_steer=0.05, tau_brake=0.08)
    act = Actuators(st, [0.0, 0.0])
    act.command(0.0, [1.0, 100.0])
    f = act.input_function(0.0, 0.2)
    assert f(0.02).tolist() == [0.0, 0.0]
    for t in (0.05, 0.1, 0.2):
        assert f(t) == pytest.approx([1 - np.exp(-(t - 0.03) / 0.05),
                                      100 * (1 - np.exp(-(t - 0.03) / 0.08))], rel=1e-12)
    rng = np.random.default_rng(3)
    dt, n = 0.02, 30
    cmds = np.c_[rng.uniform(-0.05, 0.05, n), rng.uniform(0, 800, n)]
    act = Actuators(st, [0.01, 50.0])
    got = []
    for k in range(n):
        act.command(k * dt, cmds[k])
        got.append(act.advance((k + 1) * dt))

    def c_at(t):
        j = int(np.floor((t - st.dead_time) / dt + 1e-9))
        return np.array([0.01, 50.0]) if j < 0 else cmds[min(j, n - 1)]

    def rhs(t, a):
        return (c_at(t) - a) / st.taus

    knots = np.r_[0.0, st.dead_time + dt * np.arange(n)]
    a, want = np.array([0.01, 50.0]), []
    grid = dt * np.arange(1, n + 1)
    pts = np.unique(np.r_[knots, grid])
    for t0, t1 in zip(pts[:-1], pts[1:], strict=True):
        a = solve_ivp(rhs, (t0, t1), a, rtol=1e-11, atol=1e-12, first_step=1e-5,
                      t_eval=[t1], args=()).y[:, -1] if t1 > t0 else a
        if np.any(np.isclose(t1, grid, atol=1e-12)):
            want.append(a.copy())
    assert np.abs(np.array(got) - np.array(want)).max() / 800 < 1e-8
    with pytest.raises(ValueError, match="dead_time"):
        ActuatorSettings(dead_time=0.6)


# ----------------------------------------------------------------------------- estimator
def _measured_run(scn, seed, t_final=4.0):
    """An ideal LTV run and the sensors' measurements of it (the plant's own road)."""
    b = region_bound(CAR, BoundSettings(**TEST_BOUND))
    st, run = ideal()
    r = run_closed_loop(scenario(scn, 40.0, t_final=t_final), LTVMPC(CAR, b, st), CAR,
                        bound=b, run=run)
    mu = r.road_mu if r.road_mu is not None else np.ones(len(r.t))
    ss = SensorSettings(seed=seed) if seed is not None else SensorSettings.none()
    sens = Sensors(ss)
    ys = [sens.measure(r.x[k], r.u[k], CAR.with_values({"mu": float(mu[k])}).to_vector())
          for k in range(len(r.t))]
    return r, ys, sens, ss


@pytest.fixture(scope="module")
def turn_run(bound_cache):
    return _measured_run("brake-in-turn", None)


def test_the_ekf_on_exact_measurements_finds_the_state_the_bias_and_the_road(turn_run):
    """Exact measurements of a brake-in-turn on mu 1. Told mu 1, the filter has vy to
    5 mm/s throughout. Told mu 0.7: in the steady turn (tyres in their linear range, where
    the force does not depend on mu) mu is not observable and the estimate holds its
    prior; once the brakes work the tyres, it finds mu 1 and vy follows."""
    r, ys, _, ss = turn_run
    right = EKF(CAR, 0.02, EKFSettings(sensors=ss))
    est = [right.start(ys[0])] + [right.step(y) for y in ys[1:]]
    X = np.array([e.x for e in est])
    assert np.abs(X[1:, 1] - r.x[1:, 1]).max() < 0.005  # vy [m/s], never measured
    assert np.abs(X[1:, 0] - r.x[1:, 0]).max() < 0.005
    assert abs(est[-1].mu - 1.0) < 0.005 and abs(est[-1].gyro_bias) < 1e-4
    wrong = EKF(CAR, 0.02, EKFSettings(sensors=ss, mu0=0.7))
    est = [wrong.start(ys[0])] + [wrong.step(y) for y in ys[1:]]
    mu = np.array([e.mu for e in est])
    X = np.array([e.x for e in est])
    braking = r.u[:, 1] > 50.0
    assert np.abs(mu[~braking & (r.t < 1.0)] - 0.7).max() < 0.05
    later = r.t >= 2.5
    assert np.abs(mu[later] - 1.0).max() < 0.02
    assert np.abs(X[later, 1] - r.x[later, 1]).max() < 0.02


def test_the_ekfs_covariance_is_not_overconfident(turn_run):
    """NEES of the five states and the bias, averaged over the run: at most its chi-square
    mean (6) for three seeds; an over-confident filter (too small a P) fails it."""
    r = turn_run[0]
    for seed in (0, 1, 2):
        sens = Sensors(SensorSettings(seed=seed))
        ekf = EKF(CAR, 0.02)
        nees = []
        for k in range(len(r.t)):
            y = sens.measure(r.x[k], r.u[k], CAR.to_vector())
            e = ekf.start(y) if k == 0 else ekf.step(y)
            if k >= 10:
                d = np.r_[e.x, e.gyro_bias] - np.r_[r.x[k], sens.gyro_bias]
                nees.append(d @ np.linalg.solve(ekf.P[:6, :6], d))
        assert 0.5 < np.mean(nees) < 6.0, seed


def test_the_ekf_finds_a_new_road_within_a_second():
    """The road goes 1.0 -> 0.4 at 2 s while the car brakes in a turn: the estimate is
    within 0.05 of 0.4 within 1 s and stays there."""
    r, ys, _, _ = _measured_run("mu-step", 5, t_final=3.5)
    ekf = EKF(CAR, 0.02)
    mu = np.array([(ekf.start(ys[0]) if k == 0 else ekf.step(ys[k])).mu
                   for k in range(len(ys))])
    after = r.t >= 2.0
    ax = np.array([ys[k][1] for k in range(len(ys))])
    assert np.mean(np.abs(ax[after])) > 0.1 * 9.81  # braking at 0.1 g or more
    close = np.abs(mu - 0.4) <= 0.05
    k0 = np.flatnonzero(after)[0]
    first = next(k for k in range(k0, len(mu)) if np.all(close[k:]))
    assert r.t[first] - 2.0 <= 1.0
    assert np.all(np.abs(mu[r.t < 2.0] - 1.0) < 0.1)


def test_estimation_metrics_by_hand():
    """A hand-made run: vx 10 m/s, true vy 0; the estimate's vy 0.1 m/s at two steps; the
    road 1.0 -> 0.4 at t = 1.0 s; the mu estimate 0.43 at 1.3 s, 0.5 at 1.4 s, 0.42 from
    1.5 s: found after 0.5 s (1.3 s is close but not held for 0.5 s)."""
    t = np.round(np.arange(0, 2.05, 0.1), 10)
    n = t.size
    x = np.tile([10.0, 0.0, 0.0, 30.0, 30.0], (n, 1))
    est = np.c_[x, np.zeros(n), np.ones(n)]
    est[[3, 7], 1] = 0.1
    road = np.where(t >= 1.0 - 1e-9, 0.4, 1.0)
    mu_est = np.ones(n)
    mu_est[(t >= 1.0 - 1e-9) & (t < 1.3 - 1e-9)] = 0.9
    mu_est[np.isclose(t, 1.3)] = 0.43
    mu_est[np.isclose(t, 1.4)] = 0.5
    mu_est[t >= 1.5 - 1e-9] = 0.42
    est[:, 6] = mu_est
    z = np.zeros(n)
    res = ClosedLoopResult("hand", "none", 10.0, t, x, np.zeros((n, 3)), np.zeros((n, 2)),
                           np.zeros((n, 2)), z, z, z, z, ("",) * n, (Fallback.NONE,) * n,
                           StoppedBy.END_TIME, "", (), {}, None, est, road)
    m = estimation_metrics(res, CAR)
    beta = np.arctan2(0.1, 10.0)
    assert m["sideslip_estimate_error_max_rad"] == pytest.approx(beta, rel=1e-12)
    assert m["sideslip_estimate_error_rms_rad"] == pytest.approx(beta * np.sqrt(2 / (n - 1)),
                                                                 rel=1e-12)
    assert m["mu_found_after_s"] == [pytest.approx(0.5, abs=1e-9)]
    assert m["mu_estimate_error_end"] == pytest.approx(0.02, abs=1e-12)


# ----------------------------------------------------------------------------- the road axis
def test_a_bound_over_roads_is_the_smallest_of_the_roads_it_covers(roads_bound):
    """By hand from the layers: between two roads the values are linear in mu where both
    roads have a boundary (else the smaller), less 4 w (1 - w) of the between-road margin
    field; a range of roads takes the elementwise smallest of its ends and the layers
    inside it, and the largest margin."""
    b = roads_bound
    assert b.mu.tolist() == list(ROADS)
    L = [b.eroded_layer(k) for k in range(len(ROADS))]
    cap = b.settings.delta_cap

    def at(k, w):  # a share w of the way from road k to road k + 1
        both = (L[k] > 0) & (L[k + 1] > 0) & (L[k] < cap) & (L[k + 1] < cap)
        lin = np.where(both, (1 - w) * L[k] + w * L[k + 1], np.minimum(L[k], L[k + 1]))
        return np.maximum(lin - 4 * w * (1 - w) * b.mu_margin[k], 0.0)

    E, m = b.values((0.4, 0.6))  # 0.4 and 0.6 halfway in (0.3, 0.5) and (0.5, 0.7)
    assert np.allclose(E, np.minimum(np.minimum(at(0, 0.5), L[1]), at(1, 0.5)), atol=1e-15)
    assert m == max(b.margin[:3])
    E, m = b.values(0.92)  # 40 % of the way from 0.9 to 0.95
    assert np.allclose(E, at(3, 0.4), atol=1e-15) and m == max(b.margin[3:5])
    E5, m5 = b.values(0.5)
    assert np.array_equal(E5, L[1]) and m5 == b.margin[1]
    # the margin field is 0 where the check found the interpolation below the exact values
    assert b.mu_margin.shape == (len(ROADS) - 1, b.speeds.size, b.tb.size)
    assert np.all(b.mu_margin >= 0) and np.any(b.mu_margin == 0)
    vx, tb = np.array([20.0, 35.0, 47.0]), np.array([0.0, 310.0, 640.0])
    band = b.delta_max(vx, tb, (0.3, 1.0))
    for mu in ROADS:
        assert np.all(band <= b.delta_max(vx, tb, mu) + 1e-15)
    # the CasADi forms agree with the numpy one
    f = b.function((0.4, 0.6))
    pf = b.parametric_function()
    Ef, mf = b.flat_values((0.4, 0.6))
    for v, T in zip(vx, tb, strict=True):
        d = float(b.delta_max(v, T, (0.4, 0.6)))
        assert float(f(v, T)) == pytest.approx(d, abs=1e-12)
        assert float(pf(v, T, Ef, mf)) == pytest.approx(d, abs=1e-12)
    with pytest.raises(ValueError, match=r"outside the roads of this bound \[0.3, 1\]"):
        b.delta_max(30.0, 0.0, 0.2)
    with pytest.raises(ValueError, match="say which"):
        b.delta_max(30.0, 0.0)


def test_the_bound_between_roads_holds_on_a_road_it_was_not_built_on(roads_bound, rng):
    """At mu 0.4 and 0.85 (no layer there) the bound of the two roads around it lies below
    fresh first-loss scans at random (vx, Tb)."""
    b = roads_bound
    st = RegionSettings(delta_limit=0.3)
    checked = 0
    for mu, band in ((0.4, (0.3, 0.5)), (0.8, (0.7, 0.9))):
        road = CAR.with_values({"mu": mu})
        for _ in range(3):
            vx, tb = rng.uniform(15.0, 50.0), rng.uniform(0.0, 500.0)
            d = float(b.delta_max(vx, tb, band))
            ex = first_loss(vx, tb, road, st)[0].delta
            assert np.isnan(ex) or d <= ex + 1e-9, (mu, vx, tb, d, ex)
            checked += bool(np.isfinite(ex) and d > 0)
    assert checked >= 3  # most points have a finite bound to compare with


def test_the_nmpcs_parametric_region_is_the_bound_of_the_roads_believed(roads_bound, rng):
    """One NLP for every road: its region rows, fed the numbers of a band, are that band's
    bound (bilinear, and rounded at its kinks, the default, on and off a Tb grid line); and
    the stage-wise NLP equals the expanded one there (1e-9)."""
    import dataclasses

    from test_ocp_mpc import _nlp_point

    st = MPCSettings(horizon=6)
    assert st.region_rounding == 1.0
    band = (0.45, 0.8)
    step = float(roads_bound.tb[1] - roads_bound.tb[0])
    for rounding in (0.0, 1.0):
        n = NMPC(CAR, roads_bound, dataclasses.replace(st, region_rounding=rounding))
        for vx, tb in ((25.0, 100.0), (41.0, 420.0), (41.0, 420.0 + 0.2 * step)):
            # the numbers of the grid speeds a horizon from vx + 0.5 m/s reaches
            P = n._parameters(band, vx + 0.5)
            g = n._region_function(P)
            want = (roads_bound(vx, tb, band) if rounding == 0 else
                    roads_bound.rounded(vx, tb, band, rounding=rounding))
            assert float(g(vx, tb)) == pytest.approx(float(want), abs=1e-12), (rounding, tb)
            assert n._rows < roads_bound.speeds.size  # a window, not the whole grid
    n = NMPC(CAR, roads_bound, st)
    P = n._parameters(band, 41.5)
    solvers = {m: NMPC(CAR, roads_bound, dataclasses.replace(st, nlp_functions=m)).build(1)
               for m in ("compiled", "expanded")}
    w, Pn = _nlp_point(solvers["expanded"], rng, P)
    out = [[np.array(v, float) for v in s.nlp.get_function("nlp_jac_g")(w, Pn)]
           for s in solvers.values()]
    assert np.abs(out[0][0] - out[1][0]).max() < 1e-9
    assert np.abs(out[0][1] - out[1][1]).max() < 1e-9 * max(1.0, np.abs(out[1][1]).max())
    # and the region rows bind somewhere near this point's plan, else the test is empty
    assert solvers["compiled"].n_soft > 0


def test_the_hardest_braking_by_hand_and_against_the_model(rng):
    """max_deceleration = (mu (Dx_f + Dx_r + Dy_f sin delta) + Fwx) / m: 3.8045 m/s^2 for
    the paper's car at 60 m/s, mu 1, 0.1 rad (by hand: (2574.8 + 1749.6 + 2574.7 sin 0.1 +
    0.5 1.2258 0.3 1.7 60^2) / 1500); and the model's own dvx/dt (vy = r = 0) never
    passes it at random wheel speeds and steering."""
    from vehstab.ocp.nmpc import max_deceleration

    a = max_deceleration(CAR, 1.0, 60.0, 0.1)
    hand = (2574.8 + 1749.6 + 2574.7 * np.sin(0.1) + 0.5 * 1.2258 * 0.3 * 1.7 * 3600) / 1500
    assert a == pytest.approx(hand, rel=1e-12)
    p = CAR.to_vector()
    worst = 0.0
    for _ in range(300):
        vx = rng.uniform(5.0, 60.0)
        w = vx / CAR.Re * rng.uniform(0.0, 1.2, 2)
        e = vehicle_equations(vx, 0.0, 0.0, w[0], w[1], rng.uniform(-0.1, 0.1), 0.0, p)
        worst = max(worst, -float(e["dvx_noFI"]) / max_deceleration(CAR, 1.0, vx, 0.1))
    assert 0.5 < worst <= 1.0  # close to the peak somewhere, never past it


def test_a_plan_below_the_region_rows_it_was_given_is_refused(roads_bound, monkeypatch):
    """Rows chosen for a horizon that cannot slow down (a span of +-0.01 m/s) while the
    plan brakes from 30.5 m/s below 30 m/s: the solve is refused (its region past there was
    the 30 m/s row's) and the fallback applied, never the plan as an answer."""
    n = NMPC(CAR, roads_bound, MPCSettings(horizon=30, deadline_ms=np.inf))
    monkeypatch.setattr(NMPC, "_speed_span", lambda self, vx: (vx - 0.01, vx + 0.01))
    w = 30.5 / CAR.Re
    u, info = n.step(0.0, [30.5, 0.0, 0.0, w, w], DriverRequest(0.0, 1000.0),
                     Belief(mu=0.8, mu_band=(0.8, 0.8)))
    assert not info.outcome.ok and "below the region rows" in info.outcome.message
    assert info.fallback not in (Fallback.NONE, Fallback.ITERATE)


# ----------------------------------------------------------------------------- closed loop
def test_the_same_seed_gives_the_same_run(roads_bound):
    sc = scenario("step-steer-brake", 40.0, t_final=1.5)

    def go(seed):
        run = RunSettings(sensors=SensorSettings(seed=seed))
        return run_closed_loop(sc, LTVMPC(CAR, roads_bound, MPCSettings(horizon=15)), CAR,
                               bound=roads_bound, run=run)

    a, b, c = go(3), go(3), go(4)
    assert np.array_equal(a.x, b.x) and np.array_equal(a.estimate, b.estimate)
    ka = {k: v for k, v in a.metrics.items() if k not in ("solve_time_ms",
                                                          "estimator_step_ms")}
    kb = {k: v for k, v in b.metrics.items() if k not in ("solve_time_ms",
                                                          "estimator_step_ms")}
    assert ka == kb
    assert not np.array_equal(a.x, c.x)


def test_a_controller_without_a_belief_argument_still_runs(bound):
    """A user's controller with the three-argument step of earlier releases is called
    without the belief (it acts on the estimate)."""

    class Old:
        name, n_fallbacks, n_nonconverged = "old", 0, 0

        def __init__(self):
            self.inner = DriverController(CAR, bound)
            self.seen = []

        def reset(self):
            pass

        def step(self, t, x, request):
            self.seen.append(np.asarray(x, float).copy())
            return self.inner.step(t, x, request)

    c = Old()
    r = run_closed_loop(scenario("step-steer-brake", 30.0, t_final=0.5), c, CAR, bound=bound)
    assert len(c.seen) == len(r.t) - 1
    assert np.allclose(np.array(c.seen), r.estimate[:-1, :5])


@pytest.mark.slow
def test_not_over_cautious_at_mu_1(roads_bound):
    """At mu 1 the estimating controller brakes and steers as the informed one (same
    actuators): braking distance and yaw-rate error within 5 %."""
    sc = scenario("brake-in-turn", 40.0, t_final=4.0)
    out = {}
    for tag, b, run in (("ekf", roads_bound, RunSettings()),
                        ("informed", region_bound(CAR, BoundSettings(**TEST_BOUND)),
                         RunSettings(estimator="none"))):
        r = run_closed_loop(sc, LTVMPC(CAR, b, MPCSettings()), CAR, bound=b, run=run)
        out[tag] = r.metrics
    e, p = out["ekf"], out["informed"]
    assert e["stable"] and p["stable"]
    assert e["braking_distance_m"] == pytest.approx(p["braking_distance_m"], rel=0.05)
    assert e["yaw_rate_rms_error"] == pytest.approx(p["yaw_rate_rms_error"], rel=0.05)
    assert e["sideslip_estimate_error_rms_rad"] <= 0.005
    assert e["sideslip_estimate_error_max_rad"] <= 0.015


@pytest.mark.slow
def test_low_mu_floors_with_the_road_estimated(roads_bound, bound_cache):
    """Issue 22's floors on short runs, the controller's mu estimate starting at 1: mu 0.3
    brake-in-turn and step-steer-brake, and mu-step, for ltv and nmpc: stable, at most
    0.2 s of wheel lock, at most 0.3 s outside the plant's true region; on mu-step the road
    is found within 1 s (the other roads are in benchmarks/bench_realcar.py)."""
    from vehstab.core.executor import process_pool, shut_down_after
    from vehstab.ocp.suite import run_suite

    bs = BoundSettings(**TEST_BOUND)
    with shut_down_after(process_pool(2)) as ex:
        for mu, scns, tf in ((0.3, ["brake-in-turn", "step-steer-brake"], 3.0),
                             (1.0, ["mu-step"], 3.2)):
            road = CAR.with_values({"mu": mu})
            pb = region_bound(road, bs, cache=bound_cache)
            for r in run_suite(scns, ["ltv", "nmpc"], [40.0], CAR, road, MPCSettings(), bs,
                               bound=roads_bound, plant_bound=pb, executor=ex, t_final=tf):
                m, tag = r.metrics, (mu, r.scenario, r.controller)
                assert m["stable"], tag
                assert sum(m["wheel_lock_time_s"].values()) <= 0.2, tag
                assert m["time_outside_plant_region_s"] <= 0.3, tag
                if r.scenario == "mu-step":
                    assert m["mu_found_after_s"][0] is not None and \
                        m["mu_found_after_s"][0] <= 1.0, tag


@pytest.mark.slow
def test_a_longer_dead_time_and_brake_lag_stay_stable(roads_bound):
    """60 ms dead time and an 80 ms brake lag in the plant, the controllers predicting
    with their nominal 20 ms."""
    run = RunSettings(actuators=ActuatorSettings(dead_time=0.06, tau_brake=0.08))
    for C in (LTVMPC, NMPC):
        r = run_closed_loop(scenario("step-steer-brake", 40.0, t_final=4.0),
                            C(CAR, roads_bound, MPCSettings()), CAR, bound=roads_bound,
                            run=run)
        assert r.metrics["stable"] and r.metrics["time_outside_plant_region_s"] == 0, \
            C.__name__


# ----------------------------------------------------------------------------- CLI
def test_cli_estimator_sensors_and_actuators(tmp_path, bound_cache, capsys):
    from vehstab.cli import main

    grid = ["--table-speeds", *map(str, TEST_BOUND["speeds"]), "--table-tb-step",
            str(TEST_BOUND["tb_step"]), "--cache", str(bound_cache)]
    base = ["mpc", "--scenario", "step-steer-brake", "--vx", "30", "--t-final", "0.6",
            "--controller", "ltv", "--no-plot", *grid]
    rc = main([*base, "--seed", "5", "--dead-time", "0.04", "--out", str(tmp_path / "a"),
               "--json"])
    assert rc == 0
    out = json.loads(capsys.readouterr().out)
    saved = json.loads((tmp_path / "a" / "metrics.json").read_text())
    run = saved["metadata"]["settings"]["run"]
    assert run["estimator"] == "ekf" and run["sensors"]["seed"] == 5
    assert run["actuators"]["dead_time"] == 0.04
    assert saved["metadata"]["settings"]["mpc"]["actuators"]["dead_time"] == 0.02  # nominal
    assert out["metrics"]["sideslip_estimate_error_rms_rad"] is not None
    assert saved["metrics"] == out["metrics"]
    rc = main([*base, "--estimator", "none", "--sensor-noise", "none", "--actuators", "none",
               "--out", str(tmp_path / "b"), "--json"])
    assert rc == 0
    out = json.loads(capsys.readouterr().out)
    saved = json.loads((tmp_path / "b" / "metrics.json").read_text())
    assert saved["metadata"]["settings"]["run"]["estimator"] == "none"
    assert out["metrics"]["sideslip_estimate_error_rms_rad"] is None
    for bad, word in ((["--dead-time", "0.7"], "--dead-time"),
                      (["--actuators", "none", "--tau-steer", "0.1"], "--tau-steer"),
                      (["--seed", "-1"], "--seed")):
        assert main([*base, *bad, "--out", str(tmp_path / "c")]) == 2
        err = capsys.readouterr().err
        assert word in err and "Traceback" not in err and len(err.strip().splitlines()) == 1
