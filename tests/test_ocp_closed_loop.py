"""Closed loop: scenario definitions, the stability criterion, region use, road mismatch,
determinism, and ``vehstab mpc``."""

import json

import numpy as np
import pytest
from conftest import TEST_BOUND, ideal

from vehstab.cli import main
from vehstab.models import HybridPlant, SimulationSettings, paper_vehicle
from vehstab.ocp import (
    LTVMPC,
    DriverController,
    LaneChangeCourse,
    MPCSettings,
    is_stable,
    run_closed_loop,
    scenario,
)
from vehstab.ocp.scenarios import exact_delta_max
from vehstab.ocp.suite import run_suite, summary_rows
from vehstab.region import RegionSettings, first_loss


def test_brake_in_turn_definition():
    car = paper_vehicle()
    sc = scenario("brake-in-turn", 40.0)
    st = RegionSettings(tb_range=(0.0, 400.0), delta_limit=0.2)
    d0 = first_loss(40.0, 0.0, car, st)[0].delta
    d300 = first_loss(40.0, 300.0, car, st)[0].delta
    d, tb = sc.open_loop(np.array([0.0, 0.99, 1.5, 2.0, 2.1, 2.2, 5.0]))
    assert np.allclose(tb, [0, 0, 150, 300, 300, 300, 300])
    assert d[0] == pytest.approx(0.7 * d0) and d[3] == pytest.approx(0.7 * d0)
    assert d[4] == pytest.approx(0.7 * d0 + 0.5 * (1.5 * d300 - 0.7 * d0))
    assert d[5] == pytest.approx(1.5 * d300) and d[6] == pytest.approx(1.5 * d300)
    # the start is the steady turn: the equivalent system's equilibrium (zero rates)
    from vehstab.models import build_model

    m = build_model("equivalent")
    rate = np.asarray(m.f(sc.x0[1:], [0.7 * d0, 0.0], m.p(car, vx=40.0))).ravel()
    assert np.abs(rate).max() < 1e-9


def test_step_steer_definition():
    sc = scenario("step-steer-brake", 30.0)
    d, tb = sc.open_loop(np.array([0.49, 0.5, 0.99, 1.05, 1.1, 3.0]))
    assert np.allclose(tb, [0, 300, 300, 300, 300, 300])
    dm = exact_delta_max(paper_vehicle(), 30.0, 300.0)
    assert np.allclose(d, [0, 0, 0, 0.75 * dm, 1.5 * dm, 1.5 * dm])


@pytest.mark.parametrize("vx,length", [(30.0, 90.0), (50.0, 150.0)])
def test_lane_change_course(vx, length):
    c = LaneChangeCourse.for_speed(vx)
    assert 2 * c.length + c.hold >= length
    assert c.max_lateral_acceleration(vx) <= 0.2 * 9.81 + 1e-9
    # centre line: numerical second derivative of y(X) times vx^2 stays within 0.2 g
    X = np.linspace(0, c.total_length, 20001)
    y = c.y(X)
    ay = np.gradient(np.gradient(y, X), X) * vx**2
    assert np.abs(ay).max() <= 0.2 * 9.81 * 1.001
    # the gates hold the centre line: entry and exit lanes at 0, the offset lane at h
    for gx, lo, hi in c.gates():
        assert lo < float(c.y(gx)) < hi
    assert float(c.y(c.x0 + c.length + 0.5 * c.hold)) == pytest.approx(3.5)


@pytest.mark.parametrize("vx", [30.0, 40.0, 50.0])
def test_driver_spins_in_brake_in_turn(vx, bound):
    r = run_closed_loop(scenario("brake-in-turn", vx), DriverController(bound=bound),
                        bound=bound)
    assert r.stopped_by == "spin" and not r.metrics["stable"]
    assert r.metrics["max_sideslip_rad"] == pytest.approx(0.5, abs=1e-6)


