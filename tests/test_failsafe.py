"""Controllers that fail safe and metrics that tell (issue 21): each of the five failures
the issue found is a test here that failed on the code before it, and the low-mu floors."""

import dataclasses

import numpy as np
import pytest
from conftest import TEST_BOUND, ideal

from vehstab.models import paper_vehicle
from vehstab.ocp import (
    LTVMPC,
    NMPC,
    DriverController,
    MPCSettings,
    run_closed_loop,
    scenario,
)
from vehstab.ocp.closed_loop import RunSettings
from vehstab.region import BoundSettings, RegionSettings, first_loss, region_bound

CAR = paper_vehicle()


#: A bound fine enough in Tb near the icy road's lock torque (247 N m): the coarse test grid
#: (25 N m) erodes a whole cell below the drop.
ICE_BOUND = BoundSettings(speeds=(30.0, 40.0, 50.0), tb_max=400.0, tb_step=10.0)


@pytest.fixture(scope="module")
def ice(bound_cache):
    """The mu 0.3 road and its bound (the controller told the true mu)."""
    road = CAR.with_values({"mu": 0.3})
    return road, region_bound(road, ICE_BOUND, cache=bound_cache)


def _rate_ok(u, st):
    du = np.abs(np.diff(u, axis=0)) / st.dt
    return np.all(du[:, 0] <= st.limits.delta_rate + 1e-9) and \
        np.all(du[:, 1] <= st.limits.tb_rate + 1e-6)


@pytest.mark.parametrize("how", ["iteration cap", "injected fault"])
def test_a_solver_that_fails_every_step_hands_over_to_the_driver(bound, how):
    """The fallback padded the shifted plan with its last input for ever: the first step's
    Tb = 0 was held for the whole run (0-60 N m against a 300 N m request)."""
    st = MPCSettings(horizon=10, max_iter=1) if how == "iteration cap" else \
        MPCSettings(horizon=10, faults=("solver@0-3",))
    sc = scenario("step-steer-brake", 40.0, t_final=3.0)
    r = run_closed_loop(sc, LTVMPC(CAR, bound, st), CAR, bound=bound, plant_bound=bound)
    m = r.metrics
    assert m["failed_steps"] == len(r.t) - 1  # every step on the fallback
    late = r.t[:-1] >= 0.5 + 300.0 / st.limits.tb_rate + 2 * st.horizon * st.dt
    assert np.allclose(r.u_cmd[:-1][late, 1], r.driver[:-1][late, 1], atol=1e-9)
    assert _rate_ok(r.u_cmd, st)
    # what the fault lost is the ramp of the step, nothing more: at most the rate limit's
    # triangle (300 N m over 0.06 s) plus one step of the request
    assert m["brake_shortfall_fault_Nms"] <= 0.5 * 300 * 300 / st.limits.tb_rate + 300 * 0.02
    assert m["brake_shortfall_protection_Nms"] == 0.0
    # and the steering stays inside the region although no solve succeeded
    assert m["time_outside_plant_region_s"] == 0.0 and m["stable"]


def test_a_wheel_locked_past_the_road_is_released_not_held(ice):
    """mu 0.3 with the true mu known: 300 N m is past front lock (about 247 N m), the bound
    there is 0, and the LTV-MPC held 300 N m with the front wheel locked and delta near 0
    for 7.4 s; the run read stable."""
    road, b = ice
    sc = scenario("step-steer-brake", 40.0, CAR, t_final=4.0, road=road)
    st = MPCSettings(horizon=15)
    r = run_closed_loop(sc, LTVMPC(road, b, st), road, bound=b, plant_bound=b)
    m = r.metrics
    cap = (1 - st.lock_margin) * road.rolling_torque_limit
    assert np.max(r.u[:, 1]) <= cap + 1e-9
    assert sum(m["wheel_lock_time_s"].values()) <= 0.2 and m["stable"]
    assert m["time_outside_plant_region_s"] <= 0.2
    # the driver's steering is followed (within the region), not ignored
    assert np.max(np.abs(r.u[:, 0])) > 0.5 * np.max(np.abs(r.driver[:, 0]))
    assert m["brake_shortfall_protection_Nms"] > 0 and m["brake_shortfall_fault_Nms"] == 0


