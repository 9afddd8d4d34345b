"""CommonRoad's single-track drift model in CasADi (models/commonroad.py) against CommonRoad's
own implementation (commonroad-vehicle-models, a test dependency): the parameter sets, the
right-hand side at random states, and trajectories of braking turns."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp
from vehiclemodels.parameters_vehicle1 import parameters_vehicle1
from vehiclemodels.parameters_vehicle2 import parameters_vehicle2
from vehiclemodels.parameters_vehicle3 import parameters_vehicle3
from vehiclemodels.vehicle_dynamics_std import vehicle_dynamics_std

from vehstab.models.commonroad import (
    TYRE_NAMES,
    CommonRoadVehicle,
    build_commonroad_model,
    commonroad_vehicle,
)

CR = {"commonroad-1": parameters_vehicle1, "commonroad-2": parameters_vehicle2,
      "commonroad-3": parameters_vehicle3}


def _theirs(x: np.ndarray, u: np.ndarray, car: CommonRoadVehicle, pcr) -> np.ndarray:
    """CommonRoad's STD at our state (vx, vy, r, wf, wr) and input (delta, Tb), converted
    to our state's derivative: v = hypot(vx, vy), beta = atan2(vy, vx)."""
    vx, vy, r, wf, wr = x
    v, beta = math.hypot(vx, vy), math.atan2(vy, vx)
    xs = [0.0, 0.0, float(u[0]), v, 0.0, r, beta, wf, wr]
    acc = -float(u[1]) / (car.m * car.R_w)
    f = vehicle_dynamics_std(xs, [0.0, acc], pcr)
    dv, dbeta, dr, dwf, dwr = f[3], f[6], f[5], f[7], f[8]
    assert f[2] == 0.0  # steering rate 0: delta held
    return np.array([dv * math.cos(beta) - v * math.sin(beta) * dbeta,
                     dv * math.sin(beta) + v * math.cos(beta) * dbeta, dr, dwf, dwr])


@pytest.mark.parametrize("name", list(CR))
def test_parameters_are_commonroads(name: str) -> None:
    car, pcr = commonroad_vehicle(name), CR[name]()
    for ours, theirs in (("m", "m"), ("I_z", "I_z"), ("a", "a"), ("b", "b"), ("h_s", "h_s"),
                         ("R_w", "R_w"), ("I_y_w", "I_y_w"), ("T_sb", "T_sb")):
        assert getattr(car, ours) == getattr(pcr, theirs), ours
    assert car.a_max == pcr.longitudinal.a_max and car.mu == 1.0
    for k in TYRE_NAMES:
        assert car.tyre[k] == getattr(pcr.tire, k), k


@pytest.mark.parametrize("name", list(CR))
def test_right_hand_side_matches_commonroad(name: str) -> None:
    car, pcr = commonroad_vehicle(name), CR[name]()
    f = build_commonroad_model("original").f
    p = car.to_vector()
    rng = np.random.default_rng(7)
    worst = 0.0
    for _ in range(200):
        vx = rng.uniform(5.0, 45.0)
        vy = rng.uniform(-0.15, 0.15) * vx
        r = rng.uniform(-0.6, 0.6)
        slip = rng.uniform(-0.1, 0.3, 2)  # CommonRoad's s, both signs, no lock
        delta = rng.uniform(-0.1, 0.1)
        uwf = vx * math.cos(delta) + (vy + car.a * r) * math.sin(delta)
        x = np.array([vx, vy, r, (1 - slip[0]) * uwf / car.R_w, (1 - slip[1]) * vx / car.R_w])
        u = np.array([delta, rng.uniform(0.0, 0.95 * car.tb_max)])
        ours = np.asarray(f(x, u, p)).ravel()
        ref = _theirs(x, u, car, pcr)
        scale = np.maximum(np.abs(ref), 1e-6 * np.max(np.abs(ref)))
        worst = max(worst, float(np.max(np.abs(ours - ref) / scale)))
    assert worst < 1e-9, worst


@pytest.mark.parametrize("name", ["commonroad-2"])
def test_braking_turn_matches_commonroad(name: str) -> None:
    car, pcr = commonroad_vehicle(name), CR[name]()
    f = build_commonroad_model("original").f
    p = car.to_vector()
    delta, tb = 0.03, 0.3 * car.tb_max
    x0 = np.array([30.0, 0.0, 0.0, 30.0 / car.R_w, 30.0 / car.R_w])

    def ours(t, x):
        return np.asarray(f(x, [delta, tb], p)).ravel()

    def theirs(t, z):  # CommonRoad's own state (v, beta, r, wf, wr), its own equations
        v, beta, r, wf, wr = z
        out = vehicle_dynamics_std([0.0, 0.0, delta, v, 0.0, r, beta, wf, wr],
                                   [0.0, -tb / (car.m * car.R_w)], pcr)
        return [out[3], out[6], out[5], out[7], out[8]]

    kw = {"method": "DOP853", "rtol": 1e-11, "atol": 1e-11}
    a = solve_ivp(ours, (0, 3.0), x0, **kw).y[:, -1]
    z0 = [30.0, 0.0, 0.0, x0[3], x0[4]]
    b = solve_ivp(theirs, (0, 3.0), z0, **kw).y[:, -1]
    b_ours = np.array([b[0] * math.cos(b[1]), b[0] * math.sin(b[1]), b[2], b[3], b[4]])
    assert a[0] < 25.0 and abs(a[2]) > 0.05  # a braking turn, not a straight coast
    assert np.max(np.abs(a - b_ours) / np.maximum(np.abs(b_ours), 1e-3)) < 1e-6


