"""Energy budget of a trajectory: closure, hand-checkable terms, the issue's figures."""

import numpy as np
import pytest

from vehstab.models import (
    POWER_NAMES,
    InputSignal,
    SimulationSettings,
    paper_case,
    paper_vehicle,
    simulate,
)

ENERGY = SimulationSettings(energy=True)


@pytest.mark.parametrize("case", [1, 2, 3])
def test_budget_closes_on_the_paper_cases(case):
    x0, u = paper_case(case)
    E = simulate(x0, u, 5.0, settings=ENERGY).energy()
    assert E.max_relative_error < 1e-6
    # slip and drag dissipate; nothing but the inertia force (absent here) adds energy
    for name in ("slip_long_f", "slip_long_r", "slip_lat_f", "slip_lat_r", "drag_x",
                 "brake_f", "brake_r"):
        assert E.term(name)[-1] <= 1e-9
    assert np.all(E.term("inertia") == 0)


def test_paper_lateral_energy_rises_in_its_stable_cases():
    """The issue's figures: cases 1 and 2 settle to a steady turn while the
    lateral-plus-yaw energy rises from 22.5 J to 63 J and 164 J."""
    got = []
    for case in (1, 2):
        x0, u = paper_case(case)
        E = simulate(x0, u, 5.0, settings=ENERGY).energy()
        got.append((E.lateral_yaw[0], E.lateral_yaw[-1]))
    assert got[0][0] == pytest.approx(22.5, abs=0.05)
    assert got[0][1] == pytest.approx(63.0, abs=0.5) and got[1][1] == pytest.approx(164, abs=1)


def test_budget_closes_with_random_inputs_and_wheel_lock(rng):
    car = paper_vehicle()
    w = 30 / car.Re
    t = np.arange(0, 4.0, 0.25)
    u = np.column_stack([rng.uniform(-0.03, 0.03, t.size), rng.uniform(0, 1400, t.size)])
    run = simulate([30, 0.1, 0.1, w, w], InputSignal(t, u, "linear"), 4.0, car,
                   settings=ENERGY)
    assert any(e.kind == "lock" for e in run.events)  # the budget goes through lock
    assert run.energy().max_relative_error < 1e-6


def test_budget_closes_on_a_locked_wheel():
    car = paper_vehicle()
    w = 30 / car.Re
    run = simulate([30, 0, 0, w, w], [0.01, 2000.0], 3.0, car, settings=ENERGY)
    assert run.locked[:, 0].any()
    E = run.energy()
    assert E.max_relative_error < 1e-6
    # while the front wheel is locked its brake does no work (w = 0)
    i = np.flatnonzero(run.locked[:, 0])
    assert np.ptp(E.term("brake_f")[i]) < 1e-6 * E.total[0]


def test_straight_braking_by_hand():
    """delta = 0, no drag: the lateral terms vanish, and the brake work of each wheel is
    its share beta (1 - beta) of Tb times the integral of its own speed (trapezoid of
    the sampled trajectory: an independent quadrature)."""
    car = paper_vehicle().with_values({"Cair_x": 0.0, "Cair_y": 0.0})
    w = 30 / car.Re
    Tb = 500.0
    run = simulate([30, 0, 0, w, w], [0.0, Tb], 3.0, car, dt=0.001, settings=ENERGY)
    E = run.energy()
    for name in ("slip_lat_f", "slip_lat_r", "drag_x", "drag_y", "exchange"):
        assert np.abs(E.term(name)).max() < 1e-9
    wf, wr = run["wf"], run["wr"]
    bf = -car.beta * Tb * np.trapezoid(wf, run.t)
    br = -(1 - car.beta) * Tb * np.trapezoid(wr, run.t)
    assert E.term("brake_f")[-1] == pytest.approx(bf, rel=1e-6)
    assert E.term("brake_r")[-1] == pytest.approx(br, rel=1e-6)
    assert E.max_relative_error < 1e-6


def test_paper_form_inertia_work():
    """With the inertia force FI = Tb/Re + Fwx(vx0) its work FI * integral(vx) enters."""
    car = paper_vehicle()
    x0, u = paper_case(2)
    run = simulate(x0, u, 3.0, car, form="paper", vx0=30.0, dt=0.001, settings=ENERGY)
    E = run.energy()
    assert E.max_relative_error < 1e-6
    FI = u[1] / car.Re + 0.5 * car.rho * car.Cair_x * car.AL_x * 30.0**2
    assert E.term("inertia")[-1] == pytest.approx(FI * np.trapezoid(run["vx"], run.t),
                                                  rel=1e-6)
    with pytest.raises(ValueError, match="5-state"):
        simulate(x0[1:], u, 1.0, car, form="equivalent", vx=30.0, settings=ENERGY)
    assert len(POWER_NAMES) == 10
    with pytest.raises(ValueError, match="energy=True"):
        simulate(x0, u, 1.0, car).energy()