def test_the_brakes_stay_off_the_lock_cliff(bound):
    """With a 600 N m request the NMPC braked to 792 N m, 32 N m below front lock: the cap
    keeps (1 - lock_margin) of the rolling-torque limit free."""
    st = MPCSettings(horizon=15)
    sc = scenario("brake-in-turn", 30.0, t_final=3.5)
    sc = dataclasses.replace(sc, params={**sc.params, "tb": 900.0})  # asks for lock itself
    for C in (LTVMPC, NMPC):
        r = run_closed_loop(sc, C(CAR, bound, st), CAR, bound=bound, plant_bound=bound)
        assert np.max(r.u[:, 1]) <= (1 - st.lock_margin) * CAR.rolling_torque_limit + 1e-6
        assert not r.metrics["wheel_lock"], C.__name__


def test_a_released_wheel_comes_down_at_the_actuators_rate():
    """The ABS rule by hand: a locking front wheel (slip below -0.3) lowers this step's
    cap to the previous torque less one step of the rate limit."""
    from vehstab.ocp.safety import KAPPA_LOCK, brake_cap, wheel_slips

    st = MPCSettings()
    vx = 30.0
    rolling = np.array([vx, 0.0, 0.0, vx / CAR.Re, vx / CAR.Re])
    assert wheel_slips(rolling, 0.0, CAR) == pytest.approx((0.0, 0.0), abs=1e-12)
    cap, now = brake_cap(rolling, np.array([0.0, 700.0]), CAR, st)
    assert cap == now == pytest.approx(0.9 * CAR.rolling_torque_limit)
    locking = rolling.copy()
    locking[3] *= 1 + 1.01 * KAPPA_LOCK
    assert wheel_slips(locking, 0.0, CAR)[0] < KAPPA_LOCK
    cap, now = brake_cap(locking, np.array([0.0, 700.0]), CAR, st)
    assert now == pytest.approx(700.0 - st.limits.tb_rate * st.dt) and cap > now


def test_speeds_the_bound_covers_and_refuses(bound):
    """Above 50 m/s the table held its 50 m/s values (outside the exact region at 19 of
    401 torques at 55 m/s): the default grid reaches 60 m/s, the top of what the command
    line accepts, and a speed outside a bound's grid is refused with the range named."""
    assert BoundSettings().speeds[-1] == 60.0 and BoundSettings().speeds[0] <= 0.88
    with pytest.raises(ValueError, match=r"vx = 55 m/s is outside .* \[10, 50\] m/s"):
        bound(55.0, 300.0)
    with pytest.raises(ValueError, match="outside the speeds"):
        bound.delta_max(np.array([20.0, 9.0]), 100.0)


def test_time_outside_is_measured_against_the_plants_exact_region(bound, bound_cache):
    """time_outside_region_s read 0 because it was measured against the controller's own
    table. A controller that believes mu = 1 on a mu 0.5 road keeps its own bound (0 s
    beyond it) and still leaves the road's region: the plant's exact region (first-loss
    scans at the plant's parameters) is what counts."""
    from vehstab.ocp.closed_loop import plant_inside

    road = CAR.with_values({"mu": 0.5})
    sc = scenario("brake-in-turn", 40.0, t_final=3.0, road=road)
    st, run = ideal(horizon=15)  # told mu 1 and not estimating it
    r = run_closed_loop(sc, LTVMPC(CAR, bound, st), road, bound=bound, run=run)
    m = r.metrics
    assert m["time_outside_controller_bound_s"] == 0 < m["time_outside_plant_region_s"]
    # against full first-loss scans of the road at every step (no prefilter, no shortcut)
    inside = plant_inside(r, road)
    st = RegionSettings(tb_range=(0.0, 300.0), delta_limit=0.2)
    full = [first_loss(float(r.x[k, 0]), float(r.u[k, 1]), road, st)[0].delta
            for k in range(len(r.t) - 1)]
    want = [bool(np.isnan(f)) or (f > abs(r.u[k, 0]) and f > 0) for k, f in enumerate(full)]
    assert inside.tolist() == want and not all(want) and any(want)
    # and the prefilter with the road's own bound changes nothing
    rb = region_bound(road, BoundSettings(**TEST_BOUND), cache=bound_cache)
    assert plant_inside(r, road, rb).tolist() == want