def test_exact_jacobian_against_finite_differences() -> None:
    m = build_commonroad_model("original")
    car = commonroad_vehicle("commonroad-3")
    p = car.to_vector()
    x = np.array([25.0, 0.4, 0.1, 25.0 / car.R_w * 0.97, 25.0 / car.R_w * 0.99])
    u = np.array([0.02, 800.0])
    A, B = (np.asarray(v) for v in m.jac(x, u, p))
    h = 1e-6
    for j in range(5):
        e = np.zeros(5)
        e[j] = h * max(1.0, abs(x[j]))
        fd = (m.rhs(x + e, u, p) - m.rhs(x - e, u, p)) / (2 * e[j])
        assert np.allclose(A[:, j], fd, rtol=1e-5, atol=1e-6 * np.max(np.abs(A)))
    for j in range(2):
        e = np.zeros(2)
        e[j] = h * max(1.0, abs(u[j]))
        fd = (m.rhs(x, u + e, p) - m.rhs(x, u - e, p)) / (2 * e[j])
        assert np.allclose(B[:, j], fd, rtol=1e-5, atol=1e-6 * np.max(np.abs(B)))


def test_frozen_speed_form_and_load_transfer_by_hand() -> None:
    car = commonroad_vehicle("commonroad-2")
    eq, orig = build_commonroad_model("equivalent"), build_commonroad_model("original")
    x = np.array([30.0, 0.2, 0.05, 86.0, 87.0])
    u = np.array([0.01, 600.0])
    full = orig.rhs(x, u, car.to_vector())
    frozen = eq.rhs(x[1:], u, np.r_[car.to_vector(), 30.0])
    assert np.allclose(frozen, full[1:], rtol=1e-14, atol=0)  # the same lateral, yaw, wheels
    # load transfer by hand: a = -Tb / (m R_w); F_zf = m (-a h + g b) / L
    from vehstab.models.commonroad import G_COMMONROAD, commonroad_equations

    a = -600.0 / (car.m * car.R_w)
    fzf = car.m * (-a * car.h_s + G_COMMONROAD * car.b) / car.L
    fzr = car.m * (a * car.h_s + G_COMMONROAD * car.a) / car.L
    e = commonroad_equations(*x, *u, car.to_vector())
    assert float(e["Fzf"]) == pytest.approx(fzf, rel=1e-14)
    assert float(e["Fzr"]) == pytest.approx(fzr, rel=1e-14)
    assert fzf + fzr == pytest.approx(car.m * G_COMMONROAD, rel=1e-14)  # only shifted
    assert fzf > car.m * G_COMMONROAD * car.b / car.L  # braking loads the front axle


def test_road_factor_and_lock_margin() -> None:
    from vehstab.models.commonroad import commonroad_equations

    car = commonroad_vehicle("commonroad-1")
    icy = car.with_values({"mu": 0.3})
    # pure braking slip far past the peak: the force scales with mu
    x = np.array([20.0, 0.0, 0.0, 0.5 * 20.0 / car.R_w, 0.5 * 20.0 / car.R_w])
    u = np.array([0.0, 0.0])
    dry = commonroad_equations(*x, *u, car.to_vector())
    ice = commonroad_equations(*x, *u, icy.to_vector())
    assert float(dry["Fxf"]) < 0 and float(ice["Fxf"]) < 0
    assert 0.2 < float(ice["Fxf"]) / float(dry["Fxf"]) < 0.45
    # a locked wheel without brake spins up; with the whole limit torque it stays locked
    lock0 = build_commonroad_model("original").lock(x, [0.0, 0.0], car.to_vector())
    assert np.all(np.asarray(lock0) > 0)
    lockb = build_commonroad_model("original").lock(x, [0.0, car.tb_max], car.to_vector())
    assert float(np.asarray(lockb).ravel()[0]) < 0
    with pytest.raises(ValueError, match="T_sb = 1.5 is outside the allowed range"):
        car.with_values({"T_sb": 1.5})
    with pytest.raises(ValueError, match="unknown CommonRoad vehicle"):
        commonroad_vehicle("commonroad-9")
    again = CommonRoadVehicle.from_dict(car.to_dict())
    assert again == car and np.array_equal(CommonRoadVehicle.from_vector(
        car.to_vector(), car.name).to_vector(), car.to_vector())


