import numpy as np
import pytest

from vehstab.core.status import Status
from vehstab.models import (
    InputSignal,
    SimulationSettings,
    Trajectory,
    build_model,
    paper_case,
    simulate,
    tyre_forces,
)


@pytest.mark.parametrize("case", [1, 2, 3])
def test_default_accuracy_against_tight_reference(case):
    x0, u = paper_case(case)
    run = simulate(x0, u, 5.0)
    ref = simulate(x0, u, 5.0, settings=SimulationSettings(method="Radau", rtol=1e-12,
                                                           atol=1e-12))
    assert run.status is Status.SUCCESS and ref.status is Status.SUCCESS
    assert np.array_equal(run.t, ref.t) and run.t[-1] == pytest.approx(5.0)
    assert np.abs(run.x - ref.x).max() < 1e-6
    # Radau and BDF agree too (other methods, same equations)
    rad = simulate(x0, u, 5.0, settings=SimulationSettings(method="Radau", rtol=1e-8, atol=1e-9))
    assert np.abs(rad.x - ref.x).max() < 1e-6
    bdf = simulate(x0, u, 5.0, settings=SimulationSettings(method="BDF", rtol=1e-10, atol=1e-10))
    assert np.abs(bdf.x - ref.x).max() < 1e-5


def test_lock_threshold_in_pure_slip(vehicle):
    """Straight braking: the front wheel locks iff beta Tb > Re Dx_front (about 824 N m)."""
    tb_lock = vehicle.Re * vehicle.front.Dx / vehicle.beta
    assert tb_lock == pytest.approx(824, abs=1)
    w = 30 / vehicle.Re
    below = simulate([30, 0, 0, w, w], [0, 0.98 * tb_lock], 4.0, vehicle)
    above = simulate([30, 0, 0, w, w], [0, 1.10 * tb_lock], 4.0, vehicle)
    assert not below.locked.any() and not below.events
    # below the peak the front slip settles on the rising side of the tyre curve
    k = np.linspace(-1, 0, 100001)
    k_peak = k[np.argmin(tyre_forces(k, 0.0, vehicle, "front")[0])]
    assert k_peak < below["kappa_f"][-1] < 0
    assert above.locked[-1, 0] and not above.locked[:, 1].any()
    assert [e.kind for e in above.events] == ["lock"]


def test_lock_release_hysteresis(vehicle):
    """Locked front wheel stays locked above the release torque (about 648 N m) and rolls
    again below it; while locked its speed is exactly 0 and every force is finite."""
    fx_lock, _ = tyre_forces(-1.0, 0.0, vehicle, "front", pure=True)
    tb_release = -vehicle.Re * float(fx_lock) / vehicle.beta
    assert tb_release == pytest.approx(648, abs=1)
    w = 30 / vehicle.Re
    sig = InputSignal([0.0, 1.0, 2.0], [[0, 1500.0], [0, tb_release + 30], [0, tb_release - 200]])
    run = simulate([30, 0, 0, w, w], sig, 3.0, vehicle)
    kinds = [(e.kind, e.wheel) for e in run.events]
    assert kinds == [("lock", "front"), ("release", "front")]
    t_lock, t_rel = run.events[0].t, run.events[1].t
    assert t_lock < 1.0 and t_rel == pytest.approx(2.0, abs=1e-9)
    held = (run.t > t_lock + 1e-9) & (run.t < t_rel - 1e-9)
    assert run.locked[held, 0].all() and np.all(run.x[held, 3] == 0.0)
    assert np.allclose(run["kappa_f"][held], -1.0)
    assert np.all(np.isfinite(run.y)) and np.all(np.isfinite(run.x))
    assert run.x[:, 3:].min() >= 0.0
    assert run.x[-1, 3] > 0.5 * run.x[-1, 0] / vehicle.Re  # spun up again


def test_release_torque_band(vehicle):
    """The band delays the release: a margin below the band keeps the wheel locked."""
    fx_lock, _ = tyre_forces(-1.0, 0.0, vehicle, "front", pure=True)
    tb_release = -vehicle.Re * float(fx_lock) / vehicle.beta
    w = 30 / vehicle.Re
    # 5 N m of front margin: released with a 1 N m band, held with a 10 N m band
    tb = tb_release - 5 / vehicle.beta
    sig = InputSignal([0.0, 1.0], [[0, 1500.0], [0, tb]])
    a = simulate([30, 0, 0, w, w], sig, 1.5, vehicle, settings=SimulationSettings(lock_band=1))
    b = simulate([30, 0, 0, w, w], sig, 1.5, vehicle, settings=SimulationSettings(lock_band=10))
    assert [e.kind for e in a.events] == ["lock", "release"]
    assert [e.kind for e in b.events] == ["lock"]