def test_constrained_ltv_stays_inside_the_region(bound):
    """Ideal run: the applied input lies inside the bound at the true state at every step.
    Realistic run (EKF, actuators): the command lies inside the bound at the estimated
    state (what the controller can know), and the car stays inside its true region."""
    sc = scenario("brake-in-turn", 40.0)
    st, run = ideal(horizon=20)
    r = run_closed_loop(sc, LTVMPC(bound=bound, settings=st), bound=bound, run=run)
    b = bound(r.x[:-1, 0], r.u[:-1, 1])
    assert np.all(np.abs(r.u[:-1, 0]) <= b)  # every step, no tolerance
    m = r.metrics
    assert m["stable"] and m["time_outside_controller_bound_s"] == 0 and \
        m["time_outside_plant_region_s"] == 0 and m["failed_steps"] == 0
    assert m["min_controller_bound_margin_rad"] >= 0
    real = run_closed_loop(sc, LTVMPC(bound=bound, settings=MPCSettings(horizon=20)),
                           bound=bound)
    b = bound(np.clip(real.estimate[:-1, 0], *bound.vx_range), real.u_cmd[:-1, 1])
    assert np.all(np.abs(real.u_cmd[:-1, 0]) <= b)
    assert real.metrics["stable"] and real.metrics["time_outside_plant_region_s"] == 0
    # the same controller without the region leaves it
    free = run_closed_loop(sc, LTVMPC(bound=bound, settings=MPCSettings(horizon=20,
                                                                        region=False)),
                           bound=bound)
    assert free.metrics["time_outside_plant_region_s"] > 0.5


def test_mismatch_uses_plant_and_controller_parameters(bound, bound_cache):
    """Replaying the applied inputs open loop on the plant's parameters gives the run's
    states; on the controller's parameters it does not (a swap would be caught)."""
    from vehstab.region import BoundSettings, region_bound

    car = paper_vehicle()
    road = car.with_values({"mu": 0.8})
    sc = scenario("step-steer-brake", 30.0, t_final=3.0)
    mpc = LTVMPC(car, bound, MPCSettings(horizon=15))
    plant_bound = region_bound(road, BoundSettings(**TEST_BOUND), cache=bound_cache)
    r = run_closed_loop(sc, mpc, road, bound=bound, plant_bound=plant_bound)
    assert mpc.vehicle.mu == 1.0

    def replay(vehicle):
        """The commands through a fresh set of the default actuators into the plant."""
        from vehstab.models.actuators import Actuators, ActuatorSettings

        p = HybridPlant(vehicle, settings=SimulationSettings(pose=True, max_sideslip=0.5))
        s = p.initial_state(sc.x0)
        act = Actuators(ActuatorSettings(), r.u[0])
        xs = [s.xa[:5]]
        for k in range(len(r.t) - 1):
            act.command(r.t[k], r.u_cmd[k])
            s = p.advance(s, act.input_function(r.t[k], r.t[k + 1]), r.t[k + 1]).state
            act.advance(s.t)
            xs.append(s.xa[:5])
        return np.array(xs)

    assert np.abs(replay(road) - r.x).max() < 1e-9
    assert np.abs(replay(car) - r.x).max() > 1e-3
    # the plant's true region is smaller: time outside it is at least that of the
    # controller's region
    m = r.metrics
    assert m["time_outside_plant_region_s"] >= m["time_outside_controller_bound_s"]


def test_stability_criterion():
    assert is_stable(0.1, "") and is_stable(0.15, "low_speed")
    assert not is_stable(0.16, "") and not is_stable(0.1, "spin")
    assert not is_stable(0.1, "failed")


def test_suite_is_deterministic(bound_cache):
    from vehstab.region import BoundSettings

    # no deadline: a run where one fires depends on the machine's timing
    kw = dict(bound_settings=BoundSettings(**TEST_BOUND), cache=bound_cache, t_final=2.5,
              settings=MPCSettings(deadline_ms=float("inf")))
    a = summary_rows(run_suite(["step-steer-brake"], ["ltv", "driver"], [40.0], **kw))
    b = summary_rows(run_suite(["step-steer-brake"], ["ltv", "driver"], [40.0], **kw))
    strip = [{k: v for k, v in r.items() if not k.startswith("solve_time")} for r in a]
    assert strip == [{k: v for k, v in r.items() if not k.startswith("solve_time")}
                     for r in b]