def test_the_hybrid_plant_runs_a_commonroad_car() -> None:
    # simulate() takes the car: its LSODA run of a braking turn ends where CommonRoad's own
    # equations, integrated tightly, end; the energy budget closes (its own powers)
    from vehstab.models import SimulationSettings, simulate

    car, pcr = commonroad_vehicle("commonroad-1"), CR["commonroad-1"]()
    delta, tb = 0.02, 0.2 * car.tb_max
    w = 25.0 / car.R_w
    run = simulate([25.0, 0.0, 0.0, w, w], [delta, tb], 2.0, car,
                   settings=SimulationSettings(rtol=1e-10, atol=1e-10))
    assert run.status.value == "success" and not run.events

    def theirs(t, z):
        v, beta, r, wf, wr = z
        out = vehicle_dynamics_std([0.0, 0.0, delta, v, 0.0, r, beta, wf, wr],
                                   [0.0, -tb / (car.m * car.R_w)], pcr)
        return [out[3], out[6], out[5], out[7], out[8]]

    b = solve_ivp(theirs, (0, 2.0), [25.0, 0.0, 0.0, w, w], method="DOP853", rtol=1e-11,
                  atol=1e-11).y[:, -1]
    ref = np.array([b[0] * math.cos(b[1]), b[0] * math.sin(b[1]), b[2], b[3], b[4]])
    assert np.max(np.abs(run.x[-1] - ref) / np.maximum(np.abs(ref), 1e-3)) < 1e-6
    e = simulate([25.0, 0.0, 0.0, w, w], [delta, tb], 1.0, car,
                 settings=SimulationSettings(energy=True, rtol=1e-9, atol=1e-9)).energy()
    assert e.max_relative_error < 1e-7 and e.term("drag_x")[-1] == 0.0
    with pytest.raises(TypeError, match="Vehicle or a CommonRoadVehicle"):
        simulate([25.0, 0.0, 0.0, w, w], [delta, tb], 1.0, {"m": 1000.0})


def test_linearize_takes_a_commonroad_car() -> None:
    from vehstab.models import linearize

    car = commonroad_vehicle("commonroad-3")
    w = 20.0 / car.R_w
    x, u = np.array([20.0, 0.1, 0.05, 0.98 * w, 0.99 * w]), np.array([0.01, 300.0])
    lin = linearize(x, u, car)
    A, B = (np.asarray(v) for v in build_commonroad_model("original").jac(x, u,
                                                                         car.to_vector()))
    assert np.array_equal(lin.A, A) and np.array_equal(lin.B, B)
    assert list(lin.state_labels) == ["vx", "vy", "r", "wf", "wr"]
    with pytest.raises(ValueError, match="paper's car"):
        linearize(x, u, car, form="paper", vx0=20.0)


@pytest.mark.parametrize("name", list(CR))
def test_lock_torques_by_the_tyre_peak(name: str) -> None:
    # straight braking at 20 m/s: just below the rear limit some slip holds the wheel's
    # share of the torque, just above none does (a scan of the slip, load transfer included)
    from vehstab.models.commonroad import commonroad_equations

    car = commonroad_vehicle(name)
    front, rear = car.lock_torques
    assert front == float("inf") and rear < car.tb_max == car.m * car.R_w * car.a_max
    assert car.rolling_torque_limit == rear

    def margin(tb: float) -> float:
        s = np.linspace(0.0, 1.0, 2001)
        w = (1 - s) * 20.0 / car.R_w
        e = commonroad_equations(20.0, 0.0, 0.0, w, w, 0.0, tb, car.to_vector())
        return float(np.max(-np.asarray(e["Fxr"]).ravel())) * car.R_w - (1 - car.T_sb) * tb

    assert margin(0.99 * rear) > 0 > margin(1.01 * rear)


def test_cli_simulate_takes_a_commonroad_car(tmp_path, capsys) -> None:
    import json

    from vehstab.cli import main

    out = tmp_path / "s"
    assert main(["simulate", "--vehicle", "commonroad-2", "--vx", "30", "--delta", "0.02",
                 "--tb", "1300", "--t-final", "2", "--set", "mu=0.9", "--out", str(out),
                 "--json"]) == 0
    meta = json.loads((out / "trajectory.meta.json").read_text())
    assert meta["vehicle"]["family"] == "commonroad-std" and meta["vehicle"]["mu"] == 0.9
    assert (out / "trajectory.csv").exists()
    capsys.readouterr()
    assert main(["simulate", "--vehicle", "commonroad-3", "--case", "1", "--out",
                 str(tmp_path / "c")]) == 2
    assert main(["simulate", "--vehicle", "commonroad-3", "--vx", "30", "--delta", "0.0",
                 "--tb", "0", "--set", "Iz=5", "--out", str(tmp_path / "d")]) == 2
    assert "I_z" in capsys.readouterr().err