def test_low_speed_stop(vehicle):
    w = 5 / vehicle.Re
    run = simulate([5, 0, 0, w, w], [0.0, 600.0], 10.0, vehicle)
    assert run.status is Status.EVENT_STOP and run.success
    assert run.x[-1, 0] == pytest.approx(1.0, abs=1e-6)
    assert run.events[-1].kind == "low_speed"
    assert np.all(np.isfinite(run.x)) and run.x[:, 3:].min() >= 0


def test_hard_braking_in_a_turn_never_goes_negative(vehicle):
    w = 25 / vehicle.Re
    run = simulate([25, 0.5, 0.2, w, w], [0.05, 2000.0], 8.0, vehicle)
    assert run.success
    assert run.x[:, 3:].min() >= 0 and np.all(np.isfinite(run.y))
    assert run.locked[:, 0].any() and run.locked[:, 1].any()  # both lock at 2000 N m


def test_time_varying_inputs_and_callable(vehicle):
    x0, _ = paper_case(1)
    lin = InputSignal([0.0, 5.0], [[0.0, 0.0], [0.01, 300.0]], kind="linear")
    a = simulate(x0, lin, 2.0, vehicle)
    b = simulate(x0, lambda t: [0.002 * t, 60.0 * t], 2.0, vehicle)
    assert np.abs(a.x - b.x).max() < 1e-6
    assert a.u[-1] == pytest.approx([0.004, 120.0])


def test_equivalent_system_reaches_its_equilibrium(vehicle):
    model = build_model("equivalent")
    w = 30 / vehicle.Re
    run = simulate([0.0, 0.0, w, w], [0.004, 100.0], 20.0, vehicle, form="equivalent", vx=30.0)
    assert run.success
    assert np.all(run["vx"] == 30.0)
    res = model.rhs(run.x[-1], run.u[-1], model.p(vehicle, vx=30.0))
    assert np.linalg.norm(res) < 1e-5


def test_round_trip_and_csv(tmp_path):
    x0, u = paper_case(2)
    run = simulate(x0, u, 0.5)
    again = Trajectory.from_dict(run.to_dict())
    assert np.array_equal(again.x, run.x) and again.status is run.status
    path = run.to_csv(tmp_path / "t.csv")
    header = path.read_text().splitlines()[0].split(",")
    assert header[:6] == ["t", "vx", "vy", "r", "wf", "wr"]
    assert {"kappa_f", "alpha_r", "Fyf", "locked_f", "locked_r"} <= set(header)
    data = np.loadtxt(path, delimiter=",", skiprows=1)
    assert np.allclose(data[:, 1:6], run.x, rtol=1e-9)


@pytest.mark.parametrize(
    "kwargs,fragment",
    [
        (dict(x0=[30, 0, 0, 1], u=[0, 0]), "x0 must have 5"),
        (dict(x0=[30, 0, 0, -1, 1], u=[0, 0]), "wheel speeds"),
        (dict(x0=[30, 0, 0, 1, 1], u=[0, -3]), "Tb = -3"),
        (dict(x0=[30, 0, 0, 1, 1], u=[0, np.nan]), "finite"),
        (dict(x0=[0.5, 0, 0, 1, 1], u=[0, 0]), "v_stop"),
        (dict(x0=[30, 0, 0, 1, 1], u=[0, 0], t_final=-1), "t_final"),
        (dict(x0=[30, 0, 0, 1, 1], u=[0, 0], dt=0), "dt"),
    ],
)
def test_bad_inputs(kwargs, fragment):
    with pytest.raises(ValueError, match=None) as err:
        simulate(**kwargs)
    assert fragment in str(err.value)


def test_settings_validation():
    with pytest.raises(ValueError, match="method"):
        SimulationSettings(method="RK45")  # type: ignore[arg-type]
    assert SimulationSettings().method == "LSODA"
    with pytest.raises(ValueError, match="rtol"):
        SimulationSettings(rtol=0)
    with pytest.raises(ValueError, match="unknown solver_options"):
        SimulationSettings(solver_options={"foo": 1})
    with pytest.raises(ValueError, match="unknown simulation setting"):
        SimulationSettings.from_dict({"rtoll": 1e-6})
    assert SimulationSettings.from_dict({"rtol": 1e-6}).rtol == 1e-6