def _cli(tmp_path, bound_cache, *extra):
    return main(["mpc", "--table-speeds", *map(str, TEST_BOUND["speeds"]), "--table-tb-step",
                 str(TEST_BOUND["tb_step"]), "--cache", str(bound_cache), *extra])


def test_cli_mpc_single_run(tmp_path, bound_cache, capsys):
    out = tmp_path / "run"
    rc = _cli(tmp_path, bound_cache, "--scenario", "brake-in-turn", "--vx", "40",
              "--controller", "ltv", "--t-final", "3", "--horizon", "15", "--out", str(out),
              "--json")
    assert rc == 0
    js = json.loads(capsys.readouterr().out)
    m = js["metrics"]
    for k in ("stable", "max_sideslip_rad", "yaw_rate_rms_error", "time_outside_plant_region_s",
              "stopping_distance_m", "solve_time_ms", "failed_steps", "nonconverged_solves"):
        assert k in m
    assert set(m["solve_time_ms"]) >= {"median", "p99", "max"}
    head = (out / "run.csv").read_text().splitlines()[0].split(",")
    assert head[:8] == ["t", "vx", "vy", "r", "wf", "wr", "delta", "Tb"]
    assert {"X", "Y", "psi", "delta_driver", "r_ref", "region_bound", "slack",
            "solve_time_ms", "status"} <= set(head)
    data = np.genfromtxt(out / "run.csv", delimiter=",", skip_header=1, usecols=range(8))
    assert data[0, 1] == pytest.approx(40.0) and data[-1, 0] == pytest.approx(3.0)
    meta = json.loads((out / "metrics.json").read_text())["metadata"]
    assert meta["vehstab_version"] and meta["vehicle"]["mu"] == 1.0
    for f in ("timeseries.png", "region_path.png", "ground_path.png"):
        assert (out / f).stat().st_size > 10_000
    assert oct((out / "run.csv").stat().st_mode & 0o777) == "0o644"


def test_cli_mpc_list_and_errors(tmp_path, bound_cache, capsys):
    assert main(["mpc", "--list"]) == 0
    text = capsys.readouterr().out
    for name in ("brake-in-turn", "lane-change-brake", "step-steer-brake", "ltv-noregion",
                 "nmpc"):
        assert name in text
    f = tmp_path / "file"
    f.write_text("x")
    assert _cli(tmp_path, bound_cache, "--out", str(f)) == 2
    assert "not a folder" in capsys.readouterr().err
    assert _cli(tmp_path, bound_cache, "--vx", "30", "30", "--out", str(tmp_path / "o")) == 2
    assert "repeated" in capsys.readouterr().err
    assert _cli(tmp_path, bound_cache, "--vx", "80", "--out", str(tmp_path / "o")) == 2
    assert "[3, 60]" in capsys.readouterr().err
    assert _cli(tmp_path, bound_cache, "--workers", "0", "--out", str(tmp_path / "o")) == 2
    assert "--workers" in capsys.readouterr().err
    assert main(["mpc", "--controller", "pid"]) == 2  # returned, one line
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "(see vehstab mpc --help)" in err


def test_cli_output_folder_holds_one_run(tmp_path, bound_cache, capsys):
    out = tmp_path / "o"
    base = ["--scenario", "step-steer-brake", "--t-final", "1", "--horizon", "10",
            "--no-plot", "--serial", "--out", str(out)]
    assert _cli(tmp_path, bound_cache, *base, "--controller", "ltv", "driver") == 0
    assert (out / "step-steer-brake" / "driver_vx40").is_dir()
    assert _cli(tmp_path, bound_cache, *base, "--controller", "ltv") == 0
    assert not (out / "step-steer-brake").exists() and (out / "run.csv").exists()
    assert not list(tmp_path.glob(".o.*"))
