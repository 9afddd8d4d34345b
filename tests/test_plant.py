"""The hybrid plant step: equal to simulate(), never crashing, spin stop, pose."""

import numpy as np
import pytest

from vehstab.core.status import Status
from vehstab.models import HybridPlant, InputSignal, SimulationSettings, simulate
from vehstab.region import solve_equilibrium


def _zoh_signal(t_steps, rng):
    u = np.column_stack([rng.uniform(-0.03, 0.03, t_steps.size),
                         rng.uniform(0, 700, t_steps.size)])
    return InputSignal(t_steps, u, kind="zoh")


def test_step_loop_equals_simulate_and_tight_reference(vehicle, rng):
    dt = 0.05
    tk = np.arange(0, 2.0, dt)
    sig = _zoh_signal(tk, rng)
    w = 30 / vehicle.Re
    x0 = [30.0, 0.1, 0.1, w, w]
    st = SimulationSettings(pose=True)
    run = simulate(x0, sig, 2.0, vehicle, dt=dt, settings=st)
    plant = HybridPlant(vehicle, settings=st)
    s = plant.initial_state(x0)
    xs = [s.xa]
    for k, t in enumerate(tk):
        res = plant.advance(s, sig.u[k], t + dt)
        assert res.status is Status.SUCCESS
        s = res.state
        xs.append(s.xa)
    X = np.array(xs)
    assert run.status is Status.SUCCESS and run.t.size == X.shape[0]
    assert np.abs(X[:, :5] - run.x).max() < 1e-12
    assert np.abs(X[:, 5:] - run.pose).max() < 1e-12
    ref = simulate(x0, sig, 2.0, vehicle, dt=dt,
                   settings=SimulationSettings(method="Radau", rtol=1e-12, atol=1e-12))
    assert np.abs(ref.x - run.x).max() < 1e-6


def _grid_row(d):
    """One delta row of the crash grid (a process of its own): (tb, status, message, ok)."""
    from vehstab.models import paper_vehicle

    vehicle = paper_vehicle()
    w = 30 / vehicle.Re
    out = []
    for tb in np.linspace(0, 900, 6):
        run = simulate([30, 0.1, 0.1, w, w], [d, tb], 5.0, vehicle)
        ok = bool(np.all(run.x[:, 3:] >= 0) and np.all(np.isfinite(run.x)))
        out.append((float(tb), run.status, run.message, ok))
    return out


@pytest.mark.slow
def test_no_crash_on_the_grid_that_crashed():
    """6 x 6 grid (delta <= 0.06 rad, Tb <= 900 N m): SciPy's event bracketing raised in 4
    runs (LSODA's dense output); now every run ends with a status. (Rows on 2 processes:
    runs without a spin stop slide on to a crawl, 50 s one after another.)"""
    import multiprocessing as mp
    from concurrent.futures import ProcessPoolExecutor

    with ProcessPoolExecutor(2, mp_context=mp.get_context("spawn")) as ex:
        rows = list(ex.map(_grid_row, np.linspace(0, 0.06, 6)))
    bad = []
    for d, row in zip(np.linspace(0, 0.06, 6), rows, strict=True):
        for tb, status, message, ok in row:
            assert isinstance(status, Status) and ok, (d, tb)
            if status is Status.FAILED:
                bad.append((d, tb, message))
    # the runs that spin down to a crawl may chatter; they say so, they do not raise
    assert all("chattering" in m or "integrator" in m for *_, m in bad)


def test_spin_stop(vehicle):
    w = 30 / vehicle.Re
    st = SimulationSettings(max_sideslip=0.5)
    run = simulate([30, 0.1, 0.1, w, w], [0.06, 360.0], 5.0, vehicle, settings=st)
    assert run.status is Status.EVENT_STOP and run.events[-1].kind == "spin"
    beta = np.arctan2(run.x[:, 1], run.x[:, 0])
    assert abs(abs(beta[-1]) - 0.5) < 1e-6 and np.all(np.abs(beta[:-1]) <= 0.5 + 1e-9)
    # without the spin stop the same run slides on far past it
    free = simulate([30, 0.1, 0.1, w, w], [0.06, 360.0], 5.0, vehicle)
    assert np.abs(np.arctan2(free.x[:, 1], free.x[:, 0])).max() > 1.0


def test_stop_uses_total_speed(vehicle):
    plant = HybridPlant(vehicle)
    with pytest.raises(ValueError, match="hypot"):
        plant.initial_state([0.5, 0.6, 0.0, 1.0, 1.0])
    # vx below v_stop but the total speed above it: a valid start
    s = plant.initial_state([0.9, 0.6, 0.0, 0.9 / vehicle.Re, 0.9 / vehicle.Re])
    assert s.running


def test_pose_against_analytic_circle(vehicle):
    """Equivalent system at its stable steady turn: constant speed and yaw rate, so the
    ground path is a circle of radius hypot(vx, vy) / r about a fixed centre."""
    vx = 20.0
    w = vx / vehicle.Re
    e = solve_equilibrium(vx, 0.01, 0.0, vehicle, guess=[0.0, 0.05, w, w])
    assert e.stable
    z = e.x[1:]
    plant = HybridPlant(vehicle, form="equivalent", vx=vx,
                        settings=SimulationSettings(pose=True, rtol=1e-11, atol=1e-11))
    s = plant.initial_state(z)
    T = 4.0
    res = plant.advance(s, [0.01, 0.0], T, t_eval=np.linspace(0.1, T, 40))
    V, r = np.hypot(vx, z[0]), z[1]
    R = V / r
    heading0 = np.arctan2(z[0], vx)  # velocity direction at psi = 0
    cx, cy = -R * np.sin(heading0), R * np.cos(heading0)
    XY = res.xa[:, 4:6]
    assert np.abs(np.hypot(XY[:, 0] - cx, XY[:, 1] - cy) - abs(R)).max() < 1e-6
    assert res.xa[-1, 6] == pytest.approx(r * T, rel=1e-9)


def test_failures_are_status_not_exceptions(vehicle):
    st = SimulationSettings(max_switches=1)
    w = 30 / vehicle.Re
    plant = HybridPlant(vehicle, settings=st)
    s = plant.initial_state([30, 0, 0, w, w])
    res = plant.advance(s, [0.0, 2000.0], 3.0)  # locks the front wheel: a second switch
    assert res.status is Status.FAILED and "chattering" in res.message
    again = plant.advance(res.state, [0, 0], 4.0)
    assert again.status is Status.FAILED and "stopped" in again.message


def test_bad_inputs_named(vehicle):
    with pytest.raises(ValueError, match="Tb = -5000"):
        InputSignal([0, 1], [[0.01, 300], [0.01, -5000]], kind="linear")
    with pytest.raises(ValueError, match="max_sideslip"):
        SimulationSettings(max_sideslip=-1)
    with pytest.raises(ValueError, match="output points"):
        simulate([30, 0, 0, 134, 134], [0, 0], 5.0, dt=1e-9)
    with pytest.raises(TypeError, match="t_final"):
        simulate([30, 0, 0, 134, 134], [0, 0], "5")
    with pytest.raises(TypeError, match="vehicle"):
        HybridPlant("x")