def test_a_plough_out_of_the_driver_is_not_stable(ice):
    """A front-wheel lock of the driver alone (plough-out: no sideslip, no steering)
    counted as stable."""
    road, b = ice
    sc = scenario("step-steer-brake", 40.0, CAR, t_final=8.0, road=road)
    m = run_closed_loop(sc, DriverController(road, b), road, bound=b).metrics
    # 300 N m against a 247 N m lock torque: the front tyre runs down its falling side
    # (slip -0.3 at 3 s) and its wheel stops at 6.9 s
    assert m["longest_wheel_lock_s"] > 0.5 and m["longest_wheel_slide_s"] > 3.0
    assert m["wheel_slide_time_s"]["rear"] == 0 and m["max_sideslip_rad"] < 0.15
    assert m["stable_parts"] == {"not_spun": True, "no_long_wheel_lock": False,
                                 "ended_normally": True}
    assert not m["stable"]


def test_a_scenario_is_the_same_on_every_road():
    """scenario() raised at mu 0.3: the request was scaled on the plant's road."""
    ice = CAR.with_values({"mu": 0.3})
    a = scenario("step-steer-brake", 40.0, ice)
    b = scenario("step-steer-brake", 40.0, CAR)
    assert a.params == b.params  # the driver does not know the road
    turn = scenario("brake-in-turn", 40.0, CAR, road=ice)
    assert turn.params["delta1"] == scenario("brake-in-turn", 40.0).params["delta1"]
    # it starts from the icy road's own steady turn, inside that road's region
    d_ice = first_loss(40.0, 0.0, ice, RegionSettings(tb_range=(0, 1), delta_limit=0.2))[0]
    assert turn.params["delta0"] <= 0.7 * d_ice.delta + 1e-12


def test_fault_specs_are_checked():
    from vehstab.ocp.faults import parse_fault

    f = parse_fault("stall@1.5-2")
    assert (f.kind, f.t0, f.t1) == ("stall", 1.5, 2.0) and f.active(1.5) and not f.active(2.1)
    for bad in ("solver@2", "boom@1-2", "solver@3-1"):
        with pytest.raises(ValueError):
            parse_fault(bad)
    with pytest.raises(ValueError, match="KIND@T0-T1"):
        MPCSettings(faults=("solver",))
    assert MPCSettings.from_dict(MPCSettings(faults=("solver@0-1",)).to_dict()).faults == \
        ("solver@0-1",)


def test_a_stall_is_a_deadline_and_the_cli_takes_faults(tmp_path, capsys, bound_cache):
    import json

    from vehstab.cli import main

    rc = main(["mpc", "--scenario", "step-steer-brake", "--vx", "40", "--t-final", "1.5",
               "--controller", "ltv", "--fault", "stall@0.5-0.7", "--no-plot",
               "--table-speeds", *map(str, TEST_BOUND["speeds"]), "--table-tb-step",
               str(TEST_BOUND["tb_step"]), "--cache", str(bound_cache), "--out",
               str(tmp_path / "o"), "--json"])
    assert rc == 0
    m = json.loads(capsys.readouterr().out)["metrics"]
    assert m["failed_steps"] == 11  # 0.5 .. 0.7 s at 50 Hz, ends included
    rows = (tmp_path / "o" / "run.csv").read_text().splitlines()
    assert sum(",deadline," in row for row in rows) == 11
    assert main(["mpc", "--fault", "boom@1-2", "--out", str(tmp_path / "p")]) == 2
    assert "KIND@T0-T1" in capsys.readouterr().err


@pytest.mark.slow
def test_low_mu_floors_with_the_true_mu(bound_cache):
    """Floors of issue 21 (ideal information, short runs): on roads of mu 0.3, 0.5 and 0.7
    with the controller told the true mu, step-steer-brake (and brake-in-turn at mu 0.3)
    stay stable for ltv and nmpc, no wheel is locked for more than 0.2 s in all, and the
    time outside the plant's true region is at most 0.2 s."""
    from vehstab.core.executor import process_pool, shut_down_after
    from vehstab.ocp.suite import run_suite

    bs = BoundSettings(**TEST_BOUND)
    runs = [(0.3, "brake-in-turn"), (0.3, "step-steer-brake"), (0.5, "step-steer-brake"),
            (0.7, "step-steer-brake")]
    with shut_down_after(process_pool(2)) as ex:
        for mu, scn in runs:
            road = CAR.with_values({"mu": mu})
            for r in run_suite([scn], ["ltv", "nmpc"], [40.0], road, road, MPCSettings(),
                               bs, cache=bound_cache, executor=ex, t_final=4.0,
                               run=RunSettings(estimator="none")):
                m = r.metrics
                tag = (mu, scn, r.controller)
                assert m["stable"], tag
                assert sum(m["wheel_lock_time_s"].values()) <= 0.2, tag
                assert m["time_outside_plant_region_s"] <= 0.2, tag
